"""Reading (and writing) the BOP format: the owner of its conventions here.

BOP (bop.felk.cvut.cz) conventions: millimetres; ``cam_K`` is a row-major 3x3;
``cam_R_m2c`` a row-major 3x3 rotation and ``cam_t_m2c`` (mm) map model to
OpenCV camera coordinates, x_cam = R @ x_model + t; depth PNGs are uint16 and
``depth * depth_scale`` gives mm; ids are zero-padded to 6 digits in file names
and plain integers (as strings) in JSON keys; boxes are (x, y, width, height) in pixels.

The object ids of every command that takes meshes or views folders follow one rule, built on
BOP's model file names: :data:`ID_RULE`, :func:`object_ids`.
"""
from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from ..conventions import check_intrinsics
from ..errors import ConfError, FormatError
from ..rotations import ROTATION_TOL, is_rotation
from .fileio import atomic_write_bytes
from .jsonfile import finite_number, parse_json


MAX_SIDE = 1 << 31   # an image side in pixels is below this (a larger one is a corrupt file)


class BopError(FormatError):
    """A BOP file with missing or malformed content; the message names the file and the field."""


MODEL_NAME = re.compile(r"obj_(\d{6})\.ply")   # BOP's model file name: models/obj_NNNNNN.ply


def model_file_id(path) -> int | None:
    """The object id of a mesh file named exactly as BOP names its models, ``obj_NNNNNN.ply`` (6
    digits, id > 0); None for any other name (no digits are taken from other names)."""
    m = MODEL_NAME.fullmatch(Path(path).name)
    return int(m.group(1)) if m and int(m.group(1)) > 0 else None


ID_RULE = ("a views folder's recorded obj_id (model_info.json), else the number of a BOP model file name "
           "obj_NNNNNN.ply, else the position 1, 2, ...; refused, asking for --ids, where two inputs would get "
           "one id or only some inputs carry one")
"""The default object ids of every command that takes meshes or views folders (after ``--ids``,
which comes first), as each ``--ids`` help states it."""


