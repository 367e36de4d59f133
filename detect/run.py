"""The detection stage over a BOP dataset: ``main(conf, inputs, output, overwrite=False) -> Path``.

inputs: {'dataset': BOP root or split folder (scene folders below it), 'codebook': folder,
'scenes': [ids] or None, 'images': [ids] or None, 'targets': test_targets_bop19.json or None,
'objects': [ids] or None, 'protocol': what is looked for in a frame (:mod:`detect.protocols`):
'instances' (every object, the default), 'single' (only the frame's annotated objects, the
LineMOD protocol) or 'bop' (the objects the targets file names for the frame; needs 'targets');
the old names 'all' and 'linemod' are accepted and recorded as the new ones}. A targets file
narrows the frames and objects under every protocol.

A frame is (split, scene_id, im_id): split is the folder above the scene folder relative to the
dataset (``'test'``; ``''`` for a split or scene folder given directly), so two splits holding the
same scene id are two sets of frames. Writes, in ``output`` (layout: :mod:`detect.runfolder`):
``conf.json`` (the resolved configuration and inputs, the fingerprints, the splits), one frame
record per frame (every hypothesis with its support, verification scores and pose, the
detections, per-stage timings; or status 'missing' / 'unreadable' and the reason), per split a
BOP 2019 ``results.csv`` (``results_<split>.csv`` for several splits; ``time`` the frame's seconds)
rebuilt from the frame records at the end, and with ``pictures`` the frame's pictures.

Order: validate, then write, then swap. Every input is checked before the output is touched
(the dataset's frames, the codebook, the Detector, the conf, the first readable frame's
plausibility, ``Detector.check_frame``): a problem that would affect every frame is one error,
exit 2, nothing written. A frame whose rgb or depth file is missing or cannot be read is reported
in one line, recorded (so that ``detect eval`` scores its ground truth as missed) and counted in
the summary; when no frame could be detected the run is an error.

Resume and fingerprints: a frame record is reused (the frame not detected again) only when
``conf.json`` is the same (the conf, the inputs, and the sha256 of each scene's
``scene_camera.json`` and ``scene_gt.json`` and of the codebook's ``manifest.json``:
:func:`fingerprints`), the frame's objects are the same, and its rgb and depth files are those it
was made from: the record keeps their size, mtime_ns and sha256 (hashed once, from the bytes read
for detection); a file of another size or mtime is hashed again and the record still reused while
its sha256 is equal. A dataset made again in place (other images, byte-identical JSON) is
detected again; a missing frame whose file is back is detected. A corrupt frame record is
reported and the frame detected again. A conf.json of another configuration or inputs is refused
unless ``overwrite``: then the new run is written into ``<parent>/.<name>.staging`` and swapped in
only when complete, so a failed or killed run leaves the old results; the same command again
resumes it. A folder holding files but no run record is refused, with ``overwrite`` too.
:func:`linemod` writes the same for the LINEMOD baseline (:mod:`detect.linemod`) in place,
:func:`run_frames` for both.
"""
from __future__ import annotations

import json
import shutil
import sys
import time
from pathlib import Path

from gen.errors import ConfError, FormatError, InputError, OutputError
from gen.formats.fileio import atomic_write_bytes
from gen.formats.lock import output_lock

from . import datasetmodels, pipeline
from . import runfolder as rf
from .eval import write_results
from .framejob import _where, detect_frame  # noqa: F401  (public: detect.run.detect_frame)
from .protocols import canonical
from .runfolder import read_frame_record  # noqa: F401  (public: detect.run.read_frame_record)


