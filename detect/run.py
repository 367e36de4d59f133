"""The detection stage over a BOP dataset: ``main(conf, inputs, output, overwrite=False) -> Path``.

inputs: {'dataset': BOP root or split folder (scene folders below it), 'codebook': folder,
'scenes': [ids] or None, 'images': [ids] or None, 'targets': test_targets_bop19.json or None,
'objects': [ids] or None, 'protocol': 'all' (look for every object) or 'linemod' (look only for
the frame's annotated objects, the LineMOD protocol)}.

Writes, in ``output``: ``conf.json`` (the resolved configuration and inputs), one
``frames/<scene>_<image>.json`` per frame (every hypothesis with its support, verification
scores and pose, the detections, per-stage timings), ``results.csv`` (BOP 2019: one row per
detection, ``time`` the frame's seconds) rebuilt from the frame files at the end, and with
``pictures`` the frame's pictures (:mod:`detect.pictures`). A frame already on disk is skipped,
so a stopped run resumes, while ``conf.json`` is the same: it also records a sha256 of each
scene's ``scene_camera.json`` and ``scene_gt.json`` and of the codebook's ``manifest.json``
(:func:`fingerprints`), so a dataset or codebook made again in the same folder is not mistaken for
the one detected before; a frame that cannot be read is reported and skipped. :func:`linemod`
writes the same for the LINEMOD baseline (:mod:`detect.linemod`), :func:`run_frames` for both.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from gen.errors import FormatError, InputError, OutputError
from gen.formats.fileio import atomic_write_bytes
from gen.formats.lock import output_lock

from . import pipeline
from .eval import write_results


def frames_of(inputs: dict) -> list[tuple]:
    """[(scene (:class:`gen.formats.bopscene.BopScene`, its JSON read once), scene_id, im_id, objects to
    look for or None)] in order."""
    from gen.formats.bopscene import BopScene, find_scenes

    root = Path(inputs["dataset"])
    scenes = find_scenes(root)
    if not scenes:
        raise InputError(f"{root}: no BOP scene (no scene_camera.json at or below it); give a dataset root, a "
                         f"split folder or a scene folder")
    want_s = set(inputs.get("scenes") or []) or None
    want_i = set(inputs.get("images") or []) or None
    targets = None
    if inputs.get("targets"):
        try:
            rows = json.loads(Path(inputs["targets"]).read_text())
            targets = {}
            for r in rows:
                targets.setdefault((int(r["scene_id"]), int(r["im_id"])), []).append(int(r["obj_id"]))
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise InputError(f"{inputs['targets']}: not a BOP targets file ({exc}); expected a JSON list of "
                             f"{{scene_id, im_id, obj_id, inst_count}}") from None
    out = []
    for s in scenes:
        try:
            sid = int(s.name)
        except ValueError:
            raise InputError(f"{s}: a BOP scene folder is named by its id (e.g. 000002)") from None
        if want_s is not None and sid not in want_s:
            continue
        sc = BopScene(s)
        for im in sc.image_ids():
            if want_i is not None and im not in want_i:
                continue
            objs = inputs.get("objects")
            if targets is not None:
                if (sid, im) not in targets:
                    continue
                objs = sorted(set(targets[(sid, im)]) & set(objs)) if objs else sorted(set(targets[(sid, im)]))
            elif inputs.get("protocol") == "linemod":
                gt = sorted({g["obj_id"] for g in sc.gt.get(im, [])})
                objs = sorted(set(gt) & set(objs)) if objs else gt
            out.append((sc, sid, im, objs))
    if not out:
        raise InputError(f"{root}: no frame matches the scenes, images or targets given")
    return out


def _jsonable(x):
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    raise TypeError(type(x))


def main(conf: dict, inputs: dict, output, overwrite: bool = False, preset: str = "default", pictures: bool = True,
         log=None) -> Path:
    """Detect in every selected frame; returns ``output/results.csv`` (module docstring)."""
    log = sys.stderr if log is None else log
    c = pipeline.resolve(preset, **(conf or {}))
    output = Path(output).resolve()
    inputs = dict(inputs, dataset=str(Path(inputs["dataset"]).resolve()), codebook=str(Path(inputs["codebook"]).resolve()))
    frames = frames_of(inputs)
    det = pipeline.Detector(inputs["codebook"], conf=c)
    det.codebook.check_objects(inputs.get("objects") or (), "--objects")
    record = json.loads(json.dumps({"conf": c, "preset": preset, "inputs": inputs}))
    with output_lock(output, "detect", log=log):
        return run_frames(det, frames, record, output, overwrite, pictures, log)


def fingerprints(frames: list, codebook=None) -> dict:
    """{'scenes': {scene folder: sha256 of its scene_camera.json + scene_gt.json (when present)},
    'codebook': sha256 of ``codebook``/manifest.json or None}: what the frames' detections depend on
    besides the configuration (the manifest lists every shard's checksum)."""
    import hashlib

    from gen.formats.fileio import sha256_file

    out: dict = {}
    for sc, *_ in frames:
        key = str(sc.dir.resolve())
        if key not in out:
            h = hashlib.sha256()
            for name in ("scene_camera.json", "scene_gt.json"):
                if (sc.dir / name).is_file():
                    h.update(name.encode() + (sc.dir / name).read_bytes())
            out[key] = h.hexdigest()
    man = Path(codebook) / "manifest.json" if codebook else None
    return {"scenes": out, "codebook": sha256_file(man) if man is not None and man.is_file() else None}


def run_frames(det, frames: list, record: dict, output: Path, overwrite: bool, pictures: bool, log) -> Path:
    """The frames (:func:`frames_of`) through ``det`` (called as :class:`detect.pipeline.Detector`,
    filling ``info`` with 'timings' and 'hypotheses', and what of 'samples', 'votes', 'modes' and
    'matches' it has, recorded as counts), under ``output``'s lock: ``conf.json`` (``record``),
    the frame files and ``results.csv`` (module docstring)."""
    record = dict(record, fingerprints=fingerprints(frames, record.get("inputs", {}).get("codebook")))
    rec_path = output / "conf.json"
    if rec_path.exists():
        old = json.loads(rec_path.read_text())
        if old != record:
            if not overwrite:
                raise OutputError(f"{output} holds detections made with another configuration or inputs; pass "
                                  f"--overwrite to replace them or choose another --out")
            for f in (output / "frames").glob("*.json"):
                f.unlink()
    atomic_write_bytes(rec_path, json.dumps(record, indent=1).encode())
    (output / "frames").mkdir(exist_ok=True)
    t_all, done = time.time(), 0
    for n, (sc, sid, im, objs) in enumerate(frames, 1):
        path = output / "frames" / f"{sid:06d}_{im:06d}.json"
        if path.exists():
            continue
        try:
            f = sc.frame(im)
        except (FormatError, OSError, ValueError) as exc:
            print(f"detect: frame {sid}/{im}: skipped, cannot be read: {exc}", file=log)
            continue
        info: dict = {}
        t0 = time.perf_counter()
        try:
            found = det(f["rgb"], f["depth"], f["K"], objects=objs, info=info)
        except InputError as exc:      # this frame's data, not the run's: the others go on
            print(f"detect: frame {sid}/{im}: skipped: {exc}", file=log)
            continue
        secs = time.perf_counter() - t0
        rec = {"scene_id": sid, "im_id": im, "objects": objs, "seconds": secs, "timings_ms": info["timings"],
               **{k: int(len(info[k])) for k in ("samples", "votes", "modes", "matches") if k in info},
               "hypotheses": info["hypotheses"],
               "detections": [{"obj_id": d.obj_id, "score": d.score, "support": d.support, "visible": d.visible,
                               "R": d.R, "t": d.t} for d in found]}
        if pictures:
            from . import pictures as pics
            pics.frame_pictures(output / "pictures" / f"{sid:06d}_{im:06d}", f["rgb"], f["depth"], f["K"],
                                info, found, det)
        atomic_write_bytes(path, json.dumps(rec, default=_jsonable).encode())
        done += 1
        el = time.time() - t_all
        print(f"detect: [{n}/{len(frames)}] scene {sid} image {im}: {len(found)} detections "
              f"({', '.join(str(d.obj_id) for d in found) or 'none'}), {1000 * secs:.0f} ms; "
              f"{el / done:.1f} s/frame", file=log, flush=True)
    rows = []
    for _, sid, im, _ in frames:
        path = output / "frames" / f"{sid:06d}_{im:06d}.json"
        if not path.exists():
            continue
        rec = json.loads(path.read_text())
        rows += [{"scene_id": sid, "im_id": im, "obj_id": d["obj_id"], "score": d["score"], "R": d["R"],
                  "t": d["t"], "time": rec["seconds"]} for d in rec["detections"]]
    return write_results(output / "results.csv", rows)


def linemod(conf: dict, inputs: dict, output, overwrite: bool = False, preset: str = "default", log=None) -> Path:
    """The LINEMOD baseline (:mod:`detect.linemod`) over a BOP dataset, written as :func:`main` writes
    ours (no pictures). inputs: :func:`main`'s with 'views' {obj_id: views folder} instead of
    'codebook' and 'model', the folder of its templates (default ``output/model``): trained there on
    first use, reused while trained on the same views with the same ``conf['train']``. The other conf
    keys are the detection's (:func:`detect.linemod.resolve`)."""
    from . import linemod as lmod

    log = sys.stderr if log is None else log
    conf = dict(conf or {})
    train_conf = lmod.resolve_train(**(conf.pop("train", None) or {}))
    c = lmod.resolve(preset, **conf)
    output = Path(output).resolve()
    views = lmod.check_views(inputs["views"])
    model_dir = Path(inputs.get("model") or output / "model").resolve()
    inputs = dict(inputs, dataset=str(Path(inputs["dataset"]).resolve()), model=str(model_dir),
                  views={str(o): str(d) for o, d in sorted(views.items())})
    unknown = sorted(set(inputs.get("objects") or ()) - set(views))
    if unknown:
        raise InputError(f"--objects {unknown} have no views folder (given for {sorted(views)})")
    frames = frames_of(inputs)
    record = json.loads(json.dumps({"method": "linemod", "conf": c, "train": train_conf, "preset": preset,
                                    "inputs": inputs}))
    with output_lock(output, "detect", log=log):
        det = lmod.LinemodDetector(lmod.trained(views, train_conf, model_dir, overwrite, log), c)
        return run_frames(det, frames, record, output, overwrite, False, log)


def single(conf: dict, inputs: dict, output, overwrite: bool = False, preset: str = "default",
           pictures: bool = True, log=None) -> Path:
    """Detect in one frame given as files: inputs {'rgb': PNG, 'depth': PNG (uint16), 'K': [fx, fy,
    cx, cy], 'depth_scale': mm per unit, 'codebook', 'objects'}. Writes ``output/detections.json``
    (and pictures); returns it."""
    log = sys.stderr if log is None else log
    from gen.formats.png import read_png

    output = Path(output).resolve()
    try:
        rgb = read_png(inputs["rgb"])
        raw = read_png(inputs["depth"])
    except (OSError, ValueError) as exc:
        raise InputError(f"{exc}; give a colour PNG and a single-channel depth PNG") from None
    rgb = np.repeat(rgb[..., None], 3, 2) if rgb.ndim == 2 else rgb[..., :3]
    if raw.ndim != 2:
        raise InputError(f"{inputs['depth']}: expected a single-channel depth PNG, got shape {raw.shape}")
    fx, fy, cx, cy = inputs["K"]
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], np.float64)
    det = pipeline.Detector(inputs["codebook"], conf=pipeline.resolve(preset, **(conf or {})))
    det.codebook.check_objects(inputs.get("objects") or (), "--objects")
    info: dict = {}
    with output_lock(output, "detect", log=log):
        path = output / "detections.json"
        if path.exists() and not overwrite:
            raise OutputError(f"{path} exists; pass --overwrite or choose another --out")
        found = det(rgb, raw.astype(np.float32) * float(inputs["depth_scale"]), K, inputs.get("objects"), info)
        if pictures:
            from . import pictures as pics
            pics.frame_pictures(output / "pictures", rgb, raw * float(inputs["depth_scale"]), K, info, found, det)
        rec = {"inputs": {k: str(v) for k, v in inputs.items()}, "timings_ms": info["timings"],
               "detections": [{"obj_id": d.obj_id, "score": d.score, "support": d.support, "visible": d.visible,
                               "R": d.R, "t": d.t} for d in found]}
        atomic_write_bytes(path, json.dumps(rec, default=_jsonable, indent=1).encode())
    return path
