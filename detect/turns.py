"""Turned hypotheses: every mode chosen for verification is also tried turned about its object's
roundest axis, ``turns - 1`` more times (360 / turns degrees apart), and the best turn is verified
beside it.

Why: a near-round object's turn about its axis is decided by a small part of it (the can's spout
and label, the ape's face), which few scene patches see, so its votes put a mode at the right
place turned by any angle (the eval split's failure table: 24 of the can's 29 misses had a mode
at the right place, turned about the can's axis by 20 to 178 degrees). Depth, normals and colour
see the difference once the pose is there. Verifying every turn costs ``turns`` times the
verification, so the turns are screened first (:func:`screen`): each is checked at a coarse pixel
stride (by default every 8th, and without ICP), and only the best turn of each mode goes on to the
full ICP and check, beside the mode itself; the suppression of overlapping detections keeps the
better of the two. The same screening takes other rotations of a mode as well
(``screen``'s ``extra``: the pipeline's :func:`detect.filtering.rotation_alternatives`), so the
best of the turns and those goes on. Measured on the eval split (benchmarks/report/failures.md, 2 cores): no turns
261 of 355 instances at a median 158 ms a frame; screened as by default 274 at 252 ms; screened
after 3 ICP iterations at stride 4, 279 at 497 ms; every turn verified in full, 285.

The axis: of the three principal axes of the object's surface sample (through the sample's
centroid), the one about which turning the sample by 90, 180 and 270 degrees moves it least (the
largest of the three mean distances of a turned point to the nearest sample point). It depends on
the mesh alone; for an object with no near-symmetry it is still the axis least changed by a turn.

Conventions (``gen/conventions.py``): model frame, mm; ``x_cam = R @ x_model + t``; a mode's
``centroid`` is the model point ``centre`` (its views' look-at point) in the camera frame.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from gen.conventions import check_shape
from gen.rotations import rodrigues

TREE_POINTS = 4000    # surface points a turned sample is compared with
QUERY_POINTS = 1000   # surface points turned


class Axis(NamedTuple):
    """An object's turning axis: direction (3,) float64 unit, model frame; point (3,) float64 mm,
    model frame, on the axis (the surface sample's centroid); spread float mm (the largest mean
    distance moved by a 90, 180 or 270 degree turn: 0 for a body of revolution)."""
    direction: np.ndarray
    point: np.ndarray
    spread: float


def roundest_axis(points) -> Axis:
    """The :class:`Axis` of a surface sample ``points`` (n, 3) float, mm, model frame, n >= 4, in
    random order (as :class:`gen.surface.SurfaceModel` holds it; module docstring). The axis goes
    through the centroid of all points; the spread is measured on the first :data:`QUERY_POINTS`
    turned against the first :data:`TREE_POINTS`."""
    from scipy.spatial import cKDTree

    p = check_shape("points", points, (None, 3), np.float64)
    if len(p) < 4 or not np.isfinite(p).all():
        raise ValueError(f"points: expected at least 4 finite surface points, got {len(p)}")
    c = p.mean(0)
    _, vecs = np.linalg.eigh((p - c).T @ (p - c))
    # a sample in random order (gen.surface): its first TREE_POINTS points are an even subsample, and
    # QUERY_POINTS of them are turned (a large mesh's full sample took minutes of nearest-point queries)
    tree = cKDTree(p[:TREE_POINTS])
    q = p[:QUERY_POINTS] - c
    best = None
    for j in range(3):
        a = vecs[:, j]
        spread = max(float(tree.query(q @ R.T + c)[0].mean()) for R in rodrigues(np.radians([[90.0], [180.0], [270.0]]) * a))
        if best is None or spread < best.spread:
            best = Axis(a / np.linalg.norm(a), c, spread)
    return best


def turned(modes: list, axes: dict, centres: dict, turns: int) -> list:
    """``modes`` (anything with obj_id, R (3, 3) and centroid (3,) mm, and ``_replace``) followed by
    each one turned about its object's axis by 360 / turns, 2 * 360 / turns, ... degrees: len(modes)
    * turns in all (the modes themselves first, unchanged). axes: {obj_id: :class:`Axis`}; centres:
    {obj_id: (3,) float mm, the model point a centroid locates}. turns: 1 returns ``modes``."""
    if turns <= 1:
        return list(modes)
    angles = np.radians(360.0 * np.arange(1, turns) / turns)[:, None]
    out = list(modes)
    for m in modes:
        ax, c = axes[m.obj_id], np.asarray(centres[m.obj_id], np.float64)
        for Ra in rodrigues(angles * ax.direction):
            # the model turned about its axis through ax.point: x -> Ra (x - p) + p, so the centre point
            # moves by (I - Ra)(p - c) in the model frame
            out.append(m._replace(R=m.R @ Ra, centroid=m.centroid + m.R @ ((np.eye(3) - Ra) @ (ax.point - c))))
    return out


def screen(models: list, chosen: list, starts: list, looks_at: dict, axes: dict, frame, conf: dict, turns: int,
           stride: int, icp_iterations: int, colours=None, extra: list | None = None) -> tuple[list, list]:
    """The modes to verify: each of ``chosen`` (with its start translation ``starts`` (3,) mm), and
    after it its best alternative where that beats the mode itself. A mode's alternatives are its
    ``turns - 1`` turns and, with ``extra`` (one list per mode), the modes listed there (other
    rotations at its place, :func:`detect.filtering.rotation_alternatives`). Every mode and each
    alternative is aligned by ``icp_iterations`` of ICP (0: none) and checked at pixel ``stride``
    (:func:`detect.verification.check_many`); the alternative with the highest confidence
    (:func:`detect.verification.confidence`) is the best.
    models: one :class:`gen.surface.SurfaceModel` per mode; looks_at, axes: as :func:`turned`;
    conf: the verification settings; colours: None or one :class:`detect.appearance.ModelColours`
    (or None) per mode. Returns (modes, starts): the alternative goes on with its own start, not with
    the screening's ICP result, so that the full verification of both starts alike."""
    from . import verification

    n = len(chosen)
    extra = [[] for _ in range(n)] if extra is None else [list(e) for e in extra]
    if len(extra) != n:
        raise ValueError(f"extra: {len(extra)} lists for {n} modes; expected one list per mode")
    if not chosen or (turns <= 1 and not any(extra)):
        return list(chosen), list(starts)
    turn = turned(chosen, axes, looks_at, turns)[n:]      # each mode's turns - 1 turns, mode by mode
    alts = [turn[i * (turns - 1):(i + 1) * (turns - 1)] + extra[i] for i in range(n)]
    flat = [a for mine in alts for a in mine]
    of = np.r_[np.arange(n), np.repeat(np.arange(n), [len(a) for a in alts])].astype(np.int64)
    ts = list(starts) + [m.centroid - m.R @ np.asarray(looks_at[m.obj_id], np.float64) for m in flat]
    who = [models[i] for i in of]
    Rs = [m.R for m in list(chosen) + flat]
    if icp_iterations > 0:
        aligned = verification.icp_many(who, Rs, ts, frame, dict(conf, icp_iterations=int(icp_iterations)))
        Rs, ts_check = [a[0] for a in aligned], [a[1] for a in aligned]
    else:
        ts_check = ts
    look = None if colours is None else [colours[i] for i in of]
    score = np.array([verification.confidence(g, conf) for g in verification.check_many(
        who, Rs, ts_check, frame, dict(conf, stride=int(stride)), look)])
    out_m, out_t = [], []
    first = n + np.cumsum([0] + [len(a) for a in alts])
    for i, m in enumerate(chosen):
        out_m.append(m)
        out_t.append(starts[i])
        if not alts[i]:
            continue
        mine = np.arange(first[i], first[i + 1])
        best = int(mine[int(np.argmax(score[mine]))])
        if score[best] > score[i]:
            out_m.append(flat[best - n])
            out_t.append(ts[best])
    return out_m, out_t