def frames_of(inputs: dict) -> list[tuple]:
    """[(scene (:class:`gen.formats.bopscene.BopScene`, its JSON read once), split, scene_id, im_id,
    objects to look for or None)] in order: every frame ``scene_camera.json`` lists (its images
    present or not), narrowed by 'scenes', 'images' and 'targets'."""
    from gen.formats.bopscene import BopScene, find_scenes, split_of

    protocol = canonical(inputs.get("protocol"))
    if protocol == "bop" and not inputs.get("targets"):
        raise ConfError("protocol 'bop' looks for the objects of a BOP 2019 targets file: give --targets "
                        "test_targets_bop19.json, or choose --protocol instances or single")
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
        sc, split = BopScene(s), split_of(s, root)
        for im in sc.frame_ids():
            if want_i is not None and im not in want_i:
                continue
            objs = inputs.get("objects")
            if targets is not None:
                if (sid, im) not in targets:
                    continue
                objs = sorted(set(targets[(sid, im)]) & set(objs)) if objs else sorted(set(targets[(sid, im)]))
            elif protocol == "single":
                gt = sorted({g["obj_id"] for g in sc.gt.get(im, [])})
                objs = sorted(set(gt) & set(objs)) if objs else gt
            out.append((sc, split, sid, im, objs))
    if not out:
        raise InputError(f"{root}: no frame matches the scenes, images or targets given")
    return out


def first_frame(det, frames: list) -> dict:
    """{(split, scene_id, im_id): frame} of the first frame that reads, checked by
    ``det.check_frame(rgb, depth, K)`` where the detector has it. InputError when no frame reads, or
    when the check refuses it (a problem of the run: the same camera and depth units hold for all)."""
    reasons = []
    for sc, split, sid, im, _ in frames:
        try:
            f = sc.frame(im)
        except (FormatError, OSError, ValueError) as exc:
            reasons.append(f"{_where(split, sid, im)}: {exc}")
            continue
        check = getattr(det, "check_frame", None)
        if check is not None:
            try:
                check(f["rgb"], f["depth"], f["K"])
            except InputError as exc:
                raise InputError(f"{sc.dir} image {im} (the first frame, checked before any is detected): {exc}") \
                    from None
        return {(split, sid, im): f}
    raise InputError(f"none of the {len(frames)} frames can be read (first: {reasons[0]}); nothing detected")


def main(conf: dict, inputs: dict, output, overwrite: bool = False, preset: str = "default", pictures: bool = True,
         log=None, executor: str = "local", address: str | None = None, workers: int = 0) -> Path:
    """Detect in every selected frame; returns ``output/results.csv`` (the first split's CSV where
    the run covers several) (module docstring). executor 'ray': the frames to detect go to
    ``workers`` Ray workers (0: one per core, at most 4) on the cluster at ``address`` (a local
    instance without one), :mod:`detect.cluster`; where the frames are detected is not part of the
    run's record, so a run resumes with either executor."""
    log = sys.stderr if log is None else log
    preset = pipeline.preset_name(preset)      # recorded under its current name
    c = pipeline.resolve(preset, **(conf or {}))
    output = Path(output).resolve()
    inputs = dict(inputs, dataset=str(Path(inputs["dataset"]).absolute()),   # (a link: its root is above it)
                  codebook=str(Path(inputs["codebook"]).resolve()), protocol=canonical(inputs.get("protocol")))
    if inputs.get("descriptor"):
        inputs["descriptor"] = str(Path(inputs["descriptor"]).resolve())
    else:
        inputs.pop("descriptor", None)       # not given: the record stays what runs before the flag wrote
    if executor not in ("local", "ray"):
        raise ConfError(f"--executor {executor!r}: expected 'local' or 'ray'")
    if executor == "ray":
        from codebook.executors import check_address

        from . import cluster
        cluster.check(workers)
        check_address(address)
    frames = frames_of(inputs)
    det = pipeline.Detector(inputs["codebook"], inputs.get("descriptor"), conf=c)
    det.codebook.check_objects(inputs.get("objects") or (), "--objects")
    notes = datasetmodels.check(det.codebook, inputs["dataset"], sorted({str(fr[0].dir) for fr in frames}))
    first = first_frame(det, frames)
    record = json.loads(json.dumps({"conf": c, "preset": preset, "inputs": inputs}))
    with output_lock(output, "detect", is_file=True, log=log):
        rf.recover(output, log)
        kind, old = rf.classify(output)
        target, full, fresh = output, run_record(record, frames), not output.exists()
        if kind == "run" and old != full:
            if not overwrite:
                raise OutputError(f"{output} holds detections made with another configuration or inputs; pass "
                                  f"--overwrite to replace them or choose another --out")
            target = rf.staging_of(output)
            if target.exists() and rf.read_run_record(target) != full:
                shutil.rmtree(target)       # a staging run of another command: ours, stale
        for line in notes:   # (once every check has passed: a refusal stays one line)
            print(f"detect: {line}", file=log)
        try:
            remote = None if executor == "local" else {
                "spec": {"codebook": inputs["codebook"], "descriptor": inputs.get("descriptor"), "conf": c},
                "address": address, "workers": workers}
            path = run_frames(det, frames, record, target, True, pictures, log, first, remote)
        except InputError:
            if target != output or fresh:      # no frame detected: what this run made holds nothing
                shutil.rmtree(target, ignore_errors=True)
            raise
        if target != output:
            rf.swap(target, output)
            path = output / path.name
        return path


