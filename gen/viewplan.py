"""What a view render will produce, decided without Blender: the model as the renderer loads
it, the views to render (poses, camera) and each view's crop box.

Blender-safe: numpy and the standard library only. Conventions (``gen/conventions.py``):
millimetres, OpenCV camera, ``x_cam = R @ x_model + t``.
"""
from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from . import conventions, viewsampling
from .errors import InputError
from .rotations import is_rotation

VIEWS_FORMAT = "patchvote-views/1"


def read_mesh(path, units: str = "auto") -> dict:
    """Read a PLY or prepared NPZ as the Blender renderers do, with numpy alone (the host-side loader,
    :func:`gen.models.load_model`, gives a :class:`gen.models.Model`). Returns a dict: vertices (N, 3)
    float64 mm, faces (M, 3) int64, colors (N, 3) float32 sRGB or None, units (what was decided) and
    warnings (a list of str)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"model file not found: {path}")
    suffix = path.suffix.lower()
    if suffix == ".ply":
        from gen.formats.ply import read_ply
        m = read_ply(path)
    elif suffix == ".npz":
        try:
            with np.load(path, allow_pickle=False) as z:
                m = {"vertices": z["vertices"].astype(np.float64), "faces": z["faces"].astype(np.int64),
                     "colors": z["colors"].astype(np.float32) if "colors" in z.files else None}
                if units == "auto":
                    units = str(z["units"]) if "units" in z.files else "mm"
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
            raise InputError(f"{path}: not a prepared model ({type(exc).__name__}: {exc}); write it with "
                             f"'gen prepare MODEL --out DIR'") from None
    else:
        raise InputError(f"{path}: unknown model format {suffix!r} for the Blender renderer; "
                         f"expected .ply or a .npz from 'gen prepare' (which also reads .obj and .stl)")
    v, f = m["vertices"], m["faces"]
    if len(f) == 0:
        raise InputError(f"{path}: the mesh has no faces; nothing to render")
    if not np.all(np.isfinite(v)):
        raise InputError(f"{path}: {int((~np.isfinite(v)).any(1).sum())} vertices are NaN or infinite")
    if f.min() < 0 or f.max() >= len(v):
        raise InputError(f"{path}: face indices out of range 0..{len(v) - 1}")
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
            try:
                Rin, tin = np.asarray(ps["R"], np.float64), np.asarray(ps["t"], np.float64)
            except (KeyError, TypeError, ValueError):
                raise InputError(f"poses[{i}]: expected {{'R': 9 numbers row-major, 't': 3 numbers (mm)}}, "
                                 f"got {str(ps)[:80]}") from None
            if Rin.size != 9 or tin.size != 3 or not (np.isfinite(Rin).all() and np.isfinite(tin).all()):
                raise InputError(f"poses[{i}]: R must hold 9 finite numbers and t 3 (mm), got {str(ps)[:80]}")
            R = conventions.check_shape(f"poses[{i}].R", Rin.reshape(3, 3), (3, 3), np.float64)
            if not is_rotation(R):
                raise InputError(f"poses[{i}].R is not a rotation matrix: {R.tolist()}")
            # annotations store rotations to a few digits: render the nearest rotation (SVD)
            u, _, vt = np.linalg.svd(R)
            R = u @ vt
            t = conventions.check_shape(f"poses[{i}].t", tin.reshape(-1), (3,), np.float64)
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


PLAN_KEYS = ("format", "K", "width", "height", "level", "centre", "config", "views")
MODEL_CONTENT = ("sha256", "units_in_file", "vertices", "faces", "colored")   # views.json's 'model', less 'path'


def same_plan(a: dict, b: dict) -> bool:
    """Whether views plans ``a`` and ``b`` (views.json) render the same pixels: the same camera,
    configuration and views, and a model of the same content (sha256, units, size, colour). Where
    the model file lies (its path) does not count: a moved mesh or a moved views folder stays valid
    (:func:`moved_note` says so)."""
    ma, mb = a.get("model") or {}, b.get("model") or {}
    return all(a.get(k) == b.get(k) for k in PLAN_KEYS) and all(ma.get(k) == mb.get(k) for k in MODEL_CONTENT)


def moved_note(a: dict, b: dict) -> str | None:
    """A note (one line) where plans ``a`` (the views folder's) and ``b`` (this run's) are the same
    (:func:`same_plan`) but name the model by other paths; None otherwise."""
    was, now = (a.get("model") or {}).get("path"), (b.get("model") or {}).get("path")
    if not same_plan(a, b) or was == now:
        return None
    return (f"note: the views were made from {was}; {now} has the same content (sha256 "
            f"{str(b['model'].get('sha256'))[:12]}), so they stay valid")
