"""Render the synthetic RGB-D views of one CAD model on a refined icosahedron.

Usage (Blender's own Python, e.g. Debian's Blender 3.4)::

    blender -b --factory-startup --python-exit-code 1 -P gen/render_views.py -- \\
        --model model.ply --out views/obj_000001 [--preset default] [--level 2] \\
        [--radii 800] [--hemisphere] [--inplane 0 ...] [--units auto] [--overwrite]

or with the ``bpy`` wheel (4.2 to 5.x) in its own environment::

    python gen/render_views.py -- --model model.ply --out views/obj_000001

Writes ``<out>/views.json`` (K, image size, every view's pose, the resolved
configuration, Blender's version) and one EXR per view, ``<out>/<id:06d>.exr``
(format in :mod:`gen.formats.viewfile`). Deterministic; resumable: finished views are
skipped, and an output folder holding views of other settings is refused
unless ``--overwrite`` is given. Models: PLY (read in numpy) or the ``.npz``
written by ``gen prepare`` (for OBJ, STL, textures and repaired meshes).
Only bpy, mathutils, numpy, the standard library and the project's
Blender-safe modules are imported here.
"""
from __future__ import annotations

import argparse
import importlib.machinery
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

_ROOT = str(Path(__file__).resolve().parents[1])


class _OwnPackages:
    """Import gen and blend_templates from beside this script, and nothing else found there: an
    installed copy lies in a site-packages whose numpy 2, torch, ... must not reach Blender."""
    @staticmethod
    def find_spec(name, path=None, target=None):
        return importlib.machinery.PathFinder.find_spec(name, [_ROOT]) if name in ("gen", "blend_templates") else None


sys.meta_path.insert(0, _OwnPackages)

import numpy as np  # noqa: E402

from gen import conventions, presets  # noqa: E402
from gen.command import run  # noqa: E402
from gen.errors import InputError, RenderError  # noqa: E402
from gen.formats.exr import read_exr  # noqa: E402
from gen.formats.fileio import atomic_write_bytes, ensure_writable_dir  # noqa: E402
from gen.viewplan import crop_box, load_model, plan, same_plan  # noqa: E402


def main(conf: dict, model_path, output, overwrite: bool = False, units: str = "auto", log=sys.stderr) -> Path:
    """Render every view of ``model_path`` into ``output``; skips views already on disk. Returns output."""
    from gen.blender import scene as bs
    from gen.blender.runtime import open_template, quiet_stdout
    from gen.formats.viewfile import blender_layers, write_view

    output = Path(output)
    model = load_model(model_path, units)
    for w in model["warnings"]:
        print(f"warning: {w}", file=log)
    p = plan(conf, model)
    p["model"] = {"path": str(Path(model_path).resolve()), "units_in_file": model["units"],
                  "vertices": int(len(model["vertices"])), "faces": int(len(model["faces"])),
                  "colored": model["colors"] is not None}
    index = output / "views.json"
    if index.exists():
        old = json.loads(index.read_text())
        if not same_plan(old, p):
            if not overwrite:
                raise FileExistsError(f"{output} holds views rendered with other settings or another model; "
                                      f"pass --overwrite to replace them or choose another --out")
            for f in output.glob("*.exr"):
                f.unlink()
    ensure_writable_dir(output)
    p["blender"] = ".".join(str(x) for x in bs.version())
    p["complete"] = False
    atomic_write_bytes(index, json.dumps(p, indent=1).encode())

    todo = [v for v in p["views"] if not (output / v["file"]).exists()]
    print(f"render_views: {len(p['views'])} views of {model_path} (units: {model['units']}) -> {output}; "
          f"{len(p['views']) - len(todo)} already done", file=log)
    if todo:
        K = np.asarray(p["K"])
        W, H = p["width"], p["height"]
        scene = open_template(bs)
        space = bs.configure(scene, conf, K, W, H)
        colors = None if model["colors"] is None else conventions.srgb_to_linear(model["colors"])
        obj = bs.add_mesh(model["vertices"], model["faces"], colors)
        bs.attach(obj, space)
        tmp = Path(tempfile.mkdtemp(prefix="patchvote-render-", dir="/dev/shm" if os.path.isdir("/dev/shm") else None))
        t0 = time.time()
        try:
            for n, v in enumerate(todo, 1):
                R, t = np.asarray(v["R"]).reshape(3, 3), np.asarray(v["t"])
                box = crop_box(model["vertices"], K, R, t, W, H, conf["crop_margin"]) if conf["crop"] else (0, 0, W - 1, H - 1)
                if box is None:
                    box = (0, 0, 0, 0)
                bs.set_crop(scene, box, W, H)
                bs.set_model_pose(obj, R, t)
                raw = str(tmp / "raw.exr")
                with quiet_stdout():
                    bs.render_to(scene, raw)
                _, chans = read_exr(raw)
                layers = blender_layers(chans, raw)
                exp = (box[3] - box[1] + 1, box[2] - box[0] + 1)
                if layers["z"].shape != exp:
                    raise RenderError(f"Blender rendered a {layers['z'].shape} region, expected {exp}")
                write_view(output / v["file"], layers, box[:2], (W, H), v["id"], conf["exr_level"])
                if n == len(todo) or n % 10 == 0:
                    rate = n / (time.time() - t0)
                    print(f"  [{n:5d}/{len(todo)}] {rate:6.1f} views/s", file=log, flush=True)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        p["seconds"] = round(time.time() - t0, 3)
    p["complete"] = True
    atomic_write_bytes(index, json.dumps(p, indent=1).encode())
    return output


def parse_args(argv):
    ap = argparse.ArgumentParser(prog="render_views.py", description=__doc__.split("\n")[1],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True, help="PLY, or .npz from 'gen prepare'")
    ap.add_argument("--out", required=True, help="output folder for this object")
    presets.add_view_flags(ap)
    ap.add_argument("--poses", help="JSON list of explicit poses [{'R': 9 floats, 't': 3 floats mm}] instead of the sphere")
    ap.add_argument("--units", default="auto", choices=["auto", "mm", "cm", "m"])
    ap.add_argument("--no-crop", action="store_true")
    ap.add_argument("--config-json", help="a fully resolved configuration (as the 'gen' launcher passes it)")
    return ap.parse_args(argv)


def cli(argv=None) -> int:
    from gen.blender.runtime import blender_argv
    a = parse_args(blender_argv() if argv is None else argv)
    poses = None
    if a.poses:
        with open(a.poses) as fh:
            poses = json.load(fh)
    K = presets.K_from_flags(a.K)
    if a.config_json:
        conf = presets.resolve("default", **json.loads(a.config_json))
    else:
        conf = presets.resolve(a.preset, level=a.level, radii=a.radii, inplane=a.inplane, hemisphere=a.hemisphere,
                               width=a.width, height=a.height, K=K, threads=a.threads,
                               crop=False if a.no_crop else None, poses=poses)
    return run("render_views", main, conf, a.model, a.out, overwrite=a.overwrite, units=a.units)


if __name__ == "__main__":
    code = cli()
    if code:
        sys.exit(code)
