"""Hypothesis verification: projective point-to-plane ICP, then depth and normal agreement over
the hypothesis's visible surface (paper, section 3.5, with a rendered-surface test).

The model is rendered on the CPU by a vectorised z-buffer rasteriser of its mesh, subdivided so that
each triangle covers a few pixels (:func:`render`); ICP uses an area-uniform sample of its surface
(:class:`SurfaceModel`). Per pixel of the
rendered silhouette with scene depth, the scene either *agrees* (depth within ``depth_tol_mm``
and normals within ``normal_tol_deg``), is *nearer* (an occluder: allowed, counted neither way),
or is *farther or disagreeing* (the model would hide what the camera sees: counted against).
score = agree / (agree + against); visible = (agree + against) / silhouette pixels. A pose lying
flush on a table is refused, since the table is seen behind where the model would be.

Conventions: mm; scene camera (OpenCV); ``x_cam = R @ x_model + t``; depth planar, 0 = none.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from gen.conventions import backproject

EDGE_MM = 15.0    # a central difference spanning more depth than this crosses a depth edge
MAX_EDGE_MM = 4.0  # the rendered mesh's longest edge: a triangle covers a few pixels at working distances
DEFAULTS = {"icp_iterations": 8, "icp_max_mm": 20.0, "icp_points": 1500, "depth_tol_mm": 10.0,
            "normal_tol_deg": 35.0, "min_score": 0.6, "min_visible": 0.15, "stride": 2}


class SurfaceModel(NamedTuple):
    """What verification needs of a model. points (n, 3) float32 mm and normals (n, 3) float32 unit:
    an area-uniform surface sample in random order (ICP); vertices (V, 3) float64 mm and faces (F, 3) int64: the
    mesh subdivided to edges of at most ``MAX_EDGE_MM`` (rendering); diameter float mm."""
    points: np.ndarray
    normals: np.ndarray
    diameter: float
    vertices: np.ndarray
    faces: np.ndarray


def sample_surface(vertices, faces, spacing_mm: float = 0.7, seed: int = 0, most: int = 400_000) -> SurfaceModel:
    """An area-uniform random sample of a triangle mesh, about one point per ``spacing_mm``^2
    (at most ``most``). vertices (V, 3) float mm, faces (F, 3) int."""
    from gen.formats.bop import diameter

    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    n = np.cross(b - a, c - a)
    area = 0.5 * np.linalg.norm(n, axis=1)
    keep = area > 0
    a, b, c, n, area = a[keep], b[keep], c[keep], n[keep], area[keep]
    count = int(min(most, max(1000, area.sum() / spacing_mm ** 2)))
    rng = np.random.default_rng(seed)
    tri = rng.choice(len(area), count, p=area / area.sum())
    r1, r2 = rng.random(count), rng.random(count)
    s = np.sqrt(r1)
    p = (1 - s)[:, None] * a[tri] + (s * (1 - r2))[:, None] * b[tri] + (s * r2)[:, None] * c[tri]
    nn = n[tri] / np.linalg.norm(n[tri], axis=1, keepdims=True)
    from trimesh.remesh import subdivide_to_size
    sv, sf = subdivide_to_size(v, f, MAX_EDGE_MM, max_iter=20)
    return SurfaceModel(p.astype(np.float32), nn.astype(np.float32), float(diameter(v)), np.asarray(sv, np.float64),
                        np.asarray(sf, np.int64))


def render(model: SurfaceModel, R, t, K, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Depth (H, W) float32 mm (0 = background) and normals (H, W, 3) float32 (camera frame,
    turned towards the camera) of the model's mesh at pose (R, t): a z-buffer rasteriser (a pixel
    is covered when its centre lies in a projected triangle, as in Blender), depth interpolated
    perspective-correctly, each pixel the nearest triangle's."""
    h, w = shape
    R, t = np.asarray(R, np.float64), np.asarray(t, np.float64).reshape(3)
    P = model.vertices @ R.T + t
    F = model.faces
    z = P[:, 2]
    front = (z[F] > 1.0).all(1)                       # triangles behind or at the camera are dropped
    F = F[front]
    zs = np.where(z > 1.0, z, np.nan)
    u, v = K[0, 0] * P[:, 0] / zs + K[0, 2], K[1, 1] * P[:, 1] / zs + K[1, 2]
    fu, fv, fz = u[F], v[F], z[F]
    x0 = np.clip(np.ceil(fu.min(1)), 0, w).astype(np.int64)
    x1 = np.clip(np.floor(fu.max(1)), -1, w - 1).astype(np.int64)
    y0 = np.clip(np.ceil(fv.min(1)), 0, h).astype(np.int64)
    y1 = np.clip(np.floor(fv.max(1)), -1, h - 1).astype(np.int64)
    bw, bh = x1 - x0 + 1, y1 - y0 + 1
    ok = (bw > 0) & (bh > 0)
    depth = np.zeros((h, w), np.float32)
    normals = np.zeros((h, w, 3), np.float32)
    if not ok.any():
        return depth, normals
    idx = np.flatnonzero(ok)
    n = (bw * bh)[idx]
    tri = np.repeat(idx, n)
    k = np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)
    px = x0[tri] + k % bw[tri]
    py = y0[tri] + k // bw[tri]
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
    pix = py * w + px
    order = np.lexsort((zz, pix))
    first = np.ones(len(order), bool)
    first[1:] = pix[order][1:] != pix[order][:-1]
    sel = order[first]
    fn = np.cross(P[F[:, 1]] - P[F[:, 0]], P[F[:, 2]] - P[F[:, 0]])
    fn /= np.linalg.norm(fn, axis=1, keepdims=True) + 1e-12
    fn *= np.where(np.einsum("ni,ni->n", fn, P[F[:, 0]]) > 0, -1.0, 1.0)[:, None]   # towards the camera
    depth.reshape(-1)[pix[sel]] = zz[sel]
    normals.reshape(-1, 3)[pix[sel]] = fn[tri[sel]]
    return depth, normals


