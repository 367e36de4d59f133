"""BOP 2019 average recall (AR) of a results CSV: targets, matching and the VSD / MSSD / MSPD recalls (and AP).

The procedure of the BOP Challenge 2019/2020 (Hodan et al., ECCV 2018 and ECCVW 2020; checked
against the bop_toolkit's ``scripts/eval_bop19_pose.py``, ``eval_calc_errors.py``,
``eval_calc_scores.py``, ``bop_toolkit_lib/pose_matching.py`` and ``score.py``):

* Targets: per image and object an instance count n (``test_targets_bop19.json``, else the number
  of ground-truth instances of the object with visib_fract >= 0.1). The n most visible instances
  of the object are the image's valid ground truth for it; the others neither count nor match.
* Per image and target object the n estimates of highest score (ties: file order) are taken; each
  one's error is computed against every ground-truth instance of its object (:mod:`detect.bop_metrics`).
* For each error function and threshold (and, for VSD, each tau) the estimates are matched
  greedily, best score first, each to the unmatched valid instance of the lowest error below the
  threshold (strictly). Recall = matched instances / valid instances, over the whole dataset.
* AR_VSD = mean recall over the 10 taus x 10 thresholds, AR_MSSD and AR_MSPD over their 10
  thresholds, AR = (AR_VSD + AR_MSSD + AR_MSPD) / 3. Per object: the same over its instances.

Beside AR the report gives the BOP 2024 6D detection AP of the same rows (:mod:`detect.bop_ap`):
every estimate, not the top n of a target; the score of a run where nothing is named.

Shortcuts of the bop_toolkit kept (they save work and change no decision of note): MSSD is
infinite where the bounding spheres at the two poses do not overlap, VSD 1 where their image
discs do not. Models: ``<root>/models_eval`` where it exists (the BOP evaluation meshes, as the
bop_toolkit uses), else ``<root>/models``; MSSD and MSPD use all the mesh's vertices.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from gen.errors import FormatError, InputError

from . import bop_ap
from . import bop_metrics as bm

MIN_VISIB = 0.1


def read_targets(path) -> dict:
    """A BOP 2019 targets file (a JSON list of {'im_id', 'inst_count', 'obj_id', 'scene_id'}):
    {(scene_id, im_id): {obj_id: inst_count}}. FormatError naming the file and the entry."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        raise InputError(f"{path}: cannot read the targets ({exc.strerror})") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FormatError(f"{path}: not valid JSON ({exc}); expected a BOP 2019 targets list") from None
    if not isinstance(data, list):
        raise FormatError(f"{path}: expected a JSON list of {{im_id, inst_count, obj_id, scene_id}} (as "
                          f"test_targets_bop19.json), got {type(data).__name__}")
    out: dict = {}
    for j, e in enumerate(data):
        keys = ("scene_id", "im_id", "obj_id", "inst_count")
        if not isinstance(e, dict) or not all(isinstance(e.get(k), int) and not isinstance(e.get(k), bool)
                                              and e[k] >= 0 for k in keys):
            raise FormatError(f"{path}: entry {j} ({json.dumps(e)[:80]}): expected integers >= 0 for "
                              f"{', '.join(keys)}")
        frame = out.setdefault((e["scene_id"], e["im_id"]), {})
        if e["obj_id"] in frame:
            raise FormatError(f"{path}: entry {j}: scene {e['scene_id']} image {e['im_id']} object {e['obj_id']} "
                              f"is listed twice; give each image and object once")
        frame[e["obj_id"]] = e["inst_count"]
    return out


