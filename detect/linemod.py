"""The classical baseline: OpenCV's LINEMOD (Hinterstoisser et al., ACCV 2012)
on the views our codebook is built from, its matches turned into poses and passed through our
verification, so that it differs from our detector only in how the hypotheses are made.

    from detect import linemod
    model = linemod.train({1: "views/obj_000001", 5: "views/obj_000005"})   # LinemodModel
    model.save("out/lm"); model = linemod.load("out/lm")
    found = linemod.detect_linemod(rgb, depth, K, model, objects=[5])        # list[pipeline.Detection]

Templates, their training and the model on disk: :mod:`detect.linemod_templates`, whose public
names (:func:`train`, :func:`load`, :func:`trained`, :class:`LinemodModel` ...) are re-exported here.

A match (x, y, template, similarity in percent) becomes a pose (:func:`hypotheses`): the template's
object centre lies at a known offset from its top left corner; its planar depth is that of a
cluster (within ``depth_tol_mm``) of the scene depth under the template's mask samples, each
moved by that sample's depth offset from the centre: the nearest cluster holding ``front_share``
as many samples as the densest (a template half on the object, half on the table behind, placed
it in the table, where the check cannot refuse it); the template's rotation is then turned by
the smallest rotation taking the optical axis onto the centre's viewing ray (the template looked
along the axis: the same correction as our votes', :mod:`detect.voting`). Matches at or above
``linemod.threshold`` (80 %, as the paper ran it) are taken by similarity, per object as many as
our detector's vote filtering gives it modes (:func:`detect.hypotheses.candidates`); one within
``nms_fraction`` of the diameter of a taken one is taken only if its rotation is ``distinct_deg``
from theirs (and, with ``per_place``, while fewer than that many are there). Then
:func:`detect.hypotheses.choose` and :func:`detect.hypotheses.verify`, with our detector's values
(``hypotheses``, ``verification``, ``nms_fraction`` ...): ICP, the depth and normal check,
acceptance, duplicate suppression. A detection's ``support`` is its similarity / 100.
"""
from __future__ import annotations

import time

import numpy as np

from gen.conf import merge
from gen.errors import InputError
from gen.rotations import angle_deg

from . import hypotheses as decide, pipeline, verification
from .filtering import Mode
from .linemod_templates import (FORMAT, PIN, TRAIN_DEFAULTS, LinemodModel, check_views,  # noqa: F401
                                load, resolve_train, train, trained)
from .voting import ray_rotations

# the public API: the detection (defined here) and the templates' (re-exported from detect.linemod_templates)
__all__ = ["DEFAULTS", "SHARED", "resolve", "match", "place_in_depth", "hypotheses", "LinemodDetector", "run",
           "detect_linemod", "train", "load", "trained", "check_views", "resolve_train", "LinemodModel",
           "TRAIN_DEFAULTS", "FORMAT", "PIN"]

# what the baseline shares with our detector: the same keys, defaults and presets (detect.pipeline)
SHARED = ("hypotheses", "round_robin", "hypotheses_per_target", "best_per_target", "verification", "nms_fraction",
          "max_detections", "max_per_object")
DEFAULTS = {**{k: pipeline.DEFAULTS[k] for k in SHARED}, "linemod": {
    "threshold": 80.0,         # LINEMOD similarity, percent: matches below it are dropped (the paper: 80)
    "max_candidates": None,    # hypotheses per object before choosing (None: as detect.hypotheses.candidates)
    "per_place": None,         # rotations kept at one place (None: any number; LINEMOD's ranking of them is weak)
    "distinct_deg": 20.0,      # ... at least this far apart
    "depth_tol_mm": 10.0,      # the depth cluster's half width
    "front_share": 0.5,        # the nearest cluster with this share of the densest one's samples (1: the densest)
    "min_depth_samples": 8,    # a match with fewer depth samples in its cluster makes no hypothesis
    "chunk": 256,              # matches placed in depth at a time
}}


