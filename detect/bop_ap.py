"""BOP 2024 6D detection: average precision (AP) of MSSD and MSPD over a results CSV.

The 6D detection task of the BOP Challenge 2023/2024 gives no targets: the method reports every
instance it finds, any number of each object, with a score. Written from the bop_toolkit's
``scripts/eval_bop24_pose.py`` (with what it runs: ``eval_calc_errors.py`` and
``eval_calc_scores.py`` in their ``eval_mode=detection``, ``bop_toolkit_lib/pose_matching.py``
``match_poses``, ``score.py`` ``calc_pose_detection_scores`` and ``calc_ap``, ``inout.py``
``load_bop_results``; read at the toolkit's commit cea62d6, not copied):

* Estimates: per image, the 100 of highest score (ties: file order); the rest are dropped.
* Errors: each estimate against every ground-truth instance of its object in its image, whatever
  the instance's visibility: MSSD / diameter (infinite where the bounding spheres do not
  overlap) and MSPD * 640 / image width (:mod:`detect.bop_metrics`). No VSD.
  An estimate of an object that has no ground-truth instance in its image is not scored at all,
  neither a true nor a false positive: the toolkit computes errors only for the objects
  annotated in each image. The report counts these as ``unscored``.
* Thresholds: MSSD 0.05, 0.10, ..., 0.50 of the diameter; MSPD 5, 10, ..., 50 px.
* Matching, per error, threshold, image and object: the estimates best score first, each takes the
  not yet taken instance (of any visibility) of least error strictly below the threshold.
* Per object and threshold: an estimate that took an instance with visib_fract >= 0.1 is a true
  positive; one that took a less visible instance is ignored (neither true nor false positive);
  one that took none is a false positive. The ground truth: the instances with visib_fract >= 0.1
  (a less visible one missed is not a miss). All the object's scored estimates over all images,
  sorted by score (ties: image order, then score order within the image), give precision
  tp / (tp + fp) and recall tp / instances after each one.
* AP of one precision / recall curve, COCO style: the mean over the 101 recall levels
  r = 0, 0.01, ..., 1 of the highest precision at a recall >= r (0 where the curve never reaches
  r). No estimate: AP 0.
* AP_MSSD: the mean over the objects with at least one instance of visib_fract >= 0.1 of the
  object's mean AP over the 10 MSSD thresholds; AP_MSPD alike; AP = (AP_MSSD + AP_MSPD) / 2 (the
  toolkit's ``bop24_mAP``). Objects without such an instance are left out, their estimates too.

Conventions: mm; ``x_cam = R @ x_model + t``; result rows as :func:`detect.eval.read_results`.
"""
from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from gen.errors import FormatError, InputError

from . import bop_metrics as bm

MAX_PER_IMAGE = 100                                  # estimates kept per image (xyzibd: 200 in the toolkit)
MSSD_THRESHOLDS = bm.MSSD_THRESHOLDS                 # fractions of the diameter (as BOP 2019)
MSPD_THRESHOLDS = bm.MSPD_THRESHOLDS                 # px at an image width of 640
RECALL_LEVELS = np.linspace(0.0, 1.0, 101)           # COCO's 101 recall levels
TP, FP, IGNORED = 1, 0, -1                           # what an estimate is at one threshold


def top_per_image(rows: list[dict], n: int = MAX_PER_IMAGE) -> list[dict]:
    """The rows of each (scene_id, im_id) with the ``n`` highest scores (ties: file order), in that
    order, images in the order they first appear."""
    by: dict = {}
    for r in rows:
        by.setdefault((r["scene_id"], r["im_id"]), []).append(r)
    return [r for v in by.values() for r in sorted(v, key=lambda r: -r["score"])[:n]]


