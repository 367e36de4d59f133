"""Synthetic BOP scenes, rendered with every Blender backend on the built-in objects."""
import io
import json

import numpy as np
import pytest

from gen import presets, scenes, views
from gen.formats import bop
from gen.launcher import BlenderError
from gen.formats.bopwrite import read_xyz
from gen.formats.png import read_png
from gen.sensor import depth_noise_bound, resolve_depth

pytestmark = pytest.mark.blender
SMALL = dict(width=320, height=240, samples=2, frames=2)


@pytest.fixture(scope="module")
def scene(tmp_path_factory, blender_backend):
    root = tmp_path_factory.mktemp("ds")
    conf = scenes.resolve(preset="occlusion", **SMALL)
    d = scenes.main(conf, scenes.builtin_models(), root, blender=blender_backend, log=io.StringIO())
    return root, d, conf, blender_backend


def _erode(m, r):
    out = m.copy()
    for _ in range(r):
        out &= np.roll(out, 1, 0) & np.roll(out, -1, 0) & np.roll(out, 1, 1) & np.roll(out, -1, 1)
    return out


def test_bop_files_and_conventions(scene):
    root, d, conf, _ = scene
    cam = bop.read_camera(root / "camera.json")
    np.testing.assert_allclose(cam["K"], conf["K"])
    assert set(bop.read_models_info(root / "models" / "models_info.json")) == {1, 2, 3}
    gt = bop.read_scene_gt(d / "scene_gt.json")
    sc = bop.read_scene_camera(d / "scene_camera.json")
    info = bop.read_scene_gt_info(d / "scene_gt_info.json")
    assert sorted(gt) == sorted(sc) == sorted(info) == [0, 1]
    raw = json.loads((d / "scene_gt.json").read_text())
    for im, lst in gt.items():
        np.testing.assert_allclose(sc[im]["K"], conf["K"])
        assert len(lst) == 3
        for j, e in enumerate(lst):
            np.testing.assert_allclose(e["R"] @ e["R"].T, np.eye(3), atol=1e-9)
            assert np.linalg.det(e["R"]) == pytest.approx(1.0)
            assert 500 < e["t"][2] < 2000  # mm in front of the camera
            assert raw[str(im)][j]["cam_R_m2c"] == e["R"].reshape(-1).tolist()  # row-major, bit for bit
            vis = read_png(d / "mask_visib" / f"{im:06d}_{j:06d}.png") > 0
            full = read_png(d / "mask" / f"{im:06d}_{j:06d}.png") > 0
            assert vis.sum() == info[im][j]["px_count_visib"]
            assert not (vis & ~full).any()
            if vis.any():
                assert bop.mask_bbox(vis) == info[im][j]["bbox_visib"]
    meta = json.loads((d / "scene_meta.json").read_text())
    assert meta["sensor"]["model"] == "kinect_v1" and meta["config"]["preset"] == "occlusion"


def test_depth_agrees_with_gt_pose_rendered_alone(scene, tmp_path):
    """Inside each instance's visible mask (away from its edges), the noisy depth equals the depth of
    the GT pose rendered alone within the sensor model's stated bound, and the full masks match."""
    root, d, conf, backend = scene
    gt = bop.read_scene_gt(d / "scene_gt.json")
    p = resolve_depth(json.loads((d / "scene_meta.json").read_text())["sensor"]["depth"])
    K = np.asarray(conf["K"])
    checked = 0
    for oid in (1, 2, 3):
        items = [(im, j, e) for im, lst in gt.items() for j, e in enumerate(lst) if e["obj_id"] == oid]
        vc = presets.resolve("default", K=conf["K"], width=conf["width"], height=conf["height"], crop=False,
                             poses=[{"R": e["R"].ravel().tolist(), "t": e["t"].tolist()} for _, _, e in items])
        out = views.main(vc, root / "models" / f"obj_{oid:06d}.ply", tmp_path / str(oid), blender=backend,
                         log=io.StringIO())
        from gen.formats.viewfile import read_view
        for k, (im, j, e) in enumerate(items):
            alone = read_view(out / f"{k:06d}.exr")
            full = read_png(d / "mask" / f"{im:06d}_{j:06d}.png") > 0
            assert (full != alone["mask"]).sum() <= 0.002 * full.size, (oid, im)
            vis = _erode(read_png(d / "mask_visib" / f"{im:06d}_{j:06d}.png") > 0, 2)
            noisy = read_png(d / "depth" / f"{im:06d}.png").astype(np.float64)
            # away from depth edges, also those inside one object (the lamp's shade over its foot)
            z = alone["depth"]
            jump = np.zeros(z.shape, bool)
            jump[:, 1:] |= np.abs(np.diff(z, axis=1)) > 10
            jump[1:] |= np.abs(np.diff(z, axis=0)) > 10
            m = vis & (noisy > 0) & alone["mask"] & _erode(~jump, 3)
            err = np.abs(noisy[m] - alone["depth"][m])
            bound = depth_noise_bound(alone["depth"][m], K[0, 0], p)
            assert (err <= bound).all(), (oid, im, float(err.max()))
            checked += int(m.sum())
    assert checked > 1000


