"""Training batches of patches: drawn at random from the inputs and augmented as the paper does
(flips, colour-channel permutations), with the optional colour jitter and sensor-style noise.

Patches are (N, 4, 32, 32) float32 in [-1, 1] (colour channels 0-2, depth channel 3, +1 = far
or missing), as :func:`codebook.patches.extract_patches` cuts them. Every draw comes from the
``numpy.random.Generator`` passed in, so a run is reproducible from its seed.
"""
from __future__ import annotations

import math

import numpy as np

JITTER_OFF = {"gain": 1.0, "white_balance": 0.0, "saturation": 1.0}   # colour_jitter that changes nothing


def add_noise(x: np.ndarray, rng: np.random.Generator, noise: dict | None) -> np.ndarray:
    """Sensor-style noise on (N, 4, 32, 32) patches: Gaussian colour and depth noise and depth
    holes (set to +1, "far", as :mod:`codebook.patches` encodes missing depth). Returns a copy."""
    y = x.copy()
    if not noise:
        return y
    if noise.get("color_sigma"):
        y[:, :3] += rng.normal(0, noise["color_sigma"], y[:, :3].shape).astype(np.float32)
    if noise.get("depth_sigma"):
        y[:, 3] += rng.normal(0, noise["depth_sigma"], y[:, 3].shape).astype(np.float32)
    if noise.get("holes"):
        y[:, 3][rng.random(y[:, 3].shape) < noise["holes"]] = 1.0
    return np.clip(y, -1.0, 1.0, out=y)


_LUMA = np.array([0.299, 0.587, 0.114], np.float32).reshape(1, 3, 1, 1)


def colour_jitter(x: np.ndarray, rng: np.random.Generator, jitter: dict | None) -> np.ndarray:
    """Per-patch colour changes of (N, 4, 32, 32) patches in [-1, 1] (see DEFAULTS, "colour_jitter"),
    on colour c = (x + 1) / 2 in [0, 1]: saturation about the luma (Rec. 601), then brightness gain
    times white-balance gains, clipped to [0, 1]. Depth is untouched. Returns a copy, or ``x``
    itself when every change is off, drawing nothing from ``rng`` then (so runs without jitter keep
    their random streams and their one copy, :func:`add_noise`'s)."""
    j = dict(JITTER_OFF, **(jitter or {}))
    if j == JITTER_OFF:
        return x
    y = x.copy()
    n = len(y)
    c = (y[:, :3] + 1.0) * 0.5
    if float(j["saturation"]) != 1.0:
        ls = math.log(float(j["saturation"]))
        s = np.exp(rng.uniform(-ls, ls, n)).astype(np.float32).reshape(n, 1, 1, 1)
        lum = (c * _LUMA).sum(1, keepdims=True)
        c = lum + s * (c - lum)
    g = np.ones((n, 3), np.float32)
    if float(j["gain"]) != 1.0:
        lg = math.log(float(j["gain"]))
        g *= np.exp(rng.uniform(-lg, lg, (n, 1))).astype(np.float32)
    if float(j["white_balance"]):
        g *= np.clip(1.0 + float(j["white_balance"]) * rng.standard_normal((n, 3)), 0.5, 1.5).astype(np.float32)
    c = np.clip(c * g[:, :, None, None], 0.0, 1.0)
    y[:, :3] = c * 2.0 - 1.0
    return y


def draw_batch(arrays, rng: np.random.Generator, n: int, augment: bool) -> np.ndarray:
    """n random patches (N, 4, 32, 32) float32 from the inputs, augmented per patch."""
    sizes = np.array([len(a) for a in arrays])
    idx = np.sort(rng.integers(0, sizes.sum(), n))
    which = np.searchsorted(np.cumsum(sizes), idx, side="right")
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    x = np.concatenate([arrays[k][idx[which == k] - starts[k]] for k in range(len(arrays))])
    if augment:
        fh, fv = rng.random(n) < 0.5, rng.random(n) < 0.5
        x[fh] = x[fh, :, :, ::-1]
        x[fv] = x[fv, :, ::-1, :]
        perm = np.argsort(rng.random((n, 3)), axis=1)
        x[:, :3] = np.take_along_axis(x[:, :3], perm[:, :, None, None], axis=1)
    return np.ascontiguousarray(x, np.float32)
