"""The rendered-view file: one EXR per view. Owner of the view-file contract.

Writing is Blender-safe (numpy + :mod:`gen.formats.exr`); reading uses the OpenEXR
library (imported lazily) and validates every channel.

Channels of ``<out>/<view id:06d>.exr`` (all lossless, ZIP compressed):

=========  ======  ==================================================================
channel    type    meaning
=========  ======  ==================================================================
R, G, B    HALF    colour, sRGB-encoded, in [0, 1] (like a camera image / 255)
depth.Z    FLOAT   planar depth along the camera's z axis, mm; 0 where the object is absent
xyz.X/Y/Z  FLOAT   model-frame coordinates of the surface point seen in the pixel, mm; NaN
                   where the object is absent
mask.Y     HALF    1 where the object is seen, else 0 (always equal to depth > 0)
=========  ======  ==================================================================

The EXR display window is the full image (width x height); the data window is
the object's tight box, so a view stores only the pixels around the object.
:func:`read_view` returns full-size arrays. Header strings: ``patchvote.format``
(``views-exr/1``) and ``patchvote.view`` (the view id).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..conventions import linear_to_srgb
from ..errors import FormatError
from ..rotations import ROTATION_TOL, is_rotation
from .exr import ExrError, read_exr, write_exr
from .jsonfile import finite_number, parse_json

FORMAT = "views-exr/1"
CHANNELS = {"R": "HALF", "G": "HALF", "B": "HALF", "depth.Z": "FLOAT", "xyz.X": "FLOAT",
            "xyz.Y": "FLOAT", "xyz.Z": "FLOAT", "mask.Y": "HALF"}


MAX_PIXELS = 1 << 26   # the largest display window read_view expands a view to (8192 x 8192)
INDEX = "views.json"
_REDO = "render the folder again (gen render-views ... --overwrite)"


class ViewsIndexError(FormatError):
    """A ``views.json`` that is not a views index; the message names the file, the view and the key."""


def _numbers(where: str, value, n: int) -> np.ndarray:
    """value as (n,) float64 of finite numbers, else ViewsIndexError naming ``where``."""
    flat = value if isinstance(value, list) else None
    if flat is not None and n == 9 and len(flat) == 3 and all(isinstance(r, list) for r in flat):
        flat = [x for r in flat for x in r]
    if flat is None or len(flat) != n or not all(finite_number(x) for x in flat):
        raise ViewsIndexError(f"{where}: expected {n} finite numbers, got {json.dumps(value)[:80]}; {_REDO}")
    return np.asarray(flat, np.float64)


def read_views_index(folder) -> dict:
    """Read and validate ``<folder>/views.json``, the index a view render writes beside its EXRs.

    Returns the parsed dict as written (``K`` 3x3 nested lists, pixels; ``width``, ``height`` int;
    ``views``: [{'id': int, 'file': '<id:06d>.exr', 'R': 9 floats row-major, 't': 3 floats mm, ...}];
    ``config``, ``complete`` ...). Raises ViewsIndexError (a FormatError) naming the file and, for a
    bad view, its id: malformed JSON, not an object, missing keys, K that is not an intrinsic
    matrix, a view without R or t, an R that is not a rotation.
    """
    from ..conventions import check_intrinsics

    path = Path(folder) / INDEX
    if not path.is_file():
        raise ViewsIndexError(f"{path}: not found; {Path(folder)} is not a views folder (render one with "
                              f"gen render-views)")
    try:
        p = parse_json(path.read_bytes())
    except ValueError as exc:
        raise ViewsIndexError(f"{path}: not valid JSON ({str(exc)[:200]}); {_REDO}") from None
    if not isinstance(p, dict):
        raise ViewsIndexError(f"{path}: expected a JSON object with K, width, height and views, "
                              f"got a {type(p).__name__}; {_REDO}")
    missing = [k for k in ("K", "width", "height", "views") if k not in p]
    if missing:
        raise ViewsIndexError(f"{path}: missing keys {missing}; {_REDO}")
    for k in ("width", "height"):
        if not isinstance(p[k], int) or isinstance(p[k], bool) or not 1 <= p[k] < 1 << 31:
            raise ViewsIndexError(f"{path}: {k} must be a positive integer below 2^31, got {str(p[k])[:40]}; "
                                  f"{_REDO}")
    K = _numbers(f"{path}: K", p["K"], 9).reshape(3, 3)
    try:
        check_intrinsics(K, p["width"], p["height"])
    except ValueError as exc:
        raise ViewsIndexError(f"{path}: {exc}; {_REDO}") from None
    if not isinstance(p["views"], list):
        raise ViewsIndexError(f"{path}: views must be a list, got a {type(p['views']).__name__}; {_REDO}")
    for i, v in enumerate(p["views"]):
        if not isinstance(v, dict):
            raise ViewsIndexError(f"{path}: views[{i}] must be an object, got {json.dumps(v)[:60]}; {_REDO}")
        vid = v.get("id")
        if not isinstance(vid, int) or isinstance(vid, bool) or vid < 0:
            raise ViewsIndexError(f"{path}: views[{i}] has id {vid!r}, expected a non-negative integer; {_REDO}")
        where = f"{path}: view {vid}"
        gone = [k for k in ("file", "R", "t") if k not in v]
        if gone:
            raise ViewsIndexError(f"{where} lacks {gone}; {_REDO}")
        f = v["file"]
        if not isinstance(f, str) or not f.endswith(".exr") or Path(f).name != f:
            raise ViewsIndexError(f"{where}: file must be a plain file name ending in .exr, got {f!r}; {_REDO}")
        R = _numbers(f"{where} R", v["R"], 9).reshape(3, 3)
        if not is_rotation(R):
            raise ViewsIndexError(f"{where}: R is not a rotation matrix (|R R^T - I| > {ROTATION_TOL} or det <= 0: "
                                  f"{np.round(R, 4).tolist()}); {_REDO}")
        _numbers(f"{where} t", v["t"], 3)
    return p


def blender_layers(channels: dict, path="render") -> dict:
    """Find Blender's passes in a raw multilayer render: Combined RGBA, planarz AOV, objcoord RGB.

    Returns dict with 'rgba' (h, w, 4), 'z' (h, w), 'xyz' (h, w, 3), all float32.
    """
    def find(suffix):
        hits = [k for k in channels if k.endswith(suffix)]
        if len(hits) != 1:
            raise ExrError(f"{path}: expected one channel ending in {suffix!r}, found {hits}; "
                           f"channels are {sorted(channels)}")
        return np.asarray(channels[hits[0]], np.float32)
    rgba = np.stack([find(f".Combined.{c}") for c in "RGBA"], -1)
    return {"rgba": rgba, "z": find(".planarz.X"), "xyz": np.stack([find(f".objcoord.{c}") for c in "RGB"], -1)}


def write_view(path, layers: dict, origin: tuple[int, int], size: tuple[int, int], view_id: int,
               level: int = 1) -> dict:
    """Convert a raw Blender render (see :func:`blender_layers`) and write the view file.

    origin: (col, row) of the raw render's first pixel in the full image; size: (width, height).
    Returns {'box': [x0, y0, x1, y1] inclusive or None if the object is not seen, 'bytes': n, 'pixels': n}.
    """
    mask = layers["rgba"][..., 3] > 0.5
    ys, xs = np.nonzero(mask)
    if len(ys):
        r0, r1, c0, c1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
    else:
        r0, r1, c0, c1 = 0, 1, 0, 1
    m = mask[r0:r1, c0:c1]
    rgb = linear_to_srgb(layers["rgba"][r0:r1, c0:c1, :3])
    z = np.where(m, layers["z"][r0:r1, c0:c1], 0.0).astype(np.float32)
    xyz = np.where(m[..., None], layers["xyz"][r0:r1, c0:c1], np.nan).astype(np.float32)
    ch = {"R": rgb[..., 0].astype(np.float16), "G": rgb[..., 1].astype(np.float16),
          "B": rgb[..., 2].astype(np.float16), "depth.Z": z, "xyz.X": xyz[..., 0],
          "xyz.Y": xyz[..., 1], "xyz.Z": xyz[..., 2], "mask.Y": m.astype(np.float16)}
    ox, oy = int(origin[0]) + int(c0), int(origin[1]) + int(r0)
    n = write_exr(path, ch, size, (ox, oy), compression="ZIP", level=level,
                  strings={"patchvote.format": FORMAT, "patchvote.view": str(view_id)})
    box = [ox, oy, ox + int(c1 - c0) - 1, oy + int(r1 - r0) - 1] if len(ys) else None
    return {"box": box, "bytes": n, "pixels": int(mask.sum())}


def read_view(path, crop: bool = False) -> dict:
    """Read and validate a view file.

    Returns a dict: ``rgb`` (H, W, 3) float32 sRGB in [0, 1]; ``depth`` (H, W) float32 mm, 0 = absent;
    ``xyz`` (H, W, 3) float32 mm model frame, NaN = absent; ``mask`` (H, W) bool;
    ``box`` [x0, y0, x1, y1] of the stored window (inclusive); ``size`` (W, H).
    With ``crop=True`` the arrays cover only the stored window (offset ``box[:2]``).
    Raises ExrError naming the file and the missing or malformed channel (NaN colour or depth included).
    """
    import OpenEXR  # host side only

    try:  # a truncated file opens, then fails on the header or the pixels
        f = OpenEXR.File(str(path), separate_channels=True)
        hdr = f.header()
        chans = f.channels()
    except Exception as exc:  # OpenEXR raises plain RuntimeError/OSError/ValueError
        raise ExrError(f"{path}: cannot be read as OpenEXR ({exc}); the file is truncated or corrupt: "
                       f"run the same render-views command again, which renders views that do not read back") from exc
    fmt = hdr.get("patchvote.format")
    if not isinstance(fmt, str):   # a string that is not UTF-8 comes as an OpaqueAttribute, whose str() raises
        fmt = None if fmt is None else f"<unreadable {type(fmt).__name__}>"
    if fmt != FORMAT:
        raise ExrError(f"{path}: not a patchvote view file (patchvote.format={fmt!r}, expected {FORMAT!r})")
    want = {"HALF": np.float16, "FLOAT": np.float32}
    for name, typ in CHANNELS.items():
        if name not in chans:
            raise ExrError(f"{path}: missing channel {name!r} (expected {sorted(CHANNELS)}); re-render the view")
        px = chans[name].pixels
        if px.dtype != want[typ]:
            raise ExrError(f"{path}: channel {name!r} has dtype {px.dtype}, expected {np.dtype(want[typ])}")
    (x0, y0), (x1, y1) = [tuple(int(v) for v in a) for a in hdr["dataWindow"]]
    (_, _), (W1, H1) = [tuple(int(v) for v in a) for a in hdr["displayWindow"]]
    W, H = W1 + 1, H1 + 1
    h, w = y1 - y0 + 1, x1 - x0 + 1
    for name in CHANNELS:
        if chans[name].pixels.shape != (h, w):
            raise ExrError(f"{path}: channel {name!r} has shape {chans[name].pixels.shape}, expected {(h, w)}")
    rgb = np.stack([chans[c].pixels for c in "RGB"], -1).astype(np.float32)
    depth = chans["depth.Z"].pixels.astype(np.float32)
    xyz = np.stack([chans[f"xyz.{c}"].pixels for c in "XYZ"], -1).astype(np.float32)
    mask = chans["mask.Y"].pixels > 0.5
    if not np.array_equal(mask, depth > 0):
        raise ExrError(f"{path}: mask.Y disagrees with depth.Z > 0 in {(mask != (depth > 0)).sum()} pixels")
    for name, a in (("R, G, B", rgb), ("depth.Z", depth)):
        if not np.isfinite(a).all():
            raise ExrError(f"{path}: {int((~np.isfinite(a)).sum())} values of channel {name} are NaN or infinite "
                           f"(depth is 0 where the object is absent, colour in [0, 1]); re-render the view")
    out = {"box": [x0, y0, x1, y1], "size": (W, H)}
    if not (W >= 1 and H >= 1 and W * H <= MAX_PIXELS):
        raise ExrError(f"{path}: display window {W}x{H} is not an image size patchvote renders (1 to "
                       f"{MAX_PIXELS} pixels); the file is corrupt: re-render the view")
    if crop:
        out.update(rgb=rgb, depth=depth, xyz=xyz, mask=mask)
        return out
    if x0 < 0 or y0 < 0 or x1 >= W or y1 >= H:
        raise ExrError(f"{path}: data window {out['box']} lies outside the {W}x{H} image")
    full = {"rgb": np.zeros((H, W, 3), np.float32), "depth": np.zeros((H, W), np.float32),
            "xyz": np.full((H, W, 3), np.nan, np.float32), "mask": np.zeros((H, W), bool)}
    for k, v in (("rgb", rgb), ("depth", depth), ("xyz", xyz), ("mask", mask)):
        full[k][y0:y1 + 1, x0:x1 + 1] = v
    out.update(full)
    return out


def verify_view(path, view_id: int, size: tuple[int, int]) -> str | None:
    """Why view file ``path`` cannot be trusted, or None if it reads back whole.

    Blender-safe (decodes every block with :func:`gen.formats.exr.read_exr`): checks the header
    strings (``patchvote.format``, ``patchvote.view == view_id``), the display window against
    size (width, height), every channel of :data:`CHANNELS` with its type, and at least one
    object pixel. A missing file reads as 'missing'.
    """
    import os
    import struct
    if not os.path.exists(path):
        return "missing"
    try:
        hdr, ch = read_exr(path)
    except (ExrError, struct.error, ValueError, IndexError, OSError) as exc:
        return f"unreadable ({exc})"
    if hdr.get("patchvote.format") != FORMAT or hdr.get("patchvote.view") != str(view_id):
        return (f"header says format {hdr.get('patchvote.format')!r}, view {hdr.get('patchvote.view')!r}; "
                f"expected {FORMAT!r}, view {view_id}")
    W, H = size
    if tuple(hdr["displayWindow"]) != (0, 0, W - 1, H - 1):
        return f"display window {hdr['displayWindow']}, expected {W}x{H}"
    want = {"HALF": np.float16, "FLOAT": np.float32}
    for name, typ in CHANNELS.items():
        if name not in ch or ch[name].dtype != want[typ]:
            return f"channel {name!r} missing or not {typ}"
    if not (ch["mask.Y"] > 0.5).any():
        return "no object pixel"
    return None
