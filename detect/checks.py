"""Plausibility checks at the detector's boundary: its configuration and its frames.

A value that every frame would get wrong (an impossible setting) is refused once, when the
configuration is resolved (:func:`check_conf`, one :class:`gen.errors.ConfError` line naming the
dotted key and the value); a frame whose arrays cannot be what the detector expects is refused
before any work on it (:func:`check_frame`, one :class:`gen.errors.InputError` line naming the
value and what was expected), so a wrong depth scale or camera never turns into silently wrong
detections.

Conventions (:mod:`detect.pipeline`): rgb (H, W, 3) uint8; depth (H, W) float32/float64 planar mm,
0 = no measurement; K (3, 3) pixels, ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``.
"""
from __future__ import annotations

import math
import numbers

import numpy as np

from gen.conventions import check_intrinsics, check_shape
from gen.errors import ConfError, InputError

# ---------------------------------------------------------------------------------------------
# configuration: one rule per dotted key, (predicate, what was expected)


def _is_int(v) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, (bool, np.bool_))


def _is_num(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_)) and math.isfinite(v)


def whole(lo: int, none: bool = False):
    """A whole number >= ``lo`` (not a bool, not 8.0); with ``none``, also None."""
    want = f"a whole number >= {lo}" + (" or null" if none else "")
    return (lambda v: (none and v is None) or (_is_int(v) and v >= lo)), want


def number(lo: float, hi: float | None = None, lo_open: bool = False, hi_open: bool = False, why: str = ""):
    """A finite number in the interval from ``lo`` to ``hi`` (None: unbounded), ends open or closed."""
    if hi is None:
        want = f"a finite number {'>' if lo_open else '>='} {lo:g}"
    else:
        want = f"a finite number in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"

    def ok(v):
        if not _is_num(v):
            return False
        above = v > lo if lo_open else v >= lo
        below = hi is None or (v < hi if hi_open else v <= hi)
        return above and below
    return ok, want + (f" ({why})" if why else "")


def flag():
    return (lambda v: isinstance(v, bool)), "true or false"


def one_of(*choices):
    return (lambda v: isinstance(v, str) and v in choices), "one of " + ", ".join(repr(c) for c in choices)


RULES = {
    "step": whole(1),
    "sampling.skip_plane": flag(),
    "sampling.plane_mm": number(0, lo_open=True, why="mm"),
    "sampling.min_fraction": number(0, 1, why="a share of the samples"),
    "sampling.iterations": whole(1),
    "sampling.seed": whole(0),
    "k": whole(1),
    "distinct": whole(1),
    "turns": whole(1),
    "turn_stride": whole(1),
    "turn_icp_iterations": whole(0),
    "turn_faces": whole(0),
    "alternatives": whole(0),
    "alternatives_deg": number(0, 180, lo_open=True, why="degrees"),
    "tau": number(0, 2, lo_open=True, why="the largest distance of unit features is 2"),
    "weight_scale": number(0, lo_open=True),
    "ray_correction": flag(),
    "hypotheses": whole(1),
    "round_robin": flag(),
    "hypotheses_per_target": whole(0),
    "best_per_target": flag(),
    "vote_hypotheses": whole(0),
    "vote_hypotheses_deg": number(0, 180, why="degrees"),
    "filtering.cell": whole(1),
    "filtering.min_votes": whole(1),
    "filtering.max_candidates": whole(1, none=True),
    "filtering.shift_mm": number(0, lo_open=True, why="mm"),
    "filtering.shift_deg": number(0, 180, lo_open=True, why="degrees"),
    "filtering.iterations": whole(1),
    "filtering.modes_per_candidate": whole(1),
    "filtering.next_mode_share": number(0, 1, why="a share of the first mode's support"),
    "verification.icp_iterations": whole(0),
    "verification.icp_max_mm": number(0, lo_open=True, why="mm"),
    "verification.icp_points": whole(1),
    "verification.icp_revisit": whole(1),
    "verification.depth_tol_mm": number(0, lo_open=True, why="mm"),
    "verification.icp_normal_px": whole(1),
    "verification.normal_tol_deg": number(0, 180, why="degrees"),
    "verification.normal_px": whole(1),
    "verification.min_score": number(0, 1, why="a verification score"),
    "verification.min_visible": number(0, 1, why="a share of the silhouette"),
    "verification.stride": whole(1),
    "verification.threads": whole(1),
    "verification.appearance": one_of("off", "hue", "colour", "edges"),
    "verification.min_appearance": number(-1, 1, why="hue: a share in [0, 1]; colour, edges: a correlation in "
                                          "[-1, 1]"),
    "verification.appearance_pixels": whole(1),
    "verification.appearance_weight": number(0, 1, why="the appearance's share of a hypothesis's confidence"),
    "nms_fraction": number(0, 1, why="a share of the object's diameter"),
    "max_detections": whole(1),
    "max_per_object": whole(1, none=True),
    "device": one_of("cpu", "cuda"),
    "batch_size": whole(1),
}


def shown(v) -> str:
    """A value as Python writes it: nan, inf, True, 'text', [1, 2]."""
    return repr(v)


def check_conf(conf: dict, what: str = "detect", rules: dict | None = None) -> dict:
    """Refuse a resolved configuration with a value its rule does not allow: ConfError
    ``detect: tau=nan: expected a finite number in (0, 2] (...)``, the key dotted. Every rule of
    ``rules`` (default :data:`RULES`) whose key is in ``conf`` is checked (a configuration sharing
    some keys, as LINEMOD's, checks those). Returns ``conf``."""
    for key, (ok, want) in (RULES if rules is None else rules).items():
        node, found = conf, True
        for part in key.split("."):
            if not isinstance(node, dict) or part not in node:
                found = False
                break
            node = node[part]
        if found and not ok(node):
            raise ConfError(f"{what}: {key}={shown(node)}: expected {want}; fix --set {key}=...")
    return conf


