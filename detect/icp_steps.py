"""The iterations of :func:`detect.verification.icp_many`, compiled (numba): per hypothesis, its
model points paired with the scene pixel they project to, point-to-plane residuals, the pairs
trimmed, one Gauss-Newton step. What the numpy version did in some forty whole-array passes an
iteration (half a frame's verification: ``benchmarks/report/speed.md``) is one loop over the pairs
here; the rules are unchanged:

- a model point pairs with the scene point at its projected pixel (rounded half to even, as
  ``np.rint``), where the scene has depth and a normal (central differences ``px`` pixels each
  side, none within ``px`` of the border or across a depth edge of more than ``EDGE_MM`` per pixel
  of baseline; turned towards the camera; held in float32, as :func:`detect.verification.scene_normals`
  returns it), and the residual along that normal is below the hypothesis's current distance;
- a hypothesis with fewer than 30 such pairs stops where it is, rms inf; with none left at all,
  no hypothesis takes another step;
- of the rest, pairs beyond max(3 x the median residual, 1 mm) are dropped;
- the step rotates about the pairs' centroid (``x' = dR (x - c) + c + dt``), solved from the 6 x 6
  normal equations (+ 1e-9 I); the distance shrinks by 0.7 down to ``depth_tol``; a step below
  1e-4 rad and 0.05 mm ends the hypothesis.

Conventions: mm; ``x_cam = R @ x_model + t``; the scene's back-projected points (H, W, 3) float64,
NaN where there is no depth; K (3, 3) pixels. One thread (``nogil``).
"""
from __future__ import annotations

import numba
import numpy as np

EDGE_MM = 15.0    # as detect.verification.EDGE_MM (a test keeps them equal)
MIN_PAIRS = 30    # a hypothesis with fewer pairs stops


@numba.njit(cache=True, nogil=True)
def _solve6(A, b):
    """x of A x = b, A (6, 6) float64 (copied), b (6,): Gaussian elimination with partial pivoting."""
    M = A.copy()
    x = b.copy()
    for k in range(6):
        p = k
        for r in range(k + 1, 6):
            if abs(M[r, k]) > abs(M[p, k]):
                p = r
        if p != k:
            for c in range(6):
                M[k, c], M[p, c] = M[p, c], M[k, c]
            x[k], x[p] = x[p], x[k]
        for r in range(k + 1, 6):
            f = M[r, k] / M[k, k]
            for c in range(k, 6):
                M[r, c] -= f * M[k, c]
            x[r] -= f * x[k]
    for k in range(5, -1, -1):
        s = x[k]
        for c in range(k + 1, 6):
            s -= M[k, c] * x[c]
        x[k] = s / M[k, k]
    return x


@numba.njit(cache=True, nogil=True)
def _rodrigues(w):
    """(3, 3) rotation of the rotation vector w (3,) rad (the identity below 1e-12): gen.rotations.rodrigues."""
    ang = np.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    out = np.eye(3)
    if ang <= 1e-12:
        return out
    kx = np.zeros((3, 3))
    k0, k1, k2 = w[0] / ang, w[1] / ang, w[2] / ang
    kx[0, 1], kx[0, 2], kx[1, 2] = -k2, k1, -k0
    kx[1, 0], kx[2, 0], kx[2, 1] = k2, -k1, k0
    s, c = np.sin(ang), 1.0 - np.cos(ang)
    kk = kx @ kx
    for i in range(3):
        for j in range(3):
            out[i, j] += s * kx[i, j] + c * kk[i, j]
    return out


@numba.njit(cache=True, nogil=True, inline="always")
def _pixel(X, Y, Z, K, h, w):
    """(column, row) int of camera-frame point (X, Y, Z) mm, rounded half to even as ``np.rint``
    rounds gen.conventions.project's (skew honoured); (-1, -1) at z <= 1 mm, for NaN, or outside
    the (h, w) image."""
    if not Z > 1.0:
        return -1, -1
    x, y = X / Z, Y / Z
    u = np.rint(K[0, 0] * x + K[0, 2] if K[0, 1] == 0 else K[0, 0] * x + K[0, 1] * y + K[0, 2])
    v = np.rint(K[1, 1] * y + K[1, 2])
    if not (u >= 0 and u < w and v >= 0 and v < h):
        return -1, -1
    return int(u), int(v)


