"""Bad BOP files: wrong JSON types at any level, non-numbers, rotations that are not, zero
focal lengths, negative or metre-like depth scales, a depth PNG of another size than its RGB.
Refused by the readers of gen.formats.bop (BopError naming the file and the field) and by
``codebook pool`` (exit 2, one line, no pool left)."""
from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import R90, assert_nothing_trusted, cli_error

from codebook import cli as codebook_cli
from gen.errors import FormatError
from gen.formats import bop
from gen.formats.png import write_png



def _edit(path, fn):
    d = json.loads(path.read_text())
    out = fn(d)
    path.write_text(json.dumps(d if out is None else out))


def _cam(key, value, im="0"):
    def f(d):
        d[im][key] = value
    return f


def _gt(key, value, im="0", j=0):
    def f(d):
        d[im][j][key] = value
    return f


def _top(value, im="0"):
    def f(d):
        d[im] = value
    return f


# (file, reader, edit, words of the message)
READERS = {"scene_camera.json": bop.read_scene_camera, "scene_gt.json": bop.read_scene_gt,
           "scene_gt_info.json": bop.read_scene_gt_info, "models_info.json": bop.read_models_info,
           "camera.json": bop.read_camera}
CASES = {
    "camera_top_level_list": ("scene_camera.json", lambda d: list(d.values()), "the top level must be a JSON object"),
    "camera_image_is_list": ("scene_camera.json", _top([1, 2]), "image 0 must be a JSON object"),
    "camera_key_not_id": ("scene_camera.json", lambda d: {"first": d["0"]}, "key 'first' is not an integer id"),
    "cam_K_zero_focal": ("scene_camera.json", _cam("cam_K", [0, 0, 79.5, 0, 200, 59.5, 0, 0, 1]), "[0].cam_K has focal lengths"),
    "cam_K_negative_focal": ("scene_camera.json", _cam("cam_K", [200, 0, 79.5, 0, -200, 59.5, 0, 0, 1], "1"), "[1].cam_K has focal lengths"),
    "cam_K_strings": ("scene_camera.json", _cam("cam_K", ["200"] * 9), "[0].cam_K must be a list of 9 finite numbers"),
    "cam_K_eight_values": ("scene_camera.json", _cam("cam_K", [200, 0, 79.5, 0, 200, 59.5, 0, 0]), "[0].cam_K has 8 values"),
    "cam_K_not_pinhole": ("scene_camera.json", _cam("cam_K", [200, 0, 79.5, 0, 200, 59.5, 1, 0, 1]), "not a pinhole"),
    "cam_K_missing": ("scene_camera.json", lambda d: d["0"].pop("cam_K") and None, "image 0 lacks 'cam_K'"),
    "depth_scale_negative": ("scene_camera.json", _cam("depth_scale", -1.0), "[0].depth_scale -1 is out of range"),
    "depth_scale_metres": ("scene_camera.json", _cam("depth_scale", 0.001), "[0].depth_scale 0.001 is metres-like"),
    "depth_scale_string": ("scene_camera.json", _cam("depth_scale", "1.0"), "[0].depth_scale must be a finite number"),
    "depth_scale_zero": ("scene_camera.json", _cam("depth_scale", 0), "[0].depth_scale 0 is out of range"),
    "cam_R_w2c_not_rotation": ("scene_camera.json", lambda d: d["0"].update(cam_R_w2c=[1] * 9, cam_t_w2c=[0, 0, 0]),
                               "[0].cam_R_w2c is not a rotation"),
    "gt_top_level_list": ("scene_gt.json", lambda d: [d["0"]], "the top level must be a JSON object"),
    "gt_image_is_object": ("scene_gt.json", _top({"obj_id": 1}), "image 0 must be a JSON list"),
    "gt_instance_is_list": ("scene_gt.json", _top([[1, 2, 3]]), "image 0 instance 0 must be a JSON object"),
    "gt_R_not_rotation": ("scene_gt.json", _gt("cam_R_m2c", [2 * x for x in R90]), "[0][0].cam_R_m2c is not a rotation"),
    "gt_R_reflection": ("scene_gt.json", _gt("cam_R_m2c", [0, 1, 0, 1, 0, 0, 0, 0, 1], im="1"), "[1][0].cam_R_m2c is not a rotation"),
    "gt_R_non_numeric": ("scene_gt.json", _gt("cam_R_m2c", [0, -1, 0, 1, "x", 0, 0, 0, 1]), "[0][0].cam_R_m2c must be a list"),
    "gt_R_null": ("scene_gt.json", _gt("cam_R_m2c", None), "[0][0].cam_R_m2c must be a list"),
    "gt_t_two_values": ("scene_gt.json", _gt("cam_t_m2c", [0, 700]), "[0][0].cam_t_m2c has 2 values"),
    "gt_t_nan": ("scene_gt.json", _gt("cam_t_m2c", [0, float("nan"), 700]), "[0][0].cam_t_m2c must be a list"),
    "gt_obj_id_string": ("scene_gt.json", _gt("obj_id", "one"), "[0][0].obj_id must be a finite integer"),
    "gt_obj_id_fraction": ("scene_gt.json", _gt("obj_id", 1.5), "[0][0].obj_id must be a finite integer"),
    "gt_obj_id_zero": ("scene_gt.json", _gt("obj_id", 0), "[0][0].obj_id must be > 0"),
    "gt_missing_t": ("scene_gt.json", lambda d: d["0"][0].pop("cam_t_m2c") and None, "image 0 instance 0 lacks 'cam_t_m2c'"),
    "gt_info_bbox_string": ("scene_gt_info.json", _gt("bbox_obj", "0 0 10 10"), "[0][0].bbox_obj must be a list"),
    "gt_info_count_string": ("scene_gt_info.json", _gt("px_count_all", "many"), "[0][0].px_count_all must be a finite integer"),
    "gt_info_image_is_number": ("scene_gt_info.json", _top(3), "image 0 must be a JSON list"),
    "models_info_entry_list": ("models_info.json", _top([80.0], im="1"), "object 1 must be a JSON object"),
    "models_info_diameter_string": ("models_info.json", lambda d: d["1"].update(diameter="80 mm"), "[1].diameter must be a finite number"),
    "models_info_diameter_negative": ("models_info.json", lambda d: d["1"].update(diameter=-80.0), "[1].diameter must be > 0"),
    "dataset_camera_zero_focal": ("camera.json", lambda d: d.update(fx=0.0), "focal lengths"),
    "dataset_camera_width_string": ("camera.json", lambda d: d.update(width="160"), "width must be a finite integer"),
    "dataset_camera_depth_scale_negative": ("camera.json", lambda d: d.update(depth_scale=-0.1), "depth_scale -0.1 is out of range"),
    "dataset_camera_a_list": ("camera.json", lambda d: [d], "the top level must be a JSON object"),
    "malformed_json": ("scene_gt.json", None, "not valid JSON"),
}


