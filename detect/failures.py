"""Which stage of the detector lost each ground-truth instance of a frame.

    from detect.failures import classify, symmetry_transforms
    info = {}
    found = det(rgb, depth, K, objects=None, info=info)
    rows = classify(gt, info, found, centres, points, diameters, symmetric, symmetries)

Every ground-truth instance with ``visib_fract >= min_visib`` gets exactly one stage, the first
of these that holds (a pose is "near" the truth when some symmetry-equivalent true pose is within
``near_mm`` (20 mm) in translation and ``near_deg`` (15 degrees) in rotation, :func:`near`):

1. ``found``: the frame's detections, best (highest score) first, are matched greedily to the first
   unmatched instance of their object whose ADD (ADI for ``symmetric`` objects) is below ``km``
   times the object's diameter, as :func:`detect.eval.score_instances` matches them; a matched
   instance is found.
2. ``no_mode``: no vote mode of the instance's object (``info['modes']``, pose ``R = mode.R``,
   ``t = mode.centroid - R @ centre``) is near the truth: retrieval or the views lost it
   (``placed`` when one is within ``near_mm`` of the true place but turned further than ``near_deg``).
3. ``ranking``: a near mode exists, but no verified hypothesis (``info['hypotheses']``) of the
   object started near the truth (its start pose from ``mode_R`` and ``mode_centroid`` as above):
   the modes sent to verification were others.
4. ``refused``: a hypothesis started near the truth, but none of those was accepted: verification
   refused it (its refined pose right: ``detail`` ``score S < ...``) or ICP moved it off (its
   refined pose's ADD(-S) >= km d: ``detail`` ``ICP moved it off``).
5. ``wrong_pose``: a hypothesis started near the truth was accepted, yet no detection matched the
   instance: ICP moved the accepted pose off, or a wrong detection of the object won over the right
   one (duplicate suppression, ``max_detections``, or the matching).

Conventions: mm and degrees; poses ``x_cam = R @ x_model + t``; R (3, 3) float, t (3,) float mm.
"""
from __future__ import annotations

import numpy as np

from gen.rotations import angle_deg

from .eval import add_error, adi_error, greedy_match

STAGES = ("found", "no_mode", "ranking", "refused", "wrong_pose")   # the order in which they are tried
NEAR_MM, NEAR_DEG = 20.0, 15.0


def symmetry_transforms(entry: dict, steps: int = 36) -> np.ndarray:
    """(S, 4, 4) float64 model-frame symmetries of one models_info entry, the identity first, as
    :func:`detect.bop_metrics.symmetry_transformations` makes them (``symmetries_discrete`` as given,
    each ``symmetries_continuous`` sampled every 360 / ``steps`` degrees and combined with the discrete
    ones; FormatError for a malformed entry), as 4x4 matrices (translation mm)."""
    from .bop_metrics import symmetry_transformations

    syms = symmetry_transformations(entry, angles=steps)
    out = np.tile(np.eye(4), (len(syms), 1, 1))
    for T, (R, t) in zip(out, syms):
        T[:3, :3], T[:3, 3] = R, t
    return out


def _gaps(R, t, R_g, t_g, syms) -> tuple[np.ndarray, np.ndarray]:
    """(S,) translation gaps mm and (S,) rotation gaps degrees from (R, t) to each symmetry
    equivalent ``(R_g S_R, t_g + R_g S_t)`` of the true pose, S over ``syms`` ((S, 4, 4); None: identity)."""
    syms = np.eye(4)[None] if syms is None else np.asarray(syms, np.float64)
    R_g, t_g = np.asarray(R_g, np.float64), np.asarray(t_g, np.float64).reshape(3)
    dt = np.linalg.norm(t_g[None] + syms[:, :3, 3] @ R_g.T - np.asarray(t, np.float64).reshape(3), axis=1)
    return dt, angle_deg(np.asarray(R, np.float64)[None], R_g[None] @ syms[:, :3, :3])


def pose_gap(R, t, R_g, t_g, syms=None) -> tuple[float, float]:
    """(translation mm, rotation degrees) from pose (R, t) to the nearest symmetry equivalent of the
    true pose (:func:`_gaps`), nearest by the larger of the two gaps over :data:`NEAR_MM` and :data:`NEAR_DEG`."""
    dt, da = _gaps(R, t, R_g, t_g, syms)
    i = int(np.argmin(np.maximum(dt / NEAR_MM, da / NEAR_DEG)))
    return float(dt[i]), float(da[i])


def near(R, t, R_g, t_g, syms=None, near_mm: float = NEAR_MM, near_deg: float = NEAR_DEG) -> bool:
    """Whether pose (R, t mm) is within ``near_mm`` and ``near_deg`` of one symmetry equivalent of the
    true pose (R_g, t_g mm; syms (S, 4, 4) or None: :func:`_gaps`)."""
    dt, da = _gaps(R, t, R_g, t_g, syms)
    return bool(np.any((dt < near_mm) & (da < near_deg)))


