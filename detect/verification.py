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
DEFAULTS = {"icp_iterations": 6, "icp_max_mm": 20.0, "icp_points": 600, "icp_revisit": 4, "depth_tol_mm": 10.0,
            "icp_normal_px": 1, "normal_tol_deg": 35.0, "normal_px": 3, "min_score": 0.6, "min_visible": 0.15,
            "stride": 2}


COARSE_FACES = 5000  # the mesh the per-hypothesis check renders (at ``stride``) is decimated to this


class SurfaceModel(NamedTuple):
    """What verification needs of a model. points (n, 3) float32 mm and normals (n, 3) float32 unit:
    an area-uniform surface sample in random order (ICP); vertices (V, 3) float64 mm and faces (F, 3) int64: the
    mesh subdivided to edges of at most ``MAX_EDGE_MM`` (rendering the final silhouettes); diameter
    float mm; coarse_vertices (V', 3) float64 mm and coarse_faces (F', 3) int64: the mesh decimated to
    at most ``COARSE_FACES`` faces (quadric edge collapse), which the per-hypothesis check renders at
    reduced resolution, where a triangle still covers about a pixel."""
    points: np.ndarray
    normals: np.ndarray
    diameter: float
    vertices: np.ndarray
    faces: np.ndarray
    coarse_vertices: np.ndarray
    coarse_faces: np.ndarray

    def coarse(self) -> "SurfaceModel":
        """This model with the decimated mesh as its mesh (what :func:`check` renders)."""
        return self._replace(vertices=self.coarse_vertices, faces=self.coarse_faces)


def decimate(vertices, faces, most: int = COARSE_FACES) -> tuple[np.ndarray, np.ndarray]:
    """The mesh (V, 3) float mm, (F, 3) int with at most ``most`` faces: itself when it has no more,
    else pymeshlab's quadric edge collapse (normals preserved). Returns float64, int64 arrays."""
    v, f = np.asarray(vertices, np.float64), np.asarray(faces, np.int64)
    if len(f) <= most:
        return v, f
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(v, f.astype(np.int32)))
    ms.meshing_decimation_quadric_edge_collapse(targetfacenum=int(most), preservenormal=True, qualitythr=0.5)
    m = ms.current_mesh()
    return np.asarray(m.vertex_matrix(), np.float64), np.asarray(m.face_matrix(), np.int64)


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
    cv, cf = decimate(v, f)
    return SurfaceModel(p.astype(np.float32), nn.astype(np.float32), float(diameter(v)), np.asarray(sv, np.float64),
                        np.asarray(sf, np.int64), cv, cf)