def match(errors: np.ndarray, thresholds) -> np.ndarray:
    """(n_est, S) int64: per estimate and threshold the index of the instance it takes, -1 for none.
    errors (n_est, n_gt) float, one image and object, the estimates best score first; thresholds
    (S,). Each estimate takes the not yet taken instance of least error strictly below the
    threshold (the first such on ties); NaN and inf take nothing."""
    errors = np.asarray(errors, np.float64)
    th = np.asarray(thresholds, np.float64)
    n_est, n_gt = errors.shape
    out = np.full((n_est, len(th)), -1, np.int64)
    taken = np.zeros((len(th), n_gt), bool)
    cols = np.arange(len(th))
    for i in range(n_est if n_gt else 0):
        ok = (errors[i][None, :] < th[:, None]) & ~taken                 # (S, n_gt)
        best = np.argmin(np.where(ok, errors[i][None, :], np.inf), axis=1)
        hit = ok[cols, best]
        out[i, hit] = best[hit]
        taken[cols[hit], best[hit]] = True
    return out


def status(taken: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """(n_est, S) int8 TP / FP / IGNORED of :func:`match`'s ``taken`` (n_est, S) given ``visible``
    (n_gt,) bool: the instances with visib_fract >= the minimum."""
    vis = np.append(np.asarray(visible, bool), False)                    # index -1: took nothing
    out = np.where(taken < 0, FP, np.where(vis[taken], TP, IGNORED))
    return out.astype(np.int8)


def precision_recall(scores, kinds, instances: int) -> tuple[np.ndarray, np.ndarray]:
    """(recall (m,), precision (m,)) float64 after each of the m estimates that are not IGNORED,
    sorted by descending score (ties: the order given). scores (n,) float; kinds (n,) TP / FP /
    IGNORED; instances: the number of ground-truth instances (> 0)."""
    scores, kinds = np.asarray(scores, np.float64), np.asarray(kinds)
    keep = kinds != IGNORED
    order = np.argsort(-scores[keep], kind="stable")
    tp = np.cumsum(kinds[keep][order] == TP)
    fp = np.cumsum(kinds[keep][order] == FP)
    return tp / float(instances), tp / np.maximum(tp + fp, 1)


def average_precision(recall, precision) -> float:
    """COCO's 101-point AP of a precision / recall curve: recall (m,), precision (m,) float, in any
    order; the points (0, 0) and (1, 0) are added (so no point at all gives 0)."""
    rec = np.concatenate(([0.0], np.asarray(recall, np.float64), [1.0]))
    pre = np.concatenate(([0.0], np.asarray(precision, np.float64), [0.0]))
    order = np.argsort(rec, kind="stable")
    rec, pre = rec[order], pre[order]
    best_after = np.maximum.accumulate(pre[::-1])[::-1]                 # highest precision at recall >= rec[i]
    return float(np.mean(best_after[np.searchsorted(rec, RECALL_LEVELS, side="left")]))


def image_width(scene, im: int) -> int:
    """Width in px of frame ``im`` of a BOP scene (:class:`gen.formats.bopscene.BopScene`), from the
    header of its depth PNG (else its RGB PNG); InputError / FormatError naming the file."""
    p = scene.path("depth", im)
    p = p if p.is_file() else scene.path("rgb", im)
    try:
        head = Path(p).open("rb").read(24)
    except OSError as exc:
        raise InputError(f"{p}: cannot read it ({exc.strerror}); MSPD is scaled by the image width, read from "
                         f"the frame's depth or RGB PNG") from None
    if len(head) < 24 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        raise FormatError(f"{p}: not a PNG file (no PNG signature and IHDR header); expected the frame's image")
    return struct.unpack(">I", head[16:20])[0]


def evaluate(rows: list[dict], gt: dict, scenes: dict, models: dict, min_visib: float = 0.1) -> dict:
    """The BOP 2024 6D detection scores (module docstring) of result rows on the frames of ``gt``.

    rows: :func:`detect.eval.read_results`; gt {(scene_id, im_id): [{'obj_id', 'R', 't',
    'visib_fract'}]}: the frames scored (rows of other frames are not read); scenes {scene_id:
    BopScene} (the frames' K and width); models {obj_id: :func:`detect.bop_score.load_models`
    entry} of every object with an instance in ``gt``. Returns {'AP', 'AP_MSSD', 'AP_MSPD',
    'objects', 'instances', 'estimates' (scored), 'unscored' (of an object absent from its image),
    'dropped' (beyond the 100 of an image), 'per_object': {obj_id str: {'instances', 'estimates',
    'AP_MSSD', 'AP_MSPD', 'AP', 'ap': {'mssd' (10,), 'mspd' (10,)}}}}."""
    kept = top_per_image([r for r in rows if (r["scene_id"], r["im_id"]) in gt])
    dropped = sum((r["scene_id"], r["im_id"]) in gt for r in rows) - len(kept)
    by: dict = {}
    for r in kept:
        by.setdefault((r["scene_id"], r["im_id"]), {}).setdefault(r["obj_id"], []).append(r)
    acc: dict = {}
    unscored = 0
    for frame, insts in sorted(gt.items()):
        ests = by.get(frame, {})
        present = list(dict.fromkeys(i["obj_id"] for i in insts))        # the toolkit's order: first instance first
        unscored += sum(len(v) for o, v in ests.items() if o not in present)
        for oid in present:
            gidx = [j for j, i in enumerate(insts) if i["obj_id"] == oid]
            vis = np.array([insts[j]["visib_fract"] >= min_visib for j in gidx])
            a = acc.setdefault(oid, {"n": 0, "scores": [], "mssd": [], "mspd": []})
            a["n"] += int(vis.sum())
            es = ests.get(oid, [])
            if not es:
                continue
            if oid not in models:
                raise InputError(f"object {oid}: no model given; AP needs the mesh of every object with ground truth")
            sc = scenes[frame[0]]
            if frame[1] not in sc.camera:
                raise InputError(f"{sc.dir / 'scene_camera.json'}: image {frame[1]} is missing; MSPD needs its K")
            m = models[oid]
            e_mssd, e_mspd = bm.normalised_errors(es, [insts[j] for j in gidx], m["vertices"], m["syms"],
                                                  m["diameter"], sc.camera[frame[1]]["K"], image_width(sc, frame[1]))
            a["scores"] += [r["score"] for r in es]
            a["mssd"].append(status(match(e_mssd, MSSD_THRESHOLDS), vis))
            a["mspd"].append(status(match(e_mspd, MSPD_THRESHOLDS), vis))
    per: dict = {}
    for oid, a in sorted(acc.items()):
        if a["n"] == 0:
            continue
        ap = {}
        for k, th in (("mssd", MSSD_THRESHOLDS), ("mspd", MSPD_THRESHOLDS)):
            kinds = np.concatenate(a[k]) if a[k] else np.zeros((0, len(th)), np.int8)
            ap[k] = [average_precision(*precision_recall(a["scores"], kinds[:, s], a["n"])) for s in range(len(th))]
        m, p = float(np.mean(ap["mssd"])), float(np.mean(ap["mspd"]))
        per[str(oid)] = {"instances": a["n"], "estimates": len(a["scores"]), "AP_MSSD": m, "AP_MSPD": p,
                         "AP": (m + p) / 2, "ap": {k: np.round(v, 6).tolist() for k, v in ap.items()}}
    if not per:
        raise InputError(f"no ground-truth instance with visib_fract >= {min_visib:g} in the {len(gt)} frames "
                         f"scored; AP has nothing to find")
    m = float(np.mean([p["AP_MSSD"] for p in per.values()]))
    p = float(np.mean([p["AP_MSPD"] for p in per.values()]))
    return {"AP": (m + p) / 2, "AP_MSSD": m, "AP_MSPD": p, "objects": len(per),
            "instances": sum(q["instances"] for q in per.values()),
            "estimates": sum(q["estimates"] for q in per.values()), "unscored": unscored, "dropped": dropped,
            "per_object": per}
