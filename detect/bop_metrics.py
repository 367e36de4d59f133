"""The BOP 2019 pose-error functions: VSD, MSSD and MSPD, and the object symmetries they use.

Definitions (our implementation, written from the papers and checked against the bop_toolkit's
``pose_error.py``, ``visibility.py`` and ``misc.py``):

* Hodan, Michel et al., "BOP: Benchmark for 6D Object Pose Estimation", ECCV 2018 (VSD with the
  step cost, visibility with tolerance delta).
* The BOP Challenge 2019/2020 evaluation (bop.felk.cvut.cz/challenges/bop-challenge-2019, and
  Hodan et al., "BOP Challenge 2020 on 6D Object Localization", ECCV Workshops 2020): MSSD and MSPD,
  minimised over the object's symmetry transformations, VSD with the 'bop19' visibility (a pixel
  without a depth measurement counts as visible) and the thresholds below.
* Hodan et al., "On Evaluation of 6D Object Pose Estimation", ECCVW 2016 (VSD's original
  truncated-linear cost and the asymmetric visibility of the estimated pose, its eq. 14).

For a model point set X, the estimated pose (R_e, t_e), the true pose (R_g, t_g) and the set S of
symmetry transformations (R_s, t_s) of the object (the identity included)::

    MSSD = min_{S} max_{x in X} || (R_e x + t_e) - (R_g (R_s x + t_s) + t_g) ||          (mm)
    MSPD = min_{S} max_{x in X} || proj(R_e x + t_e) - proj(R_g (R_s x + t_s) + t_g) ||  (px)

VSD renders the model at both poses: D_e, D_g (distance from the camera centre, not planar
depth) and the test image's D_t. V_g = pixels where D_g > 0 and (D_g - D_t <= delta or D_t = 0);
V_e = pixels where D_e > 0 and (D_e - D_t <= delta or D_t = 0), or D_e > 0 inside V_g. With the
step cost, VSD(tau) = (#{p in V_e & V_g : |D_e - D_g| >= tau} + #(V_e ^ V_g)) / #(V_e | V_g),
and 1 when the union is empty; distances are divided by the diameter when normalised.

The BOP 2019 settings (bop_toolkit ``scripts/eval_bop19_pose.py``, ``eval_calc_scores.py``): VSD
delta 15 mm, tau 0.05..0.5 of the diameter, a pose correct at threshold 0.05..0.5 (VSD is already
in [0, 1]); MSSD correct below 0.05..0.5 of the diameter; MSPD correct below 5..50 px after the
error is multiplied by 640 / image width (the threshold scales with the width); continuous
symmetries sampled with max_sym_disc_step 0.01. All steps of 0.05 or 5: ten values each.

Conventions: mm; ``x_cam = R @ x_model + t``; K (3, 3) pinhole, pixel centres at integer
coordinates (as in the bop_toolkit's distance images and our rasteriser).
"""
from __future__ import annotations

import math

import numpy as np

from gen.conventions import project
from gen.errors import FormatError, InputError
from gen.rotations import is_rotation, rodrigues

VSD_DELTA = 15.0                                     # mm (bop_toolkit: 15 for every dataset but ITODD, 5)
VSD_TAUS = np.arange(0.05, 0.51, 0.05)               # fractions of the diameter
VSD_THRESHOLDS = np.arange(0.05, 0.51, 0.05)         # VSD values, in [0, 1]
MSSD_THRESHOLDS = np.arange(0.05, 0.51, 0.05)        # fractions of the diameter
MSPD_THRESHOLDS = np.arange(5, 51, 5).astype(float)  # px at an image width of 640
MAX_SYM_DISC_STEP = 0.01
_CHUNK = 2_000_000                                   # (point, symmetry) pairs MSSD / MSPD evaluate at once


