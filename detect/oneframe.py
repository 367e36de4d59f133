"""The detection stage on one RGB-D frame given as files (``detect run --rgb --depth --K``):
``one_frame(conf, inputs, output, overwrite=False) -> Path``.

inputs: {'rgb': colour PNG (grey is repeated to 3 channels, alpha dropped), 'depth': single-channel
PNG (uint16, 0 = no depth), 'K': [fx, fy, cx, cy] px, 'depth_scale': mm per depth unit,
'codebook': folder, 'objects': [ids] or None (every object of the codebook)}. Writes, in
``output``, ``detections.json`` ({'inputs' as given, as text; 'timings_ms' per stage;
'detections' [each as :func:`detect.runfolder.detection_record` makes it, best first]}) and, with
``pictures``, the frame's pictures in ``pictures/`` (:mod:`detect.pictures`). The inputs, the
codebook and the conf are checked before anything is written; an existing ``detections.json`` is
refused unless ``overwrite``. A BOP dataset's frames go through :mod:`detect.run` instead.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from gen.errors import InputError, OutputError
from gen.formats.fileio import atomic_write_bytes
from gen.formats.lock import output_lock
from gen.formats.png import read_png

from . import pipeline
from .runfolder import detection_record, jsonable


def one_frame(conf: dict, inputs: dict, output, overwrite: bool = False, preset: str = "default",
              pictures: bool = True, log=None) -> Path:
    """Detect in the frame ``inputs`` names (module docstring); returns ``output/detections.json``."""
    log = sys.stderr if log is None else log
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
    det = pipeline.Detector(inputs["codebook"], inputs.get("descriptor"), conf=pipeline.resolve(preset, **(conf or {})))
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
               "detections": [detection_record(det, d) for d in found]}
        atomic_write_bytes(path, json.dumps(rec, default=jsonable, indent=1).encode())
    return path
