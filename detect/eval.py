"""Scoring detections against BOP ground truth: ADD, ADI, and the paper's two protocols.

* ADD (Hinterstoisser et al.): mean distance of the model's points under the estimated and the
  true pose; ADI (for symmetric objects): mean distance of each estimated point to the nearest
  true one. A pose is correct when the error is below ``km`` times the object's diameter.

Protocols (:mod:`detect.protocols` names them; the old names are accepted):

* ``single``, the LineMOD protocol: per frame and target object (the first ground-truth
  instance of each object in the frame, or ``targets``), the top-scoring detection of that
  object; success rate per object, km = 0.1.
* ``instances``, the Tejani / BOP-style instance protocol: every ground-truth instance with
  visib_fract at least ``min_visib``; each frame's detections, best first, are matched greedily
  to an unmatched instance of their object with error below km d (km = 0.15 in the paper, 0.1
  here by default); precision, recall and F1 per object and overall. Instances below
  ``min_visib`` are neither counted as misses nor allowed to make their matches false positives.
* ``bop``, the BOP 2019 protocol: average recall of VSD, MSSD and MSPD over their
  thresholds, per object and overall (:mod:`detect.bop_score`, :mod:`detect.bop_metrics`), and
  beside it the BOP 2024 6D detection average precision of MSSD and MSPD (:mod:`detect.bop_ap`).

Conventions: mm; ``x_cam = R @ x_model + t``. Results rows are BOP 2019 CSV
(``scene_id,im_id,obj_id,score,R,t,time``: R row-major, t mm; every number finite).

Which frames and which ground truth: a CSV written by ``detect run`` belongs to one split of its
run (the run's ``conf.json`` names the split and its scene folders, :mod:`detect.runfolder`); its
ground truth is that split's scenes below ``dataset`` (a dataset root with two splits holding the
same scene id is refused for a CSV from elsewhere: give the split folder), and the frames scored
are the run's frame records of that split, those it could not read (missing or unreadable images)
included: their ground truth counts as missed, and their number is the report's
``missing_frames``. Flags are checked first: km finite in (0, 1], min_visib in [0, 1], top a
positive integer, ``symmetric`` and every row's obj_id objects of the dataset's models_info.
"""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from gen.errors import ConfError, FormatError, InputError
from gen.rotations import ROTATION_TOL, is_rotation

from .datasetmodels import report_names
from .evalframes import dataset_scenes, evaluated_frames, run_of  # noqa: F401  (the frames scored; public here)
from .protocols import canonical

CAPTIONS = {"single": "single (LineMOD) protocol", "instances": "instances protocol"}   # a table's first words
COLUMNS = ("scene_id", "im_id", "obj_id", "score", "R", "t", "time")


def add_error(R_e, t_e, R_g, t_g, pts) -> float:
    """ADD in mm: pts (n, 3) model points, mm."""
    pe = pts @ np.asarray(R_e).T + np.reshape(t_e, 3)
    pg = pts @ np.asarray(R_g).T + np.reshape(t_g, 3)
    return float(np.linalg.norm(pe - pg, axis=1).mean())


def adi_error(R_e, t_e, R_g, t_g, pts) -> float:
    """ADI (ADD-S) in mm: mean distance from each estimated point to the nearest true point."""
    from scipy.spatial import cKDTree

    pe = pts @ np.asarray(R_e).T + np.reshape(t_e, 3)
    pg = pts @ np.asarray(R_g).T + np.reshape(t_g, 3)
    return float(cKDTree(pg).query(pe, k=1)[0].mean())


