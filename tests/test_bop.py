import json

import numpy as np
import pytest

from benchmarks._silhouettes import box_iou
from gen.formats import bop


def test_reads_real_lmo_files(shared_data):
    d = shared_data / "lmo"
    cam = bop.read_camera(d / "camera.json")
    assert cam["K"][0, 0] == pytest.approx(572.4114) and (cam["width"], cam["height"]) == (640, 480)
    sc = bop.read_scene_camera(d / "test" / "000002" / "scene_camera.json")
    gt = bop.read_scene_gt(d / "test" / "000002" / "scene_gt.json")
    info = bop.read_scene_gt_info(d / "test" / "000002" / "scene_gt_info.json")
    assert len(sc) == len(gt) == len(info) == 99
    e = gt[min(gt)][0]
    raw = json.loads((d / "test" / "000002" / "scene_gt.json").read_text())[str(min(gt))][0]
    np.testing.assert_array_equal(e["R"], np.reshape(raw["cam_R_m2c"], (3, 3)))  # row-major
    np.testing.assert_allclose(e["R"] @ e["R"].T, np.eye(3), atol=1e-3)  # BOP stores ~6 digits
    assert 300 < e["t"][2] < 2000  # mm
    mi = bop.read_models_info(d / "models" / "models_info.json")
    assert set(mi) == {1, 5, 6, 8, 9, 10, 11, 12}


def test_malformed_files_are_named(tmp_path):
    p = tmp_path / "scene_gt.json"
    p.write_text(json.dumps({"0": [{"obj_id": 1, "cam_R_m2c": [1, 0, 0], "cam_t_m2c": [0, 0, 1]}]}))
    with pytest.raises(bop.BopError, match=r"scene_gt.json: \[0\]\[0\].cam_R_m2c has 3 values, expected 9"):
        bop.read_scene_gt(p)
    p.write_text("{not json")
    with pytest.raises(bop.BopError, match="not valid JSON"):
        bop.read_scene_gt(p)
    c = tmp_path / "camera.json"
    c.write_text(json.dumps({"fx": -1, "fy": 500, "cx": 320, "cy": 240, "width": 640, "height": 480}))
    with pytest.raises(bop.BopError, match="focal lengths must be positive"):
        bop.read_camera(c)
    with pytest.raises(bop.BopError, match="file not found"):
        bop.read_camera(tmp_path / "nope.json")


def test_mask_bbox_follows_bop_toolkit_convention():
    m = np.zeros((10, 12), bool)
    m[2:5, 3:9] = True
    assert bop.mask_bbox(m) == [3, 2, 5, 2]
    assert bop.mask_bbox(m, (100, 50)) == [103, 52, 5, 2]
    assert bop.mask_bbox(np.zeros((3, 3), bool)) is None
    assert box_iou([0, 0, 10, 10], [5, 0, 10, 10]) == pytest.approx(50 / 150)


def test_diameter_is_exact_for_any_point_set():
    from scipy.spatial.distance import pdist

    from gen.formats.bop import diameter, models_info_entry
    rng = np.random.default_rng(0)
    for n in (2, 3, 50, 400):
        for shape in ("box", "sphere", "line"):
            v = rng.normal(size=(n, 3)) * rng.uniform(0.1, 10, 3)
            if shape == "sphere":   # every point near the boundary: the pruning's worst case
                v = 80.0 * v / np.linalg.norm(v, axis=1, keepdims=True)
            elif shape == "line":
                v = np.outer(rng.uniform(-1, 1, n), [3.0, 1.0, 2.0])
            assert diameter(v) == pytest.approx(pdist(v).max(), rel=1e-12, abs=1e-12)
    assert diameter(np.zeros((1, 3))) == 0.0
    info = models_info_entry([[0, 0, 0], [3, 4, 0], [0, 0, 12]])
    assert info["diameter"] == pytest.approx(13.0) and info["size_y"] == 4.0 and info["min_z"] == 0.0


def _scene(d, frames=2, depth_scale=1.0):
    from gen.formats.bopwrite import SceneWriter
    K = [[200.0, 0, 80], [0, 200.0, 60], [0, 0, 1]]
    rng = np.random.default_rng(0)
    with SceneWriter(d, K, 160, 120, depth_scale=depth_scale) as w:
        for _ in range(frames):
            depth = np.full((120, 160), 800.0, np.float32)
            mask = np.zeros((120, 160), bool)
            mask[40:80, 60:100] = True
            depth[mask] = 700.0
            w.add_frame(rng.integers(0, 255, (120, 160, 3), dtype=np.uint8), depth,
                        [{"obj_id": 3, "R": np.eye(3), "t": [0, 0, 700.0], "mask": mask}], mask.astype(np.int32))
    return d


def test_bop_scene_reads_frames_in_mm_and_names_a_depth_of_another_size(tmp_path):
    from gen.formats.bopscene import BopScene, find_scenes
    from gen.formats.png import write_png
    d = _scene(tmp_path / "ds" / "test" / "000000", depth_scale=0.5)
    assert find_scenes(tmp_path / "ds") == [d]
    s = BopScene(d)
    assert s.image_ids() == [0, 1]
    f = s.frame(1, masks=True)
    assert f["rgb"].shape == (120, 160, 3) and f["rgb"].dtype == np.uint8
    assert f["depth"].dtype == np.float32 and f["depth"][50, 70] == pytest.approx(700.0, abs=0.5)
    assert f["K"][0, 0] == 200.0 and f["gt"][0]["obj_id"] == 3
    assert f["mask_visib"][0].sum() == 40 * 40
    write_png(d / "depth" / "000001.png", np.zeros((60, 80), np.uint16))
    with pytest.raises(bop.BopError, match=r"000001\.png: depth is 80x60 but the RGB of frame 1 is 160x120"):
        s.frame(1)
    (d / "rgb" / "000000.png").unlink()
    assert s.image_ids() == [1]
    with pytest.raises(bop.BopError, match=r"000000\.png: missing"):
        s.frame(0)
    with pytest.raises(bop.BopError, match="no scene_camera.json"):
        BopScene(tmp_path)
