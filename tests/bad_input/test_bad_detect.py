"""Bad detector inputs: ``detect`` flags and stages, results CSVs and datasets of ``detect eval``."""
from __future__ import annotations

import io

import numpy as np
import pytest
from conftest import ascii_ply, cli_error, synthetic_views, write

from detect import cli as detect_cli
from gen.errors import InputError

ROW = "1,2,1,0.5,1 0 0 0 1 0 0 0 1,0 0 700,0.1\n"
HEAD = "scene_id,im_id,obj_id,score,R,t,time\n"


def test_no_stage_and_an_unknown_stage(capsys):
    cli_error(capsys, detect_cli.main, [], "detect", "no stage given")
    cli_error(capsys, detect_cli.main, ["find"], "detect", "unknown stage 'find'")


def test_run_without_a_frame_or_dataset(tmp_path, capsys):
    cli_error(capsys, detect_cli.main, ["run", "--codebook", tmp_path, "--out", tmp_path / "o"], "detect run",
              "give --dataset DIR, or --rgb, --depth and --K")


def test_run_with_a_folder_that_is_no_codebook(scene, tmp_path, capsys):
    (tmp_path / "nocb").mkdir()
    cli_error(capsys, detect_cli.main, ["run", "--codebook", tmp_path / "nocb", "--dataset", scene, "--out",
                                        tmp_path / "o"], "detect run", tmp_path / "nocb" / "manifest.json")
    assert not (tmp_path / "o" / "results.csv").exists()


@pytest.mark.parametrize("text,words", [
    (None, "cannot read the results"), ("scene_id,im_id,obj_id\n", "missing columns ['score', 'R', 't', 'time']"),
    (HEAD + "1,2,1,0.5,1 0 0 0 1 0 0 0 1,0 0,0.1\n", "line 2: not a BOP result row"),
    (HEAD + "1,2,1,high,1 0 0 0 1 0 0 0 1,0 0 700,0.1\n", "line 2: not a BOP result row"),
    (HEAD + "1,2,1,0.5,1 0 0 0 1 0 0 0 2,0 0 700,0.1\n", "line 2: R is not a rotation"),
    (HEAD + "5,0,1,0.5,1 0 0 0 1 0 0 0 1,0 0 700,0.1\n", "frames are not in"),
])
def test_eval_refuses_bad_results(scene, tmp_path, capsys, text, words):
    write(scene.parents[1] / "models" / "obj_000001.ply", ascii_ply())   # the fixture's dataset has none
    f = tmp_path / "results.csv"
    if text is not None:
        f.write_text(text)
    line = cli_error(capsys, detect_cli.main, ["eval", "--results", f, "--dataset", scene.parents[1]], "detect eval", f)
    assert words in line
    assert not (tmp_path / "report.json").exists()


def test_eval_needs_the_models(scene, tmp_path, capsys):
    f = tmp_path / "results.csv"
    f.write_text(HEAD + ROW.replace("1,2,1", "0,0,1", 1))
    info = scene.parents[1] / "models" / "models_info.json"
    info.unlink()
    cli_error(capsys, detect_cli.main, ["eval", "--results", f, "--dataset", scene.parents[1], "--json",
                                        tmp_path / "report.json"], "detect eval", "no models/models_info.json")
    assert not (tmp_path / "report.json").exists()


@pytest.fixture(scope="module")
def card_codebook(tmp_path_factory):
    """A one-object codebook (id 1) of synthetic card views, with a box mesh as the views' model
    (what verification renders)."""
    import trimesh

    from codebook import build
    from gen.models import Model, save_prepared
    root = tmp_path_factory.mktemp("detcb")
    views = synthetic_views(root / "obj_000001", 1)
    box = trimesh.creation.box((60.0, 50.0, 20.0))
    save_prepared(Model(np.asarray(box.vertices), np.asarray(box.faces), None), views / "model.npz")
    return build.main({"step": 8, "threads": 1, "inplane": [0.0]}, {1: views}, root / "cb", log=io.StringIO())


KF = np.array([[572.4, 0, 325.3], [0, 573.6, 242.0], [0, 0, 1]])


def _frame():
    rgb = np.random.default_rng(0).integers(0, 255, (480, 640, 3), dtype=np.uint8)
    return rgb, np.full((480, 640), 800.0, np.float32)


@pytest.mark.parametrize("case,words", [
    ("size", "rgb is 640x240 but depth is 640x480"), ("metres", "looks like metres"),
    ("zeros", "has no valid pixel"), ("nan", "has no valid pixel"),
    ("K", "principal point (1325.3, 242.0) is far outside the 640x480 image"),
])
def test_the_detector_refuses_a_bad_frame(card_codebook, case, words):
    from detect.pipeline import Detector
    rgb, depth = _frame()
    K = KF.copy()
    if case == "size":
        rgb = rgb[:240]
    elif case == "metres":
        depth = depth / 1000
    elif case == "zeros":
        depth = depth * 0
    elif case == "nan":
        depth = depth * np.nan
    elif case == "K":
        K[0, 2] = 1325.3
    with pytest.raises(InputError, match=None) as e:
        Detector(card_codebook)(rgb, depth, K)
    assert words in str(e.value)


def test_the_manifest_records_the_diameter_of_the_views_model(card_codebook):
    import json
    rec = json.loads((card_codebook / "manifest.json").read_text())["objects"]["1"]
    assert abs(rec["diameter"] - np.sqrt(60 ** 2 + 50 ** 2 + 20 ** 2)) < 1e-3     # the box's diagonal