def resolve(preset: str = "default", **overrides) -> dict:
    """DEFAULTS, then the shared keys of our detector's preset (:data:`detect.pipeline.PRESETS`), then overrides."""
    from .checks import check_conf

    shared = {k: v for k, v in pipeline.PRESETS[pipeline.preset_name(preset)].items() if k in SHARED}
    # the settings shared with our detector are checked by its rules (detect.checks.RULES)
    return check_conf(merge(merge(DEFAULTS, shared, "detect linemod"), overrides, "detect linemod"), "detect linemod")



def _padded(img: np.ndarray, mult: int) -> np.ndarray:
    h, w = img.shape[:2]
    return np.pad(img, [(0, -h % mult), (0, -w % mult)] + [(0, 0)] * (img.ndim - 2))


def match(model: LinemodModel, rgb, depth, objects, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """LINEMOD's matches at or above the threshold: (n, 4) float64 (x, y, template id, similarity %)
    and (n,) int obj_ids, best first. The images are zero-padded to what its pyramid needs."""
    T = [int(t) * 2 ** i for i, t in enumerate(model.conf["pyramid_T"])]
    mult = int(np.lcm.reduce(T))
    z16 = np.clip(np.rint(depth), 0, 65535).astype(np.uint16)
    ids = {model.objects[o]["class_id"]: o for o in objects}
    found, _ = model.detector.match([_padded(rgb, mult), _padded(z16, mult)], float(threshold), list(ids))
    arr = np.array([(m.x, m.y, m.template_id, m.similarity) for m in found], np.float64).reshape(-1, 4)
    return arr, np.array([ids[m.class_id] for m in found], np.int64)


def place_in_depth(r: dict, m: np.ndarray, depth: np.ndarray, K: np.ndarray, tol: float, least: int,
                   share: float = 0.5):
    """Matches m (n, 4) of one object -> (centres (n, 3) mm camera frame, rotations (n, 3, 3)); a
    centre is NaN where fewer than ``least`` depth samples agree (module docstring)."""
    h, w = depth.shape
    tid = m[:, 2].astype(np.int64)
    smp = r["samples"][tid].astype(np.float64)
    px = np.rint(m[:, :1] + smp[..., 0])
    py = np.rint(m[:, 1:2] + smp[..., 1])
    ok = np.isfinite(px) & (px >= 0) & (px < w) & (py >= 0) & (py < h)
    z = np.where(ok, depth[np.where(ok, py, 0).astype(np.int64), np.where(ok, px, 0).astype(np.int64)], 0)
    cand = np.where(ok & (z > 0), z + smp[..., 2], np.nan)
    with np.errstate(invalid="ignore"):
        near = np.abs(cand[:, :, None] - cand[:, None, :]) <= tol          # NaN is near nothing
        cnt = near.sum(2)
        # the nearest cluster holding at least ``share`` as many samples as the densest: the object is in
        # front of what lies around it (a template spilling onto the table behind placed it in the table)
        front = np.where(cnt >= share * cnt.max(1, keepdims=True), np.nan_to_num(cand, nan=np.inf), np.inf)
        best = np.argmin(front, 1)
        inl = near[np.arange(len(m)), best]
    cnt = inl.sum(1)
    Z = np.array([np.median(c[i]) if n >= least else np.nan for c, i, n in zip(cand, inl, cnt)]).reshape(-1)
    uv = m[:, :2] + r["offset"][tid]
    ray = np.stack([(uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1], np.ones(len(m))], 1)
    C = ray_rotations(np.tile([0.0, 0.0, 1.0], (len(m), 1)), ray)
    return ray * Z[:, None], C @ r["R"][tid]


def hypotheses(model: LinemodModel, arr, obj_ids, depth, K, objects, per_object: int, c: dict) -> tuple[list, list]:
    """The matches as :class:`detect.filtering.Mode` (support: similarity / 100; votes: none), per
    object at most ``per_object``, best first, and per mode its (template id, x, y)."""
    L = c["linemod"]
    modes, where = [], []
    for o in objects:
        r = model.objects[o]
        mine = np.flatnonzero(obj_ids == o)
        reach = c["nms_fraction"] * model.surface(o).diameter
        places: list = []               # [(centre, [rotations])]
        taken = 0
        for lo in range(0, len(mine), int(L["chunk"])):
            part = arr[mine[lo: lo + int(L["chunk"])]]
            P, R = place_in_depth(r, part, depth, K, float(L["depth_tol_mm"]), int(L["min_depth_samples"]),
                                  float(L["front_share"]))
            for j in np.flatnonzero(np.isfinite(P).all(1)):
                pl = next((p for p in places if np.linalg.norm(p[0] - P[j]) < reach), None)
                if pl is None:
                    places.append((P[j], [R[j]]))
                elif (L["per_place"] is None or len(pl[1]) < int(L["per_place"])) and all(
                        angle_deg(q, R[j]) > L["distinct_deg"] for q in pl[1]):
                    pl[1].append(R[j])
                else:
                    continue
                modes.append(Mode(o, P[j], R[j], float(part[j, 3]) / 100, np.zeros(0, np.int64), float(part[j, 3])))
                where.append((int(part[j, 2]), int(part[j, 0]), int(part[j, 1])))
                taken += 1
                if taken >= per_object:
                    break
            if taken >= per_object:
                break
    order = sorted(range(len(modes)), key=lambda i: -modes[i].support)
    return [modes[i] for i in order], [where[i] for i in order]


class LinemodDetector:
    """A :class:`LinemodModel` and the resolved conf, called like :class:`detect.pipeline.Detector`."""

    def __init__(self, model: LinemodModel, conf: dict | None = None, preset: str = "default"):
        self.lm = model
        self.conf = resolve(preset, **(conf or {}))

    def model(self, oid: int):
        return self.lm.surface(oid)

    def __call__(self, rgb, depth, K, objects=None, info: dict | None = None) -> list:
        return run(self, rgb, depth, K, objects, info)


def run(det: LinemodDetector, rgb, depth, K, objects=None, info: dict | None = None) -> list:
    """One frame: LINEMOD's matches -> poses -> our verification (module docstring). ``info``, if
    given, receives 'timings' (ms: matching, pose, verification, total), 'matches' (n, 5): x, y,
    template id, similarity, obj_id, 'modes' (the hypotheses) and 'hypotheses' (every verified pose
    with its check, its 'template' id and match 'xy')."""
    c, lm = det.conf, det.lm
    rgb, depth, K = pipeline.check_frame(rgb, depth, K)
    if objects is not None:
        objects = sorted({int(o) for o in objects})
        unknown = [o for o in objects if o not in lm.objects]
        if unknown:
            raise InputError(f"objects {unknown} are not in the LINEMOD model (it holds {sorted(lm.objects)})")
    looked = objects or sorted(lm.objects)
    tm = {}
    t0 = time.perf_counter()
    arr, oids = match(lm, rgb, depth, looked, c["linemod"]["threshold"])
    tm["matching"] = 1000 * (time.perf_counter() - t0)
    t0 = time.perf_counter()
    per = decide.candidates(dict(c, filtering={"max_candidates": c["linemod"]["max_candidates"]}), len(looked),
                            bool(objects))
    modes, where = hypotheses(lm, arr, oids, depth, K, looked, per, c)
    tm["pose"] = 1000 * (time.perf_counter() - t0)
    t0 = time.perf_counter()
    frame = verification.prepare_frame(depth, K)
    chosen = decide.choose(modes, objects, c)
    index = {id(m): w for m, w in zip(modes, where)}
    starts = [m.centroid - m.R @ lm.objects[m.obj_id]["centre"] for m in chosen]
    found, hyps = decide.verify(det.model, chosen, starts, frame, objects, c)
    for h, m in zip(hyps, chosen):
        h["template"], h["xy"] = index[id(m)][0], list(index[id(m)][1:])
    tm["verification"] = 1000 * (time.perf_counter() - t0)
    tm["total"] = sum(tm.values())
    if info is not None:
        info.update(timings=tm, matches=np.concatenate([arr, oids[:, None]], 1), modes=modes, hypotheses=hyps)
    return found


def detect_linemod(rgb, depth, K, model: LinemodModel, objects=None, info: dict | None = None,
                   preset: str = "default", **conf) -> list:
    """One frame through a fresh :class:`LinemodDetector` (for many frames make one and call it)."""
    return LinemodDetector(model, conf, preset)(rgb, depth, K, objects, info)