@numba.njit(cache=True, nogil=True, inline="always")
def _normal(points, v, u, px):
    """The unit normal (n0, n1, n2) float64, facing the camera, of the scene points (h, w, 3) at pixel
    (v, u), from central differences ``px`` pixels each side; NaN within ``px`` of the border, where
    a neighbour has no depth, and across a depth edge (more than ``EDGE_MM`` per pixel of baseline)."""
    h, w = points.shape[0], points.shape[1]
    if not (u >= px and u < w - px and v >= px and v < h - px):
        return np.nan, np.nan, np.nan
    dx0 = points[v, u + px, 0] - points[v, u - px, 0]
    dx1 = points[v, u + px, 1] - points[v, u - px, 1]
    dx2 = points[v, u + px, 2] - points[v, u - px, 2]
    dy0 = points[v + px, u, 0] - points[v - px, u, 0]
    dy1 = points[v + px, u, 1] - points[v - px, u, 1]
    dy2 = points[v + px, u, 2] - points[v - px, u, 2]
    if abs(dx2) > EDGE_MM * px or abs(dy2) > EDGE_MM * px:
        return np.nan, np.nan, np.nan
    n0 = dx1 * dy2 - dx2 * dy1
    n1 = dx2 * dy0 - dx0 * dy2
    n2 = dx0 * dy1 - dx1 * dy0
    nn = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2) + 1e-12
    n0, n1, n2 = n0 / nn, n1 / nn, n2 / nn
    if n0 * points[v, u, 0] + n1 * points[v, u, 1] + n2 * points[v, u, 2] > 0:
        return -n0, -n1, -n2
    return n0, n1, n2