def render(model: SurfaceModel, R, t, K, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Depth (H, W) float32 mm (0 = background) and normals (H, W, 3) float32 (camera frame,
    turned towards the camera) of the model's mesh at pose (R, t): a z-buffer rasteriser (a pixel
    is covered when its centre lies in a projected triangle, as in Blender), depth interpolated
    perspective-correctly, each pixel the nearest triangle's."""
    h, w = shape
    R, t = np.asarray(R, np.float64), np.asarray(t, np.float64).reshape(3)
    P = model.vertices @ R.T + t
    z = P[:, 2]
    F = model.faces
    # per-triangle minima and maxima as element-wise ops over the three corners (a reduction along
    # an axis of length 3 is several times slower in numpy)
    z0, z1, z2 = z[F[:, 0]], z[F[:, 1]], z[F[:, 2]]
    F = F[(z0 > 1.0) & (z1 > 1.0) & (z2 > 1.0)]        # triangles behind or at the camera are dropped
    zs = np.where(z > 1.0, z, np.nan)
    u, v = K[0, 0] * P[:, 0] / zs + K[0, 2], K[1, 1] * P[:, 1] / zs + K[1, 2]
    fu = [u[F[:, i]] for i in range(3)]
    fv = [v[F[:, i]] for i in range(3)]
    x0 = np.clip(np.ceil(np.minimum(np.minimum(fu[0], fu[1]), fu[2])), 0, w).astype(np.int64)
    x1 = np.clip(np.floor(np.maximum(np.maximum(fu[0], fu[1]), fu[2])), -1, w - 1).astype(np.int64)
    y0 = np.clip(np.ceil(np.minimum(np.minimum(fv[0], fv[1]), fv[2])), 0, h).astype(np.int64)
    y1 = np.clip(np.floor(np.maximum(np.maximum(fv[0], fv[1]), fv[2])), -1, h - 1).astype(np.int64)
    bw, bh = x1 - x0 + 1, y1 - y0 + 1
    ok = (bw > 0) & (bh > 0)
    depth = np.zeros((h, w), np.float32)
    normals = np.zeros((h, w, 3), np.float32)
    if not ok.any():
        return depth, normals
    idx = np.flatnonzero(ok)              # only the triangles whose box holds a pixel centre go on
    F, x0, y0, bw, bh = F[idx], x0[idx], y0[idx], bw[idx], bh[idx]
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
    pix = py * w + px
    sel = nearest_per_key(pix, zz)
    ts = tri[sel]
    Fs = F[ts]
    fn = np.cross(P[Fs[:, 1]] - P[Fs[:, 0]], P[Fs[:, 2]] - P[Fs[:, 0]])
    fn /= np.linalg.norm(fn, axis=1, keepdims=True) + 1e-12
    fn *= np.where(np.einsum("ni,ni->n", fn, P[Fs[:, 0]]) > 0, -1.0, 1.0)[:, None]   # towards the camera
    depth.reshape(-1)[pix[sel]] = zz[sel]
    normals.reshape(-1, 3)[pix[sel]] = fn
    return depth, normals


def scene_normals(points: np.ndarray, v: np.ndarray, u: np.ndarray, px: int = 1) -> np.ndarray:
    """(n, 3) float32 unit normals, facing the camera, of the back-projected scene points (H, W, 3)
    at pixels (v, u) (n,) int, from central differences of the neighbours ``px`` pixels away; NaN
    where a neighbour has no depth, near the image border, and across a depth edge (a difference
    of more than ``EDGE_MM`` per pixel of baseline, ``px`` px each side). Computed only where asked: a
    hypothesis looks at a few thousand pixels. A Kinect's depth is quantised in steps of ~3 mm at
    1 m, so over 1 px (~1.7 mm) the normals are mostly noise; over 3 px they hold within ~15 deg."""
    h, w = points.shape[:2]
    v = np.asarray(v, np.int64)
    u = np.asarray(u, np.int64)
    px = max(int(px), 1)
    inner = (u >= px) & (u < w - px) & (v >= px) & (v < h - px)
    vi, ui = np.clip(v, px, h - 1 - px), np.clip(u, px, w - 1 - px)
    dx = points[vi, ui + px] - points[vi, ui - px]
    dy = points[vi + px, ui] - points[vi - px, ui]
    n = np.cross(dx, dy)
    with np.errstate(invalid="ignore"):
        n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
        # across a depth edge the difference spans two surfaces: no normal there
        bad = ~inner | (np.abs(dx[:, 2]) > EDGE_MM * px) | (np.abs(dy[:, 2]) > EDGE_MM * px)
    n[bad] = np.nan
    n[np.einsum("ni,ni->n", n, points[v, u]) > 0] *= -1
    return n.astype(np.float32)


class Frame(NamedTuple):
    """A scene frame prepared once for all hypotheses: depth (H, W) float32 mm, K (3, 3),
    points (H, W, 3) float64 mm (NaN where no depth); normals come from :func:`scene_normals`."""
    depth: np.ndarray
    K: np.ndarray
    points: np.ndarray


def prepare_frame(depth, K) -> Frame:
    depth = np.asarray(depth, np.float32)
    K = np.asarray(K, np.float64)
    return Frame(depth, K, backproject(depth, K))


