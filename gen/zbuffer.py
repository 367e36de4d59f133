"""The compiled z-buffer behind :func:`gen.raster.rasterise`: n meshes, each at its own pose, each in
its own image, every covered pixel with its depth, normal and face, in one call of a numba kernel
(the numpy version it replaces spent a detected frame's verification in per-array passes over every
triangle and candidate pixel: ``benchmarks/report/speed.md``).

The rules are :mod:`gen.raster`'s: a pixel is covered when its centre lies in a projected triangle
(barycentric coordinates >= -1e-7, a triangle of projected area <= 1e-12 px^2 covers nothing);
depth is interpolated perspective-correctly; each pixel shows the nearest triangle (of two at the
same depth, the first); a triangle with a corner at or behind z = 1 mm (or projecting beyond 1e9 px,
or to NaN) is dropped, and a back face (given the mesh's face planes) is never drawn. The normal is
the triangle's, in the camera frame, unit, turned towards the camera.

Each image is drawn into a buffer covering only its mesh's projected box (clipped to the image), so
the memory is the objects' area, not n full images. One thread: the kernel starts no threads of its
own (no threading layer to choose, nothing to oversubscribe beside torch, faiss and several
detector processes); ``nogil``, so Python threads may draw at once.

Conventions: mm; scene camera (OpenCV, pixel centres at integer coordinates); ``x_cam = R @ x_model + t``.
"""
from __future__ import annotations

import numba
import numpy as np

EPS = -1e-7       # a pixel centre this far outside a triangle (barycentric) still counts as inside
MIN_DEN = 1e-12   # a triangle whose doubled projected area is not above this (px^2) covers nothing
NEAR_MM = 1.0     # a triangle with a corner at or nearer than this is dropped
FAR_PX = 1e9      # ... and one with a corner projected this far from the image (or to no number)


@numba.njit(cache=True, nogil=True)
def _box(centre, radius, R, t, fx, sk, fy, cx, cy, h, w):
    """The pixel box (x0, x1, y0, y1), inclusive, clipped to the (h, w) image, that holds the
    projection of every point within ``radius`` mm of ``centre`` (3,) model frame at pose (R, t)
    (x / z over the sphere's camera-aligned bounding box is extreme at its corners; fx, fy > 0,
    skew sk), one pixel wider; the whole image when the sphere reaches z = NEAR_MM; x1 < x0 when
    it misses the image."""
    X = R[0, 0] * centre[0] + R[0, 1] * centre[1] + R[0, 2] * centre[2] + t[0]
    Y = R[1, 0] * centre[0] + R[1, 1] * centre[1] + R[1, 2] * centre[2] + t[1]
    Z = R[2, 0] * centre[0] + R[2, 1] * centre[1] + R[2, 2] * centre[2] + t[2]
    if not Z - radius > NEAR_MM:
        return 0, w - 1, 0, h - 1
    near, far = Z - radius, Z + radius
    ylo, yhi = min((Y - radius) / near, (Y - radius) / far), max((Y + radius) / near, (Y + radius) / far)
    ulo = fx * min((X - radius) / near, (X - radius) / far) + min(sk * ylo, sk * yhi) + cx
    uhi = fx * max((X + radius) / near, (X + radius) / far) + max(sk * ylo, sk * yhi) + cx
    vlo = fy * ylo + cy
    vhi = fy * yhi + cy
    return (max(int(np.floor(ulo)) - 1, 0), min(int(np.ceil(uhi)) + 1, w - 1),
            max(int(np.floor(vlo)) - 1, 0), min(int(np.ceil(vhi)) + 1, h - 1))