def scene_normals(points: np.ndarray) -> np.ndarray:
    """(H, W, 3) unit normals, facing the camera, of back-projected scene points (H, W, 3) (NaN
    where there is no depth or across a depth edge of more than ``EDGE_MM``), from central
    differences."""
    dx = np.zeros_like(points)
    dy = np.zeros_like(points)
    dx[:, 1:-1] = points[:, 2:] - points[:, :-2]
    dy[1:-1] = points[2:] - points[:-2]
    n = np.cross(dx, dy)
    n /= np.linalg.norm(n, axis=2, keepdims=True) + 1e-12
    # across a depth edge the difference spans two surfaces: no normal there (NaN)
    jump = (np.abs(dx[..., 2]) > EDGE_MM) | (np.abs(dy[..., 2]) > EDGE_MM)
    n[jump] = np.nan
    flip = np.einsum("hwi,hwi->hw", n, points) > 0
    n[flip] *= -1
    return n


class Frame(NamedTuple):
    """A scene frame prepared once for all hypotheses: depth (H, W) float32 mm, K (3, 3),
    points (H, W, 3) float64 mm (NaN where no depth), normals (H, W, 3) float64."""
    depth: np.ndarray
    K: np.ndarray
    points: np.ndarray
    normals: np.ndarray


def prepare_frame(depth, K) -> Frame:
    depth = np.asarray(depth, np.float32)
    K = np.asarray(K, np.float64)
    pts = backproject(depth, K)
    return Frame(depth, K, pts, scene_normals(pts))


