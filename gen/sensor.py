"""A Kinect-v1-style RGB-D sensor model applied to clean rendered depth and colour.

Blender-safe: imports only numpy, the standard library and :mod:`gen.conventions`.

Depth (:func:`apply_depth`), in the order applied:

1. *Missing measurements*, decided on the clean depth:
   * ``range``: outside the working range (Kinect for Windows near mode 0.4 m; ~4 m usable).
   * ``shadow``: the IR projector sits ``baseline_mm`` (75 mm) beside the IR camera along x
     (at +x for ``projector_side`` = +1, as on the Kinect v1, so shadow bands lie to the left of
     foreground edges). A pixel is shadowed when the segment from its surface point to the
     projector passes behind a nearer surface. With a pure-x baseline that segment stays on the
     pixel's image row, and in disparity units (d = b fx / z) it reaches column u + k at
     disparity d + k; so pixel u is shadowed iff max over u' > u of (d(u') - (u' - u)) exceeds
     d(u) + ``margin_px``: an exact per-row running maximum, no search window.
   * ``grazing``: the angle theta between the surface normal (finite differences of the clean
     depth with K, one-sided on the smoother side so edges keep their own surface) and the
     viewing ray. Dropped with a probability that ramps from 0 at ``start_deg`` to 1 at ``full_deg``.
2. ``lateral`` noise (Nguyen et al. 2012, eq. for sigma_L): every pixel samples the measured
   depth at its position jittered by sigma_L(theta) = 0.8 + 0.035 theta / (pi/2 - theta) px
   (clipped at ``clip_sigma``, nearest neighbour). The sample is used only where it lands on
   another surface (off the local plane by more than ``jump_mm``) or on a hole, so edges and
   hole borders fray; on smooth surfaces this displacement is already part of the measured
   axial noise and is not added twice.
3. ``axial`` noise (Nguyen et al. 2012): sigma_z(z, theta) = 1.2 + 1.9 (z_m - 0.4)^2
   + 0.1 / sqrt(z_m) * theta^2 / (pi/2 - theta)^2 mm with z_m in metres (their formula, in metres:
   0.0012 + 0.0019 (z - 0.4)^2 + 0.0001 / sqrt(z) theta^2 / (pi/2 - theta)^2), theta clipped at
   ``max_noise_angle_deg``, Gaussian clipped at ``clip_sigma``. Their sigma was measured on real
   (quantised) Kinect depth, so with ``subtract_quantization`` the variance of one quantisation
   step, step^2 / 12, is taken off before quantising: the total keeps their sigma_z.
4. ``quantize``: Kinect v1 disparity d = b fx / z in 1/8 px (Khoshelham and Elberink 2012):
   z' = b fx / (round(8 d) / 8), with b = ``baseline_mm`` and fx from K.
5. ``dropout``: a small uniform random loss of pixels.

Sources: C. V. Nguyen, S. Izadi, D. Lovell, "Modeling Kinect Sensor Noise for Improved 3D
Reconstruction and Tracking", 3DIMPVT 2012 (axial and lateral noise); K. Khoshelham,
S. O. Elberink, "Accuracy and Resolution of Kinect Depth Data for Indoor Mapping
Applications", Sensors 12(2), 2012 (75 mm baseline, 1/8 px disparity, 0.5-5 m range, shadows).

Colour (:func:`apply_color`), in 8-bit code values (DN): ``vignetting`` (gain 1 - s r^2, r = 1
at the image corner), ``blur`` (separable Gaussian), ``noise`` (Poisson-Gaussian: variance
a I + b DN^2; Foi et al., "Practical Poissonian-Gaussian noise modeling and fitting for
single-image raw-data", IEEE TIP 2008), ``white_balance`` (per-channel gains, optionally jittered
per frame), then rounding to uint8. Everything is deterministic given the numpy Generator.
"""
from __future__ import annotations

import math

import numpy as np

from .conventions import check_intrinsics, check_shape
from .conf import merge
from .errors import ConfError

DEPTH_DEFAULTS = {
    "enabled": True,              # master switch: False returns the clean depth (float32)
    "baseline_mm": 75.0,          # IR projector - IR camera baseline (Khoshelham 2012: ~75 mm)
    "max_noise_angle_deg": 80.0,  # theta is clipped here in sigma_z and sigma_L (both -> inf at 90)
    "range": {"enabled": True, "min_mm": 400.0, "max_mm": 4000.0},
    "shadow": {"enabled": True, "projector_side": 1, "margin_px": 0.5},
    "grazing": {"enabled": True, "start_deg": 75.0, "full_deg": 80.0},
    "lateral": {"enabled": True, "scale": 1.0, "clip_sigma": 3.0, "jump_mm": 10.0},
    "axial": {"enabled": True, "scale": 1.0, "clip_sigma": 4.0, "subtract_quantization": True},
    "quantize": {"enabled": True, "subpixel": 8},
    "dropout": {"enabled": True, "prob": 0.002},
}

