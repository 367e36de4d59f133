"""The numpy ICP of :func:`detect.verification.icp_many` before its iterations and its front-surface
selection were compiled (:mod:`detect.icp_steps`), kept as the reference those kernels are tested
against (tests/test_icp_steps.py): the same rules as whole-array passes."""
from __future__ import annotations

import numpy as np

from gen.conventions import project
from gen.raster import cross
from gen.rotations import rodrigues
from detect.verification import DEFAULTS, EDGE_MM

from _raster_reference import key_order, nearest_per_key


def _front(P: np.ndarray, group: np.ndarray, K: np.ndarray, h: int, w: int, cell: int = 2) -> np.ndarray:
    """Indices of the points (n, 3) camera frame that are nearest the camera in their ``cell`` x
    ``cell`` pixel block and inside the (h, w) image, separately for each ``group`` (n,) int >= 0
    (a hypothesis): the visible front surface of a dense sample. Ordered by group, then block."""
    z = P[:, 2]
    u, v = np.rint(project(P, K, min_z=1.0)).T   # NaN at z <= 1 mm: never inside
    ok = np.flatnonzero((u >= 0) & (u < w) & (v >= 0) & (v < h))
    cells = (h // cell + 1) * (w // cell + 1)
    key = group[ok] * cells + (v[ok].astype(np.int64) // cell) * (w // cell + 1) + u[ok].astype(np.int64) // cell
    return ok[nearest_per_key(key, z[ok])]


def _group_median(values: np.ndarray, group: np.ndarray, n: int) -> np.ndarray:
    """(n,) float64 median of ``values`` (m,) per ``group`` (m,) int in [0, n) (NaN for an empty group)."""
    order = key_order(group, values)
    srt = values[order]
    count = np.bincount(group, minlength=n)
    start = np.cumsum(count) - count
    out = np.full(n, np.nan)
    has = count > 0
    lo = start[has] + (count[has] - 1) // 2
    hi = start[has] + count[has] // 2
    out[has] = 0.5 * (srt[lo] + srt[hi])
    return out


def icp_many_numpy(models, Rs, ts, frame, conf: dict) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Projective point-to-plane ICP of each model's visible surface sample against the scene, from
    its own start pose (Rs (n, 3, 3), ts (n, 3) mm), all hypotheses in one pass. The visible
    subset (per 2 x 2 pixel block the nearest sample point, at most ``icp_points`` of them) is
    chosen at the start and again every ``icp_revisit`` iterations, as the pose moves little
    between. Pairs farther than a shrinking distance, and beyond 3 median residuals, are dropped.
    Returns per hypothesis (R, t, rms mm of its last iteration's pairs); a hypothesis left with
    fewer than 30 pairs stops where it is, with rms inf."""
    H = len(models)
    h, w = frame.depth.shape
    K = frame.K
    R = np.array([np.asarray(r, np.float64) for r in Rs]).reshape(H, 3, 3)
    t = np.array([np.asarray(x, np.float64).reshape(3) for x in ts]).reshape(H, 3)
    rms = np.full(H, np.inf)
    if H == 0:
        return []
    dmax = np.full(H, float(conf["icp_max_mm"]))
    active = np.ones(H, bool)
    most = int(conf["icp_points"])
    revisit = max(int(conf.get("icp_revisit", DEFAULTS["icp_revisit"])), 1)
    dense = [m.points[: 10 * most].astype(np.float64) for m in models]   # random order: the head is a random subset
    rngs = [np.random.default_rng(0) for _ in range(H)]
    flat = frame.points.reshape(-1, 3)
    sub, grp = np.zeros((0, 3)), np.zeros(0, np.int64)
    for it in range(int(conf["icp_iterations"])):
        live = np.flatnonzero(active)
        if len(live) == 0:
            break
        if it % revisit == 0:
            P = np.concatenate([dense[i] @ R[i].T + t[i] for i in live])
            g = np.repeat(live, [len(dense[i]) for i in live])
            sel = _front(P, g, K, h, w)
            base = np.cumsum([0] + [len(dense[i]) for i in live])
            parts, gparts = [], []
            for j, i in enumerate(live):
                mine = sel[(sel >= base[j]) & (sel < base[j + 1])] - base[j]
                if len(mine) > most:
                    mine = mine[rngs[i].choice(len(mine), most, replace=False)]
                parts.append(dense[i][mine])
                gparts.append(np.full(len(mine), i, np.int64))
            sub, grp = np.concatenate(parts), np.concatenate(gparts)
        on = active[grp]
        sub, grp = sub[on], grp[on]
        P = np.einsum("nij,nj->ni", R[grp], sub) + t[grp]
        u, v = np.rint(project(P, K, min_z=1.0)).T   # NaN at z <= 1 mm: never inside
        ok = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        P, g, u, v = P[ok], grp[ok], u[ok].astype(np.int64), v[ok].astype(np.int64)
        Q = np.take(flat, v * w + u, axis=0)
        N = scene_normals_numpy(frame.points, v, u, conf.get("icp_normal_px", 1))
        d = np.einsum("ni,ni->n", P - Q, N)
        with np.errstate(invalid="ignore"):
            good = np.isfinite(Q).all(1) & np.isfinite(N).all(1) & (np.abs(d) < dmax[g])
        few = active & (np.bincount(g[good], minlength=H) < 30)
        active &= ~few                       # too few pairs: stop where it is, rms inf
        rms[few] = np.inf
        good &= active[g]
        P, Q, N, d, g = P[good], Q[good], N[good], d[good], g[good]
        if len(g) == 0:
            break
        # trimmed: pairs far beyond the typical residual (edges, occluders) do not pull
        ad = np.abs(d)
        keep = ad <= np.maximum(3.0 * _group_median(ad, g, H), 1.0)[g]
        P, N, d, g = P[keep], N[keep], d[keep], g[keep]
        start = np.flatnonzero(np.r_[True, g[1:] != g[:-1]])   # g is sorted: one run per hypothesis
        hyp = g[start]
        cnt = np.diff(np.r_[start, len(g)])
        # the update rotates about the pairs' centroid c, not the camera: x' = dR (x - c) + c + dt. The same
        # least-squares step with rotation and translation decoupled: about the camera, a surface that
        # leaves a rotation nearly free (a sphere, a cylinder) had ICP diverge from 8 mm off (a test)
        c = np.add.reduceat(P, start, axis=0) / cnt[:, None]
        A = np.concatenate([cross(P - np.repeat(c, cnt, axis=0), N), N], 1)
        AtA = np.add.reduceat(np.einsum("ni,nj->nij", A, A), start, axis=0)
        Atd = np.add.reduceat(A * d[:, None], start, axis=0)
        x = np.linalg.solve(AtA + 1e-9 * np.eye(6), -Atd[:, :, None])[:, :, 0]
        rms[hyp] = np.sqrt(np.add.reduceat(d * d, start) / cnt)
        dR = rodrigues(x[:, :3])
        R[hyp] = dR @ R[hyp]
        t[hyp] = np.einsum("nij,nj->ni", dR, t[hyp] - c) + c + x[:, 3:]
        dmax[hyp] = np.maximum(conf["depth_tol_mm"], dmax[hyp] * 0.7)
        done = (np.sqrt(np.einsum("ni,ni->n", x[:, :3], x[:, :3])) < 1e-4) & (np.linalg.norm(x[:, 3:], axis=1) < 0.05)
        active[hyp[done]] = False
    return [(R[i], t[i], float(rms[i])) for i in range(H)]


def scene_normals_numpy(points: np.ndarray, v: np.ndarray, u: np.ndarray, px: int = 1) -> np.ndarray:
    """detect.verification.scene_normals before it was compiled: (n, 3) float32."""
    h, w = points.shape[:2]
    v = np.asarray(v, np.int64)
    u = np.asarray(u, np.int64)
    px = max(int(px), 1)
    inner = (u >= px) & (u < w - px) & (v >= px) & (v < h - px)
    flat = points.reshape(-1, 3)
    here = v * w + u
    at = np.where(inner, here, px * w + px)     # outside the inner image: any valid pixel, refused below
    # np.take of flat rows: several times faster than 2-D fancy indexing
    dx = np.take(flat, at + px, axis=0) - np.take(flat, at - px, axis=0)
    dy = np.take(flat, at + px * w, axis=0) - np.take(flat, at - px * w, axis=0)
    n = cross(dx, dy)
    with np.errstate(invalid="ignore"):
        n /= np.sqrt(np.einsum("ni,ni->n", n, n))[:, None] + 1e-12
        # across a depth edge the difference spans two surfaces: no normal there
        bad = ~inner | (np.abs(dx[:, 2]) > EDGE_MM * px) | (np.abs(dy[:, 2]) > EDGE_MM * px)
    n[bad] = np.nan
    n *= np.where(np.einsum("ni,ni->n", n, np.take(flat, at, axis=0)) > 0, -1.0, 1.0)[:, None]
    return n.astype(np.float32)