def symmetry_transformations(info_entry: dict, max_sym_disc_step: float = MAX_SYM_DISC_STEP,
                             name: str = "models_info entry", angles: int | None = None
                             ) -> list[tuple[np.ndarray, np.ndarray]]:
    """The symmetry transformations of an object: list of (R (3, 3) float64, t (3,) float64 mm), each
    mapping the model onto itself (x -> R x + t), the identity first.

    info_entry: the object's ``models_info.json`` entry; ``symmetries_discrete``: 4x4 row-major
    matrices (16 numbers, t in mm); ``symmetries_continuous``: {'axis' (3,), 'offset' (3,) mm}, a
    rotation about the axis through the offset, sampled at n = ceil(pi / max_sym_disc_step) angles
    2 pi i / n, i = 0..n-1 (so that a point at the model's radius, half the diameter, moves at most
    max_sym_disc_step of the diameter between neighbours; the diameter cancels: 315 angles at 0.01).
    As in the bop_toolkit, each discrete one is combined with each sampled continuous one (R_c R_d,
    R_c t_d + t_c). name: how messages name the entry. angles: the number n of sampled angles instead
    (a positive int; then max_sym_disc_step is not used). FormatError for a malformed entry."""
    if angles is None and not max_sym_disc_step > 0:
        raise InputError(f"max_sym_disc_step must be > 0 (a fraction of the diameter), got {max_sym_disc_step!r}")
    if angles is not None and (isinstance(angles, bool) or not isinstance(angles, int) or angles < 1):
        raise InputError(f"angles must be a positive number of samples, got {angles!r}")
    disc = [(np.eye(3), np.zeros(3))]
    for j, m in enumerate(info_entry.get("symmetries_discrete") or []):
        try:
            m = np.asarray(m, np.float64).reshape(4, 4)
        except (ValueError, TypeError):
            raise FormatError(f"{name}: symmetries_discrete[{j}] must be 16 numbers (a 4x4 row-major matrix, "
                              f"t in mm)") from None
        R = m[:3, :3]
        if not is_rotation(R):
            raise FormatError(f"{name}: symmetries_discrete[{j}] is not a rigid transformation (its 3x3 part "
                              f"is not a rotation)")
        disc.append((R, m[:3, 3].copy()))
    cont = []
    n = int(math.ceil(math.pi / max_sym_disc_step)) if angles is None else angles
    for j, s in enumerate(info_entry.get("symmetries_continuous") or []):
        try:
            axis = np.asarray(s["axis"], np.float64).reshape(3)
            offset = np.asarray(s["offset"], np.float64).reshape(3)
        except (KeyError, ValueError, TypeError):
            raise FormatError(f"{name}: symmetries_continuous[{j}] must be {{'axis': 3 numbers, 'offset': 3 "
                              f"numbers (mm)}}") from None
        if not np.linalg.norm(axis) > 0:
            raise FormatError(f"{name}: symmetries_continuous[{j}] has a zero axis")
        Rs = rodrigues((axis / np.linalg.norm(axis)) * (2.0 * np.pi * np.arange(n) / n)[:, None])
        cont += [(R, offset - R @ offset) for R in Rs]
    if not cont:
        return disc
    return [(Rc @ Rd, Rc @ td + tc) for Rd, td in disc for Rc, tc in cont]


def _stack(syms) -> tuple[np.ndarray, np.ndarray]:
    if syms is None or len(syms) == 0:
        return np.eye(3)[None], np.zeros((1, 3))
    return (np.stack([np.asarray(R, np.float64) for R, _ in syms]),
            np.stack([np.reshape(np.asarray(t, np.float64), 3) for _, t in syms]))


def _pose(R, t) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(R, np.float64).reshape(3, 3), np.asarray(t, np.float64).reshape(3)


def _apply(pts, Rs, ts) -> list[np.ndarray]:
    """The coordinates x, y, z, each (n, s), of the points (n, 3) under each transformation
    (Rs (s, 3, 3), ts (s, 3)), x -> R x + t: three (n, 3) x (3, s) matrix products."""
    return [pts @ Rs[:, i, :].T + ts[:, i] for i in range(3)]


