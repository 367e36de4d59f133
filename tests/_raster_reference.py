"""The numpy z-buffer :func:`gen.raster.rasterise` used before its compiled kernel
(:mod:`gen.zbuffer`), kept as the reference the kernel is tested against (tests/test_kernels.py):
the same rules, written as whole-array passes over every triangle and candidate pixel."""
from __future__ import annotations

import numpy as np

from gen.conventions import project
from gen.raster import Fragments, cross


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


def rasterise_numpy(meshes, Rs, ts, K, shape: tuple[int, int], planes=None) -> Fragments:
    """The covered pixels of n meshes, each at its own pose, each in its own (H, W) image: what
    :func:`render_many` draws, without the images (a check needs only the covered pixels).
    meshes: n pairs (vertices (V, 3) float mm, faces (F, 3) int); Rs (n, 3, 3); ts (n, 3) mm;
    K (3, 3); shape (H, W). planes: None, or per mesh None or its faces' planes (F, 4) float64 in
    the model frame, (n, -n . a) with n pointing out of a closed mesh: a face whose plane does not
    have the camera on its positive side is a back face, never seen, and is not rasterised (half
    the work; :func:`gen.surface.face_planes` gives them where that is safe)."""
    h, w = shape
    K = np.asarray(K, np.float64)
    none = Fragments(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 3)), np.zeros(0, np.int64))
    if len(meshes) == 0:
        return none
    Ps, Fs, img, ids = [], [], [], []
    base = 0
    for i, ((verts, faces), R, t) in enumerate(zip(meshes, Rs, ts)):
        Pi = np.asarray(verts, np.float64) @ np.asarray(R, np.float64).T + np.asarray(t, np.float64).reshape(3)
        Fi = np.asarray(faces, np.int64)
        idi = np.arange(len(Fi))
        if planes is not None and planes[i] is not None:
            cam = -np.asarray(R, np.float64).T @ np.asarray(t, np.float64).reshape(3)   # the camera, model frame
            idi = np.flatnonzero(planes[i][:, :3] @ cam + planes[i][:, 3] > 0)
            Fi = Fi[idi]
        Ps.append(Pi)
        Fs.append(Fi + base)
        img.append(np.full(len(Fi), i, np.int64))
        ids.append(idi)
        base += len(Pi)
    P = np.concatenate(Ps)
    F = np.concatenate(Fs)
    img = np.concatenate(img)
    fid = np.concatenate(ids)
    z = P[:, 2]
    # per-triangle minima and maxima as element-wise ops over the three corners (a reduction along
    # an axis of length 3 is several times slower in numpy)
    front = (z[F[:, 0]] > 1.0) & (z[F[:, 1]] > 1.0) & (z[F[:, 2]] > 1.0)   # behind or at the camera: dropped
    F, img, fid = F[front], img[front], fid[front]
    uv = project(P, K, min_z=1.0)
    u, v = uv[:, 0], uv[:, 1]
    fu = [u[F[:, i]] for i in range(3)]
    fv = [v[F[:, i]] for i in range(3)]
    x0 = np.clip(np.ceil(np.minimum(np.minimum(fu[0], fu[1]), fu[2])), 0, w).astype(np.int64)
    x1 = np.clip(np.floor(np.maximum(np.maximum(fu[0], fu[1]), fu[2])), -1, w - 1).astype(np.int64)
    y0 = np.clip(np.ceil(np.minimum(np.minimum(fv[0], fv[1]), fv[2])), 0, h).astype(np.int64)
    y1 = np.clip(np.floor(np.maximum(np.maximum(fv[0], fv[1]), fv[2])), -1, h - 1).astype(np.int64)
    bw, bh = x1 - x0 + 1, y1 - y0 + 1
    idx = np.flatnonzero((bw > 0) & (bh > 0))   # only the triangles whose box holds a pixel centre go on
    if len(idx) == 0:
        return none
    F, img, fid, x0, y0, bw, bh = F[idx], img[idx], fid[idx], x0[idx], y0[idx], bw[idx], bh[idx]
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
    key = (img[tri] * h + py) * w + px
    sel = nearest_per_key(key, zz)
    Fsel = F[tri[sel]]
    a = P[Fsel[:, 0]]
    fn = cross(P[Fsel[:, 1]] - a, P[Fsel[:, 2]] - a)
    fn /= np.sqrt(np.einsum("ni,ni->n", fn, fn))[:, None] + 1e-12
    fn *= np.where(np.einsum("ni,ni->n", fn, a) > 0, -1.0, 1.0)[:, None]   # towards the camera
    return Fragments(img[tri[sel]], py[sel] * w + px[sel], zz[sel], fn, fid[tri[sel]])


