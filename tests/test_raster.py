"""gen.raster and gen.surface, the z-buffer rasteriser and the surface model verification and
semi-real depth use: back-face culling, the decimated check mesh, and agreement with Blender."""
from __future__ import annotations

import io
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from gen import raster, surface
from gen.rotations import rodrigues

REPO = Path(__file__).resolve().parents[1]
K = np.array([[572.4, 0, 325.3], [0, 573.6, 242.0], [0, 0, 1]])


def rot(axis, deg):
    """(3, 3): a rotation by ``deg`` degrees about ``axis`` (any length)."""
    return rodrigues(np.radians(deg) * np.asarray(axis, float) / np.linalg.norm(axis))


def test_back_face_culling_only_where_it_changes_nothing():
    """face_planes: a closed box wound outwards or inwards gets planes, and renders with them exactly
    as without; an open box, or one wound both ways, gets none (culling would cut holes in it)."""
    import trimesh
    b = trimesh.creation.box(extents=(80.0, 60.0, 40.0))
    v, f = np.asarray(b.vertices), np.asarray(b.faces)
    R, t = rot([1, 1, 0], 35), np.array([10.0, -5, 600])
    full, nf = raster.render_many([(v, f)], [R], [t], K, (480, 640))
    for faces in (f, f[:, ::-1]):
        planes = surface.face_planes(v, faces)
        assert planes is not None and planes.shape == (len(faces), 4)
        got, ng = raster.render_many([(v, faces)], [R], [t], K, (480, 640), [planes])
        assert np.array_equal(got, full) and np.array_equal(ng, nf)
    mixed = f.copy()
    mixed[::2] = mixed[::2, ::-1]
    assert surface.face_planes(v, f[:6]) is None and surface.face_planes(v, mixed) is None
    sil = raster.silhouettes([(v, f)], [R], [t], K, (480, 640))
    assert np.array_equal(sil[0], full[0] > 0)


def test_the_decimated_check_mesh_renders_like_the_full_mesh(shared_data):
    """The per-hypothesis check renders a mesh decimated to at most COARSE_FACES faces at half
    resolution: on an LM-O mesh (45,666 faces) its depth stays within 0.2 mm (median) of the full
    mesh's inside the common silhouette, silhouette IoU at least 0.99, over random poses."""
    from scipy.spatial.transform import Rotation

    from gen.models import load_model
    m = load_model(shared_data / "lmo" / "models" / "obj_000005.ply")
    sm = surface.sample_surface(m.vertices, m.faces)
    assert len(sm.coarse_faces) <= surface.COARSE_FACES < len(m.faces)
    Ks = K.copy()
    Ks[:2] /= 2
    for s in range(4):
        R = Rotation.random(random_state=s).as_matrix()
        a, _ = raster.render(sm, R, [30, -20, 900.0], Ks, (240, 320))
        b, _ = raster.render(sm.coarse(), R, [30, -20, 900.0], Ks, (240, 320))
        both = (a > 0) & (b > 0)
        assert np.median(np.abs(a[both] - b[both])) < 0.2
        assert both.sum() / ((a > 0) | (b > 0)).sum() > 0.99


def test_the_screening_mesh_has_at_most_its_faces_and_renders_like_the_check_mesh(shared_data):
    """simplified: the check mesh decimated to at most 1,000 faces (the turn screening's, at stride
    8), its face planes measured again, silhouette IoU with the check mesh at least 0.95 at that
    stride; 0, or more faces than it has, give the model itself."""
    from scipy.spatial.transform import Rotation

    from gen.models import load_model
    m = load_model(shared_data / "lmo" / "models" / "obj_000005.ply")
    sm = surface.sample_surface(m.vertices, m.faces)
    lod = surface.simplified(sm, 1000)
    assert len(lod.coarse_faces) <= 1000 and lod.coarse_planes is not None
    assert len(lod.coarse_planes) == len(lod.coarse_faces) and lod.points is sm.points
    assert surface.simplified(sm, 0) is sm and surface.simplified(sm, 10 ** 6) is sm
    Ks = K.copy()
    Ks[:2] /= 8
    for s in range(4):
        R = Rotation.random(random_state=s).as_matrix()
        a = raster.silhouettes([(sm.coarse_vertices, sm.coarse_faces)], [R], [[30, -20, 900.0]], Ks, (60, 80))[0]
        b = raster.silhouettes([(lod.coarse_vertices, lod.coarse_faces)], [R], [[30, -20, 900.0]], Ks, (60, 80),
                               [lod.coarse_planes])[0]
        assert (a & b).sum() / (a | b).sum() > 0.95