COLOR_DEFAULTS = {
    "enabled": True,
    "vignetting": {"enabled": False, "strength": 0.2},
    "blur": {"enabled": True, "sigma_px": 0.7},
    "noise": {"enabled": True, "a": 0.005, "b": 0.12},  # variance a * I + b, I in DN (0..255); matched to real LM-O frames
    "white_balance": {"enabled": True, "gains": [1.0, 1.0, 1.0], "jitter": 0.03},
}

SOURCES = {
    "axial, lateral": "Nguyen, Izadi, Lovell, Modeling Kinect Sensor Noise for Improved 3D Reconstruction "
                      "and Tracking, 3DIMPVT 2012",
    "baseline, quantize, range": "Khoshelham, Elberink, Accuracy and Resolution of Kinect Depth Data for "
                                 "Indoor Mapping Applications, Sensors 12(2) 2012",
    "color noise": "Foi, Trimeche, Katkovnik, Egiazarian, Practical Poissonian-Gaussian noise modeling and "
                   "fitting for single-image raw-data, IEEE TIP 2008",
}


# --------------------------------------------------------------------------- parameters
def resolve_depth(params=None) -> dict:
    """Full depth parameters: :data:`DEPTH_DEFAULTS` updated with ``params`` (nested dicts, partial).
    Raises ConfError naming an unknown key (:func:`gen.conf.merge`)."""
    return merge(DEPTH_DEFAULTS, params, "depth sensor")


def resolve_color(params=None) -> dict:
    """Full colour parameters: :data:`COLOR_DEFAULTS` updated with ``params`` (nested, partial)."""
    return merge(COLOR_DEFAULTS, params, "colour sensor")


def resolved(depth=None, color=None) -> dict:
    """The complete sensor description to store in a scene's metadata (plain JSON types):
    {'model': 'kinect_v1', 'depth': full depth params, 'color': full colour params, 'sources'}."""
    return {"model": "kinect_v1", "depth": resolve_depth(depth), "color": resolve_color(color),
            "sources": dict(SOURCES)}


def _on(p: dict, key: str) -> bool:
    return bool(p["enabled"]) and bool(p[key]["enabled"])


# --------------------------------------------------------------------------- the model's pieces
def axial_sigma_mm(z_mm, theta_rad, max_angle_deg: float = 80.0):
    """Nguyen et al. 2012 axial noise. z_mm: array or float, mm; theta_rad: same shape, radians
    (clipped at ``max_angle_deg``). Returns sigma_z, same shape, float32 mm."""
    zm = np.maximum(np.asarray(z_mm, np.float32), np.float32(1.0)) * np.float32(1e-3)
    th = np.minimum(np.asarray(theta_rad, np.float32), np.float32(math.radians(max_angle_deg)))
    g = th / (np.float32(math.pi / 2) - th)
    return np.float32(1.2) + np.float32(1.9) * (zm - np.float32(0.4)) ** 2 + np.float32(0.1) / np.sqrt(zm) * g * g


def lateral_sigma_px(theta_rad, max_angle_deg: float = 80.0):
    """Nguyen et al. 2012 lateral noise: 0.8 + 0.035 theta / (pi/2 - theta) pixels.
    theta_rad: array, radians (clipped at ``max_angle_deg``). Returns float32 px."""
    th = np.minimum(np.asarray(theta_rad, np.float32), np.float32(math.radians(max_angle_deg)))
    return np.float32(0.8) + np.float32(0.035) * th / (np.float32(math.pi / 2) - th)


def quantization_step_mm(z_mm, fx: float, baseline_mm: float = 75.0, subpixel: int = 8):
    """Spacing of representable depths near z: z^2 / (b fx subpixel). z_mm: array, mm. Returns mm."""
    z = np.asarray(z_mm, np.float64)
    return z * z / (float(baseline_mm) * float(fx) * float(subpixel))