def run_record(record: dict, frames: list) -> dict:
    """``record`` with the fingerprints (:func:`fingerprints`) and the splits ({split: {'results':
    CSV name, 'scenes': [scene folders]}}): the conf.json of a run over ``frames``."""
    names = rf.results_names(fr[1] for fr in frames)
    splits = {s: {"results": n, "scenes": sorted({str(fr[0].dir.resolve()) for fr in frames if fr[1] == s})}
              for s, n in names.items()}
    return json.loads(json.dumps(dict(record, fingerprints=fingerprints(frames, record.get("inputs", {}).get("codebook")),
                                      splits=splits)))


def fingerprints(frames: list, codebook=None) -> dict:
    """{'scenes': {scene folder: sha256 of its scene_camera.json + scene_gt.json (when present)},
    'codebook': sha256 of ``codebook``/manifest.json or None}: what the frames' detections depend on
    besides the configuration and the frames' own images (kept in their records)."""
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


def _reusable(path: Path, sc, split: str, sid: int, im: int, objs, log) -> dict | None:
    """The frame's record when it can be reused (module docstring), else None."""
    from gen.formats.bopscene import same_file

    if not path.exists():
        return None
    try:
        rec = read_frame_record(path)
    except FormatError as exc:
        print(f"detect: {_where(split, sid, im)}: detected again: {exc}", file=log)
        return None
    files = rec.get("files")
    if (rec["split"], rec["scene_id"], rec["im_id"]) != (split, sid, im) or rec.get("objects") != objs \
            or files is None or not all(same_file(sc.path(k, im), files[k]) for k in ("rgb", "depth")):
        return None
    return rec