def _path(scene, name):
    root = scene.parent.parent
    return {"models_info.json": root / "models" / name, "camera.json": root / name}.get(name, scene / name)


def _break(scene, case):
    name, edit, words = CASES[case]
    path = _path(scene, name)
    if edit is None:
        path.write_text(path.read_text()[:-7])
    else:
        _edit(path, edit)
    return path, READERS[name], words


def test_the_valid_files_read(scene):
    assert bop.read_scene_camera(scene / "scene_camera.json")[1]["depth_scale"] == 1.0
    assert np.allclose(bop.read_scene_gt(scene / "scene_gt.json")[0][0]["R"].reshape(-1), R90)
    assert bop.read_scene_gt_info(scene / "scene_gt_info.json")[1][0]["px_count_all"] > 0
    assert bop.read_models_info(_path(scene, "models_info.json"))[1]["diameter"] == 80.0
    assert bop.read_camera(_path(scene, "camera.json"))["width"] == 160


@pytest.mark.parametrize("case", sorted(CASES))
def test_reader_refuses(case, scene):
    path, reader, words = _break(scene, case)
    with pytest.raises(FormatError) as e:
        reader(path)
    assert str(path) in str(e.value) and words in str(e.value), str(e.value)


POOL_CASES = ["camera_top_level_list", "camera_image_is_list", "cam_K_zero_focal", "cam_K_strings",
              "depth_scale_negative", "depth_scale_metres", "depth_scale_string", "cam_R_w2c_not_rotation"]


@pytest.mark.parametrize("case", POOL_CASES)
def test_pool_refuses(case, scene, tmp_path, capsys):
    path, _, words = _break(scene, case)
    out = tmp_path / "pool.npy"
    cli_error(capsys, codebook_cli.main, ["pool", "--inputs", tmp_path / "ds", "--out", out], "codebook pool",
              path, words)
    assert not out.exists() and not out.with_suffix(".json").exists()
    assert_nothing_trusted(tmp_path)


@pytest.mark.parametrize("size", [(100, 160), (120, 150)])
def test_pool_refuses_depth_of_another_size(size, scene, tmp_path, capsys):
    write_png(scene / "depth" / "000001.png", np.full(size, 800, np.uint16))
    out = tmp_path / "pool.npy"
    cli_error(capsys, codebook_cli.main, ["pool", "--inputs", scene, "--out", out], "codebook pool",
              scene, "frame 1", "depth/000001.png", f"{size[1]}x{size[0]}", "160x120")
    assert not out.exists() and not out.with_suffix(".json").exists()
    assert_nothing_trusted(tmp_path)
