"""Vote filtering (paper, section 3.4): from thousands of 6D votes to a few pose modes per object.

Per object: the votes' centroids are projected into the image and their weights accumulated on a
grid of ``cell`` x ``cell`` pixels; cells with fewer than ``min_votes`` votes are dropped; the
grid is smoothed with a separable tent (bilinear) filter; its local maxima (3x3) are the
candidates, strongest first. Each candidate gathers the votes of its own and its 8 neighbour
cells, then a flat-kernel mean shift runs on their centroids (radius ``shift_mm``), then on the
rotations of the translation inliers (radius ``shift_deg``). A mode is the weighted mean pose of
the votes inside both kernels; its support is their summed weight. With ``modes_per_candidate``
above 1 the votes a mode left are shifted again (another rotation at the same place: an object
seen from a view that looks like another), kept while their support is at least
``next_mode_share`` of the first's.

Conventions: mm, scene camera frame, ``x_cam = R @ x_model + t``; the centroid is the object's
centre point (``centre`` of its views, model frame), so ``t = centroid - R @ centre``.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from gen.conventions import project
from gen.rotations import angle_deg

from . import checks
from .voting import Votes

DEFAULTS = {"cell": 5, "min_votes": 3, "max_candidates": 8, "shift_mm": 25.0, "shift_deg": 7.0, "iterations": 10,
            "modes_per_candidate": 1, "next_mode_share": 0.3}


class Mode(NamedTuple):
    """One pose mode: obj_id int; centroid (3,) float64 mm; R (3, 3) float64; support float (summed
    vote weight); votes (n,) int64 indices into the Votes it came from; peak float (filtered
    grid value at its candidate cell)."""
    obj_id: int
    centroid: np.ndarray
    R: np.ndarray
    support: float
    votes: np.ndarray
    peak: float


def _tent(a: np.ndarray) -> np.ndarray:
    """Separable [1, 2, 1] / 4 filter along both axes (zero padding)."""
    p = np.pad(a, 1)
    a = (p[:-2, 1:-1] + 2 * p[1:-1, 1:-1] + p[2:, 1:-1]) / 4
    p = np.pad(a, 1)
    return (p[1:-1, :-2] + 2 * p[1:-1, 1:-1] + p[1:-1, 2:]) / 4


def _local_maxima(a: np.ndarray) -> np.ndarray:
    """(n, 2) int (row, col) of cells > 0 that are >= all 8 neighbours, strongest first."""
    p = np.pad(a, 1, constant_values=-np.inf)
    nb = np.max(np.stack([p[1 + dy:p.shape[0] - 1 + dy, 1 + dx:p.shape[1] - 1 + dx]
                          for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx]), axis=0)
    r, c = np.nonzero((a > 0) & (a >= nb))
    order = np.argsort(-a[r, c], kind="stable")
    return np.stack([r[order], c[order]], 1)


def mean_shift(votes: Votes, idx: np.ndarray, conf: dict, quats: np.ndarray | None = None):
    """Translation then rotation mean shift over ``votes[idx]``; returns (inlier indices, centroid,
    R) or None when nothing stays inside the kernels."""
    c, w = votes.centroids[idx], votes.weights[idx]
    r2 = float(conf["shift_mm"]) ** 2

    def within(cur):   # squared distances: np.linalg.norm's overhead dominates on a few dozen votes
        e = c - cur
        return np.einsum("ni,ni->n", e, e) < r2

    cur = w @ c / w.sum()
    for _ in range(conf["iterations"]):
        inl = within(cur)
        if not inl.any():
            return None
        new = w[inl] @ c[inl] / w[inl].sum()
        e = new - cur
        cur = new
        if e @ e < 0.01:
            break
    idx = idx[within(cur)]
    if not len(idx):
        return None
    # rotation: in quaternions, computed once (|q1 . q2| = cos(angle / 2); the sign is free)
    from codebook.votes import matrix_from_quat, quat_from_matrix

    q = quat_from_matrix(votes.rotations[idx]) if quats is None else quats[idx]
    w = votes.weights[idx]
    cos_half = np.cos(np.radians(conf["shift_deg"]) / 2)
    done_cos = np.cos(np.radians(0.05) / 2)
    cur = q[np.argmax(w)]

    def mean(inl):
        qi = q[inl]
        m = (w[inl] * np.where(qi @ cur < 0, -1.0, 1.0)) @ qi
        return m / np.sqrt(m @ m)

    for _ in range(conf["iterations"]):
        inl = np.abs(q @ cur) > cos_half
        if not inl.any():
            return None
        new = mean(inl)
        done = abs(new @ cur) > done_cos
        cur = new
        if done:
            break
    inl = np.abs(q @ cur) > cos_half
    if not inl.any():
        return None
    idx = idx[inl]
    w2 = votes.weights[idx]
    return idx, w2 @ votes.centroids[idx] / w2.sum(), matrix_from_quat(mean(inl))


def find_modes(votes: Votes, K, shape: tuple[int, int], conf: dict | None = None, quats: np.ndarray | None = None
               ) -> tuple[list[Mode], dict]:
    """Modes of ``votes`` for every object voted for, strongest support first, and the filtered
    grids {obj_id: (gh, gw) float64} (for pictures). shape: (H, W) of the scene image; quats: None or
    the votes' rotations as unit quaternions (len(votes), 4) (:func:`codebook.votes.quat_from_matrix`)."""
    # max_candidates 0: no candidate (the detector's hypotheses_per_target 0), None: every local maximum
    c = checks.check_part(dict(DEFAULTS, **(conf or {})), "filtering", max_candidates=checks.whole(0, none=True))
    K = np.asarray(K, np.float64)
    h, w = shape
    gh, gw = -(-h // c["cell"]), -(-w // c["cell"])
    uv = project(votes.centroids, K)
    inside = np.isfinite(uv).all(1) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    cells = np.full(len(votes), -1, np.int64)
    cu = np.floor(np.where(inside, uv[:, 0], 0) / c["cell"]).astype(np.int64)
    cv = np.floor(np.where(inside, uv[:, 1], 0) / c["cell"]).astype(np.int64)
    cells[inside] = (cv * gw + cu)[inside]
    modes, grids = [], {}
    from codebook.votes import quat_from_matrix
    if quats is None:                                   # once, for every mean shift
        quats = quat_from_matrix(votes.rotations) if len(votes) else np.zeros((0, 4))
    for oid in np.unique(votes.obj_ids):
        sel = np.flatnonzero((votes.obj_ids == oid) & inside)
        if not len(sel):
            continue
        acc = np.bincount(cells[sel], votes.weights[sel], gh * gw)
        cnt = np.bincount(cells[sel], minlength=gh * gw)
        acc[cnt < c["min_votes"]] = 0
        grid = _tent(acc.reshape(gh, gw))
        grids[int(oid)] = grid
        taken = np.zeros(len(votes), bool)
        for r, col in _local_maxima(grid)[: c["max_candidates"]]:
            near = (np.abs(cv[sel] - r) <= 1) & (np.abs(cu[sel] - col) <= 1) & ~taken[sel]
            idx = sel[near]
            if len(idx) < c["min_votes"]:
                continue
            first = None
            for _ in range(int(c["modes_per_candidate"])):
                got = mean_shift(votes, idx, c, quats)
                if got is None:
                    break
                inl, centroid, R = got
                support = float(votes.weights[inl].sum())
                first = support if first is None else first
                if support < c["next_mode_share"] * first:
                    break
                taken[inl] = True
                modes.append(Mode(int(oid), centroid, R, support, inl, float(grid[r, col])))
                idx = idx[~taken[idx]]       # what the mode left: another rotation of the same place, say
                if len(idx) < c["min_votes"]:
                    break
    modes.sort(key=lambda m: -m.support)
    return modes, grids


def top_votes(votes: Votes, obj_id: int, n: int, taken: list, shift_mm: float, shift_deg: float) -> list[Mode]:
    """The paper's LineMOD protocol (section 4.2: the last filtering stage removed, the N most
    confident votes as hypotheses): object ``obj_id``'s votes by weight, highest first, each kept
    as a one-vote :class:`Mode` (support its weight, peak 0) unless a mode of ``taken`` or a vote
    kept before lies within ``shift_mm`` of its centroid and ``shift_deg`` of its rotation (a
    near-duplicate ICP would take to the same pose); at most ``n``."""
    idx = np.flatnonzero(votes.obj_ids == obj_id)
    idx = idx[np.argsort(-votes.weights[idx], kind="stable")]
    # the poses kept so far (the modes', then the votes'), in arrays filled as they grow
    kept_c = np.empty((len(taken) + n, 3))
    kept_R = np.empty((len(taken) + n, 3, 3))
    for j, m in enumerate(taken):
        kept_c[j], kept_R[j] = m.centroid, m.R
    k = len(taken)
    out: list[Mode] = []
    for i in idx:
        if len(out) >= n:
            break
        c, R = votes.centroids[i], votes.rotations[i]
        near = np.linalg.norm(kept_c[:k] - c, axis=1) <= shift_mm
        if near.any() and (angle_deg(kept_R[:k][near], R) <= shift_deg).any():
            continue
        kept_c[k], kept_R[k] = c, R
        k += 1
        out.append(Mode(obj_id=int(obj_id), centroid=c.copy(), R=R.copy(), support=float(votes.weights[i]),
                        votes=np.array([i], np.int64), peak=0.0))
    return out


def rotation_alternatives(votes: Votes, mode: Mode, n: int, radius_mm: float, kernel_deg: float,
                          apart_deg: float, most: int = 400, quats: np.ndarray | None = None) -> list[Mode]:
    """Other rotations at a mode's place: of ``mode``'s object's votes whose centroids lie within
    ``radius_mm`` of its centroid (the ``most`` heaviest), each vote's support is the summed weight
    of those within ``kernel_deg`` of its rotation; the best supported rotations more than
    ``apart_deg`` from the mode's and from each other's are returned as modes at the mode's centroid
    (support that sum, votes those inside the kernel, peak 0), strongest first, at most ``n``.
    Why: a mode's rotation is the mean of its place's largest rotation cluster; where the views
    that match are of a side that looks alike from several directions (the cat's back, the duck's
    flank) that cluster can be the wrong one while the right rotation has a few votes there too.
    ``quats``: None, or (len(votes), 4) float64 the votes' rotations as unit quaternions
    (:func:`codebook.votes.quat_from_matrix`), computed once for a frame's modes."""
    if n <= 0:
        return []
    idx = np.flatnonzero((votes.obj_ids == mode.obj_id)
                         & (np.linalg.norm(votes.centroids - mode.centroid, axis=1) <= radius_mm))
    if len(idx) == 0:
        return []
    idx = idx[np.argsort(-votes.weights[idx], kind="stable")[:most]]
    from codebook.votes import quat_from_matrix
    q = quat_from_matrix(votes.rotations[idx]) if quats is None else quats[idx]
    # angle between rotations from their unit quaternions: 2 acos |q_i . q_j|
    inside = np.abs(q @ q.T) >= np.cos(np.radians(kernel_deg) / 2)
    support = inside.astype(np.float64) @ votes.weights[idx]
    order = np.argsort(-support, kind="stable")
    far_cos = np.cos(np.radians(apart_deg) / 2)
    q_mode = quat_from_matrix(mode.R[None])[0]
    kept: list[int] = []
    # greedy, strongest first: only rotations far from the mode's are candidates at all
    for i in order[np.abs(q[order] @ q_mode) < far_cos]:
        if len(kept) >= n:
            break
        if any(abs(q[i] @ q[j]) >= far_cos for j in kept):
            continue
        kept.append(int(i))
    return [Mode(obj_id=mode.obj_id, centroid=np.asarray(mode.centroid, np.float64).copy(),
                 R=votes.rotations[idx[i]].copy(), support=float(support[i]), votes=idx[inside[i]].astype(np.int64),
                 peak=0.0) for i in kept]
