"""Bad detector inputs that could lose, mix or wrongly trust data: ``detect run``
resume and fingerprints, splits, ``--overwrite``, missing and unreadable frames, ``detect eval``'s
flags and results rows, frame records.

Each CLI refusal: exit 2, one line naming the culprit (conftest's ``cli_error``), the old output
intact by sha256 and nothing half-written; each accepted case: the outputs a user relies on.
"""
from __future__ import annotations

import hashlib
import io
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import cli_error, leftovers, synthetic_views, write

from detect import cli as detect_cli
from detect.run import read_frame_record
from gen.errors import FormatError
from gen.formats.png import read_png, write_png

HEAD = "scene_id,im_id,obj_id,score,R,t,time\n"
GOOD_R = "0 -1 0 1 0 0 0 0 1"


@pytest.fixture(scope="module")
def cb(tmp_path_factory):
    """A one-object codebook (id 1) of synthetic card views with a box mesh (as test_bad_detect's)."""
    import trimesh

    from codebook import build
    from gen.models import Model, save_prepared
    root = tmp_path_factory.mktemp("trustcb")
    views = synthetic_views(root / "obj_000001", 1)
    box = trimesh.creation.box((60.0, 50.0, 20.0))
    save_prepared(Model(np.asarray(box.vertices), np.asarray(box.faces), None), views / "model.npz")
    return build.main({"step": 8, "threads": 1, "inplane": [0.0]}, {1: views}, root / "cb", log=io.StringIO())


@pytest.fixture
def ds(scene):
    """The dataset root of conftest's two-frame scene (split 'test', scene 0), with its object's mesh:
    the codebook's box (detect run refuses a dataset mesh of another shape under the same id)."""
    import trimesh

    from gen.formats.ply import write_ply
    root = scene.parents[1]
    box = trimesh.creation.box((60.0, 50.0, 20.0))
    write_ply(root / "models" / "obj_000001.ply", np.asarray(box.vertices), np.asarray(box.faces), None)
    return root


def run(capsys, cb, dataset, out, *extra, pictures=False):
    """``detect run`` in-process: (exit code, stderr)."""
    argv = ["run", "--codebook", cb, "--dataset", dataset, "--out", out, *extra] + ([] if pictures else ["--no-pictures"])
    code = detect_cli.main([str(a) for a in argv])
    return code, capsys.readouterr().err


def evaluate(capsys, results, dataset, *extra) -> dict:
    rep = Path(results).parent / "report.json"
    assert detect_cli.main(["eval", "--results", str(results), "--dataset", str(dataset), "--json", str(rep),
                            *map(str, extra)]) == 0, capsys.readouterr().err
    capsys.readouterr()
    return json.loads(rep.read_text())


def digest(folder) -> dict:
    """{relative path: sha256} of every file below ``folder``."""
    folder = Path(folder)
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def csv_rows(path) -> list[str]:
    """A results CSV's lines without the wall-clock ``time`` column."""
    return [line.rsplit(",", 1)[0] for line in Path(path).read_text().splitlines()]


# --- fingerprints that see the images ------------------------------------------------------------
@pytest.mark.parametrize("change", ["rgb", "depth", "both", "touch", "same-bytes-rewritten"])
def test_a_dataset_made_again_in_place_is_detected_again(cb, ds, tmp_path, capsys, change):
    """Images changed in place with byte-identical JSON: the changed frame is detected again, the
    other reused; a file touched or rewritten with the same bytes is reused (its sha256 is equal)."""
    out = tmp_path / "o"
    assert run(capsys, cb, ds, out)[0] == 0
    sc = ds / "test" / "000000"
    f0, f1 = out / "frames" / "test" / "000000_000000.json", out / "frames" / "test" / "000000_000001.json"
    before = (f0.read_bytes(), f1.stat().st_mtime_ns)
    if change in ("rgb", "both"):
        write_png(sc / "rgb" / "000000.png", 255 - read_png(sc / "rgb" / "000000.png"))
    if change in ("depth", "both"):
        write_png(sc / "depth" / "000000.png", read_png(sc / "depth" / "000000.png") + 5)
    if change == "touch":
        (sc / "rgb" / "000000.png").touch()
    if change == "same-bytes-rewritten":
        data = (sc / "depth" / "000000.png").read_bytes()
        (sc / "depth" / "000000.png").unlink()
        (sc / "depth" / "000000.png").write_bytes(data)
    code, err = run(capsys, cb, ds, out)
    assert code == 0, err
    again = change in ("rgb", "depth", "both")
    assert ("scene 0 image 0:" in err) == again and "scene 0 image 1:" not in err
    assert f1.stat().st_mtime_ns == before[1]                     # the other frame reused
    rec = read_frame_record(f0)
    for k in ("rgb", "depth"):
        assert rec["files"][k]["sha256"] == hashlib.sha256((sc / k / "000000.png").read_bytes()).hexdigest()
    assert (f0.read_bytes() != before[0]) == again