def load_dataset(dataset, run: dict | None = None) -> dict:
    """What the BOP protocol reads of a dataset: {'root', 'models_dir', 'info' (models_info),
    'scenes' {scene_id: BopScene}, 'gt' {(scene_id, im_id): [{'obj_id', 'R', 't', 'visib_fract'}]}}.
    Meshes are read later, for the objects with targets only (:func:`load_models`). The scenes: those
    of ``run``'s split (:func:`detect.evalframes.dataset_scenes`; two scenes of one id are refused)."""
    from gen.formats import bop
    from gen.formats.bopscene import BopScene

    from .evalframes import dataset_scenes

    dataset = Path(dataset).absolute()   # (a linked scene folder: its root is above the link)
    root = next((p for p in [dataset, *dataset.parents] if (p / "models" / "models_info.json").is_file()
                 or (p / "models_eval" / "models_info.json").is_file()), None)
    if root is None:
        raise InputError(f"{dataset}: no models/models_info.json (or models_eval/models_info.json) at or above it; "
                         f"the BOP protocol needs each object's diameter and symmetries from it, and its meshes")
    mdir = root / ("models_eval" if (root / "models_eval" / "models_info.json").is_file() else "models")
    gt, scenes = {}, {}
    for sid, s in sorted(dataset_scenes(dataset, run).items()):
        sc = scenes[sid] = BopScene(s)
        gi_path = s / "scene_gt_info.json"
        if sc.gt and not gi_path.is_file():
            raise InputError(f"{gi_path}: missing; the BOP protocol needs each instance's visib_fract "
                             f"(bop_toolkit calc_gt_info, or gen's scene writer, makes it)")
        gi = bop.read_scene_gt_info(gi_path) if sc.gt else {}
        for im, insts in sc.gt.items():
            vis = gi.get(im, [])
            if len(vis) != len(insts) or any("visib_fract" not in v for v in vis):
                raise FormatError(f"{gi_path}: image {im} has {len(vis)} entries with visib_fract for its "
                                  f"{len(insts)} ground-truth instances; write scene_gt_info.json again")
            gt[(sid, im)] = [{**e, "visib_fract": float(v["visib_fract"])} for e, v in zip(insts, vis)]
    return {"root": root, "models_dir": mdir, "info": bop.read_models_info(mdir / "models_info.json"),
            "scenes": scenes, "gt": gt}


def load_models(ds: dict, obj_ids) -> dict:
    """{obj_id: {'vertices' (V, 3) float64 mm, 'faces' (F, 3) int64, 'diameter' mm, 'syms' list of
    (R, t)}} of the objects ``obj_ids``; InputError naming a missing mesh or models_info entry."""
    from gen.formats.ply import read_ply

    out = {}
    for oid in sorted(obj_ids):
        ply = ds["models_dir"] / f"obj_{oid:06d}.ply"
        if oid not in ds["info"] or not ply.is_file():
            raise InputError(f"object {oid}: no mesh {ply} or no entry in {ds['models_dir'] / 'models_info.json'}; "
                             f"the BOP protocol needs both for every object with targets")
        m = read_ply(ply)
        if not len(m["faces"]):
            raise InputError(f"{ply}: the mesh has no faces; VSD renders it, so give the object's triangle mesh")
        out[oid] = {"vertices": m["vertices"].astype(np.float64), "faces": m["faces"],
                    "diameter": float(ds["info"][oid]["diameter"]),
                    "syms": bm.symmetry_transformations(ds["info"][oid], bm.MAX_SYM_DISC_STEP,
                                                        f"{ds['models_dir'] / 'models_info.json'}: object {oid}")}
    return out


def default_targets(gt: dict, min_visib: float = MIN_VISIB) -> dict:
    """{(scene_id, im_id): {obj_id: number of its instances with visib_fract >= min_visib}} (the
    rule ``test_targets_bop19.json`` was made by), frames and objects with none left out."""
    out: dict = {}
    for frame, insts in gt.items():
        for i in insts:
            if i["visib_fract"] >= min_visib:
                out.setdefault(frame, {}).setdefault(i["obj_id"], 0)
                out[frame][i["obj_id"]] += 1
    return out


def valid_mask(insts: list, counts: dict) -> np.ndarray:
    """(len(insts),) bool: per target object of ``counts`` {obj_id: n}, its n most visible instances
    (ties: lower index first), as the bop_toolkit's scene_gt_valid."""
    valid = np.zeros(len(insts), bool)
    vis = np.array([i["visib_fract"] for i in insts], np.float64)
    left = dict(counts)
    for j in np.argsort(-vis, kind="stable"):
        oid = insts[j]["obj_id"]
        if left.get(oid, 0) > 0:
            valid[j] = True
            left[oid] -= 1
    return valid


