"""scripts/paint_meshes.py: the unseen-object descriptor's training meshes get seeded colours that
vary over the surface, and the written PLY reads back with them."""
from __future__ import annotations

import numpy as np

from gen.models import Model, load_model, save_ply
from scripts import paint_meshes


def _sphere(n=400):
    rng = np.random.default_rng(0)
    v = rng.normal(size=(n, 3))
    return 80.0 * v / np.linalg.norm(v, axis=1, keepdims=True)


def test_painting_is_seeded_and_varies_over_the_surface():
    v = _sphere()
    a = paint_meshes.paint(v, np.random.default_rng([0, 1]))
    assert a.shape == (len(v), 3) and a.dtype == np.float32 and a.min() >= 0 and a.max() <= 1
    np.testing.assert_array_equal(a, paint_meshes.paint(v, np.random.default_rng([0, 1])))
    assert not np.allclose(a, paint_meshes.paint(v, np.random.default_rng([0, 2])), atol=0.05)
    assert a.std(axis=0).max() > 0.05          # not one flat colour


def test_the_painted_mesh_is_written_with_vertex_colours(tmp_path):
    faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    verts = np.array([[0, 0, 0], [60, 0, 0], [0, 60, 0], [0, 0, 60]], np.float64)
    (tmp_path / "in").mkdir()
    save_ply(Model(verts, faces, None, "grey"), tmp_path / "in" / "obj_000002.ply")
    assert paint_meshes.main(["--models", str(tmp_path / "in" / "obj_000002.ply"), "--out", str(tmp_path / "out")]) == 0
    m = load_model(tmp_path / "out" / "obj_000002.ply", units="mm")
    assert m.colors is not None and m.colors.shape == (4, 3)
    np.testing.assert_allclose(m.vertices, verts)
    np.testing.assert_allclose(m.colors, paint_meshes.paint(verts, np.random.default_rng([0, 0])), atol=1 / 255)