@numba.njit(cache=True, nogil=True)
def iterate(sub, grp, first, last, R, t, rms, active, dmax, points, K, iterations, px, depth_tol):
    """Up to ``iterations`` ICP iterations (module docstring) of the hypotheses whose model points
    are ``sub`` (n, 3) float64, model frame, grouped by hypothesis ``grp`` (n,) int64, sorted, all in
    [first, last) (the hypotheses this call moves: one with no point stops); R
    (H, 3, 3), t (H, 3) mm, rms (H,) mm, active (H,) bool and dmax (H,) mm are updated in place.
    points (h, w, 3) float64 mm, NaN = no depth; K (3, 3); px int >= 1; depth_tol mm. Returns True
    when no hypothesis had a pair left (then none is active: iterating further changes nothing)."""
    H = R.shape[0]
    h, w = points.shape[0], points.shape[1]
    n = sub.shape[0]
    Pb = np.empty((n, 3))
    Nb = np.empty((n, 3))
    db = np.empty(n)
    gb = np.empty(n, np.int64)
    count = np.zeros(H, np.int64)
    for _ in range(iterations):
        m = 0
        count[:] = 0
        for j in range(n):
            g = grp[j]
            if not active[g]:
                continue
            P0 = R[g, 0, 0] * sub[j, 0] + R[g, 0, 1] * sub[j, 1] + R[g, 0, 2] * sub[j, 2] + t[g, 0]
            P1 = R[g, 1, 0] * sub[j, 0] + R[g, 1, 1] * sub[j, 1] + R[g, 1, 2] * sub[j, 2] + t[g, 1]
            P2 = R[g, 2, 0] * sub[j, 0] + R[g, 2, 1] * sub[j, 1] + R[g, 2, 2] * sub[j, 2] + t[g, 2]
            u, v = _pixel(P0, P1, P2, K, h, w)
            if u < 0:
                continue
            Q0, Q1, Q2 = points[v, u, 0], points[v, u, 1], points[v, u, 2]
            if not (np.isfinite(Q0) and np.isfinite(Q1) and np.isfinite(Q2)):
                continue
            n0, n1, n2 = _normal(points, v, u, px)
            if not (np.isfinite(n0) and np.isfinite(n1) and np.isfinite(n2)):
                continue       # near the border, a neighbour without depth, or across a depth edge
            n0, n1, n2 = float(np.float32(n0)), float(np.float32(n1)), float(np.float32(n2))
            d = (P0 - Q0) * n0 + (P1 - Q1) * n1 + (P2 - Q2) * n2
            if not abs(d) < dmax[g]:
                continue
            Pb[m, 0], Pb[m, 1], Pb[m, 2] = P0, P1, P2
            Nb[m, 0], Nb[m, 1], Nb[m, 2] = n0, n1, n2
            db[m] = d
            gb[m] = g
            count[g] += 1
            m += 1
        for g in range(first, last):
            if active[g] and count[g] < MIN_PAIRS:
                active[g] = False
                rms[g] = np.inf
        left = 0
        for k in range(m):
            if active[gb[k]]:
                left += 1
        if left == 0:
            return True
        s = 0
        while s < m:
            g = gb[s]
            e = s
            while e < m and gb[e] == g:
                e += 1
            if not active[g]:
                s = e
                continue
            srt = np.sort(np.abs(db[s:e]))
            c = e - s
            lim = max(3.0 * (0.5 * (srt[(c - 1) // 2] + srt[c // 2])), 1.0)
            cen = np.zeros(3)
            kept = 0
            for k in range(s, e):
                if abs(db[k]) <= lim:
                    cen[0] += Pb[k, 0]
                    cen[1] += Pb[k, 1]
                    cen[2] += Pb[k, 2]
                    kept += 1
            cen /= kept
            AtA = np.zeros((6, 6))
            Atd = np.zeros(6)
            a = np.empty(6)
            dd = 0.0
            for k in range(s, e):
                d = db[k]
                if not abs(d) <= lim:
                    continue
                q0, q1, q2 = Pb[k, 0] - cen[0], Pb[k, 1] - cen[1], Pb[k, 2] - cen[2]
                n0, n1, n2 = Nb[k, 0], Nb[k, 1], Nb[k, 2]
                a[0], a[1], a[2] = q1 * n2 - q2 * n1, q2 * n0 - q0 * n2, q0 * n1 - q1 * n0
                a[3], a[4], a[5] = n0, n1, n2
                for i in range(6):
                    for jj in range(6):
                        AtA[i, jj] += a[i] * a[jj]
                    Atd[i] += a[i] * d
                dd += d * d
            for i in range(6):
                AtA[i, i] += 1e-9
            xs = _solve6(AtA, -Atd)
            rms[g] = np.sqrt(dd / kept)
            dR = _rodrigues(xs[:3])
            Rn = dR @ R[g]
            tc = t[g] - cen
            for i in range(3):
                t[g, i] = dR[i, 0] * tc[0] + dR[i, 1] * tc[1] + dR[i, 2] * tc[2] + cen[i] + xs[3 + i]
            R[g] = Rn
            dmax[g] = max(depth_tol, dmax[g] * 0.7)
            if (np.sqrt(xs[0] * xs[0] + xs[1] * xs[1] + xs[2] * xs[2]) < 1e-4
                    and np.sqrt(xs[3] * xs[3] + xs[4] * xs[4] + xs[5] * xs[5]) < 0.05):
                active[g] = False
            s = e
    return False


@numba.njit(cache=True, nogil=True)
def front(P, group, K, h, w, cell):
    """Indices of the points P (n, 3) float64, camera frame, that are nearest the camera in their
    ``cell`` x ``cell`` pixel block and project inside the (h, w) image (z > 1 mm), separately for
    each ``group`` (n,) int64 (sorted: a hypothesis's points together): the visible front surface
    of a dense sample. Ordered by group, then block (row by row); of two points at the same depth,
    the first. Returns (m,) int64."""
    n = P.shape[0]
    bu = np.empty(n, np.int64)
    bv = np.empty(n, np.int64)
    out = np.empty(n, np.int64)
    m = 0
    s = 0
    while s < n:
        e = s
        while e < n and group[e] == group[s]:
            e += 1
        x0, x1, y0, y1 = 1 << 40, -1, 1 << 40, -1
        for j in range(s, e):
            bu[j] = -1
            u, v = _pixel(P[j, 0], P[j, 1], P[j, 2], K, h, w)
            if u < 0:
                continue
            bu[j], bv[j] = u // cell, v // cell
            x0, x1, y0, y1 = min(x0, bu[j]), max(x1, bu[j]), min(y0, bv[j]), max(y1, bv[j])
        if x1 >= x0:
            bw = x1 - x0 + 1
            best = np.full(bw * (y1 - y0 + 1), -1, np.int64)
            for j in range(s, e):
                if bu[j] < 0:
                    continue
                k = (bv[j] - y0) * bw + bu[j] - x0
                if best[k] < 0 or P[j, 2] < P[best[k], 2]:
                    best[k] = j
            for k in range(best.shape[0]):
                if best[k] >= 0:
                    out[m] = best[k]
                    m += 1
        s = e
    return out[:m]


@numba.njit(cache=True, nogil=True)
def normals(points, v, u, px):
    """(n, 3) float32 unit normals, facing the camera, of the scene points (h, w, 3) float64 at
    pixels (v, u) (n,) int64, from central differences ``px`` pixels each side; NaN near the border,
    where a neighbour has no depth, and across a depth edge: :func:`detect.verification.scene_normals`."""
    n = v.shape[0]
    out = np.empty((n, 3), np.float32)
    for j in range(n):
        out[j, 0], out[j, 1], out[j, 2] = _normal(points, v[j], u[j], px)
    return out
