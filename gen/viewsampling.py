"""Viewpoints on a refined icosahedron, as OpenCV model-to-camera poses.

Blender-safe: imports only numpy.

Conventions (see ``gen/conventions.py``): poses map model to camera coordinates,
``x_cam = R @ x_model + t``, t in mm, OpenCV camera (x right, y down, z forward).
The model's +z axis is "up": cameras keep it pointing up in the image (image
rows decrease along +z) except at the poles, where +y is used instead, and the
upper hemisphere is ``z >= 0`` in the model frame (relative to ``centre``).
"""
from __future__ import annotations

import math

import numpy as np

from .conventions import check_shape, rot_z
from .errors import InputError


def icosahedron(level: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and faces of an icosahedron refined ``level`` times by 4-way subdivision.

    Returns (vertices (10 * 4**level + 2, 3) float64 unit vectors, faces (20 * 4**level, 3) int64).
    Vertex counts: 12, 42, 162, 642, 2562 for levels 0..4. Deterministic order:
    the vertices of level L are the first vertices of level L + 1.
    """
    if not isinstance(level, (int, np.integer)) or level < 0 or level > 7:
        raise InputError(f"icosahedron level must be an integer in 0..7, got {level!r}")
    p = (1.0 + 5.0 ** 0.5) / 2.0
    v = [(-1, p, 0), (1, p, 0), (-1, -p, 0), (1, -p, 0),
         (0, -1, p), (0, 1, p), (0, -1, -p), (0, 1, -p),
         (p, 0, -1), (p, 0, 1), (-p, 0, -1), (-p, 0, 1)]
    f = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11),
         (1, 5, 9), (5, 11, 4), (11, 10, 2), (10, 7, 6), (7, 1, 8),
         (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9),
         (4, 9, 5), (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    verts = [np.asarray(x, np.float64) / np.linalg.norm(x) for x in v]
    faces = np.asarray(f, np.int64)
    for _ in range(level):
        cache: dict[tuple[int, int], int] = {}

        def mid(a: int, b: int) -> int:
            key = (a, b) if a < b else (b, a)
            if key not in cache:
                m = verts[a] + verts[b]
                verts.append(m / np.linalg.norm(m))
                cache[key] = len(verts) - 1
            return cache[key]

        new = []
        for a, b, c in faces:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            new += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        faces = np.asarray(new, np.int64)
    return np.stack(verts), faces


def look_at(eye, centre=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0)) -> tuple[np.ndarray, np.ndarray]:
    """Pose of a camera at ``eye`` (mm, model frame) looking at ``centre``.

    The image "up" direction follows ``up`` (the model's +z by default); when the
    viewing direction is within 0.1 degrees of ``up``, the model's +y is used.
    Returns (R (3, 3) float64, t (3,) float64 mm) with x_cam = R @ x_model + t.
    """
    eye = check_shape("eye", eye, (3,), np.float64)
    centre = check_shape("centre", centre, (3,), np.float64)
    up = check_shape("up", up, (3,), np.float64)
    z = centre - eye
    n = np.linalg.norm(z)
    if n <= 0:
        raise InputError("look_at: eye and centre coincide")
    z = z / n
    u = up / np.linalg.norm(up)
    if abs(float(z @ u)) > np.cos(np.radians(0.1)):
        u = np.array([0.0, 1.0, 0.0])
    y = -(u - (u @ z) * z)
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    R = np.stack([x, y, z])
    return R, -R @ eye


def inplane(R, angle_deg: float) -> np.ndarray:
    """Rotate a camera about its optical axis by ``angle_deg`` (positive turns the image clockwise)."""
    return rot_z(math.radians(angle_deg)) @ np.asarray(R, np.float64)


def sample_views(level: int = 2, radii=(800.0,), hemisphere: bool = False,
                 inplane_deg=(0.0,), centre=(0.0, 0.0, 0.0)) -> dict:
    """All camera poses of a view sphere.

    level: icosahedron refinement (12, 42, 162, 642, ... vertices).
    radii: camera distances from ``centre`` in mm. hemisphere: keep only vertices
    with z >= 0 (model frame, relative to centre). inplane_deg: in-plane rotations.
    Returns a dict of arrays, N = vertices * len(radii) * len(inplane_deg), ordered
    vertex-major: ``R`` (N, 3, 3) float64, ``t`` (N, 3) float64 mm,
    ``vertex`` (N,) int64 icosahedron vertex index, ``radius`` (N,) float64 mm,
    ``inplane`` (N,) float64 degrees, ``direction`` (N, 3) float64 unit vector
    from the centre to the camera.
    """
    radii = [float(r) for r in np.atleast_1d(radii)]
    if not radii or min(radii) <= 0:
        raise InputError(f"radii must be positive millimetres, got {radii}")
    angles = [float(a) for a in np.atleast_1d(inplane_deg)]
    centre = check_shape("centre", centre, (3,), np.float64)
    verts, _ = icosahedron(level)
    idx = np.arange(len(verts))
    if hemisphere:
        idx = idx[verts[:, 2] >= -1e-9]
    Rs, ts, vi, rr, aa, dd = [], [], [], [], [], []
    for i in idx:
        for r in radii:
            R0, _ = look_at(centre + r * verts[i], centre)
            for a in angles:
                R = inplane(R0, a)
                Rs.append(R)
                ts.append(-R @ (centre + r * verts[i]))
                vi.append(i)
                rr.append(r)
                aa.append(a)
                dd.append(verts[i])
    return {
        "R": np.asarray(Rs).reshape(-1, 3, 3),
        "t": np.asarray(ts).reshape(-1, 3),
        "vertex": np.asarray(vi, np.int64),
        "radius": np.asarray(rr, np.float64),
        "inplane": np.asarray(aa, np.float64),
        "direction": np.asarray(dd, np.float64).reshape(-1, 3),
    }