# --- splits --------------------------------------------------------------------------------------
@pytest.fixture
def two_splits(ds):
    """The dataset with a second split 'val' holding scene 0 too, its object 100 mm farther."""
    val = ds / "val" / "000000"
    shutil.copytree(ds / "test" / "000000", val)
    gt = json.loads((val / "scene_gt.json").read_text())
    for insts in gt.values():
        for i in insts:
            i["cam_t_m2c"][2] += 100.0
    (val / "scene_gt.json").write_text(json.dumps(gt))
    return ds


def _gt_rows(scene_dir) -> str:
    gt = json.loads((scene_dir / "scene_gt.json").read_text())
    return "".join(f"0,{im},{i['obj_id']},0.9,{' '.join(map(str, i['cam_R_m2c']))},{' '.join(map(str, i['cam_t_m2c']))},"
                   f"0.1\n" for im, insts in gt.items() for i in insts)


def test_two_splits_with_one_scene_id_are_both_detected_and_scored_apart(cb, two_splits, tmp_path, capsys):
    ds, out = two_splits, tmp_path / "o"
    code, err = run(capsys, cb, ds, out)
    assert code == 0, err
    assert "4 frames detected" in err
    assert sorted(p.name for p in (out / "frames").iterdir()) == ["test", "val"]
    for split in ("test", "val"):
        assert sorted(p.name for p in (out / "frames" / split).iterdir()) == ["000000_000000.json",
                                                                              "000000_000001.json"]
        assert all(read_frame_record(p)["split"] == split for p in (out / "frames" / split).iterdir())
    assert not (out / "results.csv").exists()
    for split in ("test", "val"):                                 # each CSV: exactly its split's ground truth
        res = out / f"results_{split}.csv"
        assert len(csv_rows(res)) >= 1
        res.write_text(HEAD + _gt_rows(ds / split / "000000"))
        rep = evaluate(capsys, res, ds)
        assert rep["split"] == split and rep["frames"] == 2
        assert (rep["tp"], rep["fp"], rep["fn"]) == (2, 0, 0), rep


@pytest.mark.parametrize("dataset,ok", [("root", False), ("test", True), ("val", True)])
def test_a_csv_of_no_run_on_a_root_with_one_scene_id_twice(two_splits, tmp_path, capsys, dataset, ok):
    """A results CSV from elsewhere: the root with scene 0 in two splits is refused (naming both);
    a split folder is scored on its own ground truth."""
    res = tmp_path / "elsewhere" / "results.csv"
    write(res, HEAD + _gt_rows(two_splits / "test" / "000000"))
    target = two_splits if dataset == "root" else two_splits / dataset
    if not ok:
        cli_error(capsys, detect_cli.main, ["eval", "--results", res, "--dataset", target], "detect eval",
                  "scene 0 is in two splits", two_splits / "test" / "000000", two_splits / "val" / "000000")
        return
    rep = evaluate(capsys, res, target)
    assert rep["tp"] == (2 if dataset == "test" else 0) and rep["fn"] == (0 if dataset == "test" else 2)