def test_a_frame_with_no_object_gives_no_detections(card_codebook):
    from detect.pipeline import Detector
    rgb, depth = _frame()                                  # a flat wall of noise: nothing to find
    assert Detector(card_codebook)(np.zeros_like(rgb), depth, KF) == []


def test_a_descriptor_other_than_the_codebooks_is_refused(card_codebook, tmp_path):
    from codebook.descriptors import make_descriptor, save_descriptor
    from detect.pipeline import Detector
    w = save_descriptor(make_descriptor("cae", 64), tmp_path / "cae64.safetensors")
    with pytest.raises(InputError) as e:
        Detector(card_codebook, descriptor=w)
    assert str(w) in str(e.value) and "feature_dim: 64 vs 128" in str(e.value)


def test_detect_run_takes_the_codebooks_descriptor_from_another_path_and_refuses_another(card_codebook, scene,
                                                                                         tmp_path, capsys):
    """``detect run --descriptor W``: a copy of the codebook's weights elsewhere runs (and is recorded);
    other weights are one line naming the file and what differs, before any frame."""
    import json
    import shutil

    from codebook import manifest as mf
    from codebook.descriptors import make_descriptor, save_descriptor
    copy = tmp_path / "moved" / "cae128.safetensors"
    copy.parent.mkdir()
    shutil.copy(mf.read(card_codebook)["descriptor"]["weights"], copy)
    out = tmp_path / "ok"
    assert detect_cli.main(["run", "--codebook", str(card_codebook), "--dataset", str(scene), "--descriptor",
                            str(copy), "--out", str(out), "--no-pictures"]) == 0
    assert json.loads((out / "conf.json").read_text())["inputs"]["descriptor"] == str(copy.resolve())
    capsys.readouterr()   # the run's progress lines
    w = save_descriptor(make_descriptor("cae", 64), tmp_path / "cae64.safetensors")
    cli_error(capsys, detect_cli.main, ["run", "--codebook", card_codebook, "--dataset", scene, "--descriptor", w,
                                        "--out", tmp_path / "o"], "detect run", str(w), "feature_dim: 64 vs 128")
    assert not (tmp_path / "o" / "frames").exists()


def test_unknown_objects_are_refused_before_any_frame(card_codebook, scene, tmp_path, capsys):
    cli_error(capsys, detect_cli.main, ["run", "--codebook", card_codebook, "--dataset", scene, "--objects", "1", "9",
                                        "--out", tmp_path / "o"], "detect run", "--objects [9]", card_codebook)
    assert not (tmp_path / "o" / "frames").exists()


def test_an_unreadable_frame_is_reported_and_the_others_go_on(card_codebook, scene, tmp_path, capsys):
    (scene / "rgb" / "000000.png").write_bytes(b"not a png")
    out = tmp_path / "o"
    assert detect_cli.main(["run", "--codebook", str(card_codebook), "--dataset", str(scene), "--out", str(out),
                            "--no-pictures"]) == 0
    err = capsys.readouterr().err
    assert "frame 0/0: skipped" in err and str(scene / "rgb" / "000000.png") in err
    assert sorted(p.name for p in (out / "frames").iterdir()) == ["000000_000000.json", "000000_000001.json"]
    from detect.run import read_frame_record        # recorded as unreadable, so eval counts it missed
    assert read_frame_record(out / "frames" / "000000_000000.json")["status"] == "unreadable"
    assert read_frame_record(out / "frames" / "000000_000001.json")["status"] == "detected"
    assert "1 frames detected, 1 missing or unreadable" in err
    assert (out / "results.csv").is_file()


@pytest.mark.parametrize("targets,words", [
    (None, "cannot read"),
    ('[{"scene_id": 0, "im_id": 5, "obj_id": 1, "inst_count": 1}]', "scene 0 image 5 is not in"),
    ('[{"scene_id": 0, "im_id": 0, "obj_id": 7, "inst_count": 1}]', "no ground-truth instance of object 7"),
    ('[{"scene_id": 0, "im_id": 0, "obj_id": 1}]', "inst_count"),
])
def test_eval_bop_refuses_bad_targets(scene, tmp_path, capsys, targets, words):
    """``detect eval --protocol bop --targets F``: a bad targets file is one line naming the file and the entry; no
    report."""
    write(scene.parents[1] / "models" / "obj_000001.ply", ascii_ply())
    f = tmp_path / "results.csv"
    f.write_text(HEAD + ROW.replace("1,2,1", "0,0,1", 1))
    tg = tmp_path / "targets.json"
    if targets is not None:
        tg.write_text(targets)
    line = cli_error(capsys, detect_cli.main, ["eval", "--results", f, "--dataset", scene.parents[1], "--protocol",
                                               "bop", "--targets", tg, "--json", tmp_path / "report.json"],
                     "detect eval", tg)
    assert words in line
    assert not (tmp_path / "report.json").exists()


def test_linemod_names_a_missing_views_folder(scene, tmp_path, capsys):
    """``detect linemod --views``: a views folder that is not there is named; nothing is trained."""
    missing = tmp_path / "nowhere"
    cli_error(capsys, detect_cli.main, ["linemod", "--views", missing, "--dataset", scene.parents[1], "--out",
                                        tmp_path / "o"], "detect linemod", missing)
    assert not (tmp_path / "o" / "model").exists() and not (tmp_path / "o" / "results.csv").exists()
