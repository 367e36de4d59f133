"""The files of a detection run's output folder, and replacing one run by another safely.

Layout of a run folder (:mod:`detect.run` writes it):

* ``conf.json``: the run's record (:func:`is_run_record`): 'conf', 'inputs', 'fingerprints',
  'splits' {split: {'results': CSV name, 'scenes': [scene folder, ...]}}.
* ``frames/<split>/<scene>_<image>.json``: one record per frame (:func:`read_frame_record`, each
  detection as :func:`detection_record` makes it); split '' (a split or scene folder given as the
  dataset) puts them in ``frames/`` itself.
* ``pictures/<split>/<scene>_<image>/``: the frame's pictures (:mod:`detect.pictures`).
* ``results.csv`` (one split) or ``results_<split>.csv`` (one per split, '/' as '-'): BOP 2019
  CSVs, which have no split column, so two splits are never mixed in one.

Replacing a run made with another configuration (``--overwrite``): the new run is written into
the sibling ``<parent>/.<name>.staging`` and swapped in only when complete (:func:`swap`: the old
folder is renamed to ``.<name>.old``, the staging folder onto the output, the old one removed,
after the files in it that no run wrote were moved into the new one). :func:`recover` finishes or
undoes a swap that was interrupted. A folder that holds files but no run record is never touched.
"""
from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np

from gen.errors import FormatError, OutputError
from gen.formats.jsonfile import finite_number, parse_json

from .pipeline import PRESET_ALIASES
from .protocols import canonical_record

STATUSES = ("detected", "missing", "unreadable")


def frame_name(sid: int, im: int) -> str:
    return f"{sid:06d}_{im:06d}"


def frame_path(folder: Path, split: str, sid: int, im: int) -> Path:
    """The record file of frame (split, scene, image) in run folder ``folder``."""
    return Path(folder) / "frames" / split / f"{frame_name(sid, im)}.json"


def picture_dir(folder: Path, split: str, sid: int, im: int) -> Path:
    return Path(folder) / "pictures" / split / frame_name(sid, im)


def results_names(splits) -> dict:
    """{split: CSV name}: ``results.csv`` for one split, ``results_<split>.csv`` for several."""
    splits = list(dict.fromkeys(splits))
    if len(splits) == 1:
        return {splits[0]: "results.csv"}
    return {s: f"results_{s.replace('/', '-')}.csv" for s in splits}


def is_ours(name: str) -> bool:
    """Whether an entry of a run folder is one a detection run writes."""
    return name in ("conf.json", "frames", "pictures", "model") or (name.startswith("results") and
                                                                    name.endswith(".csv"))


def is_run_record(rec) -> bool:
    """Whether ``rec`` (a parsed conf.json) is the record of a detection run."""
    return isinstance(rec, dict) and isinstance(rec.get("conf"), dict) and isinstance(rec.get("inputs"), dict)


def read_run_record(folder) -> dict | None:
    """The run record of ``folder/conf.json``; None where there is none or it is not a run's. A
    protocol or a preset recorded under an old name reads as the new one
    (:func:`detect.protocols.canonical_record`, :data:`detect.pipeline.PRESET_ALIASES`), so a run
    made before the rename resumes."""
    try:
        rec = parse_json((Path(folder) / "conf.json").read_bytes())
    except (OSError, ValueError):
        return None
    if not is_run_record(rec):
        return None
    if rec.get("preset") in PRESET_ALIASES:
        rec = dict(rec, preset=PRESET_ALIASES[rec["preset"]])
    return canonical_record(rec)


def _numbers(x, *shapes) -> bool:
    """Whether ``x`` is a list of finite numbers (no bools) of one of ``shapes`` (R: (3, 3) as a run
    writes it, or 9 flat; t: (3,))."""
    flat = x
    while isinstance(flat, list) and flat and all(isinstance(v, list) for v in flat):
        flat = [v for row in flat for v in row]
    if not isinstance(flat, list) or not all(finite_number(v) for v in flat):
        return False
    try:
        return np.asarray(x, np.float64).shape in shapes
    except ValueError:   # rows of unequal length
        return False


