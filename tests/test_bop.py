import json

import numpy as np
import pytest

from gen.formats import bop
from gen.silhouettes import box_iou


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