def _min_max(sq, n: int, s: int) -> float:
    """sqrt of min over the s symmetries of max over the n points of ``sq(points, syms)`` -> (len
    points, len syms) squared distances, exactly, by branch and bound: the max over a subset of the
    points bounds each symmetry's max from below, so the symmetries are evaluated in full in the
    order of their bounds until the next bound is no better than the best value found."""
    if n == 0:
        raise InputError("MSSD / MSPD need at least one model point, got none")
    if n * s <= _CHUNK or s <= 2:
        step = max(1, _CHUNK // n)
        return math.sqrt(min(float(sq(slice(None), np.arange(i, min(s, i + step))).max(0).min())
                             for i in range(0, s, step)))
    lb = sq(np.unique(np.linspace(0, n - 1, 256).astype(np.int64)), np.arange(s)).max(0)
    order = np.argsort(lb, kind="stable")
    best, step = np.inf, max(1, min(16, _CHUNK // n))
    for i in range(0, s, step):
        idx = order[i:i + step]
        if lb[idx[0]] >= best:
            break
        best = min(best, float(sq(slice(None), idx).max(0).min()))
    return math.sqrt(best)


def mssd(R_e, t_e, R_g, t_g, pts, syms=None) -> float:
    """Maximum Symmetry-aware Surface Distance, mm (float). R_e, R_g (3, 3); t_e, t_g (3,) or (3, 1)
    mm; pts (n, 3) model points mm (the bop_toolkit uses every vertex of the evaluation model); syms:
    :func:`symmetry_transformations` (None: the identity alone). Vectorised over the symmetries."""
    R_e, t_e = _pose(R_e, t_e)
    R_g, t_g = _pose(R_g, t_g)
    pts = np.asarray(pts, np.float64).reshape(-1, 3)
    Rs, ts = _stack(syms)
    # the estimated points in the true model frame: | R_g^T (p_e - t_g) - (R_s x + t_s) |, the same norm
    q = (pts @ R_e.T + t_e - t_g) @ R_g

    def sq(i, k):
        return sum((q[i, j, None] - c) ** 2 for j, c in enumerate(_apply(pts[i], Rs[k], ts[k])))
    return _min_max(sq, len(pts), len(Rs))


def mspd(R_e, t_e, R_g, t_g, K, pts, syms=None) -> float:
    """Maximum Symmetry-aware Projection Distance, px (float). Poses, pts and syms as in
    :func:`mssd`; K (3, 3). The error before BOP's scaling by 640 / image width."""
    R_e, t_e = _pose(R_e, t_e)
    R_g, t_g = _pose(R_g, t_g)
    K = np.asarray(K, np.float64)
    pts = np.asarray(pts, np.float64).reshape(-1, 3)
    Rs, ts = _stack(syms)
    pe = project(pts @ R_e.T + t_e, K, min_z=None)   # as the bop_toolkit: no depth check
    # K times the camera coordinates under the true pose after each symmetry (R_g R_s, R_g t_s + t_g)
    A, b = np.matmul(K @ R_g, Rs), ts @ (K @ R_g).T + K @ t_g

    def sq(i, k):   # gen.conventions.project with K folded into each symmetry's pose (A, b): u = x / z
        x, y, z = _apply(pts[i], A[k], b[k])
        return (pe[i, 0, None] - x / z) ** 2 + (pe[i, 1, None] - y / z) ** 2
    return _min_max(sq, len(pts), len(Rs))


def distance_image(depth, K) -> np.ndarray:
    """(H, W) float64 distance of each pixel's 3D point from the camera centre, mm, 0 where ``depth``
    (H, W) planar mm is 0. K (3, 3); pixel (u, v) looks along ((u - cx) / fx, (v - cy) / fy, 1)."""
    depth = np.asarray(depth, np.float64)
    K = np.asarray(K, np.float64)
    h, w = depth.shape
    x = (np.arange(w) - K[0, 2]) / K[0, 0]
    y = (np.arange(h) - K[1, 2]) / K[1, 1]
    return depth * np.sqrt(x[None, :] ** 2 + y[:, None] ** 2 + 1.0)


def _mesh(model) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) float64 mm, faces (F, 3) int64) of a model given as an object with
    ``vertices``/``faces`` (e.g. :class:`gen.surface.SurfaceModel`), a dict with those keys
    (:func:`gen.formats.ply.read_ply`) or a (vertices, faces) pair."""
    if isinstance(model, dict):
        v, f = model["vertices"], model["faces"]
    elif hasattr(model, "vertices") and hasattr(model, "faces"):
        v, f = model.vertices, model.faces
    else:
        v, f = model
    return np.asarray(v, np.float64).reshape(-1, 3), np.asarray(f, np.int64).reshape(-1, 3)


def vsd_from_distances(dist_test, dist_e, dist_g, delta, taus, normalized_by_diameter=True, diameter=None,
                       cost_type="step") -> np.ndarray:
    """VSD (len(taus),) float64 in [0, 1] from (H, W) distance images (mm, 0 = none: see
    :func:`distance_image`) of the test frame and of the model rendered at the estimated and true
    poses. delta mm; taus fractions of ``diameter`` (mm) when ``normalized_by_diameter``, else mm.
    cost_type 'step' (BOP 2017 onwards) or 'tlinear' (ECCVW 2016)."""
    taus = np.atleast_1d(np.asarray(taus, np.float64))
    if cost_type not in ("step", "tlinear"):
        raise InputError(f"cost_type {cost_type!r}: expected 'step' or 'tlinear'")
    if normalized_by_diameter and not (diameter is not None and diameter > 0):
        raise InputError(f"diameter must be > 0 mm to normalise VSD's distances, got {diameter!r}")
    d_t = np.asarray(dist_test, np.float64)
    d_e, d_g = np.asarray(dist_e, np.float64), np.asarray(dist_g, np.float64)
    if not d_t.shape == d_e.shape == d_g.shape:
        raise InputError(f"depth images of different sizes: test {d_t.shape}, estimated {d_e.shape}, "
                         f"true {d_g.shape}")
    no_test = d_t == 0
    vis_g = (d_g > 0) & ((d_g - d_t <= delta) | no_test)
    vis_e = ((d_e > 0) & ((d_e - d_t <= delta) | no_test)) | (vis_g & (d_e > 0))
    inter = vis_g & vis_e
    union = int((vis_g | vis_e).sum())
    if union == 0:
        return np.ones(len(taus))
    comp = union - int(inter.sum())
    dists = np.abs(d_g[inter] - d_e[inter])
    if normalized_by_diameter:
        dists = dists / float(diameter)
    if cost_type == "step":
        costs = (dists[None, :] >= taus[:, None]).sum(1)
    else:
        costs = np.minimum(dists[None, :] / taus[:, None], 1.0).sum(1)
    return (costs + comp) / float(union)


def vsd(R_e, t_e, R_g, t_g, depth_test, K, delta=VSD_DELTA, taus=VSD_TAUS, model=None, normalized_by_diameter=True,
        diameter=None, cost_type="step") -> np.ndarray:
    """Visible Surface Discrepancy (len(taus),) float64 in [0, 1], one per tau.

    R_e, R_g (3, 3); t_e, t_g (3,) mm; depth_test (H, W) float planar depth of the test frame, mm,
    0 = no measurement; K (3, 3); delta mm (visibility tolerance); taus: fractions of ``diameter``
    (mm) when ``normalized_by_diameter``, else mm; model: the mesh (see :func:`_mesh`), rendered at
    both poses with :mod:`gen.raster`'s z-buffer at the test frame's size. See
    :func:`vsd_from_distances` for the rest."""
    from gen.raster import render_many

    if model is None:
        raise InputError("vsd needs the model mesh (vertices (V, 3) mm, faces (F, 3))")
    mesh = _mesh(model)
    depth_test = np.asarray(depth_test, np.float64)
    (R_e, t_e), (R_g, t_g) = _pose(R_e, t_e), _pose(R_g, t_g)
    d, _ = render_many([mesh, mesh], [R_e, R_g], [t_e, t_g], K, depth_test.shape)
    return vsd_from_distances(distance_image(depth_test, K), distance_image(d[0], K), distance_image(d[1], K),
                              delta, taus, normalized_by_diameter, diameter, cost_type)


def spheres_overlap(t_e, t_g, diameter) -> bool:
    """The bop_toolkit's shortcut for MSSD: the model's bounding spheres (radius diameter / 2 about
    the origins t_e, t_g (3,) mm) overlap; where not, the error counts as infinite."""
    return float(np.linalg.norm(np.reshape(t_e, 3) - np.reshape(t_g, 3))) < diameter


def normalised_errors(ests: list, insts: list, pts, syms, diameter: float, K, width: int) -> tuple:
    """(MSSD / diameter (e, g), MSPD * 640 / width (e, g)) float64 of e estimates against g
    instances of one object ({'R' (3, 3), 't' (3,) mm} each) in one image, as BOP thresholds them:
    MSSD infinite where the bounding spheres do not overlap (:func:`spheres_overlap`). pts (n, 3)
    mm, syms (S, 4, 4) or None, K (3, 3), width px."""
    E = np.full((2, len(ests), len(insts)), np.inf)
    for a, e in enumerate(ests):
        for b, g in enumerate(insts):
            if spheres_overlap(e["t"], g["t"], diameter):
                E[0, a, b] = mssd(e["R"], e["t"], g["R"], g["t"], pts, syms) / diameter
            with np.errstate(divide="ignore", invalid="ignore"):
                E[1, a, b] = mspd(e["R"], e["t"], g["R"], g["t"], K, pts, syms) * 640.0 / width
    return E[0], E[1]


def sphere_projections_overlap(t_e, t_g, diameter) -> bool:
    """The bop_toolkit's shortcut for VSD (approximate): the image discs of the two bounding spheres
    (radius diameter / 2 about t_e, t_g (3,) mm) overlap, in normalised image coordinates; where not,
    VSD counts as 1 for every tau."""
    p1, p2 = np.reshape(t_e, 3).astype(np.float64), np.reshape(t_g, 3).astype(np.float64)
    if p1[2] == 0 or p2[2] == 0:
        return False
    gap = float(np.linalg.norm(p1[:2] / p1[2] - p2[:2] / p2[2]))
    return gap < 0.5 * diameter * (1.0 / p1[2] + 1.0 / p2[2])
