import json

import numpy as np
import pytest
import trimesh

from gen.models import ModelError, load_model, model_info, repair, save_ply, save_prepared
from gen.formats.ply import read_ply
from gen.procedural import BUILTIN, make


def _box_ply(path, scale=1.0, colors=True, **kw):
    m = trimesh.creation.box((80.0 * scale, 60.0 * scale, 40.0 * scale))
    if colors:
        m.visual.vertex_colors = np.tile([200, 30, 30, 255], (len(m.vertices), 1)).astype(np.uint8)
    m.export(path, **kw)
    return path


@pytest.mark.parametrize("encoding", ["ascii", "binary"])
def test_ply_reader_matches_trimesh(tmp_path, encoding):
    p = _box_ply(tmp_path / "box.ply", encoding=encoding)
    ours = read_ply(p)
    ref = trimesh.load(p, process=False)
    np.testing.assert_allclose(ours["vertices"], ref.vertices, atol=1e-5)
    np.testing.assert_array_equal(ours["faces"], ref.faces)
    np.testing.assert_allclose(ours["colors"], np.asarray(ref.visual.vertex_colors)[:, :3] / 255.0, atol=1e-6)


def test_units_detected_and_reported(tmp_path):
    m = load_model(_box_ply(tmp_path / "m.ply", scale=0.001))
    assert m.units_in_file == "m"
    assert "scaled by 1000" in m.report[0]
    np.testing.assert_allclose(np.ptp(m.vertices, axis=0), [80, 60, 40], atol=1e-6)
    mm = load_model(_box_ply(tmp_path / "mm.ply"), units="mm")
    assert "(given)" in mm.report[0]


def test_obj_and_stl_load(tmp_path):
    for ext in ("obj", "stl"):
        p = _box_ply(tmp_path / f"box.{ext}", colors=False)
        m = load_model(p)
        assert len(m.faces) == 12 and m.colors is None
        assert "grey" in m.report[-1]


def test_textured_mesh_is_baked_to_vertex_colours(tmp_path):
    from PIL import Image
    m = trimesh.creation.box((80.0, 60.0, 40.0))
    m = m.subdivide()
    uv = (m.vertices[:, :2] - m.vertices[:, :2].min(0)) / np.ptp(m.vertices[:, :2], axis=0)
    tex = np.zeros((64, 64, 3), np.uint8)
    tex[:, :32] = (255, 0, 0)
    tex[:, 32:] = (0, 0, 255)
    m.visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(tex))
    m.export(tmp_path / "tex.obj")
    got = load_model(tmp_path / "tex.obj", bake_max_edge_mm=10.0)
    assert got.colors is not None and "texture baked" in got.report[-1]
    left = got.vertices[:, 0] < -20
    right = got.vertices[:, 0] > 20
    assert got.colors[left, 0].mean() > 0.8 and got.colors[right, 2].mean() > 0.8


@pytest.mark.parametrize("content,msg", [
    (None, "model file not found"),
    (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
     b"end_header\n0 0 0\n1 0 0\n0 1 0\n", "no triangle faces"),
    (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
     b"element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\nnan 0 0\n0 50 0\n3 0 1 2\n",
     "NaN or infinite"),
    (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
     b"element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n8 0 0\n0 8 0\n3 0 1 2\n",
     "fits neither"),
])
def test_bad_models_are_refused_with_the_file_named(tmp_path, content, msg):
    p = tmp_path / "bad.ply"
    if content is not None:
        p.write_bytes(content)
    with pytest.raises(ModelError, match=msg) as e:
        load_model(p)
    assert "bad.ply" in str(e.value)


def test_unknown_format(tmp_path):
    (tmp_path / "m.xyz").write_text("1 2 3")
    with pytest.raises(ModelError, match="unknown model format '.xyz'"):
        load_model(tmp_path / "m.xyz")


def test_repair_reports_changes(tmp_path):
    m = make("block")
    v = np.concatenate([m.vertices, m.vertices[:1] + 1e-5])
    f = np.concatenate([m.faces, [[0, 0, 1]], [[len(v) - 1, 1, 2]]])
    c = np.concatenate([m.colors, m.colors[:1]])
    from gen.models import Model
    r = repair(Model(v, f, c, "x"))
    assert "merged 1 vertices" in r.report[-1]
    assert "removed 1 degenerate" in r.report[-1] or "removed 2 degenerate" in r.report[-1]
    assert len(r.vertices) == len(m.vertices) and r.colors.shape == (len(r.vertices), 3)


def test_models_info_matches_bop(shared_data):
    ref = json.loads((shared_data / "lmo" / "models" / "models_info.json").read_text())
    for oid in (1, 8):
        info = model_info(load_model(shared_data / "lmo" / "models" / f"obj_{oid:06d}.ply"))
        for k in ("diameter", "min_x", "min_y", "min_z", "size_x", "size_y", "size_z"):
            assert info[k] == pytest.approx(ref[str(oid)][k], abs=2e-3), k


def test_prepared_and_ply_outputs_round_trip(tmp_path):
    m = make("can")
    save_prepared(m, tmp_path / "can.npz")
    with np.load(tmp_path / "can.npz", allow_pickle=False) as z:
        np.testing.assert_allclose(z["vertices"], m.vertices, atol=1e-4)
        assert str(z["units"]) == "mm"
    save_ply(m, tmp_path / "can.ply")
    back = read_ply(tmp_path / "can.ply")
    np.testing.assert_array_equal(back["faces"], m.faces)
    np.testing.assert_allclose(back["colors"], np.round(m.colors * 255) / 255, atol=1e-6)


def test_builtin_objects_are_deterministic_and_coloured():
    for name in BUILTIN:
        a, b = make(name), make(name)
        np.testing.assert_array_equal(a.vertices, b.vertices)
        assert a.colors.shape == (len(a.vertices), 3) and a.colors.std() > 0.05
        assert 50 < model_info(a)["diameter"] < 300
