"""Domain randomisation of the generated scenes: geometry of walls, markers and
distractors (numpy), the photometric changes, the conf contract, and one rendered frame per Blender."""
import io
import json
import math

import numpy as np
import pytest

from gen import domain, presets, scene_layout, scenes
from gen.errors import ConfError, InputError
from gen.formats import bop


def test_marker_is_a_black_border_round_binary_cells_on_a_white_margin():
    v, f, col = domain.marker_mesh(np.random.default_rng(3), 80.0)
    n = domain.MARKER_CELLS + 4
    assert v.shape == (4 * n * n, 3) and f.shape == (2 * n * n, 3) and col.shape == v.shape
    np.testing.assert_allclose(v[:, :2].min(0), [-40, -40])
    np.testing.assert_allclose(v[:, :2].max(0), [40, 40])
    assert (v[:, 2] == 0).all()
    cell = col[::4, 0].reshape(n, n)
    assert (col.reshape(-1, 4, 3) == col.reshape(-1, 4, 3)[:, :1]).all()  # one flat colour per cell
    ring = np.ones((n, n), bool)
    ring[1:-1, 1:-1] = False
    assert (cell[ring] > 0.9).all()  # white margin
    border = np.zeros((n, n), bool)
    border[1:-1, 1:-1] = True
    border[2:-2, 2:-2] = False
    assert (cell[border] < 0.1).all()  # black border
    inner = cell[2:-2, 2:-2]
    assert np.isin(inner, np.float32([0.05, 0.95])).all() and len(np.unique(inner)) == 2
    # the areas of the two triangles of every cell add up to the marker
    a = np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1) / 2
    assert a.sum() == pytest.approx(80.0 ** 2)


def test_walls_stand_behind_the_look_at_point():
    rng = np.random.default_rng(0)
    centre, eye = np.array([10.0, -5.0, 40.0]), np.array([-900.0, 300.0, 400.0])
    for k in range(20):
        walls = domain.wall_quads(centre, eye, rng, 2, (350.0, 1200.0))
        view = (centre - eye)[:2] / np.linalg.norm((centre - eye)[:2])
        q = walls[0]
        assert q[:, 2].min() == -50 and q[:, 2].max() == 3000  # vertical, from under the table top up
        mid = q.mean(0)[:2] - centre[:2]
        along = (q[1] - q[0])[:2] / np.linalg.norm((q[1] - q[0])[:2])
        assert abs(along @ view) < 1e-9  # the first wall faces the camera
        assert 350 <= mid @ view <= 1200  # behind the centre, at the drawn distance
        n2 = np.array([-(q := walls[1])[1, 1] + q[0, 1], q[1, 0] - q[0, 0]])
        d2 = abs((q[0, :2] - centre[:2]) @ n2 / np.linalg.norm(n2))
        assert 350 - 1e-6 <= d2 <= 1200 + 1e-6  # the second one too, turned about the vertical


def test_disc_cover_of_nearer_discs_only():
    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    back = np.array([[0.0, 0.0, 1000.0, 50.0]])
    same = np.array([[0.0, 0.0, 500.0, 25.0]])  # the same disc on the image, nearer
    np.testing.assert_allclose(scene_layout.disc_cover(same, back, K), [[1.0]])
    assert scene_layout.disc_cover(back, same, K)[0, 0] == 0.0  # farther: covers nothing
    far_side = np.array([[400.0, 0.0, 500.0, 25.0]])
    assert scene_layout.disc_cover(far_side, back, K)[0, 0] == 0.0
    # a disc of the same size whose centre lies on the other's rim covers (2 pi / 3 - sqrt(3) / 2) / pi of it
    r_px = 500 * 50 / 1000 * 0.75   # the back disc's radius on the image, px
    front = np.array([[r_px * 500 / 500, 0.0, 500.0, 25.0]])  # x = r_px px * z / f: centre r_px to the right
    want = (2 * math.pi / 3 - math.sqrt(3) / 2) / math.pi
    assert scene_layout.disc_cover(front, back, K)[0, 0] == pytest.approx(want, rel=1e-6)


def _models():
    m = scenes.builtin_models()
    return {k: {"vertices": np.asarray(v.vertices, np.float64)} for k, v in m.items()}


