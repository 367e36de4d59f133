"""Defaults and named presets for the rendering stages, one documented dict each.

Blender-safe: standard library only. ``--preset NAME`` means the same in every command: the
stage's defaults updated by ``PRESETS[NAME]``, a named partial configuration, then by the flags
(:func:`gen.conf.resolve`). The resolved configuration is written beside every output
(``views.json`` -> ``"config"``, ``scene_meta.json`` -> ``"config"``).
"""
from __future__ import annotations

import json
import math

from .conf import resolve as resolve_conf
from .errors import ConfError
from .formats.bop import ID_RULE, object_ids

# LineMOD / LM-O Kinect intrinsics (BOP ``camera.json`` of lm and lmo).
LINEMOD_K = [[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]]

RENDER_VIEWS = {
    # view sphere (gen.viewsampling.sample_views)
    "level": 2,               # icosahedron refinement: 12, 42, 162, 642 vertices for 0..3
    "hemisphere": False,      # keep only views from z >= 0 (model frame)
    "radii": [800.0],         # camera distances from the model centre, mm
    "inplane": [0.0],         # in-plane rotations, degrees
    "centre": "bbox",         # look-at point: "bbox" (bounding-box centre), "origin", or [x, y, z] mm
    "poses": None,            # instead of the sphere: explicit poses [{"R": 9 floats row-major, "t": 3 floats mm}]
    # camera
    "K": LINEMOD_K,           # 3x3, pixels, OpenCV convention
    "width": 640,
    "height": 480,
    # shading (see gen/blender/scene.py): emission = albedo * (ambient + diffuse * max(0, n.v))
    "ambient": 0.35,
    "diffuse": 0.65,
    "grey": 0.6,              # albedo (sRGB) for models without colour
    # Cycles
    "filter_width": 0.01,     # pixels: every pixel is one exact surface point
    "seed": 0,
    "threads": 0,             # 0 = all cores
    # output
    "crop": True,             # render and store only the object's projected box
    "crop_margin": 2,         # pixels around the projected vertices
    "exr_level": 1,           # zlib level of the ZIP-compressed EXR (lossless at every level)
}

PRESETS = {
    "default": {},
    # Views as in the paper: a refined icosahedron (Hinterstoisser et al. use the upper
    # hemisphere); level 3 gives 642 vertices, about 321 on the upper half.
    "paper": {"level": 3, "hemisphere": True, "radii": [800.0]},
    # A quick look: 42 views.
    "fast": {"level": 1},
    # A codebook's views (codebook build --models): the default's 162 directions at two distances, since a
    # patch of an object at 1,200 mm is coarser than any a view at 800 mm shows (benchmarks/report/failures.md)
    "codebook": {"radii": [800.0, 1200.0]},
}


def resolve(preset: str = "default", **overrides) -> dict:
    """:data:`RENDER_VIEWS`, updated by :data:`PRESETS` ``[preset]``, then by the explicit
    overrides (None values are "not given"); values out of range raise ConfError
    (:func:`check_views`)."""
    return check_views(resolve_conf(RENDER_VIEWS, PRESETS, preset, overrides, "render"))


MIN_IMAGE = 32  # pixels: the smallest width or height a render accepts

# conf keys the command lines set with a flag (add_view_flags, add_scene_flags)
_FLAGS = {"level": "--level", "radii": "--radii", "inplane": "--inplane", "width": "--width", "height": "--height",
          "K": "--K", "threads": "--threads", "frames": "--frames", "scene_id": "--scene-id", "seed": "--seed",
          "samples": "--samples"}


def _refuse(key: str, value, want: str):
    """ConfError: ``--flag VALUE (setting key=VALUE): expected WANT; ...``."""
    setting = f"setting {key}={json.dumps(value)}"
    if key in _FLAGS:
        shown = " ".join(json.dumps(v) for v in value) if isinstance(value, list) else json.dumps(value)
        setting = f"{_FLAGS[key]} {shown} ({setting})"
    raise ConfError(f"{setting}: expected {want}; give a value in that range")


