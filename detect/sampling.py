"""Test-time sampling: the grid of patch centres of a frame (paper, section 3.3: every ``step``
pixels, centres without depth skipped), and optionally the centres on the frame's dominant plane
skipped too.

Why the plane: codebook entries are centred on object surfaces only, so a scene patch centred on
the supporting table has no right answer in the codebook; its nearest entries still cast votes,
which only add clutter to the vote map. In a LineMOD-style frame the table holds most of the
samples, so skipping it divides the queries (encoding, search, voting) by two to four. The plane
is found by RANSAC on the samples' back-projected centres and refined by least squares on its
inliers; it counts as dominant when it holds at least ``min_fraction`` of the samples and its
inliers spread over more than ``min_extent_mm`` along both of its axes (2nd to 98th percentile).
The detector sets that to its largest object's diameter: a planar face of an object can never
spread that far, so an object filling the frame never loses its flat side.

Conventions: pixels (u = column, v = row); depth planar, mm, 0 = none; scene camera frame (OpenCV).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from gen.errors import InputError

from . import checks

DEFAULTS = {
    "skip_plane": True,     # skip the centres on the dominant plane
    "plane_mm": 8.0,        # a centre closer than this to the plane lies on it
    "min_fraction": 0.2,    # the plane is dominant when it holds this share of the samples
    "iterations": 128,      # RANSAC hypotheses
    "seed": 0,
}


class Samples(NamedTuple):
    """centres (M, 2) int64 px: the centres to describe; no_depth (A, 2) int64 px: grid points
    without depth; on_plane (B, 2) int64 px: centres skipped on the dominant plane; plane (4,)
    float64 (unit normal n facing the camera, offset d: n . x + d = 0, mm) or None when no plane
    was looked for or none is dominant."""
    centres: np.ndarray
    no_depth: np.ndarray
    on_plane: np.ndarray
    plane: np.ndarray | None


def sample(depth: np.ndarray, K: np.ndarray, step: int, conf: dict | None = None,
           min_extent_mm: float = 0.0) -> Samples:
    """The grid of ``step`` px over depth (H, W) float32 mm with K (3, 3) px (module docstring)."""
    from codebook.patches import grid_in

    c = checks.check_part(dict(DEFAULTS, **(conf or {})), "sampling")
    grid = grid_in(np.ones(depth.shape, bool), step)
    z = depth[grid[:, 1], grid[:, 0]].astype(np.float64)
    has = z > 0
    centres, z = grid[has], z[has]
    empty = np.zeros((0, 2), np.int64)
    if not c["skip_plane"] or len(centres) < 50:
        return Samples(centres, grid[~has], empty, None)
    pts = np.stack([(centres[:, 0] - K[0, 2]) * z / K[0, 0], (centres[:, 1] - K[1, 2]) * z / K[1, 1], z], 1)
    plane = dominant_plane(pts, float(c["plane_mm"]), float(c["min_fraction"]), int(c["iterations"]),
                           int(c["seed"]), float(min_extent_mm))
    if plane is None:
        return Samples(centres, grid[~has], empty, None)
    on = np.abs(pts @ plane[:3] + plane[3]) < float(c["plane_mm"])
    return Samples(centres[~on], grid[~has], centres[on], plane)


def dominant_plane(points: np.ndarray, tol_mm: float, min_fraction: float, iterations: int = 128,
                   seed: int = 0, min_extent_mm: float = 0.0) -> np.ndarray | None:
    """The plane (4,) float64 (unit normal facing the camera, offset; n . x + d = 0) holding the
    most of points (N, 3) float64 mm within ``tol_mm``, or None when it holds fewer than
    ``min_fraction`` of them or they spread over no more than ``min_extent_mm`` along either of
    its in-plane axes (2nd to 98th percentile). RANSAC over point triples, scored on at most 2,000 of the points,
    then a least-squares refit on all inliers (twice)."""
    pts = np.asarray(points, np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"points: expected shape (N, 3), got {pts.shape}")
    n = len(pts)
    if n < 3:
        return None
    rng = np.random.default_rng(seed)
    test = pts if n <= 2000 else pts[rng.choice(n, 2000, replace=False)]
    tri = pts[rng.integers(0, n, (iterations, 3))]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    ln = np.linalg.norm(nrm, axis=1)
    good = ln > 1e-9
    if not good.any():
        return None
    nrm = nrm[good] / ln[good, None]
    off = -np.einsum("ij,ij->i", nrm, tri[good, 0])
    counts = (np.abs(test @ nrm.T + off) < tol_mm).sum(0)
    b = int(np.argmax(counts))
    plane = np.append(nrm[b], off[b])
    for _ in range(2):
        inl = pts[np.abs(pts @ plane[:3] + plane[3]) < tol_mm]
        if len(inl) < 3:
            return None
        mu = inl.mean(0)
        _, _, vt = np.linalg.svd(inl - mu, full_matrices=False)
        nv = vt[2]
        plane = np.append(nv, -nv @ mu)
    along = (inl - mu) @ vt[:2].T
    spread = np.percentile(along, 98, axis=0) - np.percentile(along, 2, axis=0)
    if spread.min() <= min_extent_mm:
        return None
    if plane[3] < 0:            # normal towards the camera (the origin on its positive side)
        plane = -plane
    frac = float((np.abs(pts @ plane[:3] + plane[3]) < tol_mm).mean())
    return plane if frac >= min_fraction else None
