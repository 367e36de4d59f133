"""Domain randomisation of the synthetic test scenes: what a frame adds to look like a real one.

Blender-safe: numpy and the standard library only (the bpy side is :mod:`gen.blender.backdrop`).
Real LineMOD frames are dense desk clutter in front of walls and monitors, with printed markers
on the table, brightly and unevenly lit; the plain generated frames are a few objects on one
textured table before black. With ``domain.enabled`` (:data:`gen.presets.DOMAIN`) a frame gets:

* ``distractors``: 10 to 30 unannotated objects, a share of them meshes given with
  ``--distractor-models`` (e.g. the other LineMOD objects), the rest primitives (box, cylinder,
  sphere) with a procedural texture each, standing on the table around the targets;
* ``walls``: vertical planes behind the look-at point, as seen from the camera, with procedural
  textures of random kind, colours and scale;
* ``markers``: square binary markers (a black border round a 6 x 6 grid of black and white
  cells, on a white margin) lying on the table;
* each target's own look (:func:`appearance`): a per-channel colour gain, a slow brightness
  mottle over its surface and a roughness (real objects are not their scanned vertex colours);
* a per-frame ``exposure`` (stops) and ``saturation`` gain applied to the rendered linear colour
  (:func:`photometric`), and a ``contrast`` gain of the sRGB colour (:func:`tone`), before the
  sensor model.

Everything is drawn from its own generator, ``default_rng([seed, scene_id, i, attempt, 7])``, so
a frame without randomisation is the same as before it existed. Conventions as in
:mod:`gen.scene_layout`: mm, world frame with the table top at z = 0 and +z up.
"""
from __future__ import annotations

import math

import numpy as np

from .conventions import hsv_to_rgb, srgb_to_linear

TEXTURE_KINDS = ("noise", "checker", "wave", "voronoi", "bricks", "plain")
MARKER_CELLS = 6
MARKER_LIFT_MM = 0.5  # markers lie this far above the table top (no z-fighting; below the sensor's noise)
DOMAIN_STREAM = 7  # the fifth entry of the frame's domain generator seed


def rng_for(conf: dict, i: int, attempt: int) -> np.random.Generator:
    """The domain generator of frame ``i`` (layout ``attempt``)."""
    return np.random.default_rng([int(conf["seed"]), int(conf["scene_id"]), int(i), int(attempt), DOMAIN_STREAM])


def _randint(rng, lo_hi) -> int:
    lo, hi = int(lo_hi[0]), int(lo_hi[1])
    return int(rng.integers(lo, hi + 1))


def texture(rng: np.random.Generator) -> dict:
    """A procedural texture: kind (one of :data:`TEXTURE_KINDS`), scale (cycles per mm), two
    colours (linear RGB in [0, 1]) and a roughness. Values spread evenly from dark to bright;
    saturation mostly low (mean 0.32, as the real frames' 0.30), now and then strong."""
    kind = TEXTURE_KINDS[int(rng.integers(len(TEXTURE_KINDS)))]
    hsv = np.column_stack([rng.uniform(0, 1, 2), 0.8 * rng.uniform(0, 1, 2) ** 1.5, rng.uniform(0.05, 1, 2)])
    cols = srgb_to_linear(hsv_to_rgb(hsv[:, 0], hsv[:, 1], hsv[:, 2])).tolist()
    return {"kind": kind, "scale": float(math.exp(rng.uniform(math.log(0.004), math.log(0.08)))),
            "colors": cols, "roughness": float(rng.uniform(0.25, 0.95))}


