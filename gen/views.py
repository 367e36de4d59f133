"""The render-views stage on the host: prepare the model, run Blender, check the result.

``main(conf, model, output, overwrite=False) -> Path`` (hloc style) skips work
already on disk: finished views are kept and the prepared model is reused.
Layout of ``output`` (one folder per object): ``model.npz`` (prepared mesh, mm),
``models_info.json`` entry in ``model_info.json``, ``views.json`` and
``<id:06d>.exr`` (see :mod:`gen.formats.viewfile`).
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from .launcher import run_script
from .conventions import backproject
from .formats.fileio import atomic_write_bytes, ensure_writable_dir
from .models import Model, load_model, model_info, repair, save_prepared
from .formats.viewfile import read_view, read_views_index


def prepare(model, output: Path, units: str = "auto", do_repair: bool = False, log=sys.stderr) -> Path:
    """Write ``output/model.npz`` and ``output/model_info.json`` from a mesh file or a Model."""
    m = model if isinstance(model, Model) else load_model(model, units)
    if do_repair:
        m = repair(m)
    ensure_writable_dir(output)  # after loading: a refused model leaves no folder behind
    for line in m.report:
        print(f"prepare: {line}", file=log)
    info = model_info(m)
    npz = save_prepared(m, output / "model.npz")
    atomic_write_bytes(output / "model_info.json",
                       json.dumps({"source": m.source, "report": m.report, "models_info": info}, indent=1).encode())
    return npz


def main(conf: dict, model, output, overwrite: bool = False, units: str = "auto", do_repair: bool = False,
         blender: str | None = None, log=sys.stderr) -> Path:
    """Render the views of ``model`` (a path or a :class:`gen.models.Model`) into ``output``. Returns output."""
    output = Path(output)
    index = output / "views.json"
    if index.exists() and not overwrite:
        done = read_views_index(output)
        if done.get("complete") and done.get("config") == json.loads(json.dumps(conf)):
            print(f"views: {output} is complete; skipping", file=log)
            return output
    npz = output / "model.npz"
    if overwrite or not npz.exists():
        prepare(model, output, units, do_repair, log)
    args = ["--model", npz, "--out", output, "--config-json", json.dumps(conf)]
    if overwrite:
        args.append("--overwrite")
    run_script("gen/render_views.py", args, blender=blender, echo=log)
    return output


def check(output) -> dict:
    """Back-project every view's depth with K and its pose and compare with its object coordinates.

    Returns {'views', 'pixels', 'median_mm', 'p99_mm', 'max_mm', 'mask_is_depth', 'mean_bytes'}.
    """
    output = Path(output)
    p = read_views_index(output)
    K = np.asarray(p["K"])
    errs, sizes, mask_ok = [], [], True
    for v in p["views"]:
        f = output / v["file"]
        d = read_view(f, crop=True)
        sizes.append(f.stat().st_size)
        mask_ok &= bool(np.array_equal(d["mask"], d["depth"] > 0))
        R, t = np.asarray(v["R"]).reshape(3, 3), np.asarray(v["t"])
        P = backproject(d["depth"], K, offset=d["box"][:2])
        X = (P - t) @ R
        errs.append(np.linalg.norm(X - d["xyz"], axis=-1)[d["mask"]])
    e = np.concatenate(errs) if errs else np.zeros(0)
    return {"views": len(p["views"]), "pixels": int(e.size),
            "median_mm": float(np.median(e)) if e.size else float("nan"),
            "p99_mm": float(np.percentile(e, 99)) if e.size else float("nan"),
            "max_mm": float(e.max()) if e.size else float("nan"), "mask_is_depth": mask_ok,
            "mean_bytes": float(np.mean(sizes)) if sizes else 0.0}

