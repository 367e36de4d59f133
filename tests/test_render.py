"""Rendering tests, run with every Blender backend (Debian's Blender 3.4 and the bpy 5.x wheel)."""
import io
import json

import numpy as np
import pytest

from benchmarks._silhouettes import render_scene_gt
from gen import presets, procedural, views
from gen.formats.viewfile import read_view
from gen.launcher import BlenderError, find_blender

from _halfsteps import half_steps

pytestmark = pytest.mark.blender


def _render(backend, out, model=None, log=None, **over):
    conf = presets.resolve("default", **{"level": 0, **over})
    return views.main(conf, model or procedural.make("block"), out, blender=backend, log=log or io.StringIO())


def test_views_geometry_and_index(tmp_path, blender_backend):
    out = _render(blender_backend, tmp_path / "block", radii=[450.0], inplane=[0.0, 45.0])
    p = json.loads((out / "views.json").read_text())
    assert p["complete"] and len(p["views"]) == 24 and p["level"] == 0
    assert p["K"] == presets.LINEMOD_K and (p["width"], p["height"]) == (640, 480)
    assert p["blender"][0].isdigit() and p["config"]["inplane"] == [0.0, 45.0]
    assert sorted(f.name for f in out.glob("*.exr")) == [v["file"] for v in p["views"]]
    r = views.check(out)
    assert r["mask_is_depth"]
    assert r["median_mm"] < 0.01 and r["p99_mm"] < 0.1, r
    v = read_view(out / "000000.exr")
    assert v["rgb"].dtype == np.float32 and 0.05 < v["rgb"][v["mask"]].mean() < 0.95
    z = v["depth"][v["mask"]]
    assert 450 - 80 < z.min() and z.max() < 450 + 80  # mm, around the 450 mm radius


def test_deterministic_and_resumable(tmp_path, blender_backend):
    out = _render(blender_backend, tmp_path / "v")
    before = {f.name: f.read_bytes() for f in out.glob("*.exr")}
    for name in ("000002.exr", "000007.exr"):
        (out / name).unlink()
    log = io.StringIO()
    # a half-finished folder (views.json not complete) is resumed: only the missing views render
    p = json.loads((out / "views.json").read_text())
    p["complete"] = False
    (out / "views.json").write_text(json.dumps(p))
    _render(blender_backend, out, log=log)
    assert "10 already done" in log.getvalue()
    after = {f.name: f.read_bytes() for f in out.glob("*.exr")}
    assert sorted(after) == sorted(before)
    # the re-rendered views as the renderer promises (gen/render_views.py): depth, object coordinates
    # and mask bit-identical, RGB within one half-float step (Blender 3.4's colour pass varies by that)
    for name in ("000002.exr", "000007.exr"):
        (tmp_path / "b.exr").write_bytes(before[name])
        a, b = read_view(out / name), read_view(tmp_path / "b.exr")
        for k in ("depth", "xyz", "mask"):
            np.testing.assert_array_equal(a[k], b[k])
        assert half_steps(a["rgb"], b["rgb"]).max() <= 1, name
    assert all(after[n] == before[n] for n in after if n not in ("000002.exr", "000007.exr"))  # untouched


def test_views_split_over_blender_processes_equal_those_of_one_process(tmp_path, blender_backend):
    """processes=3: every third view in each of three Blender processes; the folder is complete
    only once all are done and holds what one process renders (depth, coordinates and mask bit
    for bit, RGB within one half-float step, the same index but for the seconds); a resumed split
    render renders only what is missing."""
    conf = presets.resolve("default", level=0)
    one = views.main(conf, procedural.make("block"), tmp_path / "one", blender=blender_backend, log=io.StringIO(),
                     processes=1)
    log = io.StringIO()
    three = views.main(conf, procedural.make("block"), tmp_path / "three", blender=blender_backend, log=log,
                       processes=3)
    assert "12 views in 3 Blender processes; 0 already done" in log.getvalue()
    a, b = (json.loads((d / "views.json").read_text()) for d in (one, three))
    assert b["complete"] and b["seconds"] > 0
    for p in (a, b):   # the same index but for the render's seconds and the folder's own path
        p.pop("seconds")
        p["model"].pop("path")
    assert a == b
    for v in a["views"]:
        x, y = read_view(one / v["file"]), read_view(three / v["file"])
        for k in ("depth", "xyz", "mask"):
            np.testing.assert_array_equal(x[k], y[k])
        assert half_steps(x["rgb"], y["rgb"]).max() <= 1, v["file"]
    before = {f.name: f.stat().st_mtime_ns for f in three.glob("*.exr")}
    (three / "000004.exr").unlink()
    b["complete"] = False
    (three / "views.json").write_text(json.dumps(b))
    log = io.StringIO()
    views.main(conf, procedural.make("block"), three, blender=blender_backend, log=log, processes=3)
    assert "12 views in 3 Blender processes; 11 already done" in log.getvalue()
    assert json.loads((three / "views.json").read_text())["complete"]
    after = {f.name: f.stat().st_mtime_ns for f in three.glob("*.exr")}
    assert sorted(after) == sorted(before) and all(after[n] == before[n] for n in after if n != "000004.exr")