def read_results(path) -> list[dict]:
    """Rows of a BOP 2019 results CSV: {'scene_id', 'im_id', 'obj_id' int, 'score' float, 'R' (3, 3),
    't' (3,) mm, 'time' float}. FormatError naming the file, the line and what is wrong."""
    import io

    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as exc:
        raise InputError(f"{path}: cannot read the results ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise FormatError(f"{path}: not a text file ({exc}); expected a BOP 2019 results CSV") from None
    try:
        return _rows_of(path, csv.DictReader(io.StringIO(text, newline="")))
    except csv.Error as exc:
        raise FormatError(f"{path}: not a CSV file ({exc}); expected a BOP 2019 results CSV") from None


def _rows_of(path: Path, r: csv.DictReader) -> list[dict]:
    """The rows of :func:`read_results` from the CSV reader ``r`` of file ``path``."""
    rows = []
    missing = [c for c in COLUMNS if c not in (r.fieldnames or [])]
    if missing:
        raise FormatError(f"{path}: missing columns {missing}; expected the BOP 2019 header {','.join(COLUMNS)}")
    for n, row in enumerate(r, start=2):
        try:
            R = np.array([float(x) for x in row["R"].split()]).reshape(3, 3)
            t = np.array([float(x) for x in row["t"].split()])
            rec = {"scene_id": int(row["scene_id"]), "im_id": int(row["im_id"]), "obj_id": int(row["obj_id"]),
                   "score": float(row["score"]), "R": R, "t": t.reshape(3), "time": float(row["time"]), "line": n}
        except (ValueError, TypeError, AttributeError) as exc:
            raise FormatError(f"{path}: line {n}: not a BOP result row ({exc}); R is 9 numbers and t 3, "
                              f"separated by spaces") from None
        for col in ("R", "t", "score", "time"):
            if not np.all(np.isfinite(rec[col])):
                raise FormatError(f"{path}: line {n}: column {col}: {row[col]!r} is not finite (NaN or inf); "
                                  f"every number of a result row must be finite")
        for col in ("scene_id", "im_id"):
            if rec[col] < 0:
                raise FormatError(f"{path}: line {n}: column {col}: {rec[col]} is negative; ids are >= 0")
        if not is_rotation(R):
            raise FormatError(f"{path}: line {n}: R is not a rotation (|R R^T - I| > {ROTATION_TOL} or det <= 0)")
        rows.append(rec)
    return rows


def write_results(path, rows: list[dict]) -> Path:
    """Write BOP 2019 CSV rows (see :func:`read_results`) atomically."""
    from gen.formats.fileio import atomic_write_bytes

    lines = [",".join(COLUMNS)]
    for r in rows:
        lines.append(f"{r['scene_id']},{r['im_id']},{r['obj_id']},{r['score']:.6f},"
                     + " ".join(f"{x:.8f}" for x in np.reshape(r["R"], -1)) + ","
                     + " ".join(f"{x:.4f}" for x in np.reshape(r["t"], -1)) + f",{r['time']:.4f}")
    atomic_write_bytes(path, ("\n".join(lines) + "\n").encode())
    return Path(path)


def check_flags(km: float, min_visib: float, top) -> None:
    """ConfError naming the flag unless km is finite in (0, 1], min_visib in [0, 1] and top None or
    a positive integer."""
    import math
    if isinstance(km, bool) or not isinstance(km, (int, float)) or not math.isfinite(km) or not 0 < km <= 1:
        raise ConfError(f"--km {km}: expected a finite share of the object's diameter in (0, 1] (0.1 in the "
                        f"LineMOD protocol, 0.15 in the paper's)")
    if isinstance(min_visib, bool) or not isinstance(min_visib, (int, float)) or not 0 <= min_visib <= 1:
        raise ConfError(f"--min-visib {min_visib}: expected a visible fraction in [0, 1] (default 0.1)")
    if top is not None and (isinstance(top, bool) or not isinstance(top, int) or top < 1):
        raise ConfError(f"--top {top}: expected a positive number of detections per frame (the paper's 5)")


def check_objects(rows: list[dict], symmetric, objects: set, results, models) -> None:
    """InputError naming the id (and the results line) of a ``symmetric`` id or a row's obj_id that
    is not an object of the dataset (``objects``: the ids of its models_info ``models``)."""
    for o in symmetric or ():
        if o not in objects:
            raise InputError(f"--symmetric {o}: not an object of the dataset ({models} lists {sorted(objects)})")
    for r in rows:
        if r["obj_id"] not in objects:
            raise InputError(f"{results}: line {r.get('line', '?')}: obj_id {r['obj_id']} is not an object of the "
                             f"dataset ({models} lists {sorted(objects)}); evaluate against the dataset the results "
                             f"came from")


def _error_fn(obj_id, symmetric):
    return adi_error if obj_id in symmetric else add_error


def best_per_object(rows: list[dict]) -> dict:
    """{(scene_id, im_id, obj_id): the row of the highest score} of result rows (the LineMOD
    protocol's top-1 hypothesis per target)."""
    best: dict = {}
    for r in rows:
        key = (r["scene_id"], r["im_id"], r["obj_id"])
        if key not in best or r["score"] > best[key]["score"]:
            best[key] = r
    return best


def score_single(rows: list[dict], gt: dict, points: dict, diameters: dict, symmetric=(), km: float = 0.1,
            targets: dict | None = None) -> dict:
    """LineMOD protocol. gt: {(scene_id, im_id): [{'obj_id', 'R', 't', 'visib_fract'?}, ...]};
    points/diameters: per obj_id. targets: {(scene_id, im_id): [obj_id, ...]} (default: each object
    present in the frame once). Returns {'per_object': {obj: {'targets', 'correct', 'rate'}}, 'rate'}."""
    best = best_per_object(rows)
    per: dict = {}
    for frame, insts in sorted(gt.items()):
        want = targets.get(frame, []) if targets is not None else sorted({i["obj_id"] for i in insts})
        for oid in want:
            inst = next((i for i in insts if i["obj_id"] == oid), None)
            if inst is None:
                continue
            p = per.setdefault(oid, {"targets": 0, "correct": 0})
            p["targets"] += 1
            det = best.get((frame[0], frame[1], oid))
            if det is not None and oid in points:
                err = _error_fn(oid, symmetric)(det["R"], det["t"], inst["R"], inst["t"], points[oid])
                p["correct"] += int(err < km * diameters[oid])
    for p in per.values():
        p["rate"] = p["correct"] / max(p["targets"], 1)
    n = sum(p["targets"] for p in per.values())
    return {"per_object": per, "rate": sum(p["correct"] for p in per.values()) / max(n, 1), "targets": n}


def greedy_match(dets: list[dict], insts: list[dict], points: dict, diameters: dict, symmetric=(),
                 km: float = 0.1) -> list:
    """The instance protocol's matching in one frame: for each detection of ``dets`` (dicts with
    obj_id, R (3, 3), t (3,) mm; best first, in the order given) the index into ``insts`` (the
    frame's ground-truth instances, the same keys) of the instance it takes, or None: the first
    instance of its object not yet taken with ADD (ADI for ``symmetric``) below ``km`` times the
    object's diameter. Objects without ``points`` match nothing."""
    used = [False] * len(insts)
    out = []
    for d in dets:
        hit = None
        for j, inst in enumerate(insts):
            if used[j] or inst["obj_id"] != d["obj_id"] or d["obj_id"] not in points:
                continue
            err = _error_fn(d["obj_id"], symmetric)(d["R"], d["t"], inst["R"], inst["t"], points[d["obj_id"]])
            if err < km * diameters[d["obj_id"]]:
                hit = j
                break
        if hit is not None:
            used[hit] = True
        out.append(hit)
    return out


def score_instances(rows: list[dict], gt: dict, points: dict, diameters: dict, symmetric=(), km: float = 0.1,
              min_visib: float = 0.1, top: int | None = None) -> dict:
    """Instance protocol (module docstring). top: at most this many detections per frame (the
    paper's N = 5). Returns per-object and overall {'tp', 'fp', 'fn', 'precision', 'recall', 'f1'}."""
    by_frame: dict = {}
    for r in rows:
        by_frame.setdefault((r["scene_id"], r["im_id"]), []).append(r)
    per: dict = {}

    def acc(oid):
        return per.setdefault(oid, {"tp": 0, "fp": 0, "fn": 0})

    for frame, insts in sorted(gt.items()):
        dets = sorted(by_frame.get(frame, []), key=lambda r: -r["score"])[:top]
        hits = greedy_match(dets, insts, points, diameters, symmetric, km)
        used = [False] * len(insts)
        for d, hit in zip(dets, hits):
            if hit is None:
                acc(d["obj_id"])["fp"] += 1
            else:
                used[hit] = True
                if insts[hit].get("visib_fract", 1.0) >= min_visib:
                    acc(d["obj_id"])["tp"] += 1
        for j, inst in enumerate(insts):
            if not used[j] and inst.get("visib_fract", 1.0) >= min_visib:
                acc(inst["obj_id"])["fn"] += 1
    tot = {"tp": 0, "fp": 0, "fn": 0}
    for p in list(per.values()) + [tot]:
        if p is not tot:
            for k in tot:
                tot[k] += p[k]
    for p in list(per.values()) + [tot]:
        p["precision"] = p["tp"] / max(p["tp"] + p["fp"], 1)
        p["recall"] = p["tp"] / max(p["tp"] + p["fn"], 1)
        p["f1"] = 2 * p["precision"] * p["recall"] / max(p["precision"] + p["recall"], 1e-12)
    return {"per_object": per, **tot}


def ground_truth(dataset, run: dict | None = None) -> tuple[dict, dict, dict, set]:
    """(gt {(scene_id, im_id): [{'obj_id', 'R', 't', 'visib_fract'}]}, model points {obj_id: (n, 3)},
    diameters {obj_id: mm}, symmetric obj_ids from models_info's ``symmetries_*``) of a BOP dataset:
    its scenes below ``dataset`` (those of ``run``'s split, :func:`dataset_scenes`), its models in
    ``<root>/models`` (root: ``dataset`` or an ancestor)."""
    from gen.formats import bop
    from gen.formats.bopscene import BopScene
    from gen.formats.ply import read_ply

    dataset = Path(dataset).absolute()   # (a linked scene folder: its root is above the link)
    root = next((p for p in [dataset, *dataset.parents] if (p / "models" / "models_info.json").is_file()), None)
    if root is None:
        raise InputError(f"{dataset}: no models/models_info.json at or above it; evaluation needs the dataset's "
                         f"models")
    info = bop.read_models_info(root / "models" / "models_info.json")
    gt: dict = {}
    for sid, s in sorted(dataset_scenes(dataset, run).items()):
        sc = BopScene(s)
        gi_path = s / "scene_gt_info.json"
        gi = bop.read_scene_gt_info(gi_path) if gi_path.is_file() else {}
        for im, insts in sc.gt.items():
            vis = gi.get(im, [])
            gt[(sid, im)] = [{"obj_id": e["obj_id"], "R": e["R"], "t": e["t"],
                                      "visib_fract": vis[j]["visib_fract"] if j < len(vis) else 1.0}
                                     for j, e in enumerate(insts)]
    points, diameters, symmetric = {}, {}, set()
    for oid in sorted({e["obj_id"] for v in gt.values() for e in v}):
        ply = root / "models" / f"obj_{oid:06d}.ply"
        if oid not in info or not ply.is_file():
            raise InputError(f"object {oid}: no model {ply} or models_info entry; evaluation needs both")
        v = read_ply(ply)["vertices"].astype(np.float64)
        points[oid] = v[np.random.default_rng(0).permutation(len(v))[:5000]]
        diameters[oid] = float(info[oid]["diameter"])
        if info[oid].get("symmetries_discrete") or info[oid].get("symmetries_continuous"):
            symmetric.add(oid)
    return gt, points, diameters, symmetric


def main(results, dataset, protocol: str = "instances", km: float = 0.1, min_visib: float = 0.1,
         top: int | None = None, symmetric=None, json_out=None, targets=None, markdown_out=None) -> dict:
    """Score a results CSV against the dataset's ground truth; returns (and with ``json_out`` /
    ``markdown_out`` writes) the report. symmetric: obj_ids scored with ADI (default: models_info's
    symmetries). protocol: 'single', 'instances' or 'bop' (or an old name, :func:`detect.protocols.canonical`;
    the report records the new one). targets: a BOP 2019 targets JSON (``protocol='bop'`` only)."""
    protocol = canonical(protocol)
    check_flags(km, min_visib, top)
    rows = read_results(results)
    run = run_of(results)
    missing = sum(st != "detected" for st in run["frames"].values()) if run is not None else 0
    objects, models = models_info_ids(dataset)
    check_objects(rows, symmetric, objects, results, models)
    if protocol == "bop":
        from .bop_score import evaluate
        rep = evaluate(rows, dataset, results, targets, min_visib,
                       select=lambda gt: evaluated_frames(results, rows, gt, run), run=run)
        rep = dict(rep, missing_frames=missing)
        rep["names"] = report_names(results, dataset, rep["per_object"])
        return _write(rep, json_out, markdown_out)
    if targets is not None:
        raise InputError(f"targets {targets}: a BOP 2019 targets file is read by protocol 'bop' only")
    gt, points, diameters, sym = ground_truth(dataset, run)
    sym = set(symmetric) if symmetric is not None else sym
    extra = sorted({(r["scene_id"], r["im_id"]) for r in rows} - set(gt))
    if extra:
        raise InputError(f"{results}: {len(extra)} frames are not in {dataset}'s ground truth (first: scene "
                         f"{extra[0][0]} image {extra[0][1]}); evaluate against the dataset the results came from")
    gt = evaluated_frames(results, rows, gt, run)
    if protocol == "single":
        rep = score_single(rows, gt, points, diameters, sym, km)
    else:
        rep = score_instances(rows, gt, points, diameters, sym, km, min_visib, top)
    rep = {"protocol": protocol, "km": km, "min_visib": min_visib, "symmetric": sorted(sym), "frames": len(gt),
           "missing_frames": missing, "split": run["split"] if run is not None else None,
           "results": str(Path(results).resolve()), **rep}
    rep["per_object"] = {str(k): v for k, v in sorted(rep["per_object"].items())}
    rep["names"] = report_names(results, dataset, rep["per_object"])
    return _write(rep, json_out, markdown_out)


def models_info_ids(dataset) -> tuple[set, Path]:
    """(the object ids of the dataset's models_info.json, that file): ``models_eval`` or ``models`` at
    or above ``dataset``; InputError where there is none."""
    from gen.formats import bop

    dataset = Path(dataset).absolute()   # (a linked scene folder: its root is above the link)
    for p in [dataset, *dataset.parents]:
        for m in ("models", "models_eval"):
            if (p / m / "models_info.json").is_file():
                return set(bop.read_models_info(p / m / "models_info.json")), p / m / "models_info.json"
    raise InputError(f"{dataset}: no models/models_info.json (or models_eval/models_info.json) at or above it; "
                     f"evaluation needs each object's diameter and symmetries from it, and its meshes")


def _write(rep: dict, json_out, markdown_out) -> dict:
    import json

    from gen.formats.fileio import atomic_write_bytes

    if json_out is not None:
        atomic_write_bytes(json_out, json.dumps(rep, indent=1).encode())
    if markdown_out is not None:
        atomic_write_bytes(markdown_out, markdown(rep).encode())
    return rep


def markdown(rep: dict) -> str:
    """The report as Markdown: the table's caption line, then its columns as a Markdown table."""
    if canonical(rep["protocol"]) == "bop":
        from .bop_score import markdown as bop_markdown
        return bop_markdown(rep)
    from gen.formats.markdown import md_table

    head, rows = _columns(rep)
    return _caption(rep) + "\n\n" + md_table(head, rows, align="---:")


def _caption(rep: dict) -> str:
    return (f"{CAPTIONS[canonical(rep['protocol'])]}, {rep['frames']} frames, km = {rep['km']}"
            + (f", ADI for {rep['symmetric']}" if rep["symmetric"] else "")
            + (f", {rep['missing_frames']} frames missing or unreadable (their ground truth counts as missed)"
               if rep.get("missing_frames") else ""))


def _columns(rep: dict) -> tuple[list[str], list[list[str]]]:
    """(header, rows of cells) of a single or instances report: per object (its id and name) and all."""
    names = rep.get("names") or {}
    if canonical(rep["protocol"]) == "single":
        head = ["obj", "name", "targets", "correct", "rate"]
        rows = [[k, names.get(k, k), str(p["targets"]), str(p["correct"]), f"{100 * p['rate']:.1f}%"]
                for k, p in rep["per_object"].items()]
        rows.append(["all", "", str(rep["targets"]), str(sum(p["correct"] for p in rep["per_object"].values())),
                     f"{100 * rep['rate']:.1f}%"])
        return head, rows
    head = ["obj", "name", "tp", "fp", "fn", "precision", "recall", "F1"]
    rows = [[k, names.get(k, k) if k != "all" else "", str(p["tp"]), str(p["fp"]), str(p["fn"]),
             f"{p['precision']:.3f}", f"{p['recall']:.3f}", f"{p['f1']:.3f}"]
            for k, p in list(rep["per_object"].items()) + [("all", rep)]]
    return head, rows


def table(rep: dict) -> str:
    """The report as a terminal table: per object its id and name, then all objects (a report recorded
    under an old protocol name too)."""
    if canonical(rep["protocol"]) == "bop":
        from .bop_score import table as bop_table
        return bop_table(rep)
    head, rows = _columns(rep)
    width = max([len(head[1])] + [len(r[1]) for r in rows])
    fmt = lambda r: " ".join([f"{r[0]:>5s}", f"{r[1]:<{width}s}"] + [f"{c:>{max(7, len(h))}s}" for c, h in
                                                                       zip(r[2:], head[2:])])
    return "\n".join([_caption(rep), fmt(head)] + [fmt(r) for r in rows])