@numba.njit(cache=True, nogil=True)
def draw(verts, vstart, faces, fstart, planes, has_planes, centres, radii, mesh_of, Rs, ts, K, h, w):
    """Every covered pixel of n images (module docstring). verts (sum V, 3) float64 mm and faces
    (sum F, 3) int64 (indices into their own mesh's vertices) of the distinct meshes, mesh m's rows
    at vstart[m]:vstart[m + 1] and fstart[m]:fstart[m + 1]; planes (sum F, 4) float64 model frame
    (used where has_planes[m]); centres (M, 3) and radii (M,) mm: a sphere holding each mesh, model
    frame; mesh_of (n,) int64: image i's mesh; Rs (n, 3, 3), ts (n, 3) mm;
    K (3, 3). Returns (image, pixel = row * w + column, depth mm, normal (m, 3), face) ordered by
    image then pixel: int64, int64, float64, float64, int64."""
    n = mesh_of.shape[0]
    fx, sk, fy, cx, cy = K[0, 0], K[0, 1], K[1, 1], K[0, 2], K[1, 2]
    box = np.empty((n, 4), np.int64)
    size = np.zeros(n + 1, np.int64)
    for i in range(n):
        m = mesh_of[i]
        b = _box(centres[m], radii[m], Rs[i], ts[i], fx, sk, fy, cx, cy, h, w)
        box[i, 0], box[i, 1], box[i, 2], box[i, 3] = b
        size[i + 1] = max(b[1] - b[0] + 1, 0) * max(b[3] - b[2] + 1, 0)
    off = np.cumsum(size)
    total = off[n]
    zbuf = np.empty(total, np.float64)
    fbuf = np.empty(total, np.int64)      # the face seen at each box pixel (-1: none)
    kbuf = np.empty(total, np.int64)      # after compaction: the box pixel of each covered one
    count = np.zeros(n, np.int64)
    for i in range(n):
        m = mesh_of[i]
        x0, x1, y0, y1 = box[i, 0], box[i, 1], box[i, 2], box[i, 3]
        bw = x1 - x0 + 1
        if bw <= 0 or y1 < y0:
            continue
        o = off[i]
        for k in range(o, off[i + 1]):
            zbuf[k] = np.inf
            fbuf[k] = -1
        R, t = Rs[i], ts[i]
        V = verts[vstart[m]:vstart[m + 1]]
        nv = V.shape[0]
        P = np.empty((nv, 3))
        uv = np.empty((nv, 2))
        ok = np.zeros(nv, np.bool_)       # in front of the near plane, projected to a finite pixel
        for j in range(nv):
            for r in range(3):
                P[j, r] = R[r, 0] * V[j, 0] + R[r, 1] * V[j, 1] + R[r, 2] * V[j, 2] + t[r]
            if P[j, 2] > NEAR_MM:
                x, y = P[j, 0] / P[j, 2], P[j, 1] / P[j, 2]   # as gen.conventions.project rounds it
                uv[j, 0] = fx * x + cx if sk == 0 else fx * x + sk * y + cx
                uv[j, 1] = fy * y + cy
                ok[j] = abs(uv[j, 0]) < FAR_PX and abs(uv[j, 1]) < FAR_PX   # False for NaN too
        # the camera in the model frame, for the back-face test
        cam = np.empty(3)
        for r in range(3):
            cam[r] = -(R[0, r] * t[0] + R[1, r] * t[1] + R[2, r] * t[2])
        f0 = fstart[m]
        for f in range(f0, fstart[m + 1]):
            a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
            if not (ok[a] and ok[b] and ok[c]):
                continue           # a corner at or behind the near plane, or not a number
            za, zb, zc = P[a, 2], P[b, 2], P[c, 2]
            # the pixel centres the triangle's box holds: none for most faces at a coarse stride, so
            # this test comes before the back-face test and the triangle's set-up
            au, av = uv[a, 0], uv[a, 1]
            px0 = max(int(np.ceil(min(au, uv[b, 0], uv[c, 0]))), x0)
            px1 = min(int(np.floor(max(au, uv[b, 0], uv[c, 0]))), x1)
            if px1 < px0:
                continue
            py0 = max(int(np.ceil(min(av, uv[b, 1], uv[c, 1]))), y0)
            py1 = min(int(np.floor(max(av, uv[b, 1], uv[c, 1]))), y1)
            if py1 < py0:
                continue
            if has_planes[m] and not (planes[f, 0] * cam[0] + planes[f, 1] * cam[1] + planes[f, 2] * cam[2]
                                      + planes[f, 3] > 0):
                continue           # a back face (or a plane that is not a number)
            e1u, e1v = uv[b, 0] - au, uv[b, 1] - av
            e2u, e2v = uv[c, 0] - au, uv[c, 1] - av
            den = e1u * e2v - e2u * e1v
            if not abs(den) > MIN_DEN:
                continue
            for py in range(py0, py1 + 1):
                dv = py - av
                for px in range(px0, px1 + 1):
                    du = px - au
                    b1 = (du * e2v - e2u * dv) / den
                    b2 = (e1u * dv - du * e1v) / den
                    b0 = 1 - b1 - b2
                    if b0 >= EPS and b1 >= EPS and b2 >= EPS:
                        z = 1.0 / (b0 / za + b1 / zb + b2 / zc)
                        k = o + (py - y0) * bw + (px - x0)
                        if z < zbuf[k]:
                            zbuf[k] = z
                            fbuf[k] = f - f0
        # compact this image's covered pixels to the front of its slice, in pixel order
        c = 0
        for k in range(o, off[i + 1]):
            if fbuf[k] >= 0:
                zbuf[o + c] = zbuf[k]
                fbuf[o + c] = fbuf[k]
                kbuf[o + c] = k - o
                c += 1
        count[i] = c
    start = np.zeros(n + 1, np.int64)
    for i in range(n):
        start[i + 1] = start[i] + count[i]
    mtot = start[n]
    image = np.empty(mtot, np.int64)
    pixel = np.empty(mtot, np.int64)
    depth = np.empty(mtot, np.float64)
    normal = np.empty((mtot, 3), np.float64)
    face = np.empty(mtot, np.int64)
    for i in range(n):
        m = mesh_of[i]
        x0, x1, y0, y1 = box[i, 0], box[i, 1], box[i, 2], box[i, 3]
        bw = x1 - x0 + 1
        R, t = Rs[i], ts[i]
        V = verts[vstart[m]:vstart[m + 1]]
        for q in range(count[i]):
            src, dst = off[i] + q, start[i] + q
            f, kk = fbuf[src], kbuf[src]
            image[dst] = i
            pixel[dst] = (y0 + kk // bw) * w + x0 + kk % bw
            depth[dst] = zbuf[src]
            face[dst] = f
            fa = faces[fstart[m] + f]
            A = np.empty((3, 3))
            for s in range(3):
                for r in range(3):
                    A[s, r] = R[r, 0] * V[fa[s], 0] + R[r, 1] * V[fa[s], 1] + R[r, 2] * V[fa[s], 2] + t[r]
            d1x, d1y, d1z = A[1, 0] - A[0, 0], A[1, 1] - A[0, 1], A[1, 2] - A[0, 2]
            d2x, d2y, d2z = A[2, 0] - A[0, 0], A[2, 1] - A[0, 1], A[2, 2] - A[0, 2]
            nx = d1y * d2z - d1z * d2y
            ny = d1z * d2x - d1x * d2z
            nz = d1x * d2y - d1y * d2x
            nn = np.sqrt(nx * nx + ny * ny + nz * nz) + 1e-12
            nx, ny, nz = nx / nn, ny / nn, nz / nn
            if nx * A[0, 0] + ny * A[0, 1] + nz * A[0, 2] > 0:
                nx, ny, nz = -nx, -ny, -nz
            normal[dst, 0], normal[dst, 1], normal[dst, 2] = nx, ny, nz
    return image, pixel, depth, normal, face
