"""From the vote filtering's modes to detections: which modes are verified (:func:`choose`, as many
as :func:`candidates` asks the filtering for), their ICP and verification and which are accepted
(:func:`verify`), and overlapping detections of one object suppressed (:func:`suppress`,
:func:`per_object`). :mod:`detect.pipeline` runs these after the voting; :mod:`detect.linemod` runs
them on its template matches.

Conventions (those of :mod:`detect.pipeline`): poses map model to camera, ``x_cam = R @ x_model + t``,
R (3, 3) float64, t (3,) float64 mm; a mode is a :class:`detect.filtering.Mode` (obj_id, R,
centroid, support, votes); ``c`` a resolved detector config (:func:`detect.pipeline.resolve`).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from gen.raster import silhouettes

from . import verification
from .stopwatch import Stopwatch


class Detection(NamedTuple):
    """One detected object, its pose ``x_cam = R @ x_model + t``. obj_id int; R (3, 3) float64; t (3,)
    float64 mm; score float in [0, 1] (verification: depth and normals); support float (summed vote weight of its mode);
    visible float (share of its silhouette the scene sees); mask (H, W) bool (its rendered
    silhouette); votes (n,) int64 (indices of the supporting votes, into ``info['votes']``); confidence
    float (:func:`detect.verification.confidence`: the score, blended with the appearance by
    ``verification.appearance_weight``; it picks between detections of one object at one place)."""
    obj_id: int
    R: np.ndarray
    t: np.ndarray
    score: float
    support: float
    visible: float
    mask: np.ndarray
    votes: np.ndarray
    confidence: float = float("nan")


def choose(modes: list, objects, c: dict) -> list:
    """The modes (anything with ``obj_id`` and ``support``, strongest first) that go to verification:
    with ``objects`` (the LineMOD protocol) each target's first ``hypotheses_per_target``; else with
    ``round_robin`` every object's strongest, then every object's second, ..., ``hypotheses`` in all
    (a mode's support grows with its object's size and texture, so one ranking across objects starves
    the small ones); else the ``hypotheses`` strongest over all objects."""
    if objects:
        return [m for o in objects for m in [m for m in modes if m.obj_id == o][: c["hypotheses_per_target"]]]
    if c["round_robin"]:
        rank, seen = [], {}
        for m in modes:
            seen[m.obj_id] = seen.get(m.obj_id, -1) + 1
            rank.append(seen[m.obj_id])
        order = sorted(range(len(modes)), key=lambda i: (rank[i], -modes[i].support))
        return [modes[i] for i in order][: c["hypotheses"]]
    return modes[: c["hypotheses"]]


def verify(model, chosen: list, starts: list, frame, objects, c: dict, colours=None, profile=None
           ) -> tuple[list[Detection], list[dict]]:
    """ICP of the ``chosen`` modes (:class:`detect.filtering.Mode`: obj_id, R, centroid, support, votes)
    from their start poses (R, ``starts`` t mm), their verification, the accepted ones (score and
    visible share at least ``verification.min_score`` / ``min_visible``, and unless
    ``verification.appearance`` is off an appearance NaN or at least ``min_appearance``; with ``objects`` and
    ``best_per_target`` each target's best-verified pose even if rejected), duplicates suppressed,
    at most ``max_detections``, each with its full-resolution silhouette. ``model``: obj_id ->
    :class:`gen.surface.SurfaceModel`; ``colours``: None or obj_id -> :class:`detect.appearance.ModelColours`
    or None; ``profile``: None or a :class:`Stopwatch` (sub-steps icp, check, accept, silhouettes).
    Returns (detections best first, one dict per hypothesis)."""
    sw = profile if profile is not None else Stopwatch()
    v = c["verification"]
    models = [model(m.obj_id) for m in chosen]
    with sw("icp"):
        refined = verification.icp_many(models, [m.R for m in chosen], starts, frame, v)
    look = None if v["appearance"] == "off" or colours is None else [colours(m.obj_id) for m in chosen]
    with sw("check"):
        checks = verification.check_many(models, [r[0] for r in refined], [r[1] for r in refined], frame, v, look)
    with sw("accept"):
        found, hyps = _accept(model, chosen, refined, checks, objects, c)
    with sw("silhouettes"):
        # the segmentation: each detection's silhouette at full resolution (the checks ran at ``stride``), from
        # the decimated mesh (silhouette IoU with the full mesh above 0.99: a test)
        shown = [model(d.obj_id) for d in found]
        sil = silhouettes([(m.coarse_vertices, m.coarse_faces) for m in shown], [d.R for d in found],
                          [d.t for d in found], frame.K, frame.depth.shape, [m.coarse_planes for m in shown],
                          int(v.get("threads", verification.DEFAULTS["threads"])))
    return [d._replace(mask=s) for d, s in zip(found, sil)], hyps


def _accept(model, chosen: list, refined: list, checks: list, objects, c: dict) -> tuple[list[Detection], list[dict]]:
    """:func:`verify`'s decision: one dict per hypothesis, and the accepted detections (no masks yet)
    with each target's best under ``best_per_target``, suppressed and limited, best first."""
    v = c["verification"]
    hyps, found = [], []
    for m, (R, t, rms), ch in zip(chosen, refined, checks):
        # an appearance of NaN (cannot tell, or not measured) refuses nothing
        ok = ch.score >= v["min_score"] and ch.visible >= v["min_visible"] and not ch.appearance < v["min_appearance"]
        hyps.append({"obj_id": m.obj_id, "R": R, "t": t, "support": m.support, "icp_rms_mm": rms,
                     "score": ch.score, "visible": ch.visible, "appearance": ch.appearance,
                     "agree": ch.agree, "against": ch.against,
                     "occluded": ch.occluded, "silhouette": ch.silhouette, "accepted": bool(ok),
                     "mode_R": m.R, "mode_centroid": m.centroid})
        hyps[-1]["confidence"] = verification.confidence(ch, v)
        hyps[-1]["detection"] = Detection(m.obj_id, R, t, float(ch.score), m.support, float(ch.visible), None,
                                          m.votes, hyps[-1]["confidence"])
        if ok:
            found.append(hyps[-1]["detection"])
    if objects and c["best_per_target"]:
        # the LineMOD protocol: the target is known to be there; its best-verified pose is the answer
        for o in objects:
            if not any(d.obj_id == o for d in found):
                mine = [h for h in hyps if h["obj_id"] == o]
                if mine:
                    found.append(max(mine, key=lambda h: h["confidence"])["detection"])
    for h in hyps:
        del h["detection"]
    found = suppress(found, {o: model(o).diameter for o in {d.obj_id for d in found}}, c["nms_fraction"])
    found = per_object(found, c["max_per_object"])
    return found[: c["max_detections"]], hyps


def candidates(c: dict, n_objects: int, targets: bool) -> int:
    """Modes per object the vote filtering looks for: ``filtering.max_candidates`` when set, else
    what the hypotheses can use: ``hypotheses_per_target`` under the LineMOD protocol, the
    round-robin share of ``hypotheses`` plus 2 (a candidate may vanish in mean shift), or all
    ``hypotheses`` when they are the strongest over all objects. More only costs time (measured:
    4 instead of 12 per object on the occlusion set found 108 instances instead of 105)."""
    if c["filtering"]["max_candidates"]:
        return int(c["filtering"]["max_candidates"])
    if targets:
        return int(c["hypotheses_per_target"])
    if c["round_robin"]:
        return -(-int(c["hypotheses"]) // max(n_objects, 1)) + 2
    return int(c["hypotheses"])


def per_object(found: list, n: int | None) -> list:
    """At most ``n`` of each object's detections (anything with ``obj_id``), keeping the order of
    ``found`` (best first); None: all."""
    if not n:
        return list(found)
    ranks = [sum(e.obj_id == d.obj_id for e in found[:i]) for i, d in enumerate(found)]
    return [d for d, r in zip(found, ranks) if r < n]


def suppress(found: list[Detection], diameters: dict, fraction: float) -> list[Detection]:
    """Best first (confidence, :func:`detect.verification.confidence`; the verification score where it is
    NaN); a detection of an object whose centre lies within ``fraction``
    of its diameter of a better one of the same object is dropped. (Ranked by score x support, a
    well-supported wrong rotation at the right place hid the right one: LineMOD 48 against 50 of 56
    with two modes per candidate.)"""
    found = sorted(found, key=lambda d: -(d.score if np.isnan(d.confidence) else d.confidence))
    kept: list[Detection] = []
    for d in found:
        if all(k.obj_id != d.obj_id or np.linalg.norm(k.t - d.t) > fraction * diameters[d.obj_id] for k in kept):
            kept.append(d)
    return kept
