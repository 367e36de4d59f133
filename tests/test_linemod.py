"""The LINEMOD baseline (detect.linemod, ``detect linemod``): templates from the views of a built-in
object, a frame of it at a pose off the template grid (off the optical axis, turned in plane and
tilted) on a textured table, found through our verification within 0.1 of its diameter (ADD); a
table alone gives nothing; the model saved and read back finds the same; the command writes what
``detect eval`` scores; bad input (a views folder missing, cv2 missing, a folder that is no model)."""
from __future__ import annotations

import io
import json
import os
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from detect import eval as ev
from detect import linemod
from gen.errors import FormatError, InputError, OutputError

REPO = Path(__file__).resolve().parents[1]
CI = os.environ.get("CI", "").lower() == "true"
# two template distances around the frame's 830 mm keep training to seconds (42 views x 2 x 12 turns)
TRAIN = {"distances_mm": [750.0, 900.0]}


def _has_linemod() -> bool:
    try:
        import cv2
    except ImportError:
        return False
    return hasattr(cv2, "linemod")


@pytest.fixture(scope="module")
def cv2_linemod():
    if not _has_linemod():
        msg = "cv2.linemod unavailable: pip install -e '.[linemod]' (opencv-contrib-python-headless)"
        if CI:
            pytest.fail(f"{msg}; CI installs it (.ci/setup)")
        pytest.skip(msg)


def rot(axis, deg):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    x = np.radians(deg)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(x) * k + (1 - np.cos(x)) * k @ k