def mode_pose(R, centroid, centre) -> tuple[np.ndarray, np.ndarray]:
    """The model pose of a vote mode: (R (3, 3), t = centroid - R @ centre (3,) mm); centre (3,) mm:
    the model point the votes' centroids stand for (the codebook manifest's ``objects[id]['centre']``)."""
    R = np.asarray(R, np.float64)
    return R, np.asarray(centroid, np.float64).reshape(3) - R @ np.asarray(centre, np.float64).reshape(3)


def match(found: list, gt: list, points: dict, diameters: dict, symmetric=(), km: float = 0.1) -> list:
    """For each ground-truth instance (in order) the index into ``found`` of the detection matched to
    it, or None: detections (obj_id, R, t, score) best first, each to the first unmatched instance of
    its object with ADD (ADI for ``symmetric``) below ``km`` times its diameter (the instances
    protocol's matching, :func:`detect.eval.greedy_match`)."""
    order = sorted(range(len(found)), key=lambda i: -float(found[i].score))
    dets = [{"obj_id": int(found[i].obj_id), "R": found[i].R, "t": found[i].t} for i in order]
    insts = [dict(g, obj_id=int(g["obj_id"])) for g in gt]
    owner: list = [None] * len(gt)
    for i, hit in zip(order, greedy_match(dets, insts, points, diameters, {int(o) for o in symmetric}, km)):
        if hit is not None:
            owner[hit] = i
    return owner


def classify(gt: list, info: dict, found: list, centres: dict, points: dict, diameters: dict, symmetric=(),
             symmetries: dict | None = None, km: float = 0.1, min_visib: float = 0.1,
             near_mm: float = NEAR_MM, near_deg: float = NEAR_DEG) -> list[dict]:
    """One row per ground-truth instance with ``visib_fract >= min_visib`` (module docstring).

    gt: [{'obj_id', 'R' (3, 3), 't' (3,) mm, 'visib_fract'}]; info: the dict the detector filled
    (``modes``: :class:`detect.filtering.Mode`, ``hypotheses``: dicts with obj_id, R, t, accepted,
    score, mode_R, mode_centroid); found: the detections it returned; centres {obj_id: (3,) mm};
    points {obj_id: (n, 3) mm}; diameters {obj_id: mm}; symmetric: obj_ids scored with ADI;
    symmetries {obj_id: (S, 4, 4)} (:func:`symmetry_transforms`; an object without one: identity).
    Returns [{'index' (into gt), 'obj_id', 'visib_fract', 'stage' (of :data:`STAGES`), 'detail' str,
    'placed' (no_mode only: a mode of the object within ``near_mm`` of the true place, but turned),
    'nearest' {'kind': 'detection' | 'hypothesis' | 'mode', 'R', 't', 'gap_mm', 'gap_deg'} or None}]."""
    symmetries = symmetries or {}
    owner = match(found, gt, points, diameters, symmetric, km)
    rows = []
    for j, g in enumerate(gt):
        vis = float(g.get("visib_fract", 1.0))
        if vis < min_visib:
            continue
        oid = int(g["obj_id"])
        syms = symmetries.get(oid)
        centre = centres[oid]

        def is_near(R, t):
            return near(R, t, g["R"], g["t"], syms, near_mm, near_deg)

        modes = [mode_pose(m.R, m.centroid, centre) for m in info.get("modes", ()) if int(m.obj_id) == oid]
        hyps = [h for h in info.get("hypotheses", ()) if int(h["obj_id"]) == oid]
        right = [h for h in hyps if is_near(*mode_pose(h["mode_R"], h["mode_centroid"], centre))]
        err_fn = adi_error if oid in symmetric else add_error
        placed = False
        if owner[j] is not None:
            d = found[owner[j]]
            stage, detail, best = "found", f"score {float(d.score):.2f}", ("detection", d.R, d.t)
        elif not any(is_near(*p) for p in modes):
            best = _nearest([("mode",) + p for p in modes], g, syms)
            placed = any(_gaps(*p, g["R"], g["t"], syms)[0].min() < near_mm for p in modes)
            detail = f"{len(modes)} modes of the object, none near" if modes else "no mode of the object"
            stage, detail = "no_mode", detail + ("; one at the right place, turned" if placed else "")
        elif not right:
            stage, detail = "ranking", f"{len(hyps)} of its modes verified, none of the near ones"
            best = _nearest([("mode",) + p for p in modes if is_near(*p)], g, syms)
        else:
            errs = [err_fn(h["R"], h["t"], g["R"], g["t"], points[oid]) for h in right]
            ok = [h for h, e in zip(right, errs) if e < km * diameters[oid]]
            acc = [h for h in right if h["accepted"]]
            if not acc:
                stage = "refused"
                if ok:
                    h = max(ok, key=lambda h: h["score"])
                    detail = f"right pose refused: score {h['score']:.2f}, visible {h.get('visible', float('nan')):.2f}"
                else:
                    h = right[int(np.argmin(errs))]
                    detail = f"ICP moved it off: ADD {min(errs):.1f} mm >= {km * diameters[oid]:.1f}"
            else:
                stage = "wrong_pose"
                h = max(acc, key=lambda h: h["score"])
                e = err_fn(h["R"], h["t"], g["R"], g["t"], points[oid])
                detail = (f"accepted, but ICP moved it off: ADD {e:.1f} mm" if e >= km * diameters[oid]
                          else f"right pose accepted (score {h['score']:.2f}), lost to another detection")
            best = ("hypothesis", h["R"], h["t"])
        rows.append({"index": j, "obj_id": oid, "visib_fract": vis, "stage": stage, "detail": detail, "placed": placed,
                     "nearest": None if best is None else _describe(best, g, syms)})
    return rows