def icp(model: SurfaceModel, R, t, frame: Frame, conf: dict) -> tuple[np.ndarray, np.ndarray, float]:
    """Projective point-to-plane ICP of the model's visible surface sample against the scene.
    Returns (R, t, rms mm of the last iteration's pairs; inf when too few pairs)."""
    h, w = frame.depth.shape
    K = frame.K
    R, t = np.asarray(R, np.float64).copy(), np.asarray(t, np.float64).copy()
    rng = np.random.default_rng(0)
    sub = model.points[: 20 * conf["icp_points"]]   # the sample is in random order: its head is a random subset
    rms = float("inf")
    dmax = conf["icp_max_mm"]
    for it in range(conf["icp_iterations"]):
        P = sub @ R.T + t
        z = P[:, 2]
        u = np.rint(K[0, 0] * P[:, 0] / z + K[0, 2]).astype(np.int64)
        v = np.rint(K[1, 1] * P[:, 1] / z + K[1, 2]).astype(np.int64)
        ok = (z > 1) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        P, u, v = P[ok], u[ok], v[ok]
        # keep the front surface: per pixel the nearest model point
        pix = v * w + u
        order = np.lexsort((P[:, 2], pix))
        first = np.ones(len(order), bool)
        first[1:] = pix[order][1:] != pix[order][:-1]
        sel = order[first]
        if len(sel) > conf["icp_points"]:
            sel = sel[rng.choice(len(sel), conf["icp_points"], replace=False)]
        P, u, v = P[sel], u[sel], v[sel]
        Q, N = frame.points[v, u], frame.normals[v, u]
        good = np.isfinite(Q).all(1) & np.isfinite(N).all(1)
        d = np.einsum("ni,ni->n", P - Q, N)
        good &= np.abs(d) < dmax
        if good.sum() < 30:
            return R, t, float("inf")
        P, Q, N, d = P[good], Q[good], N[good], d[good]
        # trimmed: pairs far beyond the typical residual (edges, occluders) do not pull
        keep = np.abs(d) <= max(3.0 * float(np.median(np.abs(d))), 1.0)
        P, Q, N, d = P[keep], Q[keep], N[keep], d[keep]
        A = np.concatenate([np.cross(P, N), N], 1)
        x, *_ = np.linalg.lstsq(A, -d, rcond=None)
        rms = float(np.sqrt(np.mean(d ** 2)))
        wv = x[:3]
        ang = np.linalg.norm(wv)
        if ang > 1e-12:
            kx = np.array([[0, -wv[2], wv[1]], [wv[2], 0, -wv[0]], [-wv[1], wv[0], 0]]) / ang
            dR = np.eye(3) + np.sin(ang) * kx + (1 - np.cos(ang)) * kx @ kx
        else:
            dR = np.eye(3)
        R, t = dR @ R, dR @ t + x[3:]
        dmax = max(conf["depth_tol_mm"], dmax * 0.7)
        if ang < 1e-4 and np.linalg.norm(x[3:]) < 0.05:
            break
    return R, t, rms


class Check(NamedTuple):
    """Verification of one pose: score (agree / (agree + against)), visible (share of the rendered
    silhouette the scene sees), agree, against, occluded, silhouette pixel counts (at ``stride``),
    and the silhouette mask (H, W) bool at full resolution."""
    score: float
    visible: float
    agree: int
    against: int
    occluded: int
    silhouette: int
    mask: np.ndarray


def check(model: SurfaceModel, R, t, frame: Frame, conf: dict) -> Check:
    """Depth and normal agreement of the model at (R, t) with the scene (module docstring)."""
    h, w = frame.depth.shape
    depth, normals = render(model, R, t, frame.K, (h, w))
    mask = depth > 0
    s = conf["stride"]
    m = mask[::s, ::s]
    dh, nh = depth[::s, ::s][m], normals[::s, ::s][m]
    ds, ns = frame.depth[::s, ::s][m], frame.normals[::s, ::s][m]
    seen = ds > 0
    diff = ds - dh
    near = seen & (diff < -conf["depth_tol_mm"])
    close = seen & (np.abs(diff) <= conf["depth_tol_mm"])
    known = np.isfinite(ns).all(1)
    cos = np.einsum("ni,ni->n", np.nan_to_num(ns), nh)
    # where the scene has no normal (a depth edge), depth alone decides
    agree = close & (~known | (cos >= np.cos(np.radians(conf["normal_tol_deg"]))))
    against = seen & ~near & ~agree
    a, b = int(agree.sum()), int(against.sum())
    sil = int(m.sum())
    return Check(a / max(a + b, 1), (a + b) / max(sil, 1), a, b, int(near.sum()), sil, mask)
