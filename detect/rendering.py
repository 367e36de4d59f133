"""A vectorised CPU z-buffer rasteriser of triangle meshes, several poses in one pass (the
verification of a frame's hypotheses renders them all at once: numpy's per-call cost is paid once).

A pixel is covered when its centre lies in a projected triangle (as in Blender); depth is
interpolated perspective-correctly; each pixel shows the nearest triangle. Triangles with a
corner at or behind z = 1 mm are dropped.

Conventions: mm; scene camera (OpenCV, pixel centres at integer coordinates); ``x_cam = R @ x_model + t``;
depth planar, 0 = background; normals in the camera frame, turned towards the camera.
"""
from __future__ import annotations

import numpy as np


def key_order(key: np.ndarray, z: np.ndarray) -> np.ndarray:
    """The permutation sorting (n,) entries by ``key`` int >= 0, then by ``z`` float within a key: one
    argsort of key + z scaled into [0, 0.5) (several times faster than a two-key lexsort; z closer
    than ~1e-9 of its range count as equal)."""
    key = np.asarray(key, np.int64)
    z = np.asarray(z, np.float64)
    if len(key) == 0:
        return np.zeros(0, np.int64)
    lo, span = float(z.min()), float(z.max() - z.min())
    return np.argsort(key + (z - lo) * (0.5 / (span if span > 0 else 1.0)))


def nearest_per_key(key: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Indices of the smallest ``z`` (n,) float for each distinct ``key`` (n,) int >= 0 (a z-buffer: per
    pixel the nearest candidate), ordered by key."""
    order = key_order(key, z)
    k = np.asarray(key)[order]
    first = np.ones(len(order), bool)
    first[1:] = k[1:] != k[:-1]
    return order[first]


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (n, 3) arrays (np.cross's axis handling costs twice the arithmetic
    on the few-thousand-row arrays verification works on). Returns (n, 3) float64."""
    out = np.empty((max(len(a), len(b)), 3), np.result_type(a, b, np.float64))
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def render_many(meshes, Rs, ts, K, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Depth (n, H, W) float32 mm (0 = background) and normals (n, H, W, 3) float32 of n meshes, each
    at its own pose, each into its own image. meshes: n pairs (vertices (V, 3) float mm, faces (F, 3)
    int); Rs (n, 3, 3); ts (n, 3) mm; K (3, 3); shape (H, W)."""
    h, w = shape
    K = np.asarray(K, np.float64)
    n_img = len(meshes)
    depth = np.zeros((n_img, h, w), np.float32)
    normals = np.zeros((n_img, h, w, 3), np.float32)
    if n_img == 0:
        return depth, normals
    Ps, Fs, img = [], [], []
    base = 0
    for i, ((verts, faces), R, t) in enumerate(zip(meshes, Rs, ts)):
        Ps.append(np.asarray(verts, np.float64) @ np.asarray(R, np.float64).T + np.asarray(t, np.float64).reshape(3))
        Fs.append(np.asarray(faces, np.int64) + base)
        img.append(np.full(len(faces), i, np.int64))
        base += len(verts)
    P = np.concatenate(Ps)
    F = np.concatenate(Fs)
    img = np.concatenate(img)
    z = P[:, 2]
    # per-triangle minima and maxima as element-wise ops over the three corners (a reduction along
    # an axis of length 3 is several times slower in numpy)
    front = (z[F[:, 0]] > 1.0) & (z[F[:, 1]] > 1.0) & (z[F[:, 2]] > 1.0)   # behind or at the camera: dropped
    F, img = F[front], img[front]
    zs = np.where(z > 1.0, z, np.nan)
    u, v = K[0, 0] * P[:, 0] / zs + K[0, 2], K[1, 1] * P[:, 1] / zs + K[1, 2]
    fu = [u[F[:, i]] for i in range(3)]
    fv = [v[F[:, i]] for i in range(3)]
    x0 = np.clip(np.ceil(np.minimum(np.minimum(fu[0], fu[1]), fu[2])), 0, w).astype(np.int64)
    x1 = np.clip(np.floor(np.maximum(np.maximum(fu[0], fu[1]), fu[2])), -1, w - 1).astype(np.int64)
    y0 = np.clip(np.ceil(np.minimum(np.minimum(fv[0], fv[1]), fv[2])), 0, h).astype(np.int64)
    y1 = np.clip(np.floor(np.maximum(np.maximum(fv[0], fv[1]), fv[2])), -1, h - 1).astype(np.int64)
    bw, bh = x1 - x0 + 1, y1 - y0 + 1
    idx = np.flatnonzero((bw > 0) & (bh > 0))   # only the triangles whose box holds a pixel centre go on
    if len(idx) == 0:
        return depth, normals
    F, img, x0, y0, bw, bh = F[idx], img[idx], x0[idx], y0[idx], bw[idx], bh[idx]
    fu = np.stack([c[idx] for c in fu], 1)
    fv = np.stack([c[idx] for c in fv], 1)
    fz = z[F]
    n = bw * bh
    tri = np.repeat(np.arange(len(F)), n)
    k = np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)
    bwt = bw[tri]
    px = x0[tri] + k % bwt
    py = y0[tri] + k // bwt
    a_u, a_v = fu[tri, 0], fv[tri, 0]
    e1u, e1v = fu[tri, 1] - a_u, fv[tri, 1] - a_v
    e2u, e2v = fu[tri, 2] - a_u, fv[tri, 2] - a_v
    den = e1u * e2v - e2u * e1v
    du, dv = px - a_u, py - a_v
    with np.errstate(divide="ignore", invalid="ignore"):
        b1 = (du * e2v - e2u * dv) / den
        b2 = (e1u * dv - du * e1v) / den
        b0 = 1 - b1 - b2
        eps = -1e-7
        inside = (b0 >= eps) & (b1 >= eps) & (b2 >= eps) & (np.abs(den) > 1e-12)
    tri, px, py = tri[inside], px[inside], py[inside]
    b0, b1, b2 = b0[inside], b1[inside], b2[inside]
    zz = 1.0 / (b0 / fz[tri, 0] + b1 / fz[tri, 1] + b2 / fz[tri, 2])
    pix = (img[tri] * h + py) * w + px
    sel = nearest_per_key(pix, zz)
    Fsel = F[tri[sel]]
    a = P[Fsel[:, 0]]
    fn = cross(P[Fsel[:, 1]] - a, P[Fsel[:, 2]] - a)
    fn /= np.sqrt(np.einsum("ni,ni->n", fn, fn))[:, None] + 1e-12
    fn *= np.where(np.einsum("ni,ni->n", fn, a) > 0, -1.0, 1.0)[:, None]   # towards the camera
    depth.reshape(-1)[pix[sel]] = zz[sel]
    normals.reshape(-1, 3)[pix[sel]] = fn
    return depth, normals


def render(model, R, t, K, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Depth (H, W) float32 mm and normals (H, W, 3) float32 of one mesh at pose (R (3, 3), t (3,)
    mm); ``model`` has ``vertices`` (V, 3) mm and ``faces`` (F, 3) (a :class:`detect.surface.SurfaceModel`)."""
    d, nrm = render_many([(model.vertices, model.faces)], [R], [t], K, shape)
    return d[0], nrm[0]
