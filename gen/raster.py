"""A CPU z-buffer rasteriser of triangle meshes, several poses in one pass (the detector's
verification of a frame's hypotheses renders them all at once; :mod:`gen.semireal` renders the
depth of annotated objects with it). The drawing itself is the compiled :mod:`gen.zbuffer`.

A pixel is covered when its centre lies in a projected triangle (as in Blender); depth is
interpolated perspective-correctly; each pixel shows the nearest triangle. Triangles with a
corner at or behind z = 1 mm are dropped.

Conventions: mm; scene camera (OpenCV, pixel centres at integer coordinates); ``x_cam = R @ x_model + t``;
depth planar, 0 = background; normals in the camera frame, turned towards the camera.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np



def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (n, 3) arrays (np.cross's axis handling costs twice the arithmetic
    on the few-thousand-row arrays verification works on). Returns (n, 3) float64."""
    out = np.empty((max(len(a), len(b)), 3), np.result_type(a, b, np.float64))
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


class Fragments(NamedTuple):
    """The visible surface of n rendered meshes: per covered pixel, ordered by image then pixel:
    image (m,) int64 in [0, n); pixel (m,) int64, row * W + column; depth (m,) float64 mm;
    normal (m, 3) float64 unit, camera frame, towards the camera; face (m,) int64, the index of the
    triangle seen there among its own mesh's faces (what per-face data, a colour, is looked up by)."""
    image: np.ndarray
    pixel: np.ndarray
    depth: np.ndarray
    normal: np.ndarray
    face: np.ndarray


def rasterise(meshes, Rs, ts, K, shape: tuple[int, int], planes=None, threads: int = 1) -> Fragments:
    """The covered pixels of n meshes, each at its own pose, each in its own (H, W) image: what
    :func:`render_many` draws, without the images (a check needs only the covered pixels).
    meshes: n pairs (vertices (V, 3) float mm, faces (F, 3) int); Rs (n, 3, 3); ts (n, 3) mm;
    K (3, 3); shape (H, W). planes: None, or per mesh None or its faces' planes (F, 4) float64 in
    the model frame, (n, -n . a) with n pointing out of a closed mesh: a face whose plane does not
    have the camera on its positive side is a back face, never seen, and is not rasterised (half
    the work; :func:`gen.surface.face_planes` gives them where that is safe). The drawing is
    :func:`gen.zbuffer.draw`'s; a mesh given for several images is copied into it once; with
    ``threads`` > 1 the images are drawn in that many parts at once (:mod:`gen.threads`: the same
    fragments)."""
    from . import threads as threads_
    from .zbuffer import draw

    h, w = int(shape[0]), int(shape[1])
    n = len(meshes)
    K = np.asarray(K, np.float64)
    if K.shape != (3, 3) or not (K[0, 0] > 0 and K[1, 1] > 0) or K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0:
        raise ValueError(f"K: expected (3, 3) upper triangular intrinsics with fx, fy > 0, got {K.tolist()}")
    if n == 0:
        return Fragments(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 3)),
                         np.zeros(0, np.int64))
    planes = [None] * n if planes is None else list(planes)
    if len(planes) != n:
        raise ValueError(f"planes: {len(planes)} entries for {n} meshes; expected one (or None) per mesh")
    mine: dict = {}                       # distinct (vertices, faces, planes) by identity -> its index
    mesh_of = np.empty(n, np.int64)
    for i, ((verts, faces), pl) in enumerate(zip(meshes, planes)):
        mesh_of[i] = mine.setdefault((id(verts), id(faces), id(pl)), (len(mine), verts, faces, pl))[0]
    parts = sorted(mine.values(), key=lambda e: e[0])
    V = [np.asarray(p[1], np.float64).reshape(-1, 3) for p in parts]
    F = [np.asarray(p[2], np.int64).reshape(-1, 3) for p in parts]
    for f, v in zip(F, V):
        if len(f) and (f.min() < 0 or f.max() >= len(v)):
            raise ValueError(f"faces: indices {f.min()} to {f.max()} for {len(v)} vertices; expected 0 to {len(v) - 1}")
    pl = [np.zeros((len(f), 4)) if p[3] is None else np.asarray(p[3], np.float64).reshape(len(f), 4)
          for p, f in zip(parts, F)]
    # a sphere around each mesh bounds the image area it can cover
    centres = np.array([0.5 * (v.min(0) + v.max(0)) if len(v) else np.zeros(3) for v in V]).reshape(-1, 3)
    radii = np.array([np.sqrt(((v - c) ** 2).sum(1).max()) if len(v) else 0.0 for v, c in zip(V, centres)])
    Rs = np.ascontiguousarray(np.asarray(Rs, np.float64).reshape(n, 3, 3))
    ts = np.ascontiguousarray(np.asarray(ts, np.float64).reshape(n, 3))
    verts = np.ascontiguousarray(np.concatenate(V))
    vstart = np.cumsum([0] + [len(v) for v in V]).astype(np.int64)
    faces = np.ascontiguousarray(np.concatenate(F))
    fstart = np.cumsum([0] + [len(f) for f in F]).astype(np.int64)
    planes_all = np.ascontiguousarray(np.concatenate(pl))
    has = np.array([p[3] is not None for p in parts])

    def part(a: int, b: int):
        return draw(verts, vstart, faces, fstart, planes_all, has, centres, radii, mesh_of[a:b], Rs[a:b], ts[a:b],
                    K, h, w)

    ranges = threads_.split(np.diff(fstart)[mesh_of], threads)
    got = threads_.run(part, ranges)
    image = np.concatenate([g[0] + a for g, (a, _) in zip(got, ranges)])
    pixel, depth, normal, face = (np.concatenate([g[j] for g in got]) for j in range(1, 5))
    return Fragments(image, pixel, depth, normal, face)


