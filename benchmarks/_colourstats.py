"""Colour statistics of RGB frames: how generated frames differ from real ones.

Plain numpy (no bpy). Every statistic is computed on 8-bit sRGB code values scaled to [0, 1]
(``uint8 / 255``; float input is taken as already in [0, 1]) over the pixels of a mask (default:
the whole frame):

* ``brightness``: mean luma Y = 0.299 R + 0.587 G + 0.114 B (Rec. 601 weights).
* ``contrast``: standard deviation of Y (RMS contrast).
* ``saturation``: mean HSV saturation (max - min) / max of the pixels with max >= 0.04 (darker
  ones have no reliable hue).
* ``wb_r``, ``wb_b``: grey-world white balance, mean R / mean G and mean B / mean G.
* ``noise_dn``: the noise sigma of Y in code values (0..255), by Immerkaer's operator (J. Immerkaer,
  "Fast noise variance estimation", CVIU 64(2), 1996): the 3x3 difference of Laplacians
  ``[[1, -2, 1], [-2, 4, -2], [1, -2, 1]]`` cancels planes and smooth shading, and
  ``sigma = sqrt(pi / 2) / 6 * mean |response|``. Texture and edges inflate it, so the mean is taken
  over the flattest half of the masked pixels (smallest 3x3 gradient energy), the regions where the
  operator sees mostly noise.
* ``sharpness``: variance of the 4-neighbour Laplacian of Y divided by the variance of Y, over the
  masked pixels: a focus measure (Pech-Pacheco et al., ICPR 2000) made independent of contrast;
  blur lowers it (a Gaussian of sigma 1 px divides it by about 4 on natural images).

Only pixels whose 3x3 neighbourhood lies inside the image enter ``noise_dn`` and ``sharpness``.
"""
from __future__ import annotations

import math

import numpy as np

from gen.conventions import check_shape
from gen.errors import InputError

LUMA = np.array([0.299, 0.587, 0.114], np.float32)
KEYS = ("brightness", "contrast", "saturation", "wb_r", "wb_b", "noise_dn", "sharpness")
DESCRIPTIONS = {
    "brightness": "mean luma Y (Rec. 601), 0..1",
    "contrast": "std of Y",
    "saturation": "mean HSV saturation",
    "wb_r": "mean R / mean G",
    "wb_b": "mean B / mean G",
    "noise_dn": "noise sigma of Y, 8-bit code values (Immerkaer, flattest half)",
    "sharpness": "var(Laplacian Y) / var(Y)",
}
MIN_PIXELS = 64
_IMMERKAER = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)
_LAPLACE = np.array([[0, 1, 0], [1, -4, 1], [0, 1, 0]], np.float32)


def _unit_rgb(rgb) -> np.ndarray:
    a = check_shape("rgb", rgb, (None, None, 3))
    if a.dtype == np.uint8:
        return a.astype(np.float32) / np.float32(255.0)
    if np.issubdtype(a.dtype, np.floating):
        return a.astype(np.float32)
    raise InputError(f"rgb: expected uint8 (0..255) or float (0..1), got dtype {a.dtype}")


def _filter3(y: np.ndarray, k: np.ndarray) -> np.ndarray:
    """(H - 2, W - 2) float32: the 3x3 correlation of y with k over the interior pixels."""
    h, w = y.shape
    out = np.zeros((h - 2, w - 2), np.float32)
    for i in range(3):
        for j in range(3):
            if k[i, j]:
                out += k[i, j] * y[i:i + h - 2, j:j + w - 2]
    return out


def frame_stats(rgb, mask=None) -> dict:
    """The statistics of the module docstring for one frame.

    rgb: (H, W, 3) uint8 or float in [0, 1], sRGB. mask: (H, W) bool or None (all pixels).
    Returns {key: float} for every key of :data:`KEYS`, plus ``pixels`` (int, masked pixels).
    Raises InputError when the mask holds fewer than 64 pixels or has another size than rgb.
    """
    x = _unit_rgb(rgb)
    h, w = x.shape[:2]
    m = np.ones((h, w), bool) if mask is None else np.asarray(mask, bool)
    if m.shape != (h, w):
        raise InputError(f"mask: expected shape ({h}, {w}) like the rgb, got {m.shape}")
    n = int(m.sum())
    if n < MIN_PIXELS:
        raise InputError(f"mask: {n} pixels, need at least {MIN_PIXELS} for colour statistics")
    px = x[m]
    y_all = x @ LUMA
    y = y_all[m]
    mean = px.mean(0)
    hi, lo = px.max(1), px.min(1)
    lit = hi >= 0.04
    sat = float(((hi[lit] - lo[lit]) / hi[lit]).mean()) if lit.any() else 0.0
    g = max(float(mean[1]), 1e-6)
    inner = m[1:-1, 1:-1] & m[:-2, 1:-1] & m[2:, 1:-1] & m[1:-1, :-2] & m[1:-1, 2:]
    noise = sharp = float("nan")
    if inner.sum() >= MIN_PIXELS:
        y255 = y_all * np.float32(255.0)
        resp = np.abs(_filter3(y255, _IMMERKAER))[inner]
        gx = (y255[1:-1, 2:] - y255[1:-1, :-2])[inner]
        gy = (y255[2:, 1:-1] - y255[:-2, 1:-1])[inner]
        flat = np.argsort(gx * gx + gy * gy, kind="stable")[: max(len(resp) // 2, 1)]
        noise = float(math.sqrt(math.pi / 2) / 6 * resp[flat].mean())
        lap = _filter3(y_all, _LAPLACE)[inner]
        var = float(y_all[1:-1, 1:-1][inner].var())
        sharp = float(lap.var() / var) if var > 1e-12 else float("nan")
    return {"brightness": float(y.mean()), "contrast": float(y.std()), "saturation": sat,
            "wb_r": float(mean[0]) / g, "wb_b": float(mean[2]) / g, "noise_dn": noise,
            "sharpness": sharp, "pixels": n}


def summarise(stats: list[dict]) -> dict:
    """Median and 10th / 90th percentiles over frames: {key: (p10, median, p90)} for :data:`KEYS`,
    NaNs left out; plus ``frames`` (int). Raises InputError for an empty list."""
    if not stats:
        raise InputError("colour statistics: no frames to summarise")
    out: dict = {"frames": len(stats)}
    for k in KEYS:
        v = np.array([s[k] for s in stats], float)
        v = v[np.isfinite(v)]
        out[k] = tuple(float(q) for q in np.percentile(v, [10, 50, 90])) if v.size else (math.nan,) * 3
    return out