def quantize_depth(depth, fx: float, baseline_mm: float = 75.0, subpixel: int = 8) -> np.ndarray:
    """Kinect v1 disparity quantisation. depth: (H, W) float, mm; 0 = invalid.
    Returns (H, W) float32 mm, b fx / (round(subpixel * b fx / z) / subpixel); 0 stays 0."""
    z = np.asarray(depth, np.float32)
    bf = np.float32(float(baseline_mm) * float(fx))
    s = np.float32(subpixel)
    with np.errstate(divide="ignore", invalid="ignore"):
        k = np.rint(bf * s / z)
        out = np.where((z > 0) & (k > 0), bf * s / k, np.float32(0.0))
    return out.astype(np.float32, copy=False)


def _gradients(z: np.ndarray, valid: np.ndarray, axis: int) -> np.ndarray:
    """One-sided depth differences along ``axis`` (mm / px), the smaller of forward and backward
    where both neighbours are valid; 0 where neither is."""
    inf = np.float32(np.inf)
    if axis == 1:
        d = np.where(valid[:, 1:] & valid[:, :-1], z[:, 1:] - z[:, :-1], inf)
        col = np.full((z.shape[0], 1), inf, np.float32)
        fwd, bwd = np.concatenate([d, col], 1), np.concatenate([col, d], 1)
    else:
        d = np.where(valid[1:] & valid[:-1], z[1:] - z[:-1], inf)
        row = np.full((1, z.shape[1]), inf, np.float32)
        fwd, bwd = np.concatenate([d, row], 0), np.concatenate([row, d], 0)
    g = np.where(np.abs(fwd) <= np.abs(bwd), fwd, bwd)
    return np.where(np.isfinite(g), g, np.float32(0.0)).astype(np.float32, copy=False)