def _fingerprint_ok(fp) -> bool:
    return fp is None or (isinstance(fp, dict) and all(isinstance(fp.get(k), int) and not isinstance(fp.get(k), bool)
                                                       for k in ("size", "mtime_ns"))
                          and isinstance(fp.get("sha256"), str) and len(fp["sha256"]) == 64)


def detection_record(det, d) -> dict:
    """One detection as frame records and ``detections.json`` hold it: {'obj_id' int, 'name' str
    (the object's name as ``det.names`` gives it, else its id as text), 'score', 'support',
    'visible' float, 'R' (3, 3), 't' (3,) mm} (arrays as they are: :func:`jsonable` writes them)."""
    name = str((getattr(det, "names", None) or {}).get(int(d.obj_id), d.obj_id))
    return {"obj_id": d.obj_id, "name": name, "score": d.score, "support": d.support, "visible": d.visible,
            "R": d.R, "t": d.t}


def jsonable(x):
    """``json.dumps``' ``default=`` for the records: numpy arrays as lists, numpy scalars as numbers."""
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    raise TypeError(type(x))


def read_frame_record(path) -> dict:
    """A frame record: {'split' str, 'scene_id', 'im_id' int >= 0, 'status' ('detected', 'missing'
    or 'unreadable'), 'reason' (str, not detected), 'files' {'rgb', 'depth': fingerprint or None}
    (absent in records of older runs), 'seconds' float >= 0, 'detections' [{'obj_id' int, 'name' str
    (absent in records of older runs), 'score' finite, 'R' 3x3, 't' 3 mm finite}, ...], and what else
    the run recorded}. FormatError naming the
    file and what is wrong (the frame is then detected again, or the problem reported)."""
    path = Path(path)

    def bad(what):
        return FormatError(f"{path}: not a detect frame record ({what}); delete it and run the same command "
                           f"again to detect the frame again")

    try:
        rec = parse_json(path.read_bytes())
    except OSError as exc:
        raise FormatError(f"{path}: cannot read the frame record ({exc.strerror})") from None
    except ValueError as exc:
        raise bad(f"not valid JSON: {exc}") from None
    if not isinstance(rec, dict):
        raise bad(f"a JSON {type(rec).__name__}, expected an object")
    rec.setdefault("split", "")
    rec.setdefault("status", "detected")
    for k in ("scene_id", "im_id"):
        if not (isinstance(rec.get(k), int) and not isinstance(rec.get(k), bool) and rec[k] >= 0):
            raise bad(f"{k} {rec.get(k)!r}: expected an integer >= 0")
    if not isinstance(rec["split"], str) or rec["split"].startswith("/") or ".." in rec["split"].split("/"):
        raise bad(f"split {rec['split']!r}: expected a folder name relative to the dataset")
    if rec["status"] not in STATUSES:
        raise bad(f"status {rec['status']!r}: expected one of {list(STATUSES)}")
    files = rec.get("files")
    if files is not None and not (isinstance(files, dict) and set(files) == {"rgb", "depth"}
                                  and all(_fingerprint_ok(v) for v in files.values())):
        raise bad("files: expected {'rgb', 'depth'}: {size, mtime_ns, sha256} or null")
    if rec["status"] != "detected":
        if not isinstance(rec.get("reason"), str):
            raise bad(f"a {rec['status']} frame without its reason")
        rec.setdefault("detections", [])
        if rec["detections"]:
            raise bad(f"a {rec['status']} frame with detections")
    dets = rec.get("detections")
    if not isinstance(dets, list):
        raise bad("detections: expected a list")
    if rec["status"] == "detected" and not (finite_number(rec.get("seconds")) and rec["seconds"] >= 0):
        raise bad(f"seconds {rec.get('seconds')!r}: expected a finite number >= 0")
    for j, d in enumerate(dets):
        if not isinstance(d, dict):
            raise bad(f"detection {j}: expected an object")
        if not (isinstance(d.get("obj_id"), int) and not isinstance(d.get("obj_id"), bool)):
            raise bad(f"detection {j}: obj_id {d.get('obj_id')!r}: expected an integer")
        if "name" in d and not isinstance(d["name"], str):
            raise bad(f"detection {j}: name {d['name']!r}: expected a string")
        if not finite_number(d.get("score")):
            raise bad(f"detection {j}: score {d.get('score')!r}: expected a finite number")
        if not _numbers(d.get("R"), (3, 3), (9,)) or not _numbers(d.get("t"), (3,)):
            raise bad(f"detection {j}: R must be 3x3 and t 3 finite numbers")
    return rec