def marker_mesh(rng: np.random.Generator, side: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A flat square marker of ``side`` mm lying at z = 0, centred on the origin: a white margin of
    one cell, a black border of one cell and :data:`MARKER_CELLS` x :data:`MARKER_CELLS` random
    black or white cells. Every cell has its own four vertices, so its colour is flat.

    Returns (vertices (4 n, 3) float64 mm, faces (2 n, 3) int64, colors (4 n, 3) float32 sRGB in
    {0.05, 0.95}), n = (MARKER_CELLS + 4)^2 cells."""
    n = MARKER_CELLS + 4
    bits = rng.integers(0, 2, (MARKER_CELLS, MARKER_CELLS))
    white = np.ones((n, n), bool)
    white[1:-1, 1:-1] = False
    white[2:-2, 2:-2] = bits.astype(bool)
    c = side / n
    iy, ix = np.mgrid[0:n, 0:n]
    x0, y0 = (ix.ravel() * c - side / 2), (iy.ravel() * c - side / 2)
    corners = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float64) * c
    v = np.zeros((n * n, 4, 3))
    v[:, :, 0] = x0[:, None] + corners[:, 0]
    v[:, :, 1] = y0[:, None] + corners[:, 1]
    base = 4 * np.arange(n * n)[:, None]
    f = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]], 1).reshape(-1, 3)
    col = np.where(white.ravel(), 0.95, 0.05).astype(np.float32)
    return v.reshape(-1, 3), f.astype(np.int64), np.repeat(col, 4)[:, None].repeat(3, 1)


def wall_quads(centre: np.ndarray, eye: np.ndarray, rng: np.random.Generator, count: int, distance,
               height: float = 3000.0, width: float = 6000.0) -> list[np.ndarray]:
    """``count`` vertical walls behind ``centre`` (3,) mm as seen from the camera at ``eye`` (3,)
    mm: the first faces the camera's horizontal viewing direction, the others are turned by 50
    to 110 degrees about the vertical (a room's corner). Each is (4, 3) float64 mm, world frame,
    from z = -50 (below the table top) to ``height``."""
    view = np.asarray(centre, np.float64)[:2] - np.asarray(eye, np.float64)[:2]
    view /= max(np.linalg.norm(view), 1e-9)
    out = []
    for k in range(count):
        turn = 0.0 if k == 0 else math.radians(rng.uniform(50, 110)) * (1 if rng.uniform() < 0.5 else -1)
        c, s = math.cos(turn), math.sin(turn)
        n = np.array([c * view[0] - s * view[1], s * view[0] + c * view[1]])  # from the centre to the wall
        d = rng.uniform(*distance)
        p = np.asarray(centre, np.float64)[:2] + d * n
        along = np.array([-n[1], n[0]]) * width / 2
        q = [p - along, p + along]
        out.append(np.array([[*q[0], -50.0], [*q[1], -50.0], [*q[1], height], [*q[0], height]]))
    return out


def appearance(conf: dict, rng: np.random.Generator) -> dict:
    """One target's look: 'gain' (3,) per-channel colour gain (log-normal, sigma
    ``domain.object_gain``), 'mottle' (amplitude of a slow brightness modulation), 'mottle_scale'
    (cycles per mm) and 'roughness'."""
    d = conf["domain"]
    return {"gain": np.exp(rng.normal(0.0, float(d["object_gain"]), 3)).tolist(),
            "mottle": float(rng.uniform(*d["object_mottle"])),
            "mottle_scale": float(math.exp(rng.uniform(math.log(0.01), math.log(0.06)))),
            "roughness": float(rng.uniform(*d["object_roughness"]))}


def sample(conf: dict, rng: np.random.Generator, centre: np.ndarray, eye: np.ndarray, targets: int = 0) -> dict:
    """What the domain randomisation adds to a frame besides the distractors (placed with the
    layout, :func:`gen.scene_layout.frame_spec`): {'walls': [{'quad' (4, 3) mm, 'texture'}],
    'markers': [{'side' mm, 'seed', 'xy' (2,) mm, 'yaw' rad}], 'table_texture', 'exposure'
    (stops), 'saturation' and 'contrast' (gains), 'appearance': one :func:`appearance` per target
    instance}. Markers lie within the table area times ``domain.spread``."""
    d = conf["domain"]
    area = float(conf["layout"]["area"])
    walls = [{"quad": q, "texture": texture(rng)}
             for q in wall_quads(centre, eye, rng, _randint(rng, d["walls"]), d["wall_distance"])]
    markers = []
    for _ in range(_randint(rng, d["markers"])):
        r = area * float(d["spread"]) * math.sqrt(rng.uniform())
        a = rng.uniform(0, 2 * math.pi)
        markers.append({"side": float(rng.uniform(*d["marker_size"])), "seed": int(rng.integers(2**31)),
                        "xy": (np.asarray(centre, np.float64)[:2] + r * np.array([math.cos(a), math.sin(a)])).tolist(),
                        "yaw": float(rng.uniform(0, 2 * math.pi))})
    return {"walls": walls, "markers": markers, "table_texture": texture(rng),
            "exposure": float(rng.uniform(*d["exposure"])), "saturation": float(rng.uniform(*d["saturation"])),
            "contrast": float(rng.uniform(*d["contrast"])),
            "appearance": [appearance(conf, rng) for _ in range(int(targets))]}


def distractor_count(conf: dict, rng: np.random.Generator, meshes: int) -> tuple[int, int]:
    """(distractor meshes, textured primitives) of a frame: a total drawn from
    ``domain.distractors``, ``domain.mesh_share`` of it meshes when ``meshes`` > 0."""
    d = conf["domain"]
    total = _randint(rng, d["distractors"])
    n_mesh = int(round(total * float(d["mesh_share"]))) if meshes else 0
    return n_mesh, total - n_mesh


def photometric(rgb_linear: np.ndarray, exposure: float, saturation: float) -> np.ndarray:
    """A frame's exposure and saturation change. rgb_linear: (H, W, 3) float32 linear RGB.
    Returns (H, W, 3) float32 linear RGB: times 2**exposure, then each pixel's distance from its
    luma (Rec. 709 weights) times ``saturation``, clipped at 0."""
    x = np.asarray(rgb_linear, np.float32) * np.float32(2.0 ** float(exposure))
    if saturation != 1.0:
        y = (x @ np.array([0.2126, 0.7152, 0.0722], np.float32))[..., None]
        x = y + (x - y) * np.float32(saturation)
    return np.maximum(x, 0.0).astype(np.float32, copy=False)


def tone(rgb_srgb: np.ndarray, contrast: float) -> np.ndarray:
    """A frame's contrast change, as a camera's tone curve would make it. rgb_srgb: (H, W, 3)
    float32 sRGB in [0, 1]. Returns (H, W, 3) float32 sRGB: each value's distance from the frame's
    mean luma (Rec. 601) times ``contrast``, clipped to [0, 1]; gain 1 returns the input."""
    x = np.asarray(rgb_srgb, np.float32)
    if contrast == 1.0:
        return x
    m = np.float32((x @ np.array([0.299, 0.587, 0.114], np.float32)).mean())
    return np.clip(m + (x - m) * np.float32(contrast), 0.0, 1.0).astype(np.float32, copy=False)