def test_xyz_and_holes_at_edges(scene):
    root, d, conf, _ = scene
    xyz, inst = read_xyz(d / "xyz" / "000000.exr")
    gt = bop.read_scene_gt(d / "scene_gt.json")[0]
    noisy = read_png(d / "depth" / "000000.png")
    edge_holes, inner_holes = [], []
    K = np.asarray(conf["K"])
    for j, e in enumerate(gt):
        vis = read_png(d / "mask_visib" / f"000000_{j:06d}.png") > 0
        np.testing.assert_array_equal(vis, inst == j + 1)
        # object coordinates project to their pixel through the GT pose
        v, u = np.nonzero(vis)
        P = xyz[v, u] @ e["R"].T + e["t"]
        np.testing.assert_allclose(P[:, 0] / P[:, 2] * K[0, 0] + K[0, 2], u, atol=0.02)
        np.testing.assert_allclose(P[:, 1] / P[:, 2] * K[1, 1] + K[1, 2], v, atol=0.02)
        inner = _erode(vis, 3)
        ring = vis & ~_erode(vis, 2)
        edge_holes.append((noisy[ring] == 0).mean())
        inner_holes.append((noisy[inner] == 0).mean() if inner.any() else 0.0)
    assert np.mean(edge_holes) > 3 * np.mean(inner_holes) + 0.01


def test_deterministic(scene, tmp_path):
    root, d, conf, backend = scene
    c1 = dict(conf, frames=1)
    d2 = scenes.main(c1, scenes.builtin_models(), tmp_path, blender=backend, log=io.StringIO())
    for sub in ("depth/000000.png", "mask_visib/000000_000001.png", "rgb/000000.png"):
        assert (d2 / sub).read_bytes() == (d / sub).read_bytes(), sub


def test_existing_scene_refused_then_appended(scene, tmp_path, blender_backend):
    conf = scenes.resolve(preset="lm", width=160, height=120, samples=1, frames=1)
    models = scenes.builtin_models()
    scenes.main(conf, models, tmp_path, blender=blender_backend, log=io.StringIO())
    with pytest.raises(BlenderError, match="scene folder exists"):
        scenes.main(conf, models, tmp_path, blender=blender_backend, log=io.StringIO())
    d = scenes.main(conf, models, tmp_path, mode="append", blender=blender_backend, log=io.StringIO())
    assert sorted(bop.read_scene_gt(d / "scene_gt.json")) == [0, 1]
    # lm: one annotated target per frame, cycling through the objects
    assert [len(v) for v in bop.read_scene_gt(d / "scene_gt.json").values()] == [1, 1]


def test_impossible_layouts_are_refused(tmp_path, blender_backend):
    models = scenes.builtin_models()
    conf = scenes.resolve(preset="tejani", layout={"instances": 40}, width=160, height=120, samples=1, frames=1, retries=5)
    with pytest.raises(BlenderError, match="cannot place|full occlusion|visible fraction"):
        scenes.main(conf, models, tmp_path, blender=blender_backend, log=io.StringIO())


def test_invalid_settings():
    with pytest.raises(ValueError, match="unknown scene preset"):
        scenes.resolve(preset="nope")
    with pytest.raises(ValueError, match="unknown scene setting"):
        scenes.resolve(colour=1)


def test_scene_flags_are_shared_by_gen_and_render_scenes():
    import argparse

    from gen import presets
    ap = argparse.ArgumentParser()
    presets.add_scene_flags(ap)
    a = ap.parse_args(["--out", "x", "--K", "500", "501", "160", "120", "--width", "320", "--height", "240",
                       "--append", "--no-sensor", "--preset", "lm"])
    given, mode = presets.scene_overrides(a)
    assert mode == "append"
    assert given == {"preset": "lm", "width": 320, "height": 240, "sensor": False,
                     "K": [[500.0, 0.0, 160.0], [0.0, 501.0, 120.0], [0.0, 0.0, 1.0]]}
    conf = presets.resolve_scenes(**given)
    assert conf["K"] == given["K"] and conf["frames"] == presets.RENDER_SCENES["frames"]
    assert presets.scene_overrides(ap.parse_args(["--out", "x"])) == ({}, "new")
    with pytest.raises(SystemExit):   # one mode only
        ap.parse_args(["--out", "x", "--append", "--resume"])
    # gen's launcher offers the same flags, --K included
    from gen.cli import main
    with pytest.raises(SystemExit):
        main(["render-scenes", "--out", "x", "--preset", "nosuch"])


def test_symmetries_reach_the_generated_models_info(shared_data, tmp_path):
    """A BOP model's symmetries (the LM-O eggbox, obj 10) and the built-in lamp's are written into
    a generated dataset's models_info.json; an asymmetric object (the ape, obj 1; the can) gets none."""
    from gen.models import load_model
    lmo = shared_data / "lmo" / "models"
    truth = json.loads((lmo / "models_info.json").read_text())
    models = {10: load_model(lmo / "obj_000010.ply"), 1: load_model(lmo / "obj_000001.ply"),
              3: scenes.builtin_models()[3], 2: scenes.builtin_models()[2]}
    scenes.prepare_models(models, tmp_path, log=io.StringIO())
    info = bop.read_models_info(tmp_path / "models" / "models_info.json")
    assert info[10]["symmetries_discrete"] == truth["10"]["symmetries_discrete"]
    assert info[3]["symmetries_continuous"] == [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]
    for o in (1, 2):
        assert not any(k.startswith("symmetries") for k in info[o])