def _table(K, shape, seed=0):
    """A tilted table 1 m away (planar depth per pixel, mm) with a blocky texture (uint8 RGB)."""
    h, w = shape
    rows, cols = np.mgrid[0:h, 0:w]
    n = np.array([0.0, -0.5, -1.0]) / np.linalg.norm([0.0, -0.5, -1.0])
    ray = np.stack([(cols - K[0, 2]) / K[0, 0], (rows - K[1, 2]) / K[1, 1], np.ones((h, w))], -1)
    tex = np.kron(np.random.default_rng(seed).uniform(0.3, 0.7, (h // 40 + 1, w // 40 + 1, 3)), np.ones((40, 40, 1)))
    return (1000.0 / -(ray @ n)).astype(np.float32), (tex[:h, :w] * 255).astype(np.uint8)


@pytest.fixture(scope="module")
def scene(tmp_path_factory, cv2_linemod):
    """Views of the built-in block (level 1), one view rendered at a pose off their grid and put on a
    table: {'views', 'rgb', 'depth', 'K', 'R', 't', 'points', 'model' (trained), 'mask', 'mesh'}."""
    from gen import presets, procedural
    from gen import views as gviews
    from gen.formats.viewfile import read_view, read_views_index
    if shutil.which("blender") is None and not (REPO / ".venv-bpy" / "bin" / "python").is_file():
        if CI:
            pytest.fail("a Blender backend is required in CI")
        pytest.skip("no Blender backend")
    tmp = tmp_path_factory.mktemp("linemod")
    m = procedural.make("block")
    views = gviews.main(presets.resolve("default", level=1), m, tmp / "views" / "obj_000001", log=io.StringIO(),
                        obj_id=1)
    idx = read_views_index(views)
    K = np.asarray(idx["K"], np.float64)
    # a view's rotation, tilted by 9 degrees and turned 17 in plane, its centre 100 px off the axis
    R = rot([0, 0, 1], 17) @ rot([1, 0.3, 0], 9) @ np.reshape(idx["views"][12]["R"], (3, 3))
    t = np.array([70.0, -45.0, 830.0]) - R @ np.asarray(idx["centre"], np.float64)
    pose = presets.resolve("default", poses=[{"R": R.reshape(-1).tolist(), "t": t.tolist()}])
    v = read_view(gviews.main(pose, m, tmp / "frame", log=io.StringIO()) / "000000.exr")
    table, tex = _table(K, v["mask"].shape)
    depth = np.where(v["mask"], v["depth"], table).astype(np.float32)
    rgb = np.where(v["mask"][..., None], np.clip(v["rgb"] * 255 + 0.5, 0, 255).astype(np.uint8), tex)
    model = linemod.train({1: views}, TRAIN)
    return {"views": views, "rgb": rgb, "depth": depth, "K": K, "R": R, "t": t, "mask": v["mask"], "mesh": m,
            "table": (table, tex), "points": model.surface(1).points.astype(np.float64), "model": model}


def _add(d, s) -> float:
    return ev.add_error(d.R, d.t, s["R"], s["t"], s["points"]) / s["model"].surface(1).diameter


@pytest.mark.blender
def test_linemod_finds_the_object_off_the_template_grid_within_a_tenth_of_its_diameter(scene):
    model = scene["model"]
    assert len(model.objects[1]["R"]) > 0.9 * 42 * 2 * 12          # nearly every warped view gave a template
    for objects in ([1], None):                                      # the LineMOD protocol, and looking for all
        info: dict = {}
        found = linemod.detect_linemod(scene["rgb"], scene["depth"], scene["K"], model, objects=objects, info=info)
        assert found and found[0].obj_id == 1, found
        assert _add(found[0], scene) < 0.1, [(d.score, _add(d, scene)) for d in found]
        assert found[0].score >= 0.6 and found[0].mask[scene["mask"]].mean() > 0.9
        assert set(info["timings"]) == {"matching", "pose", "verification", "total"}
        assert len(info["hypotheses"]) <= (10 if objects else 16)
        assert (info["matches"][:, 3] >= 80).all()                  # only matches at or above the threshold


@pytest.mark.blender
def test_a_table_alone_gives_no_detection(scene):
    table, tex = scene["table"]
    info: dict = {}
    assert linemod.detect_linemod(tex, table, scene["K"], scene["model"], info=info) == []
    assert all(not h["accepted"] for h in info["hypotheses"])


@pytest.mark.blender
def test_the_model_reads_back_and_finds_the_same(scene, tmp_path):
    folder = scene["model"].save(tmp_path / "m")
    back = linemod.load(folder)
    assert len(back.objects[1]["R"]) == len(scene["model"].objects[1]["R"])
    args = (scene["rgb"], scene["depth"], scene["K"])
    a = linemod.detect_linemod(*args, scene["model"], objects=[1])
    b = linemod.detect_linemod(*args, back, objects=[1])
    assert len(a) == len(b) and np.allclose(a[0].R, b[0].R) and np.allclose(a[0].t, b[0].t)
    # trained() reuses it for the same views and conf, and refuses another conf without overwrite
    assert len(linemod.trained({1: scene["views"]}, TRAIN, folder).objects[1]["R"]) == len(back.objects[1]["R"])
    with pytest.raises(OutputError, match="another training conf"):
        linemod.trained({1: scene["views"]}, dict(TRAIN, inplane=6), folder)


@pytest.mark.blender
def test_detect_linemod_writes_what_detect_eval_scores(scene, tmp_path):
    """A two-frame BOP scene (the block on the table; the table alone) through ``detect linemod``:
    conf.json, frame files with the stage timings, results.csv; ``detect eval`` finds the one
    instance (LineMOD protocol 1 of 1; instances: no false positive)."""
    from detect import cli
    from gen.formats import bop
    from gen.formats.bopwrite import SceneWriter, write_dataset_info

    ds = tmp_path / "ds"
    h, w = scene["mask"].shape
    with SceneWriter(ds / "test" / "000001", scene["K"], w, h) as sw:
        sw.add_frame(scene["rgb"], scene["depth"], [{"obj_id": 1, "R": scene["R"], "t": scene["t"],
                                                      "mask": scene["mask"]}], scene["mask"].astype(np.int32))
        table, tex = scene["table"]
        sw.add_frame(tex, table, [], np.zeros((h, w), np.int32))
    m = scene["mesh"]
    write_dataset_info(ds, {"K": scene["K"], "width": w, "height": h},
                       {1: {"vertices": m.vertices, "faces": m.faces}}, {1: bop.models_info_entry(m.vertices)})
    out = tmp_path / "det"
    argv = ["linemod", "--views", str(scene["views"]), "--dataset", str(ds),
            "--set", f"train.distances_mm={json.dumps(TRAIN['distances_mm'])}"]
    assert cli.main(argv + ["--out", str(out), "--protocol", "single"]) == 0
    rec = json.loads((out / "conf.json").read_text())
    assert rec["method"] == "linemod" and rec["train"]["distances_mm"] == TRAIN["distances_mm"]
    assert rec["conf"]["verification"] == linemod.pipeline.DEFAULTS["verification"]
    frame = json.loads((out / "frames" / "test" / "000001_000000.json").read_text())   # frames/<split>/
    assert {"matching", "pose", "verification", "total"} <= set(frame["timings_ms"]) and frame["matches"] > 0
    assert (out / "model" / "linemod.json").is_file()
    rep = ev.main(out / "results.csv", ds, protocol="single")
    assert rep["targets"] == 1 and rep["rate"] == 1.0, ev.table(rep)
    out2 = tmp_path / "det_all"
    assert cli.main(argv + ["--out", str(out2), "--model", str(out / "model")]) == 0
    rep = ev.main(out2 / "results.csv", ds, protocol="instances")
    assert rep["tp"] == 1 and rep["fp"] == 0 and rep["fn"] == 0, ev.table(rep)


def test_a_missing_views_folder_is_named(tmp_path):
    with pytest.raises(InputError, match=r"object 5: views folder .*nowhere is not found"):
        linemod.train({5: tmp_path / "nowhere"})
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match=r"object 2: .*empty holds no views.json"):
        linemod.train({2: tmp_path / "empty"})


def test_without_cv2_the_error_names_the_extra(tmp_path, monkeypatch):
    (tmp_path / "v").mkdir()
    (tmp_path / "v" / "views.json").write_text("{}")
    monkeypatch.setitem(sys.modules, "cv2", None)                   # import cv2 raises ImportError
    for call in (lambda: linemod.train({1: tmp_path / "v"}), lambda: linemod.load(tmp_path)):
        with pytest.raises(InputError, match=r"pip install -e '\.\[linemod\]'.*opencv-contrib-python-headless==5"):
            call()


def test_a_folder_that_is_no_model_is_refused(tmp_path, cv2_linemod):
    with pytest.raises(FormatError, match="not a LINEMOD model"):
        linemod.load(tmp_path)
    (tmp_path / "linemod.json").write_text(json.dumps({"format": linemod.FORMAT, "conf": {}, "objects": {
        "1": {"class_id": "obj_000001", "views": str(tmp_path), "views_sha256": "", "centre": [0, 0, 0],
              "templates": 3}}}))
    with pytest.raises(FormatError, match=r"not a LINEMOD model .*train it again"):
        linemod.load(tmp_path)
