"""Hypothesis verification: projective point-to-plane ICP, then depth and normal agreement over
the hypothesis's visible surface (paper, section 3.5, with a rendered-surface test).

A frame's hypotheses are verified together (:func:`icp_many`, :func:`check_many`): their points and
pixels are concatenated and each step runs once over all of them (numpy's per-call cost, not the
arithmetic, dominated when they went one by one). ICP aligns an area-uniform sample of the model's
surface (:mod:`gen.surface`); the check renders its decimated mesh (:mod:`gen.raster`). Per
pixel of the rendered silhouette with scene depth, the scene either *agrees* (depth within
``depth_tol_mm`` and normals within ``normal_tol_deg``), is *nearer* (an occluder: allowed,
counted neither way), or is *farther or disagreeing* (the model would hide what the camera sees:
counted against). score = agree / (agree + against); visible = (agree + against) / silhouette
pixels. A pose lying flush on a table is refused, since the table is seen behind where the model would be.
Given the models' colours and the frame's, the agreeing pixels' colours are compared too
(:mod:`detect.appearance`).

Conventions: mm; scene camera (OpenCV); ``x_cam = R @ x_model + t``; depth planar, 0 = none.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from gen import threads
from gen.conventions import backproject
from gen.raster import rasterise
from gen.surface import SurfaceModel

from . import appearance, checks, icp_steps

EDGE_MM = 15.0    # a central difference spanning more depth than this crosses a depth edge
DEFAULTS = {"icp_iterations": 6, "icp_max_mm": 20.0, "icp_points": 600, "icp_revisit": 6, "depth_tol_mm": 10.0,
            "icp_normal_px": 1, "normal_tol_deg": 35.0, "normal_px": 3, "min_score": 0.6, "min_visible": 0.15,
            "stride": 2, "threads": 2, **appearance.DEFAULTS}
# threads: the compiled rendering and ICP of a frame's hypotheses split over this many threads (gen.threads;
# results unchanged); torch and faiss keep their own


def scene_normals(points: np.ndarray, v: np.ndarray, u: np.ndarray, px: int = 1) -> np.ndarray:
    """(n, 3) float32 unit normals, facing the camera, of the back-projected scene points (H, W, 3)
    at pixels (v, u) (n,) int, from central differences of the neighbours ``px`` pixels away; NaN
    where a neighbour has no depth, near the image border, and across a depth edge (a difference
    of more than ``EDGE_MM`` per pixel of baseline, ``px`` px each side). Computed only where asked: a
    hypothesis looks at a few thousand pixels. A Kinect's depth is quantised in steps of ~3 mm at
    1 m, so over 1 px (~1.7 mm) the normals are mostly noise; over 3 px they hold within ~15 deg."""
    v, u = np.broadcast_arrays(np.asarray(v, np.int64), np.asarray(u, np.int64))
    out = icp_steps.normals(np.ascontiguousarray(points, np.float64), np.ascontiguousarray(v.ravel()),
                            np.ascontiguousarray(u.ravel()), max(int(px), 1))   # compiled (detect.icp_steps)
    return out.reshape(v.shape + (3,))


class Frame(NamedTuple):
    """A scene frame prepared once for all hypotheses: depth (H, W) float32 mm, K (3, 3),
    points (H, W, 3) float64 mm (NaN where no depth); normals come from :func:`scene_normals`;
    rgb (H, W, 3) uint8 or None (no colour: the appearance check cannot judge)."""
    depth: np.ndarray
    K: np.ndarray
    points: np.ndarray
    rgb: np.ndarray | None = None


def prepare_frame(depth, K, rgb=None) -> Frame:
    depth = np.asarray(depth, np.float32)
    K = np.asarray(K, np.float64)
    return Frame(depth, K, backproject(depth, K), None if rgb is None else np.asarray(rgb, np.uint8))


def icp_many(models: list[SurfaceModel], Rs, ts, frame: Frame, conf: dict) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Projective point-to-plane ICP of each model's visible surface sample against the scene, from
    its own start pose (Rs (n, 3, 3), ts (n, 3) mm), all hypotheses in one pass. The visible
    subset (per 2 x 2 pixel block the nearest sample point, at most ``icp_points`` of them) is
    chosen at the start and again every ``icp_revisit`` iterations, as the pose moves little
    between. Pairs farther than a shrinking distance, and beyond 3 median residuals, are dropped.
    Returns per hypothesis (R, t, rms mm of its last iteration's pairs); a hypothesis left with
    fewer than 30 pairs stops where it is, with rms inf."""
    checks.check_part(conf, "verification")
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
    points = np.ascontiguousarray(frame.points, np.float64)
    px = int(conf.get("icp_normal_px", 1))
    n_threads = int(conf.get("threads", DEFAULTS["threads"]))   # the hypotheses split over this many threads
    it = 0
    while it < int(conf["icp_iterations"]):
        live = np.flatnonzero(active)
        if len(live) == 0:
            break
        # the visible subset, chosen again every ``revisit`` iterations
        P = np.concatenate([dense[i] @ R[i].T + t[i] for i in live])
        g = np.repeat(live, [len(dense[i]) for i in live]).astype(np.int64)
        base = np.cumsum([0] + [len(dense[i]) for i in live])
        # per 2 x 2 pixel block the nearest point, hypothesis by hypothesis (detect.icp_steps), on threads
        sel = np.concatenate(threads.run(
            lambda a, b: icp_steps.front(P[base[a]:base[b]], g[base[a]:base[b]], K, h, w, 2) + base[a],
            threads.split(np.diff(base) + 1, n_threads)))
        ends = np.searchsorted(sel, base)             # sel ascends by hypothesis: j's are sel[ends[j]:ends[j + 1]]
        parts, gparts = [], []
        for j, i in enumerate(live):
            mine = sel[ends[j]:ends[j + 1]] - base[j]
            if len(mine) > most:
                mine = mine[rngs[i].choice(len(mine), most, replace=False)]
            parts.append(dense[i][mine])
            gparts.append(np.full(len(mine), i, np.int64))
        steps = min(revisit, int(conf["icp_iterations"]) - it)
        sub, grp = np.ascontiguousarray(np.concatenate(parts)), np.concatenate(gparts)
        at = np.searchsorted(grp, np.arange(H + 1))     # hypothesis i's points: sub[at[i]:at[i + 1]]

        def part(a: int, b: int) -> bool:
            # detect.icp_steps (compiled): R, t, rms, active and dmax of hypotheses a..b-1 in place; a part
            # that has no pair left has no active hypothesis left, so the parts go on alone
            return icp_steps.iterate(sub[at[a]:at[b]], grp[at[a]:at[b]], a, b, R, t, rms, active, dmax, points, K,
                                     steps, px, float(conf["depth_tol_mm"]))

        threads.run(part, threads.split(np.diff(at) + 1, n_threads))
        it += steps
    return [(R[i], t[i], float(rms[i])) for i in range(H)]