def run_frames(det, frames: list, record: dict, output: Path, overwrite: bool, pictures: bool, log,
               first: dict | None = None, remote: dict | None = None) -> Path:
    """The frames (:func:`frames_of`) through ``det`` (called as :class:`detect.pipeline.Detector`,
    filling ``info`` with 'timings' and 'hypotheses', and what of 'samples', 'votes', 'modes' and
    'matches' it has, recorded as counts) into run folder ``output`` (the caller holds its lock):
    ``conf.json`` (``record`` with :func:`run_record`'s additions), the frame records and the
    results CSVs (module docstring); with ``overwrite``, a run of another record there is cleared
    first. first: frames already read ({(split, scene_id, im_id): frame}, :func:`first_frame`).
    remote: {'spec', 'address', 'workers'}: the frames to detect go to Ray workers
    (:func:`detect.cluster.run`) instead of ``det``. Returns the first split's CSV; InputError when
    no frame could be detected."""
    record = run_record(record, frames)
    output = Path(output)
    kind, old = rf.classify(output)
    if kind == "run" and old != record:
        if not overwrite:
            raise OutputError(f"{output} holds detections made with another configuration or inputs; pass "
                              f"--overwrite to replace them or choose another --out")
        rf.clear_ours(output)
    rf.clear_temps(output)   # a killed run's half-written files: no live writer while the caller holds the lock
    output.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(output / "conf.json", json.dumps(record, indent=1).encode())
    first = dict(first or {})
    t_all, done, recs, todo = time.time(), [0], {}, []

    def store(rec: dict, n: int) -> None:
        split, sid, im = rec["split"], rec["scene_id"], rec["im_id"]
        path = rf.frame_path(output, split, sid, im)
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(path, json.dumps(rec, default=rf.jsonable).encode())
        recs[(split, sid, im)] = rec
        if rec["status"] == "detected":
            done[0] += 1
            el = time.time() - t_all
            print(f"detect: [{n}/{len(frames)}] scene {sid} image {im}: {len(rec['detections'])} detections "
                  f"({', '.join(str(d['obj_id']) for d in rec['detections']) or 'none'}), "
                  f"{1000 * rec['seconds']:.0f} ms; {el / done[0]:.1f} s/frame", file=log, flush=True)

    for n, (sc, split, sid, im, objs) in enumerate(frames, 1):
        rec = _reusable(rf.frame_path(output, split, sid, im), sc, split, sid, im, objs, log)
        if rec is not None:
            recs[(split, sid, im)] = rec
        elif remote is not None:
            todo.append((sc, split, sid, im, objs))
        else:
            store(detect_frame(det, sc, split, sid, im, objs, output, pictures, log,
                               first.pop((split, sid, im), None)), n)
    if todo:
        from . import cluster
        for n, (rec, said) in enumerate(cluster.run(remote["spec"], todo, output, pictures, remote["address"],
                                                    remote["workers"], log), len(recs) + 1):
            log.write(said)
            store(rec, n)
    failed = [f"{_where(s, sid, im)} ({recs[(s, sid, im)]['status']})" for _, s, sid, im, _ in frames
              if recs[(s, sid, im)]["status"] != "detected"]
    ok = len(frames) - len(failed)
    print(f"detect: {ok} frames detected, {len(failed)} missing or unreadable"
          + (f": {', '.join(failed[:10])}{' ...' if len(failed) > 10 else ''}" if failed else ""), file=log, flush=True)
    if not ok:
        raise InputError(f"{record['inputs'].get('dataset')}: none of the {len(frames)} frames could be detected "
                         f"(first: {failed[0]}: {recs[frames[0][1:4]]['reason']}); fix the dataset and run the same "
                         f"command again")
    paths = []
    for split, info in record["splits"].items():
        rows = []
        for _, s, sid, im, _ in frames:
            if s == split:
                rec = recs[(s, sid, im)]
                rows += [{"scene_id": sid, "im_id": im, "obj_id": d["obj_id"], "score": d["score"], "R": d["R"],
                          "t": d["t"], "time": rec["seconds"]} for d in rec["detections"]]
        paths.append(write_results(output / info["results"], rows))
    if len(paths) > 1:
        print(f"detect: one results CSV per split: {', '.join(p.name for p in paths)}", file=log)
    return paths[0]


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
    preset = pipeline.preset_name(preset)
    c = lmod.resolve(preset, **conf)
    output = Path(output).resolve()
    views = lmod.check_views(inputs["views"])
    model_dir = Path(inputs.get("model") or output / "model").resolve()
    inputs = dict(inputs, dataset=str(Path(inputs["dataset"]).resolve()), model=str(model_dir),
                  views={str(o): str(d) for o, d in sorted(views.items())}, protocol=canonical(inputs.get("protocol")))
    unknown = sorted(set(inputs.get("objects") or ()) - set(views))
    if unknown:
        raise InputError(f"--objects {unknown} have no views folder (given for {sorted(views)})")
    frames = frames_of(inputs)
    record = json.loads(json.dumps({"method": "linemod", "conf": c, "train": train_conf, "preset": preset,
                                    "inputs": inputs}))
    with output_lock(output, "detect", is_file=True, log=log):
        rf.classify(output)           # a foreign folder is refused before anything is trained into it
        det = lmod.LinemodDetector(lmod.trained(views, train_conf, model_dir, overwrite, log), c)
        return run_frames(det, frames, record, output, overwrite, False, log, first_frame(det, frames))