def test_a_part_that_fails_fails_the_render_and_the_others_views_are_kept(tmp_path, blender_backend):
    """One of two Blender processes meets a view with the camera inside the model: the render fails
    naming that view, the folder stays incomplete with the other part's views in it, and the same
    command fails the same way again without rendering them anew."""
    from gen.errors import RenderError
    good = json.loads((_render(blender_backend, tmp_path / "sphere") / "views.json").read_text())["views"]
    poses = [{"R": v["R"], "t": v["t"]} for v in good[:4]]
    poses[3]["t"] = [0.0, 0.0, 0.0]   # position 3: part 1 of 2 (positions 1, 3)
    conf = presets.resolve("default", level=0, poses=poses)
    for attempt in range(2):
        log = io.StringIO()
        with pytest.raises(RenderError, match=r"the camera is inside the model .*\(views \[3\]\)"):
            views.main(conf, procedural.make("block"), tmp_path / "v", blender=blender_backend, log=log,
                       processes=2)
        p = json.loads((tmp_path / "v" / "views.json").read_text())
        assert not p["complete"]
        assert sorted(f.name for f in (tmp_path / "v").glob("*.exr")) == ["000000.exr", "000001.exr", "000002.exr"]
        if attempt:
            assert "part 0/2: 2 of 4 views" in log.getvalue() and "2 already done" in log.getvalue()


def test_a_process_count_that_is_not_a_positive_integer_is_refused():
    from gen.errors import ConfError, InputError
    from gen.render_views import parse_part
    conf = presets.resolve("default", level=0)
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ConfError, match=rf"processes={bad!r}: expected a positive number of Blender processes"):
            views.processes_for(conf, bad)
    assert views.processes_for(conf, 1) == (1, None) and views.processes_for(conf, 1, 3) == (1, 3)
    assert views.processes_for(dict(conf, threads=4), 2) == (2, 2)    # the budget shared out
    import os
    for cores, want in ((1, (1, None)), (2, (2, 1)), (3, (3, 1)), (16, (4, 4))):
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(os, "cpu_count", lambda: cores)
            assert views.processes_for(conf) == want, cores          # one per core, at most 4
            assert views.processes_for(dict(conf, threads=1)) == (1, None)   # --threads 1: one process
    for bad in ("2/2", "1", "a/b", "-1/2"):
        with pytest.raises(InputError, match=r"--part .*: expected I/N with 0 <= I < N"):
            parse_part(bad)
    assert parse_part("1/3") == (1, 3)


def test_other_settings_are_refused_without_overwrite(tmp_path, blender_backend):
    out = _render(blender_backend, tmp_path / "v")
    with pytest.raises(BlenderError, match="pass --overwrite"):
        _render(blender_backend, out, radii=[600.0])
    conf = presets.resolve("default", level=0, radii=[600.0])
    views.main(conf, procedural.make("block"), out, overwrite=True, blender=blender_backend, log=io.StringIO())
    assert json.loads((out / "views.json").read_text())["config"]["radii"] == [600.0]


def test_model_without_colour_renders_grey_with_a_warning(tmp_path, blender_backend):
    m = procedural.make("can")
    m.colors = None
    log = io.StringIO()
    out = _render(blender_backend, tmp_path / "grey", model=m, log=log)
    assert "grey" in log.getvalue()
    v = read_view(out / "000003.exr")
    rgb = v["rgb"][v["mask"]]
    np.testing.assert_allclose(rgb[:, 0], rgb[:, 1], atol=2e-3)
    np.testing.assert_allclose(rgb[:, 1], rgb[:, 2], atol=2e-3)


def test_explicit_poses_and_sphere_agree(tmp_path, blender_backend):
    a = _render(blender_backend, tmp_path / "sphere")
    p = json.loads((a / "views.json").read_text())
    poses = [{"R": v["R"], "t": v["t"]} for v in p["views"][:3]]
    b = _render(blender_backend, tmp_path / "poses", poses=poses)
    for i in range(3):
        va, vb = read_view(a / f"{i:06d}.exr"), read_view(b / f"{i:06d}.exr")
        np.testing.assert_array_equal(va["mask"], vb["mask"])
        np.testing.assert_allclose(va["depth"], vb["depth"], atol=1e-3)


def test_unwritable_output_is_refused(tmp_path, blender_backend):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(PermissionError, match="cannot be created or written"):
        _render(blender_backend, blocker / "views")


def test_missing_blender_says_how_to_install(monkeypatch):
    monkeypatch.setenv("BLENDER", "/nonexistent/blender")
    with pytest.raises(BlenderError, match="apt-get install -y blender"):
        find_blender()


@pytest.mark.slow
def test_lmo_meshes_depth_matches_object_coordinates(tmp_path, blender_backend, shared_data):
    """For every view (162 per mesh) of the 8 LM-O meshes, back-projected depth reproduces
    the object coordinates: median < 0.5 mm, p99 < 2 mm; mask == depth > 0."""
    for ply in sorted((shared_data / "lmo" / "models").glob("obj_*.ply")):
        out = views.main(presets.resolve("default"), ply, tmp_path / ply.stem, blender=blender_backend,
                         log=io.StringIO())
        r = views.check(out)
        assert r["views"] == 162 and r["mask_is_depth"], (ply.name, r)
        assert r["median_mm"] < 0.5 and r["p99_mm"] < 2.0, (ply.name, r)


@pytest.mark.slow
def test_lmo_ground_truth_silhouettes_match_bop_boxes(tmp_path, blender_backend, shared_data):
    """Every annotated instance of LM-O scene 2 rendered at its GT pose with the real K
    gives a silhouette box with IoU >= 0.9 against bbox_obj of scene_gt_info.json."""
    recs = render_scene_gt(shared_data / "lmo" / "test" / "000002", shared_data / "lmo" / "models", tmp_path,
                           blender=blender_backend, log=io.StringIO())
    assert len(recs) == 748
    bad = [r for r in recs if r["iou"] < 0.9]
    assert not bad, bad[:5]