def render_many(meshes, Rs, ts, K, shape: tuple[int, int], planes=None) -> tuple[np.ndarray, np.ndarray]:
    """Depth (n, H, W) float32 mm (0 = background) and normals (n, H, W, 3) float32 of the n meshes
    of :func:`rasterise` (same arguments)."""
    h, w = shape
    fr = rasterise(meshes, Rs, ts, K, shape, planes)
    depth = np.zeros((len(meshes), h, w), np.float32)
    normals = np.zeros((len(meshes), h, w, 3), np.float32)
    at = fr.image * (h * w) + fr.pixel
    depth.reshape(-1)[at] = fr.depth
    normals.reshape(-1, 3)[at] = fr.normal
    return depth, normals


def silhouettes(meshes, Rs, ts, K, shape: tuple[int, int], planes=None, threads: int = 1) -> np.ndarray:
    """(n, H, W) bool: the pixels the n meshes of :func:`rasterise` (same arguments) cover."""
    h, w = shape
    fr = rasterise(meshes, Rs, ts, K, shape, planes, threads)
    out = np.zeros((len(meshes), h, w), bool)
    out.reshape(-1)[fr.image * (h * w) + fr.pixel] = True
    return out


def full_silhouettes(meshes, Rs, ts, K, shape: tuple[int, int], margin: int = 1) -> list[tuple[np.ndarray, tuple]]:
    """The n meshes' silhouettes (arguments of :func:`rasterise`) including what falls outside the
    (H, W) image, drawn on a canvas reaching ``margin`` image widths and heights beyond it on every
    side (bop_toolkit's ``calc_gt_info`` draws on three times the image, as margin 1 does: what
    reaches beyond that is cut there). Per mesh (mask (h, w) bool cropped to its box, (x0, y0) int
    image pixel of mask[0, 0], negative left of or above the image); an empty silhouette is a
    (0, 0) mask at (0, 0). BOP's ``px_count_all`` and ``visib_fract`` count the whole silhouette,
    so an object the image cuts is not taken for a fully visible one. Inside the image the masks
    are exactly :func:`silhouettes`' with ``K``."""
    h, w = shape
    big = np.asarray(K, np.float64).copy()
    big[0, 2] += margin * w
    big[1, 2] += margin * h
    sil = silhouettes(meshes, Rs, ts, big, ((2 * margin + 1) * h, (2 * margin + 1) * w))
    # inside the image exactly what the image's own render covers (the shifted principal point may round
    # a pixel on a triangle's edge the other way)
    sil[:, margin * h:margin * h + h, margin * w:margin * w + w] = silhouettes(meshes, Rs, ts, K, shape)
    out = []
    for m in sil:
        ys, xs = np.nonzero(m)
        if len(ys) == 0:
            out.append((np.zeros((0, 0), bool), (0, 0)))
            continue
        y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
        out.append((m[y0:y1, x0:x1].copy(), (int(x0) - margin * w, int(y0) - margin * h)))
    return out


def render(model, R, t, K, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Depth (H, W) float32 mm and normals (H, W, 3) float32 of one mesh at pose (R (3, 3), t (3,)
    mm); ``model`` has ``vertices`` (V, 3) mm and ``faces`` (F, 3) (a :class:`gen.surface.SurfaceModel`)."""
    d, nrm = render_many([(model.vertices, model.faces)], [R], [t], K, shape)
    return d[0], nrm[0]
