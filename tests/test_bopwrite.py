import json

import numpy as np
import OpenEXR
import pytest
from PIL import Image

from gen.formats import bop
from gen.formats.bopwrite import SceneWriter, encode_depth, read_xyz, write_dataset_info
from gen.formats.ply import read_ply
from gen.formats.png import read_png

H, W = 48, 64
K = np.array([[80.25, 0.0, 31.7], [0.0, 81.5, 23.2], [0.0, 0.0, 1.0]])


def _rot(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    a, b, c, d = q
    return np.array([[a * a + b * b - c * c - d * d, 2 * (b * c - a * d), 2 * (b * d + a * c)],
                     [2 * (b * c + a * d), a * a - b * b + c * c - d * d, 2 * (c * d - a * b)],
                     [2 * (b * d - a * c), 2 * (c * d + a * b), a * a - b * b - c * c + d * d]])


def _frame(rng):
    """Two instances: a rectangle reaching 6 px past the left border (drawn on an enlarged canvas,
    offset (-6, -2)), and a disc in front of it occluding part of it."""
    rect = np.zeros((30, 26), bool)
    rect[4:24, 0:20] = True                    # image columns -6..13, rows 2..21
    yy, xx = np.mgrid[0:H, 0:W]
    disc = (xx - 14) ** 2 + (yy - 15) ** 2 <= 64
    inst = np.zeros((H, W), np.int64)
    clip_rect = np.zeros((H, W), bool)
    clip_rect[2:22, 0:14] = True
    inst[clip_rect] = 1
    inst[disc] = 2
    depth = rng.uniform(500, 1500, (H, W)).astype(np.float32)
    depth[rng.random((H, W)) < 0.1] = 0
    objects = [{"obj_id": 5, "R": _rot(rng), "t": rng.normal(size=3) * 100 + [0, 0, 800], "mask": rect,
                "mask_offset": (-6, -2)},
               {"obj_id": 9, "R": _rot(rng), "t": rng.normal(size=3) * 100 + [0, 0, 700], "mask": disc}]
    xyz = rng.normal(size=(H, W, 3)).astype(np.float32) * 50
    rgb = rng.integers(0, 256, (H, W, 3)).astype(np.uint8)
    return dict(rgb=rgb, depth=depth, objects=objects, inst=inst, xyz=xyz)


def test_scene_round_trip_and_conventions(tmp_path):
    rng = np.random.default_rng(0)
    d = tmp_path / "000001"
    frames = [_frame(rng) for _ in range(2)]
    Rw, tw = _rot(rng), np.array([1.5, -2.25, 900.125])
    with SceneWriter(d, K, W, H) as sw:
        for f in frames:
            sw.add_frame(**f, R_w2c=Rw, t_w2c=tw)
    cam, gt, info = (bop.read_scene_camera(d / "scene_camera.json"), bop.read_scene_gt(d / "scene_gt.json"),
                     bop.read_scene_gt_info(d / "scene_gt_info.json"))
    assert sorted(cam) == sorted(gt) == sorted(info) == [0, 1]
    raw = json.loads((d / "scene_camera.json").read_text())["0"]
    assert raw["cam_K"] == [80.25, 0.0, 31.7, 0.0, 81.5, 23.2, 0.0, 0.0, 1.0]  # row-major
    assert cam[0]["K"].tobytes() == K.tobytes() and cam[1]["R_w2c"].tobytes() == Rw.tobytes()
    assert cam[1]["t_w2c"].tolist() == tw.tolist() and cam[0]["depth_scale"] == 1.0
    for im, f in enumerate(frames):
        rawgt = json.loads((d / "scene_gt.json").read_text())[str(im)]
        for j, o in enumerate(f["objects"]):
            e = gt[im][j]
            assert e["obj_id"] == o["obj_id"]
            assert e["R"].tobytes() == o["R"].tobytes() and e["t"].tobytes() == np.asarray(o["t"], float).tobytes()
            assert rawgt[j]["cam_R_m2c"][1] == o["R"][0, 1] and rawgt[j]["cam_t_m2c"][2] == o["t"][2]  # mm, row-major
            mv = read_png(d / "mask_visib" / f"{im:06d}_{j:06d}.png")
            m = read_png(d / "mask" / f"{im:06d}_{j:06d}.png")
            assert set(np.unique(mv)) <= {0, 255} and mv.shape == (H, W)
            g = info[im][j]
            assert (mv > 0).sum() == g["px_count_visib"] == (f["inst"] == j + 1).sum()
            assert g["px_count_all"] == o["mask"].sum()
            assert g["visib_fract"] == g["px_count_visib"] / g["px_count_all"]
            assert g["px_count_valid"] == ((m > 0) & (f["depth"] > 0)).sum()  # bop_toolkit: silhouette in image
            assert g["bbox_visib"] == bop.mask_bbox(mv > 0)
        # rectangle: image columns -6..13, rows 2..21 -> [x, y, x_max - x_min, y_max - y_min]
        assert info[im][0]["bbox_obj"] == [-6, 2, 19, 19]
        assert info[im][0]["px_count_all"] == 400 and (read_png(d / "mask" / f"{im:06d}_000000.png") > 0).sum() == 280
        assert info[im][1]["bbox_obj"] == [6, 7, 16, 16] == info[im][1]["bbox_visib"]
        np.testing.assert_array_equal(read_png(d / "rgb" / f"{im:06d}.png"), f["rgb"])
        dp = np.asarray(Image.open(d / "depth" / f"{im:06d}.png")).astype(np.uint16)
        np.testing.assert_array_equal(dp, np.rint(f["depth"]).astype(np.uint16))
        xyz, inst = read_xyz(d / "xyz" / f"{im:06d}.exr")
        np.testing.assert_array_equal(inst, f["inst"])
        vis = f["inst"] > 0
        assert np.isnan(xyz[~vis]).all() and xyz[vis].tobytes() == f["xyz"][vis].tobytes()
        ex = OpenEXR.File(str(d / "xyz" / f"{im:06d}.exr"), separate_channels=True)
        assert ex.channels()["inst.Y"].pixels.dtype == np.uint32
        assert ex.channels()["xyz.X"].pixels[vis].tobytes() == f["xyz"][vis, 0].tobytes()


def test_depth_scale_and_overflow(tmp_path):
    d = np.array([[0.0, 1234.56, 0.04], [65535.4, 2.0, 0.6]])
    assert encode_depth(d).tolist() == [[0, 1235, 1], [65535, 2, 1]]  # positive depth never becomes 0
    assert encode_depth(d[:1], 0.1).tolist() == [[0, 12346, 1]]
    with pytest.raises(ValueError, match=r"70000.0 mm overflows .* depth_scale 1 .* use depth_scale >= 1.068, e.g. 2"):
        encode_depth(np.array([[70000.0]]))
    with pytest.raises(ValueError, match="finite"):
        encode_depth(np.array([[np.nan]]))
    rng = np.random.default_rng(1)
    f = _frame(rng)
    with SceneWriter(tmp_path / "s", K, W, H, depth_scale=0.1) as sw:
        sw.add_frame(**f)
    cam = bop.read_scene_camera(tmp_path / "s" / "scene_camera.json")
    back = read_png(tmp_path / "s" / "depth" / "000000.png") * cam[0]["depth_scale"]
    assert np.abs(back - f["depth"]).max() <= 0.05 + 1e-6
    with pytest.raises(ValueError, match="depth_scale"):
        with SceneWriter(tmp_path / "o", K, W, H, depth_scale=0.1) as sw:
            sw.add_frame(**{**f, "depth": np.full((H, W), 7000.0)})


def test_modes_new_overwrite_append(tmp_path):
    rng = np.random.default_rng(2)
    d = tmp_path / "000003"
    with SceneWriter(d, K, W, H) as sw:
        assert [sw.add_frame(**_frame(rng)) for _ in range(2)] == [0, 1]
    with pytest.raises(FileExistsError, match=r"000003: scene folder exists .*mode='overwrite'.*mode='append'"):
        SceneWriter(d, K, W, H)
    with SceneWriter(d, K, W, H, mode="append") as sw:
        assert sw.add_frame(**_frame(rng)) == 2
    assert sorted(bop.read_scene_gt(d / "scene_gt.json")) == [0, 1, 2]
    assert len(list((d / "rgb").iterdir())) == 3
    K2 = K.copy()
    K2[0, 0] += 1e-3
    with pytest.raises(ValueError, match="cannot append, image 0 has cam_K"):
        SceneWriter(d, K2, W, H, mode="append")
    with pytest.raises(ValueError, match="depth_scale"):
        SceneWriter(d, K, W, H, depth_scale=0.1, mode="append")
    with SceneWriter(d, K, W, H, mode="overwrite") as sw:
        assert sw.add_frame(**_frame(rng)) == 0
    assert sorted(bop.read_scene_gt(d / "scene_gt.json")) == [0] and len(list((d / "rgb").iterdir())) == 1
    (d / "notes.txt").write_text("mine")
    with pytest.raises(FileExistsError, match="notes.txt"):
        SceneWriter(d, K, W, H, mode="overwrite")
    assert (d / "scene_gt.json").is_file()  # nothing was deleted


def test_interrupted_frame_is_dropped_on_append(tmp_path):
    rng = np.random.default_rng(3)
    d = tmp_path / "s"
    sw = SceneWriter(d, K, W, H)
    for _ in range(2):
        sw.add_frame(**_frame(rng))
    # a crash while writing frame 2: its images and scene_gt.json are written, scene_camera.json is not
    cam_before = (d / "scene_camera.json").read_text()
    sw.add_frame(**_frame(rng))
    (d / "scene_camera.json").write_text(cam_before)
    assert sorted(bop.read_scene_gt(d / "scene_gt.json")) == [0, 1, 2]
    sw = SceneWriter(d, K, W, H, mode="append")
    assert sw.next_id == 2 and not (d / "rgb" / "000002.png").exists()
    assert not (d / "mask_visib" / "000002_000001.png").exists()
    assert sorted(bop.read_scene_gt(d / "scene_gt.json")) == [0, 1]
    sw.add_frame(**_frame(rng))
    sw.close()
    assert sorted(bop.read_scene_gt_info(d / "scene_gt_info.json")) == [0, 1, 2]


def test_refuses_inconsistent_input(tmp_path):
    f = _frame(np.random.default_rng(4))
    with SceneWriter(tmp_path / "s", K, W, H) as sw:
        bad = f["inst"].copy()
        bad[40, 60] = 2  # outside the disc
        with pytest.raises(ValueError, match=r"objects\[1\] \(obj_id 9\): 1 pixels with inst = 2 lie outside"):
            sw.add_frame(**{**f, "inst": bad})
        with pytest.raises(ValueError, match="inst: values must lie in 0..2"):
            sw.add_frame(**{**f, "inst": f["inst"] * 2})
        with pytest.raises(ValueError, match="rgb: expected shape"):
            sw.add_frame(**{**f, "rgb": f["rgb"][:10]})
        sw.add_frame(**{**f, "objects": f["objects"][:1], "inst": np.where(f["inst"] == 1, 1, 0)})
    info = bop.read_scene_gt_info(tmp_path / "s" / "scene_gt_info.json")
    assert list(info) == [0] and len(info[0]) == 1


def test_nothing_visible_gets_bop_toolkit_boxes(tmp_path):
    f = _frame(np.random.default_rng(5))
    with SceneWriter(tmp_path / "s", K, W, H) as sw:
        sw.add_frame(**{**f, "inst": np.where(f["inst"] == 2, 2, 0)})
    g = bop.read_scene_gt_info(tmp_path / "s" / "scene_gt_info.json")[0][0]
    assert g["bbox_obj"] == g["bbox_visib"] == [-1, -1, -1, -1] and g["px_count_visib"] == 0
    assert g["visib_fract"] == 0.0 and g["px_count_all"] == 400


def test_dataset_info(tmp_path):
    src = tmp_path / "src.ply"
    src.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
                    b"element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n10 0 0\n0 10 0\n3 0 1 2\n")
    v = np.array([[0, 0, 0], [50, 0, 0], [0, 50, 0], [0, 0, 50]], float)
    fc = np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]])
    info = {1: {"diameter": 10.0 * 2 ** 0.5, "min_x": 0.0}, 2: {"diameter": 70.71, "min_x": 0.0}}
    root = write_dataset_info(tmp_path / "ds", {"K": K, "width": W, "height": H, "depth_scale": 0.1},
                              {1: src, 2: {"vertices": v, "faces": fc, "colors": np.full((4, 3), 0.5)}}, info)
    cam = bop.read_camera(root / "camera.json")
    assert cam["K"].tobytes() == K.tobytes() and (cam["width"], cam["height"], cam["depth_scale"]) == (W, H, 0.1)
    assert (root / "models" / "obj_000001.ply").read_bytes() == src.read_bytes()
    m = read_ply(root / "models" / "obj_000002.ply")
    np.testing.assert_array_equal(m["vertices"], v)
    np.testing.assert_array_equal(m["faces"], fc)
    assert np.allclose(m["colors"], 128 / 255)
    assert bop.read_models_info(root / "models" / "models_info.json")[1]["diameter"] == info[1]["diameter"]