def test_randomised_frames_are_dense_clear_of_each_other_and_reproducible():
    models = _models()
    extra = {"a": models[1], "b": models[2]}
    conf = presets.resolve_scenes("occlusion", domain={"enabled": True})
    counts, gaps = [], []
    for i in range(6):
        s = scene_layout.frame_spec(conf, models, i, 0, extra)
        again = scene_layout.frame_spec(conf, models, i, 0, extra)
        assert json.dumps(s, default=lambda a: a.tolist()) == json.dumps(again, default=lambda a: a.tolist())
        n = len(s["extras"]) + sum("texture" in c for c in s["clutter"])
        assert n <= 30
        counts.append(n)
        assert all(e["name"] in extra for e in s["extras"])
        assert 1 <= len(s["domain"]["walls"]) <= 2 and 2 <= len(s["domain"]["markers"]) <= 8
        # on the table, the randomisation's distractors clear of everything; the layout's own objects
        # (targets, layout clutter) may overlap their bounding footprints by at most domain.overlap
        objs = [(models[t["obj_id"]]["vertices"], t, True) for t in s["targets"] + s["distractors"]]
        objs += [(extra[e["name"]]["vertices"], e, False) for e in s["extras"]]
        objs += [(scene_layout.clutter_mesh(c["kind"], np.asarray(c["size"]))[0], c, "texture" not in c)
                 for c in s["clutter"]]
        xy, rad, own = [], [], []
        for v, o, mine in objs:
            r, zmin, c = scene_layout.upright_footprint(v)
            xy.append((o["R_m2w"] @ np.r_[c, 0.0] + o["t_m2w"])[:2])
            rad.append(r)
            own.append(mine)
            assert (v @ o["R_m2w"].T + o["t_m2w"])[:, 2].min() == pytest.approx(0.0, abs=1e-6)  # on the table
        xy, rad, own = np.array(xy), np.array(rad), np.array(own)
        d = np.linalg.norm(xy[:, None] - xy[None], axis=2) + np.eye(len(xy)) * 1e9
        slack = np.where(own[:, None] & own[None], conf["domain"]["overlap"][1], 0.0)
        assert (d > rad[:, None] + rad[None] - slack).all()
        gaps.append((d - rad[:, None] - rad[None])[own][:, own].min())
        assert np.linalg.norm(xy, axis=1).max() <= conf["layout"]["area"] * conf["domain"]["spread"] + 1e-6
    assert np.mean(counts) >= 10  # dense: most of the 10-30 drawn survive the cover rule
    assert min(gaps) < 0  # and the targets do stand closer than footprints apart somewhere (piles)
    # off, nothing is added and the layout's own draw is untouched by the randomisation's generator
    plain = presets.resolve_scenes("occlusion")
    p1 = scene_layout.frame_spec(plain, models, 2, 0, extra)
    p2 = scene_layout.frame_spec(presets.resolve_scenes("occlusion", domain={"distractors": [3, 4]}), models, 2, 0)
    assert p1["domain"] is None and p1["extras"] == [] and all("texture" not in c for c in p1["clutter"])
    np.testing.assert_array_equal(p1["R_w2c"], p2["R_w2c"])


def _roll_deg(R_w2c) -> float:
    """The camera's turn about its optical axis: the image direction of the world's up from image up."""
    up = np.asarray(R_w2c)[:, 2]
    return float(np.degrees(np.arctan2(up[0], -up[1])))


def test_randomised_cameras_roll_like_a_hand_held_one_and_plain_ones_stay_level():
    models = _models()
    plain = presets.resolve_scenes("occlusion")
    rolled = presets.resolve_scenes("occlusion", domain={"enabled": True})
    assert rolled["domain"]["roll"] == [-25.0, 25.0]
    p = [_roll_deg(scene_layout.frame_spec(plain, models, i, 0)["R_w2c"]) for i in range(8)]
    r = [_roll_deg(scene_layout.frame_spec(rolled, models, i, 0)["R_w2c"]) for i in range(8)]
    assert max(map(abs, p)) <= 5.0 + 1e-6
    assert max(map(abs, r)) <= 25.0 + 1e-6 and max(map(abs, r)) > 5.0
    fixed = presets.resolve_scenes("occlusion", domain={"enabled": True, "roll": [30.0, 30.0]})
    assert _roll_deg(scene_layout.frame_spec(fixed, models, 0, 0)["R_w2c"]) == pytest.approx(30.0, abs=1e-6)


