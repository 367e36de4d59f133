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


def test_flat_style_gives_each_mesh_one_seeded_colour_with_slight_shading(tmp_path):
    v = _sphere()
    a = paint_meshes.paint_flat(v, np.random.default_rng([99, 0]))
    b = paint_meshes.paint_flat(v, np.random.default_rng([99, 1]))
    assert a.shape == (len(v), 3) and a.min() >= 0 and a.max() <= 1
    np.testing.assert_array_equal(a, paint_meshes.paint_flat(v, np.random.default_rng([99, 0])))
    # one hue: every vertex is the mean colour times one brightness factor (3 % noise)
    mean = a.mean(0)
    factor = a @ mean / (mean @ mean)
    np.testing.assert_allclose(a, factor[:, None] * mean[None], atol=2e-3)
    assert 0.005 < factor.std() < 0.06
    assert np.abs(a.mean(0) - b.mean(0)).max() > 0.02   # another mesh, another colour
    save_ply(Model(v, np.array([[0, 1, 2]]), None, "grey"), tmp_path / "obj_000007.ply")
    assert paint_meshes.main(["--models", str(tmp_path / "obj_000007.ply"), "--out", str(tmp_path / "out"),
                              "--style", "flat", "--seed", "99"]) == 0
    m = load_model(tmp_path / "out" / "obj_000007.ply", units="mm")
    np.testing.assert_allclose(m.colors, a, atol=0.5 / 255 + 1e-6)
