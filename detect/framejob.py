"""One frame of a dataset run detected into its record: :func:`detect_frame`, the work
:func:`detect.run.run_frames` does a frame here and :mod:`detect.cluster`'s workers do on Ray.
The record's fields: :mod:`detect.run` (module docstring) and :mod:`detect.runfolder`."""
from __future__ import annotations

import shutil
import time

from gen.errors import FormatError, InputError

from . import runfolder as rf


def _where(split: str, sid: int, im: int) -> str:
    return f"frame {split + '/' if split else ''}{sid}/{im}"


def _failed(sc, split, sid, im, objs, status: str, reason: str, files=None) -> dict:
    from gen.formats.bopscene import file_fingerprint
    files = files or {k: file_fingerprint(sc.path(k, im)) for k in ("rgb", "depth")}
    return {"split": split, "scene_id": sid, "im_id": im, "objects": objs, "status": status, "reason": reason,
            "files": files, "detections": []}


def detect_frame(det, sc, split, sid, im, objs, output, pictures, log, f=None) -> dict:
    """The record of one frame, detected now (its pictures written, stale ones removed)."""
    where = _where(split, sid, im)
    pic = rf.picture_dir(output, split, sid, im)
    if pic.exists():
        shutil.rmtree(pic)
    if f is None:
        missing = [str(sc.path(k, im)) for k in ("rgb", "depth") if not sc.path(k, im).is_file()]
        if missing:
            print(f"detect: {where}: missing: {', '.join(missing)}", file=log)
            return _failed(sc, split, sid, im, objs, "missing", f"{', '.join(missing)}: missing")
        try:
            f = sc.frame(im)
        except (FormatError, OSError, ValueError) as exc:
            print(f"detect: {where}: skipped, cannot be read: {exc}", file=log)
            return _failed(sc, split, sid, im, objs, "unreadable", str(exc))
    info: dict = {}
    t0 = time.perf_counter()
    try:
        found = det(f["rgb"], f["depth"], f["K"], objects=objs, info=info)
    except InputError as exc:      # this frame's data, not the run's: the others go on
        print(f"detect: {where}: skipped: {exc}", file=log)
        return _failed(sc, split, sid, im, objs, "unreadable", str(exc), f.get("files"))
    secs = time.perf_counter() - t0
    rec = {"split": split, "scene_id": sid, "im_id": im, "status": "detected", "objects": objs,
           "files": f.get("files"), "seconds": secs, "timings_ms": info["timings"],
           **{k: int(len(info[k])) for k in ("samples", "votes", "modes", "matches") if k in info},
           "hypotheses": info["hypotheses"],
           "detections": [rf.detection_record(det, d) for d in found]}
    if pictures:
        from . import pictures as pics
        pics.frame_pictures(pic, f["rgb"], f["depth"], f["K"], info, found, det, gt=f["gt"] if sc.gt else None)
    return rec