# --- missing and unreadable frames ---------------------------------------------------------------
def _break(sc, case):
    if case == "missing rgb":
        (sc / "rgb" / "000001.png").unlink()
        return sc / "rgb" / "000001.png"
    if case == "missing depth":
        (sc / "depth" / "000001.png").unlink()
        return sc / "depth" / "000001.png"
    if case == "truncated rgb":
        p = sc / "rgb" / "000001.png"
        p.write_bytes(p.read_bytes()[:200])
        return p
    if case == "truncated depth":
        p = sc / "depth" / "000001.png"
        p.write_bytes(p.read_bytes()[:-30])
        return p
    if case == "8-bit depth":
        p = sc / "depth" / "000001.png"
        write_png(p, np.clip(read_png(p) // 4, 0, 255).astype(np.uint8))
        return p
    if case == "rgb not a png":
        p = sc / "rgb" / "000001.png"
        p.write_text("hello")
        return p
    raise AssertionError(case)


CASES = ["missing rgb", "missing depth", "truncated rgb", "truncated depth", "8-bit depth", "rgb not a png"]


@pytest.mark.parametrize("case", CASES)
def test_a_missing_or_unreadable_frame_is_reported_counted_and_scored_as_missed(cb, ds, tmp_path, capsys, case):
    sc = ds / "test" / "000000"
    culprit = _break(sc, case)
    out = tmp_path / "o"
    code, err = run(capsys, cb, ds, out)
    assert code == 0, err
    assert "Traceback" not in err
    lines = [line for line in err.splitlines() if "frame test/0/1" in line and str(culprit) in line]
    assert len(lines) == 1, err                                    # one line naming the file
    assert "1 frames detected, 1 missing or unreadable: frame test/0/1" in err
    rec = read_frame_record(out / "frames" / "test" / "000000_000001.json")
    assert rec["status"] == ("missing" if case.startswith("missing") else "unreadable") and str(culprit) in rec["reason"]
    rep = evaluate(capsys, out / "results.csv", ds)
    assert rep["frames"] == 2 and rep["missing_frames"] == 1 and rep["fn"] >= 1
    assert rep["fn"] + rep["tp"] == 2                              # the missing frame's instance counts
    table = detect_cli.main(["eval", "--results", str(out / "results.csv"), "--dataset", str(ds)])
    assert table == 0 and "1 frames missing or unreadable" in capsys.readouterr().out


@pytest.mark.parametrize("protocol", ["single", "bop"])
def test_every_protocol_counts_a_missing_frames_ground_truth(cb, ds, tmp_path, capsys, protocol):
    _break(ds / "test" / "000000", "missing depth")
    out = tmp_path / "o"
    assert run(capsys, cb, ds, out)[0] == 0
    rep = evaluate(capsys, out / "results.csv", ds, "--protocol", protocol)
    assert rep["missing_frames"] == 1 and rep["targets"] == 2 and rep["frames"] == 2, rep
    assert detect_cli.main(["eval", "--results", str(out / "results.csv"), "--dataset", str(ds), "--protocol",
                            protocol]) == 0
    assert "1 frames missing or unreadable" in capsys.readouterr().out


@pytest.mark.parametrize("case", ["missing rgb", "missing depth", "truncated depth"])
def test_a_frame_whose_file_is_back_is_detected_on_resume(cb, ds, tmp_path, capsys, case):
    sc = ds / "test" / "000000"
    keep = {p: p.read_bytes() for p in (sc / "rgb" / "000001.png", sc / "depth" / "000001.png")}
    _break(sc, case)
    out = tmp_path / "o"
    assert run(capsys, cb, ds, out)[0] == 0
    code, err = run(capsys, cb, ds, out)                           # still missing: reused, counted again
    assert code == 0 and "scene 0 image 1:" not in err and "1 missing or unreadable" in err
    for p, data in keep.items():
        p.write_bytes(data)
    code, err = run(capsys, cb, ds, out)
    assert code == 0 and "scene 0 image 1:" in err and "2 frames detected, 0 missing" in err
    assert read_frame_record(out / "frames" / "test" / "000000_000001.json")["status"] == "detected"


@pytest.mark.parametrize("case", ["missing rgb", "8-bit depth", "truncated rgb"])
def test_when_no_frame_can_be_read_the_run_is_one_error_and_writes_nothing(cb, ds, tmp_path, capsys, case):
    sc = ds / "test" / "000000"
    for im in (0, 1):
        for k in ("rgb", "depth"):
            p = sc / k / f"{im:06d}.png"
            if case == "missing rgb" and k == "rgb":
                p.unlink()
            elif case == "8-bit depth" and k == "depth":
                write_png(p, np.clip(read_png(p) // 4, 0, 255).astype(np.uint8))
            elif case == "truncated rgb" and k == "rgb":
                p.write_bytes(p.read_bytes()[:100])
    out = tmp_path / "o"
    cli_error(capsys, detect_cli.main, ["run", "--codebook", cb, "--dataset", ds, "--out", out, "--no-pictures"],
              "detect run", "none of the 2 frames can be read", sc / ("depth" if case == "8-bit depth" else "rgb"))
    assert not out.exists() and leftovers(tmp_path) == [] and not (tmp_path / "o.lock").exists()


def test_an_8bit_depth_png_is_refused_by_the_frame_reader(ds):
    from gen.formats.bopscene import BopScene
    sc = ds / "test" / "000000"
    _break(sc, "8-bit depth")
    with pytest.raises(FormatError, match=r"depth/000001.png: an 8-bit depth PNG"):
        BopScene(sc).frame(1)
    assert BopScene(sc).frame(0)["depth"].dtype == np.float32


# --- run-level errors: before anything is written ------------------------------------------------
@pytest.mark.parametrize("case", ["check_frame", "no codebook", "unknown object", "unknown preset",
                                  "every frame refused"])
def test_a_run_level_problem_is_one_error_before_any_frame(cb, ds, tmp_path, capsys, monkeypatch, case):
    """... or, when the detector refuses every frame, one line per frame and the error: nothing
    left in the new output folder."""
    from detect import pipeline
    from gen.errors import InputError
    out = tmp_path / "o"
    extra, words, progress = [], [], None
    codebook = cb
    if case == "every frame refused":
        def refuse(self, rgb, depth, K, objects=None, info=None):
            raise InputError("depth looks scaled")
        monkeypatch.setattr(pipeline.Detector, "__call__", refuse)
        words, progress = ["none of the 2 frames could be detected", "frame test/0/0 (unreadable)"], "detect: "
    elif case == "check_frame":
        def check(self, rgb, depth, K):
            raise InputError("depth median 80 mm is far outside the codebook's view distances")
        monkeypatch.setattr(pipeline.Detector, "check_frame", check, raising=False)
        words = ["(the first frame, checked before any is detected)", "depth median 80 mm", ds / "test" / "000000"]
    elif case == "no codebook":
        codebook = tmp_path / "nocb"
        words = [codebook]
    elif case == "unknown object":
        extra, words = ["--objects", "9"], ["--objects [9]"]
    else:
        extra, words = ["--preset", "slowest"], ["--preset"]
    cli_error(capsys, detect_cli.main, ["run", "--codebook", codebook, "--dataset", ds, "--out", out, "--no-pictures",
                                        *extra], "detect run", *words, progress=progress)
    assert not out.exists() and leftovers(tmp_path) == [] and not (tmp_path / "o.lock").exists()


# --- --overwrite ---------------------------------------------------------------------------------
def test_overwrite_removes_the_previous_runs_pictures(cb, ds, tmp_path, capsys):
    out = tmp_path / "o"
    assert run(capsys, cb, ds, out, "--images", "0", "1", pictures=True)[0] == 0
    assert (out / "pictures" / "test" / "000000_000000" / "detections.png").is_file()
    (out / "notes.txt").write_text("mine")                         # not the run's: kept
    code, err = run(capsys, cb, ds, out, "--images", "1", "--overwrite", pictures=True)
    assert code == 0, err
    assert sorted(p.name for p in (out / "pictures" / "test").iterdir()) == ["000000_000001"]
    assert sorted(p.name for p in (out / "frames" / "test").iterdir()) == ["000000_000001.json"]
    assert (out / "notes.txt").read_text() == "mine"
    assert not list(tmp_path.glob(".o.*")) and not (tmp_path / "o.lock").exists() and leftovers(tmp_path) == []


@pytest.mark.parametrize("foreign", ["a file", "conf.json of another tool", "conf.json not JSON", "out is a file",
                                     "results.csv only"])
@pytest.mark.parametrize("overwrite", [False, True])
def test_a_foreign_folder_is_refused_and_untouched(cb, ds, tmp_path, capsys, foreign, overwrite):
    out = tmp_path / "o"
    if foreign == "out is a file":
        write(out, "data")
    else:
        name, text = {"a file": ("thesis.tex", "..."), "conf.json of another tool": ("conf.json", '{"lr": 0.1}'),
                      "conf.json not JSON": ("conf.json", "{"), "results.csv only": ("results.csv", HEAD)}[foreign]
        write(out / name, text)
        write(out / "frames" / "keep.json", "{}")
    before = digest(tmp_path / "o") if out.is_dir() else out.read_bytes()
    cli_error(capsys, detect_cli.main, ["run", "--codebook", cb, "--dataset", ds, "--out", out, "--no-pictures"]
              + (["--overwrite"] if overwrite else []), "detect run", out)
    assert (digest(out) if out.is_dir() else out.read_bytes()) == before
    assert not list(tmp_path.glob(".o.*")) and leftovers(tmp_path) == []


def _old_run(capsys, cb, ds, out):
    assert run(capsys, cb, ds, out, "--images", "0", pictures=True)[0] == 0
    return digest(out)


@pytest.mark.parametrize("case", ["every frame missing", "unknown object", "bad --set", "no codebook",
                                  "check_frame", "every frame refused"])
def test_overwrite_with_a_failing_new_run_keeps_the_old_results(cb, ds, tmp_path, capsys, monkeypatch, case):
    from detect import pipeline
    from gen.errors import InputError
    out = tmp_path / "o"
    old = _old_run(capsys, cb, ds, out)
    args = ["run", "--codebook", cb, "--dataset", ds, "--out", out, "--no-pictures", "--overwrite"]
    progress = None
    if case == "every frame missing":
        for im in (0, 1):
            (ds / "test" / "000000" / "depth" / f"{im:06d}.png").unlink()
        words = ["none of the 2 frames"]
    elif case == "unknown object":
        args += ["--objects", "4"]
        words = ["--objects [4]"]
    elif case == "bad --set":
        args += ["--set", "nonsense_key=1"]
        words = ["nonsense_key"]
    elif case == "no codebook":
        args[2] = tmp_path / "gone"
        words = [tmp_path / "gone"]
    elif case == "check_frame":
        monkeypatch.setattr(pipeline.Detector, "check_frame", lambda self, *a: (_ for _ in ()).throw(
            InputError("K does not fit")), raising=False)
        words = ["K does not fit"]
    else:
        monkeypatch.setattr(pipeline.Detector, "__call__", lambda self, *a, **k: (_ for _ in ()).throw(
            InputError("depth looks scaled")))
        words, progress = ["none of the 2 frames could be detected"], "detect: "
    cli_error(capsys, detect_cli.main, args, "detect run", *words, progress=progress)
    assert digest(out) == old
    assert not list(tmp_path.glob(".o.*")) and leftovers(tmp_path) == []


def test_an_overwrite_run_stopped_part_way_keeps_the_old_run_and_resumes(cb, ds, tmp_path, capsys, monkeypatch):
    """--overwrite of a run of another conf stopped after its first frame: the old run is intact
    (the new one is in the staging sibling); the same command again finishes and swaps it in, as a
    run made in one go (every column but the wall-clock time)."""
    from detect import pipeline
    out, fresh = tmp_path / "o", tmp_path / "fresh"
    old = _old_run(capsys, cb, ds, out)
    real = pipeline.Detector.__call__
    calls = []

    def stop_second(self, *a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(self, *a, **k)

    monkeypatch.setattr(pipeline.Detector, "__call__", stop_second)
    assert run(capsys, cb, ds, out, "--overwrite")[0] == 130
    monkeypatch.setattr(pipeline.Detector, "__call__", real)
    assert digest(out) == old
    staging = tmp_path / ".o.staging"
    assert sorted(p.name for p in (staging / "frames" / "test").iterdir()) == ["000000_000000.json"]
    code, err = run(capsys, cb, ds, out, "--overwrite")
    assert code == 0 and "scene 0 image 0:" not in err and "scene 0 image 1:" in err   # resumed
    assert not staging.exists() and not (out / "pictures").exists()
    assert run(capsys, cb, ds, fresh)[0] == 0
    assert csv_rows(out / "results.csv") == csv_rows(fresh / "results.csv")


@pytest.mark.parametrize("stage", ["after the first rename", "while removing the old run"])
def test_an_interrupted_swap_is_finished_by_the_next_run(cb, ds, tmp_path, capsys, stage):
    from detect import runfolder as rf
    out = tmp_path / "o"
    _old_run(capsys, cb, ds, out)
    assert run(capsys, cb, ds, tmp_path / ".o.staging")[0] == 0       # a complete staging run (all frames)
    new = digest(tmp_path / ".o.staging")
    if stage == "after the first rename":
        (out).rename(tmp_path / ".o.old")
    else:
        shutil.copytree(out, tmp_path / ".o.old")
        shutil.rmtree(tmp_path / ".o.old" / "frames")
        (tmp_path / ".o.staging").rename(tmp_path / "o-new")
        shutil.rmtree(out)
        (tmp_path / "o-new").rename(out)
    rf.recover(out, io.StringIO())
    assert digest(out) == new and not (tmp_path / ".o.old").exists() and not (tmp_path / ".o.staging").exists()


# --- detect eval: flags --------------------------------------------------------------------------
@pytest.fixture
def results(ds, tmp_path):
    f = tmp_path / "results.csv"
    f.write_text(HEAD + f"0,0,1,0.5,{GOOD_R},0 0 700,0.1\n")
    return f


@pytest.mark.parametrize("flag,value", [
    ("--km", "-1"), ("--km", "0"), ("--km", "nan"), ("--km", "inf"), ("--km", "5"), ("--km", "-inf"),
    ("--top", "0"), ("--top", "-1"),
    ("--min-visib", "-0.1"), ("--min-visib", "1.5"), ("--min-visib", "nan"),
    ("--symmetric", "999"), ("--symmetric", "0"),
])
def test_eval_refuses_bad_flags(ds, results, tmp_path, capsys, flag, value):
    rep = tmp_path / "report.json"
    cli_error(capsys, detect_cli.main, ["eval", "--results", results, "--dataset", ds, f"{flag}={value}", "--json", rep],
              "detect eval", f"{flag} {value}")
    assert not rep.exists()


@pytest.mark.parametrize("protocol", ["instances", "single"])
def test_eval_accepts_the_edges_of_its_ranges(ds, results, tmp_path, capsys, protocol):
    rep = evaluate(capsys, results, ds, "--km", "1", "--min-visib", "0", "--top", "1", "--symmetric", "1",
                   "--protocol", protocol)
    assert rep["km"] == 1.0 and rep["symmetric"] == [1]


# --- detect eval: results rows -------------------------------------------------------------------
def _row(col, value):
    vals = {"score": "0.5", "R": GOOD_R, "t": "0 0 700", "time": "0.1"}
    if col == "R":
        vals["R"] = GOOD_R.replace("1 0 0", f"1 {value} 0", 1)
    elif col == "t":
        vals["t"] = f"0 {value} 700"
    else:
        vals[col] = value
    return f"0,0,1,{vals['score']},{vals['R']},{vals['t']},{vals['time']}\n"


@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
@pytest.mark.parametrize("col", ["R", "t", "score", "time"])
def test_eval_refuses_non_finite_numbers_in_results(ds, tmp_path, capsys, col, value):
    f = tmp_path / "results.csv"
    f.write_text(HEAD + f"0,1,1,0.5,{GOOD_R},0 0 700,0.1\n" + _row(col, value))
    line = cli_error(capsys, detect_cli.main, ["eval", "--results", f, "--dataset", ds], "detect eval", f,
                     "line 3", f"column {col}", "not finite")
    assert value in line


@pytest.mark.parametrize("obj", [2, 999, 0, -1])
def test_eval_refuses_unknown_object_ids_in_results(ds, tmp_path, capsys, obj):
    f = tmp_path / "results.csv"
    f.write_text(HEAD + f"0,0,1,0.5,{GOOD_R},0 0 700,0.1\n" + f"0,1,{obj},0.5,{GOOD_R},0 0 700,0.1\n")
    cli_error(capsys, detect_cli.main, ["eval", "--results", f, "--dataset", ds, "--json", tmp_path / "r.json"],
              "detect eval", f, "line 3", f"obj_id {obj} is not an object of the dataset")
    assert not (tmp_path / "r.json").exists()


@pytest.mark.parametrize("data,words", [
    ((HEAD + "0,0,1,0.5,1 0 0 0 1 0 0 0 1,0 0 700,0.1\n").encode("utf-16"), "not a text file"),
    ((HEAD + "0,0,1,0.5,\xe9,0 0 700,0.1\n").encode("latin-1"), "not a text file"),
    ((HEAD + "0,0,1,0.5,1 0 0\x00 0 1 0 0 0 1,0 0 700,0.1\n").encode(), "line 2: not a BOP result row"),
])
def test_eval_refuses_a_results_file_that_is_no_csv_text(ds, tmp_path, capsys, data, words):
    f = tmp_path / "results.csv"
    f.write_bytes(data)
    cli_error(capsys, detect_cli.main, ["eval", "--results", f, "--dataset", ds], "detect eval", f, words)


@pytest.mark.parametrize("col", ["scene_id", "im_id"])
def test_eval_refuses_negative_frame_ids(ds, tmp_path, capsys, col):
    f = tmp_path / "results.csv"
    row = f"-1,0,1,0.5,{GOOD_R},0 0 700,0.1\n" if col == "scene_id" else f"0,-1,1,0.5,{GOOD_R},0 0 700,0.1\n"
    f.write_text(HEAD + row)
    cli_error(capsys, detect_cli.main, ["eval", "--results", f, "--dataset", ds], "detect eval", "line 2",
              f"column {col}: -1 is negative")


# --- frame records -------------------------------------------------------------------------------
GOOD_REC = {"split": "test", "scene_id": 0, "im_id": 1, "status": "detected", "seconds": 0.5, "objects": None,
            "files": {"rgb": None, "depth": None},
            "detections": [{"obj_id": 1, "score": 0.5, "R": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "t": [0, 0, 700]}]}


def _corrupt(case):
    rec = json.loads(json.dumps(GOOD_REC))
    if case == "not JSON":
        return b"{\"split\": "
    if case == "a list":
        return b"[1, 2]"
    if case == "not UTF-8":
        return b"\xff\xfe{}"
    if case == "score NaN":
        rec["detections"][0]["score"] = float("nan")
    elif case == "R of 2 numbers":
        rec["detections"][0]["R"] = [1, 0]
    elif case == "t text":
        rec["detections"][0]["t"] = ["0", "0", "700"]
    elif case == "no scene_id":
        del rec["scene_id"]
    elif case == "im_id negative":
        rec["im_id"] = -3
    elif case == "status unknown":
        rec["status"] = "fine"
    elif case == "seconds inf":
        rec["seconds"] = float("inf")
    elif case == "split escapes":
        rec["split"] = "../x"
    elif case == "detections not a list":
        rec["detections"] = {"obj_id": 1}
    elif case == "missing without reason":
        rec.update(status="missing", detections=[])
    elif case == "bad fingerprint":
        rec["files"]["rgb"] = {"size": "12", "mtime_ns": 1, "sha256": "00"}
    elif case == "obj_id float":
        rec["detections"][0]["obj_id"] = 1.5
    return json.dumps(rec).encode()


CORRUPT = ["not JSON", "a list", "not UTF-8", "score NaN", "R of 2 numbers", "t text", "no scene_id",
           "im_id negative", "status unknown", "seconds inf", "split escapes", "detections not a list",
           "missing without reason", "bad fingerprint", "obj_id float"]


def test_a_good_frame_record_reads(tmp_path):
    p = write(tmp_path / "f.json", json.dumps(GOOD_REC))
    assert read_frame_record(p)["detections"][0]["obj_id"] == 1


@pytest.mark.parametrize("case", CORRUPT)
def test_read_frame_record_refuses_a_corrupt_record(tmp_path, case):
    p = write(tmp_path / "000000_000001.json", _corrupt(case))
    with pytest.raises(FormatError) as e:
        read_frame_record(p)
    assert str(p) in str(e.value)


@pytest.mark.parametrize("case", ["not JSON", "score NaN", "status unknown", "t text"])
def test_a_corrupt_frame_record_is_detected_again_on_resume(cb, ds, tmp_path, capsys, case):
    out = tmp_path / "o"
    assert run(capsys, cb, ds, out)[0] == 0
    first = csv_rows(out / "results.csv")
    f = out / "frames" / "test" / "000000_000001.json"
    f.write_bytes(_corrupt(case))
    code, err = run(capsys, cb, ds, out)
    assert code == 0 and "Traceback" not in err
    assert f"frame test/0/1: detected again: {f}" in err and "scene 0 image 1:" in err
    assert read_frame_record(f)["status"] == "detected" and csv_rows(out / "results.csv") == first


@pytest.mark.parametrize("case", ["not JSON", "score NaN", "split escapes", "R of 2 numbers"])
def test_eval_names_a_corrupt_frame_record(cb, ds, tmp_path, capsys, case):
    out = tmp_path / "o"
    assert run(capsys, cb, ds, out)[0] == 0
    f = out / "frames" / "test" / "000000_000000.json"
    f.write_bytes(_corrupt(case))
    cli_error(capsys, detect_cli.main, ["eval", "--results", out / "results.csv", "--dataset", ds], "detect eval", f)



# --- one protocol vocabulary: the old names are read, the new ones recorded ----------------------
def test_a_run_recorded_under_old_protocol_and_preset_names_resumes_and_records_the_new_ones(cb, ds, tmp_path,
                                                                                               capsys):
    out = tmp_path / "o"
    assert run(capsys, cb, ds, out, "--protocol", "single", "--preset", "single-protocol")[0] == 0
    conf = json.loads((out / "conf.json").read_text())
    assert (conf["inputs"]["protocol"], conf["preset"]) == ("single", "single-protocol")
    conf["inputs"]["protocol"] = "linemod"                    # as a run made before the renames recorded it
    conf["preset"] = "linemod-protocol"
    (out / "conf.json").write_text(json.dumps(conf, indent=1))
    frames = digest(out / "frames")
    code, err = run(capsys, cb, ds, out, "--protocol", "linemod", "--preset", "linemod-protocol")
    assert code == 0 and "another configuration" not in err, err
    assert digest(out / "frames") == frames                    # resumed: no frame detected again
    conf = json.loads((out / "conf.json").read_text())
    assert (conf["inputs"]["protocol"], conf["preset"]) == ("single", "single-protocol")
    code, err = run(capsys, cb, ds, out, "--protocol", "single", "--preset", "default")
    assert code == 2 and "another configuration" in err       # another preset is still another run


@pytest.mark.parametrize("old, new", [("linemod", "single"), ("all", "instances")])
def test_eval_scores_an_old_protocol_name_as_the_new_one(ds, results, capsys, old, new):
    by_old, by_new = evaluate(capsys, results, ds, "--protocol", old), evaluate(capsys, results, ds, "--protocol", new)
    assert by_old["protocol"] == by_new["protocol"] == new
    assert {k: v for k, v in by_old.items() if k != "results"} == {k: v for k, v in by_new.items() if k != "results"}


def test_run_under_the_bop_protocol_without_targets_is_one_line(cb, ds, tmp_path, capsys):
    out = tmp_path / "o"
    cli_error(capsys, detect_cli.main, ["run", "--codebook", cb, "--dataset", ds, "--out", out, "--protocol", "bop"],
              "detect run", "protocol 'bop'", "--targets")
    assert not out.exists()


def test_an_unknown_protocol_given_to_a_stage_function_names_the_known_ones(ds, results):
    from detect import eval as ev
    from gen.errors import ConfError
    with pytest.raises(ConfError, match=r"protocol 'tejani': expected one of \['single', 'instances', 'bop'\]"):
        ev.main(results, ds, protocol="tejani")
