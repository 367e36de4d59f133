"""Render the synthetic RGB-D views of one CAD model on a refined icosahedron.

Usage (Blender's own Python, e.g. Debian's Blender 3.4)::

    blender -b --factory-startup --python-exit-code 1 -P gen/render_views.py -- \\
        --model model.ply --out views/obj_000001 [--preset default] [--level 2] \\
        [--radii 800] [--hemisphere] [--inplane 0 ...] [--units auto] [--overwrite]

or with the ``bpy`` wheel (4.2 to 5.x) in its own environment::

    python gen/render_views.py -- --model model.ply --out views/obj_000001

Writes ``<out>/views.json`` (K, image size, every view's pose, the resolved
configuration, Blender's version) and one EXR per view, ``<out>/<id:06d>.exr``
(format in :mod:`gen.viewfile`). Deterministic; resumable: finished views are
skipped, and an output folder holding views of other settings is refused
unless ``--overwrite`` is given. Models: PLY (read in numpy) or the ``.npz``
written by ``gen prepare`` (for OBJ, STL, textures and repaired meshes).
Only bpy, mathutils, numpy, the standard library and the project's
Blender-safe modules are imported here.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from gen import conventions, presets, viewsampling  # noqa: E402
from gen.exrfile import read_exr  # noqa: E402
from gen.fileio import atomic_write_bytes, ensure_writable_dir  # noqa: E402

VIEWS_FORMAT = "patchvote-views/1"


def load_model(path, units: str = "auto") -> dict:
    """Load a PLY or prepared NPZ. Returns vertices (N, 3) float64 mm, faces (M, 3) int64,
    colors (N, 3) float32 sRGB or None, units (what was decided) and a warning list."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"model file not found: {path}")
    suffix = path.suffix.lower()
    if suffix == ".ply":
        from gen.plyfile import read_ply
        m = read_ply(path)
    elif suffix == ".npz":
        with np.load(path, allow_pickle=False) as z:
            m = {"vertices": z["vertices"].astype(np.float64), "faces": z["faces"].astype(np.int64),
                 "colors": z["colors"].astype(np.float32) if "colors" in z.files else None}
            if units == "auto":
                units = str(z["units"]) if "units" in z.files else "mm"
    else:
        raise ValueError(f"{path}: unknown model format {suffix!r} for the Blender renderer; "
                         f"expected .ply or a .npz from 'gen prepare' (which also reads .obj and .stl)")
    v, f = m["vertices"], m["faces"]
    if len(f) == 0:
        raise ValueError(f"{path}: the mesh has no faces; nothing to render")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{path}: {int((~np.isfinite(v)).any(1).sum())} vertices are NaN or infinite")
    if f.min() < 0 or f.max() >= len(v):
        raise ValueError(f"{path}: face indices out of range 0..{len(v) - 1}")
    decided = conventions.detect_units(v, str(path)) if units == "auto" else units
    m["vertices"] = v * conventions.unit_scale(decided)
    m["units"] = decided
    m["warnings"] = [] if m["colors"] is not None else [f"{path}: no vertex colour; rendering grey"]
    return m