def test_photometric_exposure_saturation_and_tone():
    rgb = np.random.default_rng(0).uniform(0.1, 0.4, (4, 5, 3)).astype(np.float32)
    np.testing.assert_allclose(domain.photometric(rgb, 1.0, 1.0), 2 * rgb, rtol=1e-6)
    grey = domain.photometric(rgb, 0.0, 0.0)
    y = rgb @ np.array([0.2126, 0.7152, 0.0722], np.float32)
    np.testing.assert_allclose(grey, np.repeat(y[..., None], 3, -1), rtol=1e-5)
    t = domain.tone(rgb, 1.5)
    m = (rgb @ np.array([0.299, 0.587, 0.114], np.float32)).mean()
    np.testing.assert_allclose(t - m, 1.5 * (rgb - m), atol=1e-6)  # no clipping in this range
    assert domain.tone(rgb, 1.0).tolist() == rgb.tolist()


@pytest.mark.parametrize("key,value", [("distractors", [30, 10]), ("walls", [0, 9]), ("exposure", [0, "x"]),
                                       ("mesh_share", 1.5), ("spread", 0.5), ("max_cover", -1), ("enabled", 1),
                                       ("roll", [10, -10]), ("roll", [0, 200])])
def test_bad_domain_settings_are_refused_naming_the_key(key, value):
    with pytest.raises(ConfError, match=f"domain.{key}"):
        presets.resolve_scenes("occlusion", domain={key: value})


def test_randomise_flag_and_distractors_without_it(tmp_path):
    import argparse
    ap = argparse.ArgumentParser()
    presets.add_scene_flags(ap)
    given, _ = presets.scene_overrides(ap.parse_args(["--out", "x", "--randomise"]))
    assert given == {"domain": {"enabled": True}}
    rolled, _ = presets.scene_overrides(ap.parse_args(["--out", "x", "--randomise", "--roll", "-40", "10"]))
    assert presets.resolve_scenes(**rolled)["domain"]["roll"] == [-40.0, 10.0]
    assert presets.resolve_scenes(**given)["domain"]["enabled"] is True
    conf = scenes.resolve(frames=1)
    ply = tmp_path / "d.ply"
    from gen.models import save_ply
    save_ply(scenes.builtin_models()[1], ply)
    with pytest.raises(InputError, match="--randomise"):
        scenes.main(conf, scenes.builtin_models(), tmp_path / "ds", distractors=[ply], log=io.StringIO())
    assert not (tmp_path / "ds").exists()  # refused before anything is written


@pytest.mark.blender
def test_a_randomised_frame_renders_with_walls_markers_and_distractors(tmp_path, blender_backend):
    from gen.models import save_ply
    from gen.formats.png import read_png
    models = scenes.builtin_models()
    ply = tmp_path / "distractor.ply"
    save_ply(models[3], ply)
    kw = dict(width=160, height=120, samples=1, frames=1, sensor=False)
    base = scenes.main(scenes.resolve(**kw), models, tmp_path / "plain", blender=blender_backend, log=io.StringIO())
    d = scenes.main(scenes.resolve(domain={"enabled": True}, **kw), models, tmp_path / "dr",
                    blender=blender_backend, log=io.StringIO(), distractors=[ply])
    meta = json.loads((d / "scene_meta.json").read_text())["frames"]["0"]
    assert meta["walls"] >= 1 and meta["markers"] >= 2 and len(meta["extras"]) + len(meta["clutter"]) >= 10
    assert set(meta["extras"]) <= {"00_distractor"}
    depth_dr = read_png(d / "depth" / "000000.png")
    depth_plain = read_png(base / "depth" / "000000.png")
    assert (depth_dr == 0).mean() < 0.001 < (depth_plain == 0).mean()  # walls close the view behind the table
    # the annotations are still exact: the visible masks are the targets' pixels in the frame
    gt = bop.read_scene_gt(d / "scene_gt.json")[0]
    info = bop.read_scene_gt_info(d / "scene_gt_info.json")[0]
    assert len(gt) == 3
    for j in range(3):
        vis = read_png(d / "mask_visib" / f"000000_{j:06d}.png") > 0
        assert vis.sum() == info[j]["px_count_visib"] and info[j]["visib_fract"] >= 0.05


def test_a_missing_distractor_mesh_is_named_before_anything_is_written(tmp_path):
    from gen.errors import PatchvoteError
    conf = scenes.resolve(frames=1, domain={"enabled": True})
    missing = tmp_path / "nosuch.ply"
    with pytest.raises(PatchvoteError, match="nosuch.ply"):
        scenes.main(conf, scenes.builtin_models(), tmp_path / "ds", distractors=[missing], log=io.StringIO())
    assert not (tmp_path / "ds").exists()