def nearest_per_key(key: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Indices of the smallest ``z`` (n,) for each distinct ``key`` (n,) int (a z-buffer: per pixel
    the nearest candidate), ordered by key."""
    order = np.lexsort((z, key))
    first = np.ones(len(order), bool)
    first[1:] = key[order][1:] != key[order][:-1]
    return order[first]


def _front(P: np.ndarray, K: np.ndarray, h: int, w: int, cell: int = 2) -> np.ndarray:
    """Indices of the points (n, 3) camera frame that are nearest the camera in their ``cell`` x
    ``cell`` pixel block and inside the (h, w) image: the visible front surface of a dense sample."""
    z = P[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.rint(K[0, 0] * P[:, 0] / z + K[0, 2])
        v = np.rint(K[1, 1] * P[:, 1] / z + K[1, 2])
    ok = np.flatnonzero((z > 1) & (u >= 0) & (u < w) & (v >= 0) & (v < h))
    pix = (v[ok].astype(np.int64) // cell) * (w // cell + 1) + u[ok].astype(np.int64) // cell
    return ok[nearest_per_key(pix, z[ok])]


def icp(model: SurfaceModel, R, t, frame: Frame, conf: dict) -> tuple[np.ndarray, np.ndarray, float]:
    """Projective point-to-plane ICP of the model's visible surface sample against the scene.
    The visible subset (per pixel the nearest sample point, at most ``icp_points`` of them) is
    chosen at the start and again every ``icp_revisit`` iterations, as the pose moves little
    between. Returns (R, t, rms mm of the last iteration's pairs; inf when too few pairs)."""
    h, w = frame.depth.shape
    K = frame.K
    R, t = np.asarray(R, np.float64).copy(), np.asarray(t, np.float64).copy()
    rng = np.random.default_rng(0)
    dense = model.points[: 10 * conf["icp_points"]].astype(np.float64)  # random order: its head is a random subset
    rms = float("inf")
    dmax = conf["icp_max_mm"]
    revisit = max(int(conf.get("icp_revisit", 4)), 1)
    sub = dense[:0]
    for it in range(conf["icp_iterations"]):
        if it % revisit == 0:
            sel = _front(dense @ R.T + t, K, h, w)
            if len(sel) > conf["icp_points"]:
                sel = sel[rng.choice(len(sel), conf["icp_points"], replace=False)]
            sub = dense[sel]
        P = sub @ R.T + t
        z = P[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.rint(K[0, 0] * P[:, 0] / z + K[0, 2])
            v = np.rint(K[1, 1] * P[:, 1] / z + K[1, 2])
        ok = (z > 1) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        P, u, v = P[ok], u[ok].astype(np.int64), v[ok].astype(np.int64)
        Q, N = frame.points[v, u], scene_normals(frame.points, v, u, conf.get("icp_normal_px", 1))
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
        x = np.linalg.solve(A.T @ A + 1e-9 * np.eye(6), -A.T @ d)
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
    and the silhouette mask (ceil(H / stride), ceil(W / stride)) bool at that resolution."""
    score: float
    visible: float
    agree: int
    against: int
    occluded: int
    silhouette: int
    mask: np.ndarray


def check(model: SurfaceModel, R, t, frame: Frame, conf: dict) -> Check:
    """Depth and normal agreement of the model at (R, t) with the scene (module docstring), on
    every ``stride``-th pixel: the model's decimated mesh is rendered at that resolution (pixel
    (i, j) of it sees what full-resolution pixel (s i, s j) sees) and compared with the scene there."""
    h, w = frame.depth.shape
    s = int(conf["stride"])
    Ks = frame.K.copy()
    Ks[:2] /= s
    depth, normals = render(model.coarse(), R, t, Ks, ((h + s - 1) // s, (w + s - 1) // s))
    m = depth > 0
    dh, nh = depth[m], normals[m]
    vv, uu = np.nonzero(m)
    ds, ns = frame.depth[s * vv, s * uu], scene_normals(frame.points, s * vv, s * uu, conf.get("normal_px", 1))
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
    return Check(a / max(a + b, 1), (a + b) / max(sil, 1), a, b, int(near.sum()), sil, m)