def greedy_tp(errors: np.ndarray, thresholds: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """True positives (S,) int of one image and object, for S settings at once. errors (n_est, n_gt, S)
    float (or (n_est, n_gt, 1): one error for every setting), the estimates best score first;
    thresholds (S,); valid (n_gt,) bool. Each estimate takes the unmatched valid instance of least
    error below the threshold (the first such on ties)."""
    thresholds = np.asarray(thresholds, np.float64)
    n_est, n_gt, S = errors.shape[0], errors.shape[1], len(thresholds)
    errors = np.broadcast_to(errors, (n_est, n_gt, S))
    matched = np.zeros((S, n_gt), bool)
    tp = np.zeros(S, np.int64)
    for i in range(n_est):
        e = errors[i].T                                                   # (S, n_gt)
        ok = (e < thresholds[:, None]) & valid[None, :] & ~matched
        best = np.argmin(np.where(ok, e, np.inf), axis=1)
        hit = ok[np.arange(S), best]
        matched[np.flatnonzero(hit), best[hit]] = True
        tp += hit
    return tp


def _depth(sc, im: int) -> tuple[np.ndarray, np.ndarray]:
    from gen.formats.png import read_png

    p = sc.path("depth", im)
    if not p.is_file():
        raise InputError(f"{p}: missing; the BOP protocol's VSD needs the depth image of every frame with "
                         f"targets and estimates")
    raw = read_png(p)
    if raw.ndim != 2:
        raise FormatError(f"{p}: expected a single-channel depth PNG, got shape {raw.shape}")
    if im not in sc.camera:
        raise InputError(f"{sc.dir / 'scene_camera.json'}: image {im} is missing; the BOP protocol needs its K")
    cam = sc.camera[im]
    return raw.astype(np.float64) * cam["depth_scale"], cam["K"]


def _frame_errors(sc, im, insts, valid, counts, ests, models):
    """{obj_id: ([mssd (e, g), mspd (e, g), vsd (e, g, taus)], valid (g,) bool, e)} of one frame's
    target objects: e estimates (best score first, at most the object's target count) against its
    g instances, normalised as BOP thresholds them (MSSD / diameter, MSPD * 640 / image width)."""
    from gen.raster import rasterise

    out = {}
    depth = K = dist_t = ray = None
    for oid, n in sorted(counts.items()):
        gidx = [j for j, i in enumerate(insts) if i["obj_id"] == oid]
        es = sorted(ests.get(oid, []), key=lambda r: -r["score"])[:n]
        ne, ng, m = len(es), len(gidx), models[oid]
        E = [np.full((ne, ng), np.inf), np.full((ne, ng), np.inf), np.ones((ne, ng, len(bm.VSD_TAUS)))]
        if ne and ng:
            if depth is None:
                depth, K = _depth(sc, im)
                ray = bm.distance_image(np.ones(depth.shape), K)          # distance per mm of depth
                dist_t = depth * ray
            h, w = depth.shape
            poses = [(e["R"], e["t"]) for e in es] + [(insts[j]["R"], insts[j]["t"]) for j in gidx]
            fr = rasterise([(m["vertices"], m["faces"])] * len(poses), [p[0] for p in poses],
                           [p[1] for p in poses], K, (h, w))
            dist = np.zeros((len(poses), h * w))
            dist[fr.image, fr.pixel] = fr.depth
            dist = dist.reshape(-1, h, w) * ray
            E[0], E[1] = bm.normalised_errors(es, [insts[j] for j in gidx], m["vertices"], m["syms"], m["diameter"],
                                              K, w)
            for a, e in enumerate(es):
                for b, j in enumerate(gidx):
                    g = insts[j]
                    if bm.sphere_projections_overlap(e["t"], g["t"], m["diameter"]):
                        E[2][a, b] = bm.vsd_from_distances(dist_t, dist[a], dist[ne + b], bm.VSD_DELTA, bm.VSD_TAUS,
                                                           True, m["diameter"])
        out[oid] = (E, valid[gidx], ne)
    return out


def _summary(tp: dict, n: int) -> dict:
    rec = {k: (v / n if n else np.zeros_like(v, np.float64)) for k, v in tp.items()}
    ar = {f"AR_{k.upper()}": float(np.mean(v)) for k, v in rec.items()}
    return {"targets": int(n), **ar, "AR": float(np.mean(list(ar.values()))),
            "recall": {k: np.round(v, 6).tolist() for k, v in rec.items()}}


def evaluate(rows: list[dict], dataset, results=None, targets=None, min_visib: float = MIN_VISIB,
             select=None, run: dict | None = None) -> dict:
    """The BOP 2019 report of result rows (:func:`detect.eval.read_results`) on ``dataset``.

    targets: a ``test_targets_bop19.json`` path (only its image / object pairs, inst_count
    instances each), or None: every instance with visib_fract >= ``min_visib`` of the frames
    ``select(gt)`` keeps ({(scene_id, im_id): instances} -> the same, narrowed; e.g. the frames the
    run evaluated, :func:`detect.evalframes.evaluated_frames`), every frame without it. Beside AR,
    the BOP 2024 6D detection AP (:mod:`detect.bop_ap`) of every row on the same frames (those of
    the targets file, else those ``select`` keeps), all their instances. Returns {'protocol': 'bop',
    'frames', 'targets', 'estimates', 'AR_VSD', 'AR_MSSD', 'AR_MSPD', 'AR', 'AP_MSSD', 'AP_MSPD',
    'AP' (None where no instance is visible enough), 'recall': {'vsd' (taus x thresholds), 'mssd',
    'mspd'}, 'per_object': {obj_id str: the same per object (AP keys None where it has no AP)}, 'ap'
    (:func:`detect.bop_ap.evaluate`'s report, or None), 'settings', 'targets_file', 'models',
    'results'}."""
    ds = load_dataset(dataset, run)
    gt = ds["gt"]
    extra = sorted({(r["scene_id"], r["im_id"]) for r in rows} - set(gt))
    if extra:
        raise InputError(f"{results or 'results'}: {len(extra)} frames are not in {dataset}'s ground truth (first: "
                         f"scene {extra[0][0]} image {extra[0][1]}); evaluate against the dataset the results "
                         f"came from")
    if targets is not None:
        tg = read_targets(targets)
        for (s, im), objs in sorted(tg.items()):
            if (s, im) not in gt:
                raise InputError(f"{targets}: scene {s} image {im} is not in {dataset}'s ground truth (no such "
                                 f"scene folder or image in its scene_gt.json); use the targets file of this dataset")
            absent = sorted(set(objs) - {i["obj_id"] for i in gt[(s, im)]})
            if absent:
                raise InputError(f"{targets}: scene {s} image {im} has no ground-truth instance of object "
                                 f"{absent[0]}; use the targets file of this dataset")
        scored = {f: gt[f] for f in tg}
    else:
        scored = select(gt) if select is not None else gt
        tg = default_targets(scored, min_visib)
    shown = {(r["scene_id"], r["im_id"], r["obj_id"]) for r in rows}     # AP: objects with estimates where annotated
    models = load_models(ds, {o for c in tg.values() for o in c}
                         | {i["obj_id"] for f, v in scored.items() for i in v if (*f, i["obj_id"]) in shown})
    by: dict = {}
    for r in rows:
        by.setdefault((r["scene_id"], r["im_id"]), {}).setdefault(r["obj_id"], []).append(r)
    nt, nth = len(bm.VSD_TAUS), len(bm.VSD_THRESHOLDS)
    acc = {oid: {"n": 0, "vsd": np.zeros((nt, nth)), "mssd": np.zeros(len(bm.MSSD_THRESHOLDS)),
                 "mspd": np.zeros(len(bm.MSPD_THRESHOLDS))} for oid in models}
    n_est = 0
    for frame, counts in sorted(tg.items()):
        insts = gt[frame]
        valid = valid_mask(insts, counts)
        errs = _frame_errors(ds["scenes"][frame[0]], frame[1], insts, valid, counts, by.get(frame, {}), models)
        for oid, (E, v, ne) in errs.items():
            a = acc[oid]
            a["n"] += int(v.sum())
            n_est += ne
            if ne and v.any():
                a["mssd"] += greedy_tp(E[0][..., None], bm.MSSD_THRESHOLDS, v)
                a["mspd"] += greedy_tp(E[1][..., None], bm.MSPD_THRESHOLDS, v)
                a["vsd"] += greedy_tp(np.repeat(E[2], nth, axis=2), np.tile(bm.VSD_THRESHOLDS, nt), v).reshape(nt, nth)
    total = sum(a["n"] for a in acc.values())
    if total == 0:
        raise InputError(f"{dataset}: no BOP targets in the evaluated frames (no ground-truth instance with "
                         f"visib_fract >= {min_visib:g}{' in the targets file' if targets else ''}); nothing to score")
    per = {str(oid): _summary({k: a[k] for k in ("vsd", "mssd", "mspd")}, a["n"])
           for oid, a in sorted(acc.items()) if a["n"]}
    tot = _summary({k: sum(a[k] for a in acc.values()) for k in ("vsd", "mssd", "mspd")}, total)
    settings = {"vsd_delta": bm.VSD_DELTA, "vsd_taus": np.round(bm.VSD_TAUS, 6).tolist(),
                "vsd_thresholds": np.round(bm.VSD_THRESHOLDS, 6).tolist(),
                "mssd_thresholds": np.round(bm.MSSD_THRESHOLDS, 6).tolist(),
                "mspd_thresholds": bm.MSPD_THRESHOLDS.tolist(), "mspd_reference_width": 640,
                "max_sym_disc_step": bm.MAX_SYM_DISC_STEP, "min_visib": min_visib}
    settings.update(ap_mssd_thresholds=np.round(bop_ap.MSSD_THRESHOLDS, 6).tolist(),
                    ap_mspd_thresholds=bop_ap.MSPD_THRESHOLDS.tolist(), ap_recall_levels=len(bop_ap.RECALL_LEVELS),
                    ap_max_per_image=bop_ap.MAX_PER_IMAGE)
    # (a targets file may name only instances below min_visib: AR has targets, AP nothing to find)
    seen = any(i["visib_fract"] >= min_visib for v in scored.values() for i in v)
    ap = bop_ap.evaluate(rows, scored, ds["scenes"], models, min_visib) if seen else None
    for k, p in per.items():
        p.update({c: ap["per_object"][k][c] if ap and k in ap["per_object"] else None for c in _AP})
    return {"protocol": "bop", "frames": len(tg), "estimates": n_est, **tot,
            **{c: ap[c] if ap else None for c in _AP}, "per_object": per, "ap": ap, "settings": settings,
            "targets_file": str(Path(targets).resolve()) if targets else None,
            "models": str(ds["models_dir"]), "results": str(Path(results).resolve()) if results else None}


_AP = ("AP_MSSD", "AP_MSPD", "AP")
_COLS = ("AR_VSD", "AR_MSSD", "AR_MSPD", "AR") + _AP


def _rows(rep: dict):
    names = rep.get("names") or {}
    for k, p in list(rep["per_object"].items()) + [("all", rep)]:
        yield [k, names.get(k, k) if k != "all" else "", str(p["targets"])] + [
            "-" if p.get(c) is None else f"{p[c]:.3f}" for c in _COLS]


def _caption(rep: dict) -> str:
    src = "targets file" if rep["targets_file"] else f"visib_fract >= {rep['settings']['min_visib']:g}"
    miss = rep.get("missing_frames")
    return (f"BOP 2019 protocol, {rep['frames']} frames, {rep['targets']} targets ({src}), "
            f"{rep['estimates']} estimates scored, models {Path(rep['models']).name}"
            + (f", {miss} frames missing or unreadable (their targets count as missed)" if miss else "")
            + _ap_caption(rep.get("ap")))


def _ap_caption(ap: dict | None) -> str:
    if not ap:
        return ""
    return (f"; AP: BOP 2024 6D detection, {ap['instances']} instances, {ap['estimates']} estimates scored"
            + (f", {ap['unscored']} of objects absent from their frame not scored" if ap["unscored"] else "")
            + (f", {ap['dropped']} beyond {bop_ap.MAX_PER_IMAGE} a frame dropped" if ap["dropped"] else ""))


def table(rep: dict) -> str:
    """The BOP report as a terminal table: per object and all, targets, AR_VSD, AR_MSSD, AR_MSPD, AR and
    AP_MSSD, AP_MSPD, AP ('-' for an object without AP, or a report written before AP was)."""
    rows = list(_rows(rep))
    w = max([4] + [len(r[1]) for r in rows])
    lines = [_caption(rep), f"{'obj':>5s} {'name':<{w}s} {'targets':>8s} " + " ".join(f"{c:>8s}" for c in _COLS)]
    for r in rows:
        lines.append(f"{r[0]:>5s} {r[1]:<{w}s} {r[2]:>8s} " + " ".join(f"{x:>8s}" for x in r[3:]))
    return "\n".join(lines)


def markdown(rep: dict) -> str:
    """The BOP report as a Markdown table (caption line, then obj | targets | AR_VSD | ... | AR | AP_MSSD |
    AP_MSPD | AP)."""
    from gen.formats.markdown import md_table

    return _caption(rep) + "\n\n" + md_table(["obj", "name", "targets", *_COLS], list(_rows(rep)), align="---:")