def check_object_id(value, what: str) -> int:
    """``value`` as a positive integer object id; ConfError naming ``what`` otherwise."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ConfError(f"{what}: object id {value!r}; expected a positive integer (1, 2, ...)")
    return int(value)


def object_ids(paths: list, ids: list | None = None, recorded: list | None = None,
               flag: str = "--models") -> dict[int, tuple[str, str]]:
    """The object ids of a command's inputs (mesh files or views folders), by :data:`ID_RULE`.

    paths: the inputs in command-line order; ids: ``--ids`` (one per input) or None; recorded:
    per input, (id, where it is recorded) or None (a views folder's ``model_info.json``; None for
    mesh files); flag: the command's flag of the inputs, for the messages. Returns {obj_id:
    (path, where the id came from)} in input order, e.g. {5: ('obj_000005.ply', 'BOP file name
    obj_000005.ply')}, {1: ('driller.ply', 'position 1 of --models')}. ConfError naming the inputs
    (and asking for ``--ids``) for counts that differ (``ids`` or ``recorded`` against ``paths``),
    an id not positive, an id given twice, two inputs whose default ids are the same, and inputs
    of which some carry an id (recorded or a BOP name) and others none (numbering those by
    position would be a guess)."""
    paths = [str(p) for p in paths]
    if ids is not None:
        if len(ids) != len(paths):
            raise ConfError(f"--ids: {len(paths)} inputs but {len(ids)} ids; give one id per input")
        got = [(check_object_id(i, "--ids"), "--ids") for i in ids]
    else:
        recorded = list(recorded) if recorded is not None else [None] * len(paths)
        if len(recorded) != len(paths):
            raise ConfError(f"{flag}: {len(paths)} inputs but {len(recorded)} recorded ids; pass one entry per input "
                            f"(None where it records no id)")
        got = []
        for p, rec in zip(paths, recorded):
            oid = model_file_id(p) if rec is None else None
            got.append(rec if rec is not None else (oid, f"BOP file name {Path(p).name}") if oid else None)
        bare = [p for p, g in zip(paths, got) if g is None]
        if bare and len(bare) < len(paths):
            named = next((p, g) for p, g in zip(paths, got) if g is not None)
            raise ConfError(f"{named[0]} has object id {named[1][0]} ({named[1][1]}) but {', '.join(bare)} "
                            f"{'has' if len(bare) == 1 else 'have'} none (no recorded id, not a BOP model name "
                            f"obj_NNNNNN.ply), so numbering {'it' if len(bare) == 1 else 'them'} by position would "
                            f"be a guess; pass --ids, one id per input")
        if bare:
            got = [(n, f"position {n} of {flag}") for n in range(1, len(paths) + 1)]
    out: dict[int, tuple[str, str]] = {}
    for p, (oid, where) in zip(paths, got):
        if oid in out:
            if where == "--ids":
                raise ConfError(f"object id {oid} is given twice ({out[oid][0]} and {p}); give each input its own "
                                f"id with --ids")
            raise ConfError(f"{out[oid][0]} ({out[oid][1]}) and {p} ({where}) would both be object {oid}; give each "
                            f"input its own id with --ids")
        out[oid] = (p, where)
    return out


def _load(path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise BopError(f"{path}: file not found")
    try:
        return parse_json(path.read_bytes())
    except ValueError as exc:
        raise BopError(f"{path}: not valid JSON ({str(exc)[:200]}); write the file again") from None


def _kind(v) -> str:
    return {dict: "an object", list: "a list", str: "a string", bool: "a boolean"}.get(type(v), type(v).__name__)


def _obj(path, where: str, value) -> dict:
    if not isinstance(value, dict):
        raise BopError(f"{path}: {where} must be a JSON object, got {_kind(value)} ({json.dumps(value)[:60]})")
    return value


def _number(path, key: str, value, lo: float | None = None, integer: bool = False) -> float:
    """A finite JSON number (an int if ``integer``), > ``lo`` when given; else BopError naming the key."""
    if not finite_number(value) or (integer and not (isinstance(value, int) or float(value).is_integer())):
        raise BopError(f"{path}: {key} must be a finite {'integer' if integer else 'number'}, "
                       f"got {json.dumps(value)[:60]}")
    if lo is not None and not value > lo:
        raise BopError(f"{path}: {key} must be > {lo:g}, got {value}")
    return int(value) if integer else float(value)


def _matrix(path, key, value, shape) -> np.ndarray:
    n = int(np.prod(shape))
    flat = value
    while isinstance(flat, list) and flat and all(isinstance(r, list) for r in flat):
        flat = [x for r in flat for x in r]
    if not isinstance(flat, list) or not all(finite_number(x) for x in flat):
        raise BopError(f"{path}: {key} must be a list of {n} finite numbers, got {json.dumps(value)[:80]}")
    if len(flat) != n:
        raise BopError(f"{path}: {key} has {len(flat)} values, expected {n}")
    return np.asarray(flat, np.float64).reshape(shape)


def _rotation(path, key, value) -> np.ndarray:
    """A row-major 3x3 rotation (:func:`gen.rotations.is_rotation`: annotations keep a few digits)."""
    R = _matrix(path, key, value, (3, 3))
    if not is_rotation(R):
        raise BopError(f"{path}: {key} is not a rotation matrix (|R R^T - I| > {ROTATION_TOL} or det <= 0: "
                       f"{np.round(R, 4).tolist()}); fix the annotation")
    return R


def _intrinsics(path, key, value) -> np.ndarray:
    K = _matrix(path, key, value, (3, 3))
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise BopError(f"{path}: {key} has focal lengths fx={K[0, 0]:g} fy={K[1, 1]:g}; both must be > 0 "
                       f"(cam_K is row-major [fx, 0, cx, 0, fy, cy, 0, 0, 1])")
    if not np.allclose(K[2], [0, 0, 1]) or abs(K[1, 0]) > 1e-9:
        raise BopError(f"{path}: {key} is not a pinhole matrix (row-major [fx, 0, cx, 0, fy, cy, 0, 0, 1]), got "
                       f"{K.reshape(-1).tolist()}")
    return K


def depth_scale(path, key: str, value) -> float:
    """A BOP ``depth_scale`` (mm per depth PNG unit): a number in [0.01, 100]; a metre-like or
    negative scale raises BopError naming ``key``."""
    s = _number(path, key, value)
    if not 0.01 <= s <= 100:
        why = "metres-like (BOP depth is in mm)" if 0 < s < 0.01 else "out of range"
        raise BopError(f"{path}: {key} {s:g} is {why}; depth_scale gives millimetres per depth PNG unit "
                       f"(1.0 or 0.1 in BOP datasets), so it must lie in [0.01, 100]")
    return s


def _ids(path, d) -> dict:
    out = {}
    for k, v in _obj(path, "the top level", d).items():
        try:
            out[int(k)] = v
        except ValueError:
            raise BopError(f"{path}: key {k!r} is not an integer id") from None
    return dict(sorted(out.items()))


def read_camera(path) -> dict:
    """Dataset ``camera.json``. Returns {'K': (3, 3) float64, 'width', 'height', 'depth_scale'}."""
    d = _obj(path, "the top level", _load(path))
    for k in ("fx", "fy", "cx", "cy", "width", "height"):
        if k not in d:
            raise BopError(f"{path}: missing field {k!r}")
    fx, fy, cx, cy = (_number(path, k, d[k]) for k in ("fx", "fy", "cx", "cy"))
    W, H = (_number(path, k, d[k], 0, integer=True) for k in ("width", "height"))
    if not (W < MAX_SIDE and H < MAX_SIDE):
        raise BopError(f"{path}: image size {W:g}x{H:g} pixels is not a camera's; width and height must be "
                       f"below {MAX_SIDE}")
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    try:
        check_intrinsics(K, W, H)
    except ValueError as exc:
        raise BopError(f"{path}: {exc}") from exc
    return {"K": K, "width": W, "height": H, "depth_scale": depth_scale(path, "depth_scale", d.get("depth_scale", 1.0))}


def read_scene_camera(path) -> dict:
    """``scene_camera.json``: {im_id: {'K': (3, 3), 'depth_scale': float, optional 'R_w2c', 't_w2c' (mm)}}."""
    out = {}
    for im, e in _ids(path, _load(path)).items():
        _obj(path, f"image {im}", e)
        if "cam_K" not in e:
            raise BopError(f"{path}: image {im} lacks 'cam_K'")
        rec = {"K": _intrinsics(path, f"[{im}].cam_K", e["cam_K"]),
               "depth_scale": depth_scale(path, f"[{im}].depth_scale", e.get("depth_scale", 1.0))}
        if "cam_R_w2c" in e:
            rec["R_w2c"] = _rotation(path, f"[{im}].cam_R_w2c", e["cam_R_w2c"])
            if "cam_t_w2c" not in e:
                raise BopError(f"{path}: image {im} has cam_R_w2c but lacks 'cam_t_w2c'")
            rec["t_w2c"] = _matrix(path, f"[{im}].cam_t_w2c", e["cam_t_w2c"], (3,))
        out[im] = rec
    return out


def _list(path, where: str, value) -> list:
    if not isinstance(value, list):
        raise BopError(f"{path}: {where} must be a JSON list of instances, got {_kind(value)} "
                       f"({json.dumps(value)[:60]})")
    return value


def read_scene_gt(path) -> dict:
    """``scene_gt.json``: {im_id: [{'obj_id': int, 'R': (3, 3) float64, 't': (3,) float64 mm}, ...]}."""
    out = {}
    for im, lst in _ids(path, _load(path)).items():
        recs = []
        for j, e in enumerate(_list(path, f"image {im}", lst)):
            _obj(path, f"image {im} instance {j}", e)
            for k in ("obj_id", "cam_R_m2c", "cam_t_m2c"):
                if k not in e:
                    raise BopError(f"{path}: image {im} instance {j} lacks {k!r}")
            recs.append({"obj_id": _number(path, f"[{im}][{j}].obj_id", e["obj_id"], 0, integer=True),
                         "R": _rotation(path, f"[{im}][{j}].cam_R_m2c", e["cam_R_m2c"]),
                         "t": _matrix(path, f"[{im}][{j}].cam_t_m2c", e["cam_t_m2c"], (3,))})
        out[im] = recs
    return out


def read_scene_gt_info(path) -> dict:
    """``scene_gt_info.json``: {im_id: [{'bbox_obj': (x, y, w, h), 'bbox_visib', 'px_count_all', ...}]}."""
    out = {}
    for im, lst in _ids(path, _load(path)).items():
        recs = []
        for j, e in enumerate(_list(path, f"image {im}", lst)):
            _obj(path, f"image {im} instance {j}", e)
            for k in ("bbox_obj", "bbox_visib"):
                if k in e:
                    _matrix(path, f"[{im}][{j}].{k}", e[k], (4,))
            for k in ("px_count_all", "px_count_valid", "px_count_visib"):
                if k in e:
                    _number(path, f"[{im}][{j}].{k}", e[k], -1, integer=True)
            if "visib_fract" in e:
                _number(path, f"[{im}][{j}].visib_fract", e["visib_fract"])
            recs.append(dict(e))
        out[im] = recs
    return out


def read_models_info(path) -> dict:
    """``models_info.json``: {obj_id: {'diameter': mm, 'min_x', ..., 'size_z', optional symmetries}}."""
    out = {}
    for oid, e in _ids(path, _load(path)).items():
        _obj(path, f"object {oid}", e)
        if "diameter" not in e:
            raise BopError(f"{path}: object {oid} lacks 'diameter'")
        _number(path, f"[{oid}].diameter", e["diameter"], 0)
        for k in ("min_x", "min_y", "min_z", "size_x", "size_y", "size_z"):
            if k in e:
                _number(path, f"[{oid}].{k}", e[k])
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