def surface_angle(depth, K):
    """Angle between the surface normal and the viewing ray, from the depth alone.

    depth: (H, W) float, mm; 0 = invalid. K: (3, 3). Returns (theta (H, W) float32 radians, 0
    where invalid; z_u, z_v (H, W) float32 mm / px, the one-sided depth gradients used).
    The normal of the back-projected surface is n = (-fx z_u, -fy z_v, z + (u - cx) z_u + (v - cy) z_v)
    and n . r = z for the ray r = ((u - cx) / fx, (v - cy) / fy, 1), so cos theta = z / (|n| |r|).
    """
    z = check_shape("depth", depth, (None, None), np.float32)
    h, w = z.shape
    K = check_intrinsics(K, w, h)
    valid = z > 0
    zu, zv = _gradients(z, valid, 1), _gradients(z, valid, 0)
    fx, fy = np.float32(K[0, 0]), np.float32(K[1, 1])
    du = (np.arange(w, dtype=np.float32) - np.float32(K[0, 2]))[None, :]
    dv = (np.arange(h, dtype=np.float32) - np.float32(K[1, 2]))[:, None]
    n2 = (fx * zu) ** 2 + (fy * zv) ** 2 + (z + du * zu + dv * zv) ** 2
    r2 = (du / fx) ** 2 + (dv / fy) ** 2 + np.float32(1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        c = np.clip(z / np.sqrt(n2 * r2), 0.0, 1.0)
    theta = np.where(valid, np.arccos(c), np.float32(0.0)).astype(np.float32, copy=False)
    return theta, zu, zv


def projector_shadow(depth, fx: float, baseline_mm: float = 75.0, projector_side: int = 1,
                     margin_px: float = 0.5) -> np.ndarray:
    """Pixels the IR projector cannot light (see the module docstring for the derivation).

    depth: (H, W) float, mm; 0 = nothing (never occludes). fx: px. projector_side: +1 = projector
    at +x of the camera (shadows left of foreground edges), -1 = at -x. margin_px: disparity
    tolerance. Returns (H, W) bool, True = shadowed (only where depth > 0).
    """
    z = check_shape("depth", depth, (None, None), np.float32)
    if projector_side not in (1, -1):
        raise ConfError(f"projector_side must be +1 or -1, got {projector_side!r}")
    if projector_side < 0:
        z = z[:, ::-1]
    h, w = z.shape
    with np.errstate(divide="ignore"):
        d = np.where(z > 0, np.float32(float(baseline_mm) * float(fx)) / z, np.float32(0.0))
    g = d - np.arange(w, dtype=np.float32)[None, :]
    run = np.maximum.accumulate(g[:, ::-1], axis=1)[:, ::-1]          # max over u' >= u
    ahead = np.concatenate([run[:, 1:], np.full((h, 1), -np.inf, np.float32)], 1)
    shadow = (ahead > g + np.float32(margin_px)) & (z > 0)
    return shadow[:, ::-1] if projector_side < 0 else shadow


# --------------------------------------------------------------------------- depth
def apply_depth(depth, K, rng: np.random.Generator, params=None) -> np.ndarray:
    """Turn a clean rendered depth map into a Kinect-v1-like measurement.

    depth: (H, W) float, mm, planar z; 0 (or non-finite / negative) = no surface.
    K: (3, 3) intrinsics (fx is the disparity focal length). rng: numpy Generator (the only
    source of randomness). params: partial or full depth parameters (:func:`resolve_depth`).
    Returns (H, W) float32 mm; 0 = missing. With everything disabled, the clean depth exactly.
    """
    z = check_shape("depth", depth, (None, None), np.float32)
    h, w = z.shape
    K = check_intrinsics(K, w, h)
    p = resolve_depth(params)
    z = np.where(np.isfinite(z) & (z > 0), z, np.float32(0.0)).astype(np.float32, copy=False)
    if not p["enabled"]:
        return z
    fx, bl = float(K[0, 0]), float(p["baseline_mm"])
    valid = z > 0
    keep = valid.copy()
    need_angle = _on(p, "grazing") or _on(p, "lateral") or _on(p, "axial")
    if need_angle:
        theta, zu, zv = surface_angle(z, K)
    if _on(p, "range"):
        keep &= (z >= p["range"]["min_mm"]) & (z <= p["range"]["max_mm"])
    if _on(p, "shadow"):
        s = p["shadow"]
        keep &= ~projector_shadow(z, fx, bl, int(s["projector_side"]), float(s["margin_px"]))
    if _on(p, "grazing"):
        g = p["grazing"]
        lo, hi = math.radians(g["start_deg"]), math.radians(g["full_deg"])
        drop_p = np.clip((theta - np.float32(lo)) / np.float32(max(hi - lo, 1e-9)), 0.0, 1.0)
        keep &= ~(rng.random((h, w), dtype=np.float32) < drop_p) & (theta < np.float32(hi))
    m = np.where(keep, z, np.float32(0.0))
    max_deg = float(p["max_noise_angle_deg"])
    if _on(p, "lateral"):
        lp = p["lateral"]
        sig = lateral_sigma_px(theta, max_deg) * np.float32(lp["scale"])
        c = float(lp["clip_sigma"])
        ju = np.rint(np.clip(rng.standard_normal((h, w), dtype=np.float32), -c, c) * sig).astype(np.int32)
        jv = np.rint(np.clip(rng.standard_normal((h, w), dtype=np.float32), -c, c) * sig).astype(np.int32)
        su = np.clip(np.arange(w, dtype=np.int32)[None, :] + ju, 0, w - 1)
        sv = np.clip(np.arange(h, dtype=np.int32)[:, None] + jv, 0, h - 1)
        src_idx = sv * w + su
        src = m.ravel()[src_idx]
        pred = m + zu * ju.astype(np.float32) + zv * jv.astype(np.float32)
        take = ((src > 0) != (m > 0)) | ((m > 0) & (np.abs(src - pred) > np.float32(lp["jump_mm"])))
        own_idx = np.arange(h * w, dtype=np.int32).reshape(h, w)
        idx = np.where(take, src_idx, own_idx)
        m = m.ravel()[idx]
        theta = theta.ravel()[idx]
    out = m
    if _on(p, "axial"):
        ap = p["axial"]
        sig = axial_sigma_mm(out, theta, max_deg) * np.float32(ap["scale"])
        if ap["subtract_quantization"] and _on(p, "quantize"):
            q = quantization_step_mm(out, fx, bl, int(p["quantize"]["subpixel"])).astype(np.float32)
            sig = np.sqrt(np.maximum(sig * sig - q * q / np.float32(12.0), np.float32(0.0)))
        c = float(ap["clip_sigma"])
        noise = np.clip(rng.standard_normal((h, w), dtype=np.float32), -c, c) * sig
        out = np.where(out > 0, np.maximum(out + noise, np.float32(1.0)), np.float32(0.0))
    if _on(p, "quantize"):
        out = quantize_depth(out, fx, bl, int(p["quantize"]["subpixel"]))
    if _on(p, "dropout"):
        out = np.where(rng.random((h, w), dtype=np.float32) < np.float32(p["dropout"]["prob"]), np.float32(0.0), out)
    return np.ascontiguousarray(out, np.float32)


def depth_noise_bound(z_mm, fx: float, params=None, theta_deg: float | None = None):
    """Bound on |noisy - clean| for a pixel of a smooth surface that was not dropped and whose
    lateral sample stayed on its own surface (i.e. away from depth edges and holes).

    z_mm: float or array, clean depth in mm. fx: px. theta_deg: the largest surface angle to
    cover (default: ``grazing.full_deg`` when grazing is on, else ``max_noise_angle_deg``).
    Returns mm (float64, same shape): clip_sigma * scale * sigma_z(z, theta) plus one whole
    quantisation step at the noisy depth (rounding moves at most half a step), plus float32 slack.
    """
    p = resolve_depth(params)
    z = np.asarray(z_mm, np.float64)
    if not p["enabled"]:
        return np.zeros_like(z)
    if theta_deg is None:
        theta_deg = p["grazing"]["full_deg"] if _on(p, "grazing") else p["max_noise_angle_deg"]
    th = np.full(z.shape, math.radians(min(float(theta_deg), float(p["max_noise_angle_deg"]))))
    bound = np.zeros_like(z)
    if _on(p, "axial"):
        a = p["axial"]
        bound = float(a["clip_sigma"]) * float(a["scale"]) * axial_sigma_mm(z, th, p["max_noise_angle_deg"]).astype(np.float64)
    if _on(p, "quantize"):
        bound = bound + quantization_step_mm(z + bound, fx, p["baseline_mm"], int(p["quantize"]["subpixel"])) * 1.01
    return bound + 1e-5 * z + 1e-3


# --------------------------------------------------------------------------- colour
def gaussian_blur(img, sigma_px: float) -> np.ndarray:
    """Separable Gaussian blur with edge replication, numpy only.
    img: (H, W) or (H, W, C) float. Returns float32, same shape (a copy when sigma_px <= 0)."""
    x = np.asarray(img, np.float32)
    if sigma_px <= 0:
        return x.copy()
    r = max(1, int(math.ceil(3.0 * sigma_px)))
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma_px) ** 2)
    k = (k / k.sum()).astype(np.float32)
    for axis in (0, 1):
        n = x.shape[axis]
        pad = [(0, 0)] * x.ndim
        pad[axis] = (r, r)
        xp = np.pad(x, pad, mode="edge")
        acc = np.zeros_like(x)
        for i, wgt in enumerate(k):
            sl = [slice(None)] * x.ndim
            sl[axis] = slice(i, i + n)
            acc += wgt * xp[tuple(sl)]
        x = acc
    return x