def test_the_verification_renderer_agrees_with_blender(tmp_path):
    """Depth of the surface-sample renderer against Blender's for the same poses: median |difference|
    under 0.5 mm inside the silhouettes and silhouette IoU at least 0.98."""
    from gen import presets, procedural
    from gen import views as gviews
    from gen.formats.viewfile import read_view, read_views_index
    if shutil.which("blender") is None and not (REPO / ".venv-bpy" / "bin" / "python").is_file():
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail("a Blender backend is required in CI")
        pytest.skip("no Blender backend")
    m = procedural.make("can")
    out = gviews.main(presets.resolve("default", level=0), m, tmp_path / "v", log=io.StringIO())
    idx = read_views_index(out)
    Kv = np.asarray(idx["K"])
    model = surface.sample_surface(m.vertices, m.faces, spacing_mm=0.7)
    for v in idx["views"][:6]:
        ref = read_view(out / v["file"])["depth"]
        got, _ = raster.render(model, np.reshape(v["R"], (3, 3)), np.asarray(v["t"]), Kv, ref.shape)
        a, b = ref > 0, got > 0
        iou = (a & b).sum() / (a | b).sum()
        diff = np.abs(ref - got)[a & b]
        assert iou >= 0.98 and np.median(diff) < 0.5, (v["id"], iou, np.median(diff))


def test_each_fragment_names_the_face_it_shows():
    """Fragments.face: the index, among its own mesh's faces, of the triangle seen at each pixel
    (back faces culled or not): the pixel's point lies on that face's plane, inside its triangle."""
    import trimesh
    box = trimesh.creation.box(extents=(80.0, 60.0, 40.0))
    ball = trimesh.creation.icosphere(subdivisions=2, radius=30.0)
    meshes = [(np.asarray(box.vertices), np.asarray(box.faces)), (np.asarray(ball.vertices), np.asarray(ball.faces))]
    K = np.array([[572.4, 0, 325.3], [0, 573.6, 242.0], [0, 0, 1]])
    Rs = [rodrigues(np.radians(35) * np.array([1.0, 1, 0]) / np.sqrt(2)), np.eye(3)]
    ts = [np.array([10.0, -5, 600]), np.array([-120.0, 40, 560])]
    planes = [surface.planes_of(*meshes[0]), None]
    for pl in (None, planes):
        fr = raster.rasterise(meshes, Rs, ts, K, (480, 640), pl)
        assert len(fr.face) == len(fr.pixel) > 1000 and fr.face.dtype == np.int64
        v, u = fr.pixel // 640, fr.pixel % 640
        P = np.stack([(u - K[0, 2]) / K[0, 0] * fr.depth, (v - K[1, 2]) / K[1, 1] * fr.depth, fr.depth], 1)
        for i, (verts, faces) in enumerate(meshes):
            mine = fr.image == i
            X = (P[mine] - ts[i]) @ Rs[i]                  # the model frame
            a, b, c = (verts[faces[fr.face[mine], k]] for k in range(3))
            n = np.cross(b - a, c - a)
            n /= np.linalg.norm(n, axis=1, keepdims=True)
            assert np.abs(np.einsum("ni,ni->n", X - a, n)).max() < 1e-6
            # barycentric coordinates of the point in its triangle: all >= 0 (a pixel centre on an edge: ~0)
            area = np.einsum("ni,ni->n", np.cross(b - a, c - a), n)
            bary = [np.einsum("ni,ni->n", np.cross(q - X, r - X), n) / area for q, r in ((b, c), (c, a), (a, b))]
            assert min(float(x.min()) for x in bary) > -1e-6


def test_full_silhouettes_keep_what_the_image_cuts_off():
    """A box straddling the image's left edge: its full silhouette equals, pixel for pixel, the
    silhouette of the same pose seen with the principal point 300 px further right (the image
    moved by a whole number of pixels, the object then wholly inside); inside the image it is the
    image's own silhouette; a box wholly outside the canvas gives an empty mask."""
    import trimesh
    m = trimesh.creation.box(extents=(120.0, 80.0, 60.0))
    mesh = (np.asarray(m.vertices), np.asarray(m.faces))
    R, t = rot([1, 1, 0], 30), np.array([-400.0, 0.0, 700.0])     # about 40 % of it left of the image
    shape = (480, 640)
    (mask, (x0, y0)), = raster.full_silhouettes([mesh], [R], [t], K, shape)
    inside = raster.silhouettes([mesh], [R], [t], K, shape)[0]
    assert x0 < 0 and 0 < inside.sum() < 0.8 * mask.sum()
    K2 = K.copy()
    K2[0, 2] += 300
    moved = raster.silhouettes([mesh], [R], [t], K2, shape)[0]
    assert not moved[:, 0].any() and not moved[:, -1].any()      # wholly inside once moved
    ys, xs = np.nonzero(moved)
    assert (xs.min() - 300, ys.min()) == (x0, y0) and mask.sum() == moved.sum()
    np.testing.assert_array_equal(mask, moved[ys.min():ys.max() + 1, xs.min():xs.max() + 1])
    # the image's part of it is the image's own silhouette
    canvas = np.zeros(shape, bool)
    c0 = -x0
    canvas[y0:y0 + mask.shape[0], 0:mask.shape[1] - c0] = mask[:, c0:]
    np.testing.assert_array_equal(canvas, inside)
    (empty, off), = raster.full_silhouettes([mesh], [R], [np.array([-5000.0, 0.0, 700.0])], K, shape)
    assert empty.shape == (0, 0) and off == (0, 0)