def _integer(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _check_int(c, key, lo, hi=None):
    v = c[key]
    if not _integer(v) or v < lo or (hi is not None and v > hi):
        _refuse(key, v, f"a whole number >= {lo}" + ("" if hi is None else f" and <= {hi}"))


def _check_num(c, key, lo, strict=False, hi=None):
    v = c[key]
    if not _number(v) or (v <= lo if strict else v < lo) or (hi is not None and v > hi):
        _refuse(key, v, f"a finite number {'>' if strict else '>='} {lo:g}" + ("" if hi is None else f" and <= {hi:g}"))


def _check_camera(c):
    for k in ("width", "height"):
        if not _integer(c[k]) or c[k] < MIN_IMAGE:
            _refuse(k, c[k], f"a whole number of pixels >= {MIN_IMAGE}")
    K = c["K"]
    flat = [x for row in K for x in row] if isinstance(K, list) and all(isinstance(r, list) for r in K) else None
    if flat is None or len(K) != 3 or len(flat) != 9 or not all(_number(x) for x in flat):
        _refuse("K", K, "a 3x3 matrix of finite numbers, FX FY CX CY on the command line")
    fx, fy, cx, cy = flat[0], flat[4], flat[2], flat[5]
    if fx <= 0 or fy <= 0:
        _refuse("K", [fx, fy, cx, cy], "focal lengths FX and FY > 0 (pixels)")
    if not (-c["width"] <= cx <= 2 * c["width"] and -c["height"] <= cy <= 2 * c["height"]):
        _refuse("K", [fx, fy, cx, cy], f"a principal point CX CY near the {c['width']}x{c['height']} "
                f"image (give --K FX FY CX CY for this image size)")


def check_views(c: dict) -> dict:
    """Refuse a view-rendering conf with values out of range (ConfError naming the flag and the
    value, e.g. ``--radii nan``). Returns ``c``."""
    _check_int(c, "level", 0, 7)
    for k, want in (("radii", "camera distances in mm, finite and > 0"), ("inplane", "finite angles in degrees")):
        v = c[k]
        if (not isinstance(v, list) or not v or not all(_number(x) for x in v)
                or (k == "radii" and not all(x > 0 for x in v))):
            _refuse(k, v, f"one or more {want}")
    if not isinstance(c["hemisphere"], bool):
        _refuse("hemisphere", c["hemisphere"], "true or false")
    ce = c["centre"]
    if ce not in ("bbox", "origin") and not (isinstance(ce, list) and len(ce) == 3 and all(_number(x) for x in ce)):
        _refuse("centre", ce, "'bbox', 'origin' or [x, y, z] in mm")
    if c["poses"] is not None and (not isinstance(c["poses"], list) or not c["poses"]
                                   or not all(isinstance(p, dict) and "R" in p and "t" in p for p in c["poses"])):
        _refuse("poses", c["poses"], "a non-empty list of {'R': 9 numbers, 't': 3 numbers (mm)}")
    _check_camera(c)
    for k in ("ambient", "diffuse", "grey"):
        _check_num(c, k, 0.0)
    _check_num(c, "filter_width", 0.0, strict=True)
    _check_int(c, "seed", 0)
    _check_int(c, "threads", 0)
    _check_int(c, "crop_margin", 0)
    _check_int(c, "exr_level", 0, 9)
    if not isinstance(c["crop"], bool):
        _refuse("crop", c["crop"], "true or false")
    return c


def check_scenes(c: dict) -> dict:
    """Refuse a scene-rendering conf with values out of range (ConfError naming the flag and the
    value, e.g. ``--frames 0``). Returns ``c``."""
    _check_int(c, "frames", 1)
    _check_int(c, "scene_id", 0, 999999)
    _check_int(c, "seed", 0)
    _check_int(c, "samples", 1)
    _check_int(c, "bounces", 0)
    _check_int(c, "retries", 1)
    _check_int(c, "threads", 0)
    _check_camera(c)
    _check_num(c, "filter_width", 0.0, strict=True)
    _check_num(c, "light_scale", 0.0, strict=True)
    _check_num(c, "depth_scale", 0.01, hi=100.0)
    if not isinstance(c["sensor"], bool):
        _refuse("sensor", c["sensor"], "true or false")
    lay = c["layout"]
    for k, lo in (("targets", 1), ("instances", 1), ("distractors", 0), ("clutter", 0)):
        v = lay[k]
        if not _integer(v) or v < lo:
            _refuse(f"layout.{k}", v, f"a whole number >= {lo}")
    if not _number(lay["min_visib"]) or not 0 <= lay["min_visib"] <= 1:
        _refuse("layout.min_visib", lay["min_visib"], "a visible fraction in [0, 1]")
    if not _number(lay["area"]) or lay["area"] <= 0:
        _refuse("layout.area", lay["area"], "a table side in mm > 0")
    _check_domain(c["domain"])
    for k, lo in (("distance", 0.0), ("elevation", -90.0)):
        v = lay[k]
        if not (isinstance(v, list) and len(v) == 2 and all(_number(x) for x in v) and lo < v[0] <= v[1]
                and (k != "elevation" or v[1] <= 90)):
            _refuse(f"layout.{k}", v, f"[low, high] with {lo:g} < low <= high" + (" <= 90 degrees" if k == "elevation" else " mm"))
    return c


def _check_domain(d: dict):
    if not isinstance(d["enabled"], bool):
        _refuse("domain.enabled", d["enabled"], "true or false")
    for k, lo, hi, whole in (("distractors", 0, 200, True), ("walls", 0, 4, True), ("markers", 0, 50, True),
                             ("wall_distance", 100.0, 1e5, False), ("marker_size", 1.0, 1e4, False),
                             ("exposure", -8.0, 8.0, False), ("saturation", 0.0, 4.0, False),
                             ("contrast", 0.0, 4.0, False), ("object_mottle", 0.0, 1.0, False),
                             ("overlap", 0.0, 1000.0, False), ("roll", -180.0, 180.0, False),
                             ("object_roughness", 0.0, 1.0, False)):
        v = d[k]
        ok = isinstance(v, list) and len(v) == 2 and all((_integer if whole else _number)(x) for x in v)
        if not ok or not lo <= v[0] <= v[1] <= hi:
            _refuse(f"domain.{k}", v, f"[low, high] with {lo:g} <= low <= high <= {hi:g}"
                    + (", whole numbers" if whole else ""))
    if not _number(d["mesh_share"]) or not 0 <= d["mesh_share"] <= 1:
        _refuse("domain.mesh_share", d["mesh_share"], "a share in [0, 1]")
    if not _number(d["object_gain"]) or not 0 <= d["object_gain"] <= 1:
        _refuse("domain.object_gain", d["object_gain"], "a sigma of the log gain in [0, 1]")
    if not _number(d["max_cover"]) or not 0 <= d["max_cover"] <= 1:
        _refuse("domain.max_cover", d["max_cover"], "a fraction of a target's disc in [0, 1]")
    if not _number(d["spread"]) or d["spread"] < 1:
        _refuse("domain.spread", d["spread"], "a factor >= 1 of layout.area")


def K_from_flags(fx_fy_cx_cy):
    """The 3x3 K (nested lists) from the command line's ``--K FX FY CX CY``; None stays None."""
    if fx_fy_cx_cy is None:
        return None
    fx, fy, cx, cy = (float(v) for v in fx_fy_cx_cy)
    return [[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]


def _K_text(K) -> str:
    return " ".join(str(v) for v in (K[0][0], K[1][1], K[0][2], K[1][2]))


def add_view_flags(ap):
    """The view-rendering flags shared by ``gen`` and ``gen/render_views.py`` (argparse parser);
    each left out takes :data:`RENDER_VIEWS`, updated by the preset."""
    d = RENDER_VIEWS
    ap.add_argument("--preset", default="default", choices=sorted(PRESETS),
                    help="named settings over gen.presets.RENDER_VIEWS: paper (level 3, upper hemisphere), fast "
                         "(level 1), codebook (two distances, 800 and 1200 mm, as codebook build --models renders) "
                         "(default default)")
    ap.add_argument("--level", type=int, help="icosahedron refinement 0-7: 12, 42, 162, 642 view directions for "
                    f"0..3 (default {d['level']}; preset paper {PRESETS['paper']['level']}, fast "
                    f"{PRESETS['fast']['level']})")
    ap.add_argument("--radii", type=float, nargs="+", help="camera distances from the look-at point, mm, one view "
                    f"sphere each (default {' '.join(f'{r:g}' for r in d['radii'])}; preset codebook "
                    f"{' '.join(f'{r:g}' for r in PRESETS['codebook']['radii'])})")
    ap.add_argument("--inplane", type=float, nargs="+", help="rotations about the optical axis per view "
                    f"direction, degrees (default {' '.join(f'{r:g}' for r in d['inplane'])})")
    ap.add_argument("--hemisphere", action="store_true", default=None, help="only views from the upper "
                    "hemisphere, z >= 0 in the model frame (default: the whole sphere; preset paper: on)")
    ap.add_argument("--width", type=int, help=f"image width, px (default {d['width']})")
    ap.add_argument("--height", type=int, help=f"image height, px (default {d['height']})")
    ap.add_argument("--K", type=float, nargs=4, metavar=("FX", "FY", "CX", "CY"),
                    help=f"camera intrinsics, px, OpenCV convention (default LineMOD's Kinect: {_K_text(d['K'])})")
    ap.add_argument("--threads", type=int, help=f"Blender render threads (default {d['threads']}: all cores)")
    ap.add_argument("--overwrite", action="store_true", help="render every view afresh, replacing views of other "
                    "settings or another model (default: finished views kept, other settings refused)")


def add_scene_flags(ap):
    """The scene-rendering flags shared by ``gen render-scenes`` and ``gen/render_scenes.py``
    (argparse parser); :func:`scene_overrides` maps them onto :func:`resolve_scenes`. Each left
    out takes :data:`RENDER_SCENES`, updated by the preset."""
    d = RENDER_SCENES
    ap.add_argument("--ids", type=int, nargs="+", help=f"BOP object ids of --models, one per model, recorded in "
                    f"scene_meta.json with where each came from (default: {ID_RULE})")
    ap.add_argument("--out", required=True, help="BOP dataset root: OUT/models, OUT/camera.json, "
                    "OUT/test/<scene id> (required)")
    ap.add_argument("--preset", choices=sorted(SCENE_PRESETS), help="scene layout: lm (one target, low "
                    "occlusion), tejani (4 instances of one object), occlusion (8 targets, heavy occlusion) "
                    f"(default {d['preset']})")
    ap.add_argument("--frames", type=int, help=f"frames to render (default {d['frames']})")
    ap.add_argument("--scene-id", type=int, help=f"BOP scene id, 0-999999: the folder OUT/test/NNNNNN "
                    f"(default {d['scene_id']})")
    ap.add_argument("--seed", type=int, help="frame i is drawn from numpy.random.default_rng([seed, scene id, i]) "
                    f"(default {d['seed']})")
    ap.add_argument("--samples", type=int, help=f"Cycles samples per pixel of the colour pass (default {d['samples']})")
    ap.add_argument("--width", type=int, help=f"image width, px (default {d['width']})")
    ap.add_argument("--height", type=int, help=f"image height, px (default {d['height']})")
    ap.add_argument("--K", type=float, nargs=4, metavar=("FX", "FY", "CX", "CY"),
                    help=f"camera intrinsics, px (default LineMOD's Kinect: {_K_text(d['K'])}, scaled to the "
                         f"image when --width or --height is given)")
    ap.add_argument("--no-sensor", action="store_true", help="write clean depth and colour (default: the "
                    "Kinect-like sensor model of gen.sensor on both)")
    ap.add_argument("--randomise", action="store_true", help="domain randomisation: walls, markers, 10-30 "
                    "distractors, varied exposure (gen.presets.DOMAIN; default: off)")
    ap.add_argument("--distractor-models", nargs="+", metavar="MESH",
                    help="unannotated meshes placed as distractors by --randomise (default: none, primitives only)")
    ap.add_argument("--roll", type=float, nargs=2, metavar=("LOW", "HIGH"),
                    help="with --randomise: the camera's turn about its optical axis, degrees (default "
                         f"{DOMAIN['roll'][0]:g} {DOMAIN['roll'][1]:g})")
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--overwrite", action="store_true", help="render the scene afresh (default: refuse an "
                   "existing scene)")
    g.add_argument("--append", action="store_true", help="add --frames frames after the existing ones")
    g.add_argument("--resume", action="store_true", help="finish an interrupted run of the same settings")


def scene_ids(models: list, ids: list | None) -> dict[int, tuple[str, str]]:
    """{BOP object id: (model file, where the id came from)} from ``--models`` and ``--ids``, by the
    rule of every command (:func:`gen.formats.bop.object_ids`: ``--ids``, else a BOP file name
    ``obj_NNNNNN.ply``, else the position 1, 2, ...); ConfError for its refusals (counts that
    differ, an id given twice, default ids that clash, BOP-named and other files mixed)."""
    return object_ids(models, list(ids) if ids else None, None, "--models")


def scene_models(models: list, ids: list | None) -> dict:
    """{BOP object id: model file} of :func:`scene_ids`."""
    return {k: p for k, (p, _) in scene_ids(models, ids).items()}


def scene_overrides(a) -> tuple[dict, str]:
    """(overrides for :func:`resolve_scenes`, mode) from flags parsed with :func:`add_scene_flags`;
    flags left out are left out (None)."""
    given = {"preset": a.preset, "frames": a.frames, "scene_id": a.scene_id, "seed": a.seed,
             "samples": a.samples, "width": a.width, "height": a.height, "K": K_from_flags(a.K),
             "sensor": False if a.no_sensor else None,
             "domain": {"enabled": True} if getattr(a, "randomise", False) else None}
    if getattr(a, "roll", None) is not None:
        if given["domain"] is None:
            raise ConfError(f"--roll {a.roll[0]:g} {a.roll[1]:g}: the camera roll is part of the domain randomisation; "
                            f"add --randomise (plain frames keep the camera within 5 degrees of level)")
        given["domain"]["roll"] = [float(x) for x in a.roll]
    mode = "overwrite" if a.overwrite else "append" if a.append else "resume" if a.resume else "new"
    return {k: v for k, v in given.items() if v is not None}, mode


# The layout of a frame (gen/scene_layout.py:frame_spec): what stands on the table and where the
# camera is. Counts are per frame; distances mm, elevations degrees above the table.
LAYOUT_OCCLUSION = {
    "targets": 8,             # annotated objects (cycling through the given models)
    "instances": 1,           # annotated instances of each target object
    "distractors": 0,         # unannotated meshes of the other models
    "clutter": 4,             # unannotated primitives (box, cylinder, sphere)
    "min_visib": 0.1,         # every target instance at least this visible fraction
    "distance": [750.0, 1200.0],
    "elevation": [10.0, 35.0],
    "area": 320.0,            # side of the square the objects are placed in, mm
}

# Domain randomisation (gen/domain.py), off unless ``--randomise``: makes a generated frame look
# like the real LineMOD ones (dense desk clutter, walls, printed markers, bright and varied light).
# Ranges [low, high] are sampled uniformly per frame.
DOMAIN = {
    "enabled": False,
    "distractors": [10, 30],  # extra unannotated objects per frame: distractor meshes and textured primitives
    "mesh_share": 0.6,        # share of them taken from --distractor-models (when given), the rest primitives
    "spread": 2.2,            # they stand in a disc of this times layout.area around the targets' centre
    "max_cover": 0.25,        # one left out when, nearer than a target, it would cover more of its disc
    "overlap": [20.0, 80.0],  # mm the targets' bounding footprint circles may overlap (real objects touch, lean)
    # degrees the camera turns about its optical axis (plain frames: [-5, 5]); LM-O scene 2's hand-held
    # camera: -23 to 15 degrees from 10th to 90th percentile, -50 to 39 at most (benchmarks/report/real_rgb.md)
    "roll": [-25.0, 25.0],
    "walls": [1, 2],          # vertical backdrop walls behind the table, procedural textures
    "wall_distance": [350.0, 1200.0],  # mm from the look-at point to a wall, away from the camera
    "markers": [2, 8],        # printed binary square markers lying on the table
    "marker_size": [40.0, 110.0],      # mm, side
    "exposure": [0.5, 1.8],   # stops: linear colour times 2**exposure before the sensor
    "saturation": [1.0, 1.5], # gain of the colour's saturation (about its luma) before the sensor
    "contrast": [1.2, 2.0],   # gain of the sRGB colour's distance from the frame's mean luma (a camera's tone curve)
    # the annotated objects' own look: real objects are not their scanned vertex colours
    "object_gain": 0.12,      # sigma of the log of each target's per-channel colour gain
    "object_mottle": [0.0, 0.4],       # amplitude of a slow brightness modulation over a target's surface
    "object_roughness": [0.25, 0.9],   # a target's surface roughness (lower: highlights)
}

RENDER_SCENES = {
    "preset": "occlusion",    # the name of the preset these values came from (recorded, not read)
    "layout": LAYOUT_OCCLUSION,
    "domain": DOMAIN,
    "frames": 10,             # frames per scene
    "scene_id": 0,
    "seed": 0,                # frame i uses numpy.random.default_rng([seed, scene_id, i])
    "K": LINEMOD_K,
    "width": 640,
    "height": 480,
    "samples": 8,             # Cycles samples of the colour pass
    "bounces": 1,
    "filter_width": 1.5,      # pixels, colour pass (the geometry pass uses 0.01)
    "light_scale": 1.5,       # multiplies the sampled light powers
    "sensor": True,           # apply gen/sensor.py to depth and colour
    "sensor_params": {"depth": {}, "color": {}},  # partial overrides of gen.sensor's defaults
    "depth_scale": 1.0,       # depth PNG value * depth_scale = mm
    "retries": 30,            # layouts tried per frame before giving up
    "threads": 0,
}

SCENE_PRESETS = {
    # LineMOD protocol: one annotated target per frame, low occlusion, clutter from other meshes.
    "lm": {"preset": "lm", "layout": {"targets": 1, "instances": 1, "distractors": 4, "clutter": 6, "min_visib": 0.7,
                                      "distance": [600.0, 1100.0], "elevation": [25.0, 65.0], "area": 260.0}},
    # Tejani et al.: several instances of one object, with occlusion.
    "tejani": {"preset": "tejani", "layout": {"targets": 1, "instances": 4, "distractors": 1, "clutter": 4,
                                              "min_visib": 0.3, "distance": [600.0, 1000.0],
                                              "elevation": [15.0, 45.0], "area": 280.0}},
    # LM-O style: many objects together, heavy occlusion (the defaults).
    "occlusion": {"preset": "occlusion"},
}


def resolve_scenes(preset: str | None = None, **overrides) -> dict:
    """:data:`RENDER_SCENES` updated by :data:`SCENE_PRESETS` ``[preset]``, then by non-None
    overrides (``layout`` may be a partial dict). A new width or height without a K scales the
    default intrinsics with the image (the same camera, fewer pixels)."""
    conf = resolve_conf(RENDER_SCENES, SCENE_PRESETS, preset or "occlusion", overrides, "scene")
    if overrides.get("K") is None and (overrides.get("width") or overrides.get("height")):
        sx, sy = conf["width"] / RENDER_SCENES["width"], conf["height"] / RENDER_SCENES["height"]
        K = [row[:] for row in LINEMOD_K]
        K[0][0], K[0][2] = K[0][0] * sx, (K[0][2] + 0.5) * sx - 0.5
        K[1][1], K[1][2] = K[1][1] * sy, (K[1][2] + 0.5) * sy - 0.5
        conf["K"] = K
    return check_scenes(conf)