def apply_color(rgb, rng: np.random.Generator, params=None) -> np.ndarray:
    """Camera effects on a clean rendered colour image.

    rgb: (H, W, 3) uint8 (0..255) or float (0..1, any encoding; effects act on the encoded
    values). rng: numpy Generator. params: partial or full colour parameters (:func:`resolve_color`).
    Returns (H, W, 3) uint8. With everything disabled: the input (float: round(clip(x) * 255)).
    """
    a = check_shape("rgb", rgb, (None, None, 3))
    p = resolve_color(params)
    if a.dtype == np.uint8:
        x = a.astype(np.float32)
    elif np.issubdtype(a.dtype, np.floating):
        x = np.clip(a.astype(np.float32), 0.0, 1.0) * np.float32(255.0)
    else:
        raise ConfError(f"rgb: expected uint8 (0..255) or float (0..1), got dtype {a.dtype}")
    h, w = x.shape[:2]
    if _on(p, "vignetting"):
        du = (np.arange(w, dtype=np.float32) - (w - 1) / 2)[None, :]
        dv = (np.arange(h, dtype=np.float32) - (h - 1) / 2)[:, None]
        r2 = (du * du + dv * dv) / np.float32(((w - 1) / 2) ** 2 + ((h - 1) / 2) ** 2)
        x = x * (np.float32(1.0) - np.float32(p["vignetting"]["strength"]) * r2)[:, :, None]
    if _on(p, "blur"):
        x = gaussian_blur(x, float(p["blur"]["sigma_px"]))
    if _on(p, "noise"):
        n = p["noise"]
        var = np.maximum(np.float32(n["a"]) * np.maximum(x, 0) + np.float32(n["b"]), 0)
        x = x + np.sqrt(var) * rng.standard_normal(x.shape, dtype=np.float32)
    if _on(p, "white_balance"):
        wb = p["white_balance"]
        gains = np.asarray(wb["gains"], np.float32).reshape(3)
        if wb["jitter"]:
            gains = gains * (np.float32(1.0) + np.float32(wb["jitter"]) * rng.standard_normal(3).astype(np.float32))
        x = x * gains
    return np.clip(np.rint(x), 0, 255).astype(np.uint8)