def icp(model: SurfaceModel, R, t, frame: Frame, conf: dict) -> tuple[np.ndarray, np.ndarray, float]:
    """:func:`icp_many` of one hypothesis: (R (3, 3), t (3,) mm, rms mm or inf)."""
    return icp_many([model], [R], [t], frame, conf)[0]


class Check(NamedTuple):
    """Verification of one pose: score (agree / (agree + against)), visible (share of the rendered
    silhouette the scene sees), agree, against, occluded, silhouette pixel counts (at ``stride``),
    the silhouette mask (ceil(H / stride), ceil(W / stride)) bool at that resolution, and
    appearance: the colour agreement over the agreeing pixels (``hue``: a share in [0, 1], else a
    correlation in [-1, 1]), NaN where it cannot tell or was not asked for
    (:func:`detect.appearance.agreement`)."""
    score: float
    visible: float
    agree: int
    against: int
    occluded: int
    silhouette: int
    mask: np.ndarray
    appearance: float = float("nan")


def check_many(models: list[SurfaceModel], Rs, ts, frame: Frame, conf: dict, colours=None) -> list[Check]:
    """Depth and normal agreement of each model at its pose (Rs (n, 3, 3), ts (n, 3) mm) with the
    scene (module docstring), on every ``stride``-th pixel: the decimated meshes are rendered at
    that resolution (pixel (i, j) of it sees what full-resolution pixel (s i, s j) sees) and
    compared with the scene there, all hypotheses in one pass. With ``colours`` (n
    :class:`detect.appearance.ModelColours` or None) and the frame's rgb, each check's appearance
    is measured over its agreeing pixels too."""
    checks.check_part(conf, "verification")
    n = len(models)
    h, w = frame.depth.shape
    s = int(conf["stride"])
    Ks = frame.K.copy()
    Ks[:2] /= s
    hs, ws = (h + s - 1) // s, (w + s - 1) // s
    fr = rasterise([(m.coarse_vertices, m.coarse_faces) for m in models], Rs, ts, Ks, (hs, ws),
                   [m.coarse_planes for m in models], int(conf.get("threads", DEFAULTS["threads"])))
    g, dh, nh = fr.image, fr.depth, fr.normal
    vv, uu = fr.pixel // ws, fr.pixel % ws
    ds = np.take(frame.depth.reshape(-1), s * vv * w + s * uu)
    ns = scene_normals(frame.points, s * vv, s * uu, conf.get("normal_px", 1))
    seen = ds > 0
    diff = ds - dh
    near = seen & (diff < -conf["depth_tol_mm"])
    close = seen & (np.abs(diff) <= conf["depth_tol_mm"])
    known = np.isfinite(ns).all(1)
    cos = np.einsum("ni,ni->n", np.nan_to_num(ns), nh)
    # where the scene has no normal (a depth edge), depth alone decides
    agree = close & (~known | (cos >= np.cos(np.radians(conf["normal_tol_deg"]))))
    against = seen & ~near & ~agree
    a = np.bincount(g[agree], minlength=n)
    b = np.bincount(g[against], minlength=n)
    occ = np.bincount(g[near], minlength=n)
    sil = np.bincount(g, minlength=n)
    masks = np.zeros((n, hs, ws), bool)
    masks.reshape(-1)[g * (hs * ws) + fr.pixel] = True
    look = np.full(n, np.nan)
    if colours is not None and frame.rgb is not None:
        look = appearance.agreement(colours, fr, agree, frame.rgb, Ks, (hs, ws), s, conf)
    return [Check(int(a[i]) / max(int(a[i] + b[i]), 1), int(a[i] + b[i]) / max(int(sil[i]), 1), int(a[i]), int(b[i]),
                  int(occ[i]), int(sil[i]), masks[i], float(look[i])) for i in range(n)]


def confidence(check: Check, conf: dict) -> float:
    """A hypothesis's confidence, what ranks it: its depth and normal ``score``, and where its
    appearance is known and ``conf["appearance_weight"]`` w > 0, (1 - w) score + w appearance. Turns
    of a near-round object about its axis score alike in depth (within ~0.005 on the demo's can)
    while the colour of its label tells them apart."""
    w = float(conf.get("appearance_weight", 0.0))
    if w <= 0 or not np.isfinite(check.appearance):
        return float(check.score)
    return float((1.0 - w) * check.score + w * check.appearance)


def check(model: SurfaceModel, R, t, frame: Frame, conf: dict, colours=None) -> Check:
    """:func:`check_many` of one pose (``colours``: its :class:`detect.appearance.ModelColours` or None)."""
    return check_many([model], [R], [t], frame, conf, None if colours is None else [colours])[0]