def _nearest(cands: list, g: dict, syms):
    """The candidate (kind, R, t) nearest the truth (by the larger of the gaps over their thresholds), or None."""
    if not cands:
        return None
    gaps = [pose_gap(R, t, g["R"], g["t"], syms) for _, R, t in cands]
    return cands[int(np.argmin([max(a / NEAR_MM, b / NEAR_DEG) for a, b in gaps]))]


def _describe(best, g: dict, syms) -> dict:
    kind, R, t = best
    dt, da = pose_gap(R, t, g["R"], g["t"], syms)
    return {"kind": kind, "R": np.asarray(R, np.float64), "t": np.asarray(t, np.float64).reshape(3),
            "gap_mm": dt, "gap_deg": da}


def tally(rows: list[dict], names: dict | None = None) -> dict:
    """{'per_object': {obj_id: {'name', 'instances', stage: count, ..., 'no_mode_placed', 'recall'}},
    'total': {...}} of :func:`classify` rows of many frames; recall = found / instances;
    no_mode_placed: the no_mode instances with a mode of the object within ``near_mm`` of the truth's
    place but turned (the views or the descriptor's rotation lost them, not the place)."""
    per: dict = {}
    for r in rows:
        p = per.setdefault(int(r["obj_id"]), dict({"name": str((names or {}).get(int(r["obj_id"]), r["obj_id"])),
                                                   "instances": 0}, **{s: 0 for s in STAGES}, no_mode_placed=0))
        p["instances"] += 1
        p[r["stage"]] += 1
        p["no_mode_placed"] += int(r["stage"] == "no_mode" and bool(r.get("placed")))
    tot = dict({"name": "all", "instances": 0}, **{s: 0 for s in STAGES}, no_mode_placed=0)
    for p in per.values():
        for k in ["instances", *STAGES, "no_mode_placed"]:
            tot[k] += p[k]
    for p in [*per.values(), tot]:
        p["recall"] = p["found"] / max(p["instances"], 1)
    return {"per_object": dict(sorted(per.items())), "total": tot}


def markdown(tab: dict) -> str:
    """The :func:`tally` as a Markdown table: one row per object, then the totals; the no_mode
    column as ``N (P)``, P of them with a mode at the right place but turned."""
    head = ["object", "instances", *[s + " (placed)" if s == "no_mode" else s for s in STAGES], "recall"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for oid, p in [*tab["per_object"].items(), ("", tab["total"])]:
        name = f"{p['name']} ({oid})" if oid != "" else "**all**"
        cells = [f"{p[s]} ({p['no_mode_placed']})" if s == "no_mode" else str(p[s]) for s in STAGES]
        lines.append("| " + " | ".join([name, str(p["instances"]), *cells, f"{p['recall']:.3f}"]) + " |")
    return "\n".join(lines) + "\n"


SIZE_EDGES = (60.0, 80.0, 100.0, 130.0, 170.0)   # px: the bins of :func:`by_size`


def by_size(rows: list[dict], edges=SIZE_EDGES) -> list[dict]:
    """Recall by how large the object appears: rows of :func:`classify` with ``size_px`` (the
    object's diameter in pixels at its true depth, ``diameter * fx / t_z``) binned at ``edges``
    (px, ascending; below the first, between each two, above the last). One dict a bin:
    {'lo', 'hi' (None: open), 'instances', stage: count, ..., 'recall'}; empty bins included."""
    lo = [0.0, *map(float, edges)]
    hi = [*map(float, edges), None]
    out = [dict({"lo": a, "hi": b, "instances": 0}, **{s: 0 for s in STAGES}) for a, b in zip(lo, hi)]
    for r in rows:
        i = int(np.searchsorted(np.asarray(edges, float), float(r["size_px"]), side="right"))
        out[i]["instances"] += 1
        out[i][r["stage"]] += 1
    for b in out:
        b["recall"] = b["found"] / b["instances"] if b["instances"] else float("nan")
    return out


def size_markdown(bins: list[dict]) -> str:
    """:func:`by_size` as a Markdown table, one row a bin."""
    lines = ["| apparent diameter (px) | instances | " + " | ".join(STAGES) + " | recall |",
             "|" + "---|" * (len(STAGES) + 3)]
    for b in bins:
        span = (f">= {b['lo']:g}" if b["hi"] is None else f"< {b['hi']:g}" if b["lo"] == 0
                else f"{b['lo']:g}-{b['hi']:g}")
        rec = "-" if not b["instances"] else f"{b['recall']:.3f}"
        lines.append(f"| {span} | {b['instances']} | " + " | ".join(str(b[s]) for s in STAGES) + f" | {rec} |")
    return "\n".join(lines) + "\n"