def check_part(conf: dict, part: str, **replace) -> dict:
    """:func:`check_conf` of one stage's own configuration (``conf``: the keys under ``part`` of
    :data:`RULES`, e.g. a :mod:`detect.filtering` conf for 'filtering'), the keys named dotted as
    in the detector's; ``replace``: rules of this stage that differ from the detector's."""
    rules = {f"{part}.{k}": r for k, r in replace.items()}
    rules = dict({k: r for k, r in RULES.items() if k.startswith(part + ".")}, **rules)
    return check_conf({part: conf}, "detect", rules)[part]


# ---------------------------------------------------------------------------------------------
# frames

METRES_BELOW_MM = 10.0    # a median valid depth below this looks like metres
SCALE_BAND = 5.0          # the median valid depth within [nearest / 5, farthest * 5] of the views


def check_frame(rgb, depth, K, view_range: tuple[float, float] | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Refuse a frame the detector cannot read as it is; returns (rgb (H, W, 3) uint8, depth (H, W)
    float32 mm, K (3, 3) float64). InputError, one line naming the value, when:

    * rgb is not (H, W, 3) uint8, depth not (H, W) float32/float64 of the same H, W, K not a
      finite (3, 3) ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` with fx, fy > 0 and the principal
      point inside the W x H image (a K made for another image size, e.g. doubled for a
      half-size image, puts it outside);
    * depth holds NaN, infinite or negative values (0 is "no measurement"), or no valid pixel;
    * every valid depth value is a whole number <= 255: an 8-bit image (or whole centimetres: a
      scene within 2.55 m), not depth in mm;
    * the median valid depth is below 10 (metres), or, with ``view_range`` (nearest, farthest)
      mm, the distances of the codebook's patch centres in its views, outside
      [nearest / 5, farthest * 5]. The band is wide on purpose: a scene's depth is its table and
      walls behind the objects, and objects are found from somewhat nearer or farther than they
      were rendered (LM-O's 99 frames: objects at 400-1,450 mm; their depth rendered from the
      ground truth, objects on their table, since the release has none: medians 630-1,440 mm,
      against views at 800 mm: inside [160, 4,000]); a depth in the wrong unit or scale (x10,
      x0.1, metres) moves the median by a factor of 10 or more, out of the band for every frame
      whose median lies within [farthest / 2, nearest * 2].
    """
    rgb = check_shape("rgb", rgb, (None, None, 3))
    if rgb.dtype != np.uint8:
        raise InputError(f"rgb: expected dtype uint8 (colour 0-255), got {rgb.dtype}; give the frame's 8-bit "
                         f"colour image")
    d = check_shape("depth", depth, (None, None))
    if d.dtype == np.uint8:
        raise InputError("depth: dtype uint8: it looks like an 8-bit image, not depth; give 16-bit depth "
                         "in mm (or the raw depth times the depth_scale that makes it mm), as float32")
    if d.dtype not in (np.float32, np.float64):
        raise InputError(f"depth: expected dtype float32 or float64 (planar depth in mm), got {d.dtype}; give "
                         f"the raw depth times its depth_scale, as float32")
    if d.shape != rgb.shape[:2]:
        raise InputError(f"rgb is {rgb.shape[1]}x{rgb.shape[0]} but depth is {d.shape[1]}x{d.shape[0]}; give the "
                         f"colour and depth of one frame, registered")
    d = d.astype(np.float32, copy=False)
    finite = np.isfinite(d)
    valid = finite & (d > 0)
    if not valid.any():
        raise InputError(f"depth ({d.shape[1]}x{d.shape[0]}) has no valid pixel (all zero, negative or NaN); give "
                         f"the frame's depth in mm, 0 where there is none")
    if not finite.all():
        raise InputError(f"depth: {int((~finite).sum())} of {d.size} pixels are NaN or infinite; give depth in mm "
                         f"with 0 where there is no measurement")
    if (d < 0).any():
        raise InputError(f"depth: {int((d < 0).sum())} of {d.size} pixels are negative (as low as "
                         f"{float(d.min()):.4g}); give planar depth in mm, 0 where there is no measurement")
    v = d[valid]
    if float(v.max()) <= 255 and bool(np.all(v == np.round(v))):
        raise InputError(f"depth: every valid value is a whole number <= 255 (at most {float(v.max()):g}): it "
                         f"looks like an 8-bit image (or depth in cm), not depth in mm; give 16-bit depth in mm (or "
                         f"the depth_scale that makes it mm)")
    med = float(np.median(v))
    if med < METRES_BELOW_MM:
        raise InputError(f"depth: median valid depth is {med:.4g}, which looks like metres; depth must be planar "
                         f"z in millimetres (multiply by 1000)")
    if view_range is not None:
        near, far = float(view_range[0]), float(view_range[1])
        lo, hi = near / SCALE_BAND, far * SCALE_BAND
        if not lo <= med <= hi:
            raise InputError(f"depth: median valid depth {med:.4g} mm is far outside the codebook's view distances "
                             f"({near:.4g} to {far:.4g} mm; accepted {lo:.4g} to {hi:.4g}): the depth looks scaled; "
                             f"give planar depth in mm (check the depth_scale)")
    h, w = d.shape
    K = check_intrinsics(K, w, h)
    cx, cy = float(K[0, 2]), float(K[1, 2])
    if not (0 <= cx <= w and 0 <= cy <= h):
        raise InputError(f"K: principal point ({cx:g}, {cy:g}) lies outside the {w}x{h} image; this K was made for "
                         f"another image size (a doubled K?): give the K of this frame")
    return rgb, d, K