def classify(folder: Path):
    """('new', None): ``folder`` is absent or empty; ('run', record): it holds a detection run;
    OutputError for anything else (files but no run record): never written into nor removed."""
    folder = Path(folder)
    if not folder.exists():
        return "new", None
    if not folder.is_dir():
        raise OutputError(f"--out {folder}: a file, not a folder; choose another --out")
    entries = [p.name for p in folder.iterdir() if p.name not in (".lock", "model")]  # model: linemod's, first
    if not entries:
        return "new", None
    rec = read_run_record(folder)
    if rec is None:
        raise OutputError(f"--out {folder} holds files ({', '.join(sorted(entries)[:3])}) but no detection run "
                          f"(no detect conf.json); detect run writes only into a new or empty folder or one of its "
                          f"own runs, and --overwrite never removes a foreign folder: choose another --out")
    return "run", rec


def staging_of(folder: Path) -> Path:
    folder = Path(folder)
    return folder.parent / f".{folder.name}.staging"


def _old_of(folder: Path) -> Path:
    folder = Path(folder)
    return folder.parent / f".{folder.name}.old"


def clear_ours(folder: Path) -> None:
    """Remove what a run wrote in ``folder`` (its frames, pictures and results CSVs; not conf.json,
    not linemod's model, not files of others)."""
    for p in Path(folder).iterdir():
        if is_ours(p.name) and p.name not in ("conf.json", "model"):
            shutil.rmtree(p) if p.is_dir() else p.unlink()


def clear_temps(folder: Path) -> int:
    """Remove the temp files (``.tmp-*``, :func:`gen.formats.fileio.atomic_path`'s) that a writer killed
    mid-write left in the run folder ``folder``'s own parts (frames, pictures, conf.json, results);
    called under the run's lock, so no live writer owns them. Returns how many were removed."""
    folder, n = Path(folder), 0
    if not folder.is_dir():
        return 0
    for p in folder.iterdir():
        # atomic_path names a temp file ".tmp-<random><the file's own name>": at the top, ours are conf.json's and
        # the results CSVs'; below, everything in frames/ and pictures/ is ours
        top = p.name.startswith(".tmp-") and (p.name.endswith("conf.json") or (
            p.name.endswith(".csv") and "results" in p.name))
        where = [p] if top else (p.rglob(".tmp-*") if p.is_dir() and is_ours(p.name) else [])
        for t in where:
            if t.is_file():
                t.unlink()
                n += 1
    return n


def recover(folder: Path, log) -> None:
    """Finish or undo a :func:`swap` that was interrupted (see the module docstring)."""
    folder = Path(folder)
    old, staging = _old_of(folder), staging_of(folder)
    if not old.exists():
        return
    if not folder.exists():
        if staging.exists():        # between the two renames: the staging run was complete
            os.replace(staging, folder)
        else:
            os.replace(old, folder)
            return
    print(f"detect: {folder}: finishing the replacement of the previous run interrupted before", file=log)
    shutil.rmtree(old)


def swap(staging: Path, folder: Path) -> None:
    """Put the complete run in ``staging`` in the place of the run in ``folder``; files in
    ``folder`` that no run wrote are moved into the new one."""
    staging, folder = Path(staging), Path(folder)
    for p in list(folder.iterdir()):
        if not is_ours(p.name) and p.name != ".lock" and not (staging / p.name).exists():
            os.replace(p, staging / p.name)
    old = _old_of(folder)
    os.replace(folder, old)
    os.replace(staging, folder)
    shutil.rmtree(old)
