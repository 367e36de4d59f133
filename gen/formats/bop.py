"""Reading (and writing) the BOP format: the owner of its conventions here.

BOP (bop.felk.cvut.cz) conventions: millimetres; ``cam_K`` is a row-major 3x3;
``cam_R_m2c`` a row-major 3x3 rotation and ``cam_t_m2c`` (mm) map model to
OpenCV camera coordinates, x_cam = R @ x_model + t; depth PNGs are uint16 and
``depth * depth_scale`` gives mm; ids are zero-padded to 6 digits in file names
and plain integers (as strings) in JSON keys; boxes are (x, y, width, height) in pixels.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..errors import FormatError

from ..conventions import check_intrinsics
from .fileio import atomic_write_bytes


class BopError(FormatError):
    """A BOP file with missing or malformed content; the message names the file and the field."""


def _load(path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise BopError(f"{path}: file not found")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise BopError(f"{path}: not valid JSON ({exc})") from exc


def _matrix(path, key, value, shape) -> np.ndarray:
    a = np.asarray(value, np.float64)
    if a.size != int(np.prod(shape)):
        raise BopError(f"{path}: {key} has {a.size} values, expected {int(np.prod(shape))}")
    return a.reshape(shape)


def _ids(path, d: dict) -> dict:
    out = {}
    for k, v in d.items():
        try:
            out[int(k)] = v
        except ValueError:
            raise BopError(f"{path}: key {k!r} is not an integer id") from None
    return dict(sorted(out.items()))


def read_camera(path) -> dict:
    """Dataset ``camera.json``. Returns {'K': (3, 3) float64, 'width', 'height', 'depth_scale'}."""
    d = _load(path)
    for k in ("fx", "fy", "cx", "cy", "width", "height"):
        if k not in d:
            raise BopError(f"{path}: missing field {k!r}")
    K = np.array([[d["fx"], 0.0, d["cx"]], [0.0, d["fy"], d["cy"]], [0.0, 0.0, 1.0]])
    try:
        check_intrinsics(K, d["width"], d["height"])
    except ValueError as exc:
        raise BopError(f"{path}: {exc}") from exc
    return {"K": K, "width": int(d["width"]), "height": int(d["height"]),
            "depth_scale": float(d.get("depth_scale", 1.0))}


def read_scene_camera(path) -> dict:
    """``scene_camera.json``: {im_id: {'K': (3, 3), 'depth_scale': float, optional 'R_w2c', 't_w2c' (mm)}}."""
    out = {}
    for im, e in _ids(path, _load(path)).items():
        if "cam_K" not in e:
            raise BopError(f"{path}: image {im} lacks 'cam_K'")
        rec = {"K": _matrix(path, f"[{im}].cam_K", e["cam_K"], (3, 3)),
               "depth_scale": float(e.get("depth_scale", 1.0))}
        if "cam_R_w2c" in e:
            rec["R_w2c"] = _matrix(path, f"[{im}].cam_R_w2c", e["cam_R_w2c"], (3, 3))
            rec["t_w2c"] = _matrix(path, f"[{im}].cam_t_w2c", e["cam_t_w2c"], (3,))
        out[im] = rec
    return out


def read_scene_gt(path) -> dict:
    """``scene_gt.json``: {im_id: [{'obj_id': int, 'R': (3, 3) float64, 't': (3,) float64 mm}, ...]}."""
    out = {}
    for im, lst in _ids(path, _load(path)).items():
        recs = []
        for j, e in enumerate(lst):
            for k in ("obj_id", "cam_R_m2c", "cam_t_m2c"):
                if k not in e:
                    raise BopError(f"{path}: image {im} instance {j} lacks {k!r}")
            recs.append({"obj_id": int(e["obj_id"]), "R": _matrix(path, f"[{im}][{j}].cam_R_m2c", e["cam_R_m2c"], (3, 3)),
                         "t": _matrix(path, f"[{im}][{j}].cam_t_m2c", e["cam_t_m2c"], (3,))})
        out[im] = recs
    return out


def read_scene_gt_info(path) -> dict:
    """``scene_gt_info.json``: {im_id: [{'bbox_obj': (x, y, w, h), 'bbox_visib', 'px_count_all', ...}]}."""
    return {im: [dict(e) for e in lst] for im, lst in _ids(path, _load(path)).items()}


def read_models_info(path) -> dict:
    """``models_info.json``: {obj_id: {'diameter': mm, 'min_x', ..., 'size_z', optional symmetries}}."""
    out = {}
    for oid, e in _ids(path, _load(path)).items():
        if "diameter" not in e:
            raise BopError(f"{path}: object {oid} lacks 'diameter'")
        out[oid] = dict(e)
    return out


def mask_bbox(mask, offset=(0, 0)) -> list[int] | None:
    """BOP box of a mask: [x, y, w, h] with w = x_max - x_min and h = y_max - y_min (bop_toolkit's
    ``calc_2d_bbox`` convention: w and h are one less than the pixel extent). None for an empty mask.
    offset: (col, row) of mask[0, 0] in the image."""
    ys, xs = np.nonzero(np.asarray(mask))
    if len(xs) == 0:
        return None
    x0, y0 = int(xs.min()) + int(offset[0]), int(ys.min()) + int(offset[1])
    return [x0, y0, int(xs.max() - xs.min()), int(ys.max() - ys.min())]


def _fmt(x):
    return float(x) if isinstance(x, (float, np.floating)) else x


def write_json(path, data) -> Path:
    """Write BOP-style JSON atomically (keys as strings, numpy converted to lists)."""
    def conv(o):
        if isinstance(o, dict):
            return {str(k): conv(v) for k, v in o.items()}
        if isinstance(o, (list, tuple)):
            return [conv(v) for v in o]
        if isinstance(o, np.ndarray):
            return [conv(v) for v in o.tolist()]
        if isinstance(o, (np.integer,)):
            return int(o)
        if isinstance(o, (np.floating,)):
            return float(o)
        return o
    path = Path(path)
    atomic_write_bytes(path, json.dumps(conv(data), indent=2).encode())
    return path


def diameter(vertices) -> float:
    """Largest distance between two vertices, exactly (bop_toolkit's ``models_info`` diameter),
    in the vertices' units. vertices: (N, 3) float.

    No point p is farther than ``|p - c| + r`` from any other (c any centre, r the largest
    ``|q - c|``). Farthest-point hops give a long pair, whose length d is a lower bound; only
    points whose bound (the least over a few centres, tightened on the survivors) reaches d can
    end the diameter, and the exact search runs over those alone (2 to ~2,000 of the LineMOD
    meshes' 6,000-23,000 vertices), in blocks.
    """
    v = np.asarray(vertices, np.float64).reshape(-1, 3)
    if len(v) < 2:
        return 0.0
    a = v[int(np.argmax(np.linalg.norm(v - v.mean(0), axis=1)))]
    for _ in range(4):
        da = np.linalg.norm(v - a, axis=1)
        b = v[int(np.argmax(da))]
        best = float(da.max())
        a, b = b, a
    cand = v
    for _ in range(4):
        ub = np.full(len(cand), np.inf)
        for c in (cand.mean(0), (cand.min(0) + cand.max(0)) / 2, (a + b) / 2):
            dc = np.linalg.norm(cand - c, axis=1)
            ub = np.minimum(ub, dc + dc.max())
        cand = cand[ub >= best * (1 - 1e-12)]
    for k in range(0, len(cand), 256):
        blk = cand[k:k + 256]
        best = max(best, float(np.sqrt(((blk[:, None, :] - cand[None]) ** 2).sum(-1)).max()))
    return best


def models_info_entry(vertices) -> dict:
    """BOP ``models_info.json`` entry of a model: ``diameter`` (exact, :func:`diameter`),
    ``min_x/y/z`` and ``size_x/y/z``, all in mm. vertices: (N, 3) float, mm."""
    v = np.asarray(vertices, np.float64).reshape(-1, 3)
    lo, hi = v.min(0), v.max(0)
    return {"diameter": diameter(v), "min_x": float(lo[0]), "min_y": float(lo[1]), "min_z": float(lo[2]),
            "size_x": float(hi[0] - lo[0]), "size_y": float(hi[1] - lo[1]), "size_z": float(hi[2] - lo[2])}


def write_models_info(path, infos: dict) -> Path:
    """``models_info.json`` from {obj_id: entry} (entries from :func:`gen.models.model_info`)."""
    return write_json(path, {int(k): {kk: _fmt(vv) for kk, vv in v.items()} for k, v in sorted(infos.items())})