def plan(conf: dict, model: dict) -> dict:
    """The views to render: poses and everything that determines the pixels (no bpy)."""
    K = conventions.check_intrinsics(conf["K"], conf["width"], conf["height"])
    v = model["vertices"]
    if conf["centre"] == "bbox":
        centre = (v.min(0) + v.max(0)) / 2.0
    elif conf["centre"] == "origin":
        centre = np.zeros(3)
    else:
        centre = np.asarray(conf["centre"], np.float64)
    if conf.get("poses"):
        views = []
        for i, ps in enumerate(conf["poses"]):
            R = conventions.check_shape(f"poses[{i}].R", np.reshape(ps["R"], (3, 3)), (3, 3), np.float64)
            if not np.allclose(R @ R.T, np.eye(3), atol=1e-2) or np.linalg.det(R) < 0:
                raise ValueError(f"poses[{i}].R is not a rotation matrix: {R.tolist()}")
            # annotations store rotations to a few digits: render the nearest rotation (SVD)
            u, _, vt = np.linalg.svd(R)
            R = u @ vt
            t = conventions.check_shape(f"poses[{i}].t", np.reshape(ps["t"], -1), (3,), np.float64)
            views.append({"id": i, "file": f"{i:06d}.exr", "R": R.reshape(-1).tolist(), "t": t.tolist(),
                          "vertex": -1, "radius": float(np.linalg.norm(t)), "inplane": 0.0})
        return {"format": VIEWS_FORMAT, "K": K.tolist(), "width": int(conf["width"]), "height": int(conf["height"]),
                "level": None, "centre": centre.tolist(), "config": conf, "views": views}
    s = viewsampling.sample_views(conf["level"], conf["radii"], conf["hemisphere"], conf["inplane"], centre)
    views = [{"id": i, "file": f"{i:06d}.exr", "R": s["R"][i].reshape(-1).tolist(), "t": s["t"][i].tolist(),
              "vertex": int(s["vertex"][i]), "radius": float(s["radius"][i]), "inplane": float(s["inplane"][i])}
             for i in range(len(s["R"]))]
    return {"format": VIEWS_FORMAT, "K": K.tolist(), "width": int(conf["width"]), "height": int(conf["height"]),
            "level": int(conf["level"]), "centre": centre.tolist(), "config": conf, "views": views}


def crop_box(vertices, K, R, t, width, height, margin):
    """Pixel box (x0, y0, x1, y1) inclusive holding the projected model, or None if it is off-image."""
    P = vertices @ np.asarray(R).T + np.asarray(t)
    P = P[P[:, 2] > 1.0]
    if len(P) == 0:
        return None
    uv = conventions.project(P, K)
    x0 = max(0, int(np.floor(uv[:, 0].min())) - margin)
    y0 = max(0, int(np.floor(uv[:, 1].min())) - margin)
    x1 = min(width - 1, int(np.ceil(uv[:, 0].max())) + margin)
    y1 = min(height - 1, int(np.ceil(uv[:, 1].max())) + margin)
    if x1 < x0 or y1 < y0:
        return None
    return x0, y0, x1, y1


TEMPLATES = Path(__file__).resolve().parents[1] / "blend_templates"


def template_spec() -> dict:
    return json.loads((TEMPLATES / "views_scene.json").read_text())


def template_path(bs) -> Path:
    """``blend_templates/build/views_<major>.<minor>.blend`` for the running Blender."""
    v = bs.version()
    return TEMPLATES / "build" / f"views_{v[0]}.{v[1]}.blend"


def open_template(bs):
    """Load the template for this Blender version, building (and caching) it if absent."""
    tpl = template_spec()
    path = template_path(bs)
    if not path.exists():
        from blend_templates.make_templates import make
        make(path)
    return bs.load_template(path, tpl)


@contextlib.contextmanager
def quiet_stdout():
    """Silence Blender's per-render log lines (C-level stdout), keep ours on stderr."""
    sys.stdout.flush()
    saved = os.dup(1)
    null = os.open(os.devnull, os.O_WRONLY)
    os.dup2(null, 1)
    try:
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(null)
        os.close(saved)


def _same_plan(a: dict, b: dict) -> bool:
    keys = ("format", "K", "width", "height", "level", "centre", "config", "views", "model")
    return all(a.get(k) == b.get(k) for k in keys)


def main(conf: dict, model_path, output, overwrite: bool = False, units: str = "auto", log=sys.stderr) -> Path:
    """Render every view of ``model_path`` into ``output``; skips views already on disk. Returns output."""
    from gen import blender_scene as bs
    from gen.viewfile import blender_layers, write_view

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
        if not _same_plan(old, p):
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
                    raise RuntimeError(f"Blender rendered a {layers['z'].shape} region, expected {exp}")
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
    return run_reporting_errors("render_views", main, conf, a.model, a.out, overwrite=a.overwrite, units=a.units)


def blender_argv() -> list[str]:
    """The arguments after '--' (how Blender passes a script its own arguments)."""
    return sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []


def run_reporting_errors(prog: str, fn, *args, **kwargs) -> int:
    """Call ``fn``; a ValueError, OSError or RuntimeError becomes one 'prog: error: ...' line and exit code 2."""
    try:
        fn(*args, **kwargs)
    except (ValueError, OSError, RuntimeError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    code = cli()
    if code:
        sys.exit(code)
