"""Pictures of patches and their reconstructions, laid out like the paper's Fig. 4.

A patch (4, 32, 32) float32 in [-1, 1] is drawn as a (32, 64, 3) uint8 tile: its colour on the
left, its depth on the right as grey (near = white, +1 = far or missing = black).
"""
from __future__ import annotations

import numpy as np

from gen.conventions import check_shape


def patch_tile(p: np.ndarray) -> np.ndarray:
    """p: (4, 32, 32) float32 patch in [-1, 1]. Returns (32, 64, 3) uint8: colour | depth."""
    c = np.clip((p[:3].transpose(1, 2, 0) + 1) / 2, 0, 1)
    d = np.repeat(np.clip((1 - p[3]) / 2, 0, 1)[..., None], 3, 2)
    return (np.concatenate([c, d], 1) * 255).astype(np.uint8)


def reconstruction_sheet(inputs: np.ndarray, rows: list, scale: int = 3) -> np.ndarray:
    """inputs: (n, 4, 32, 32) float32; rows: list of (n, 4, 32, 32) float32 reconstructions.
    Returns (32 * scale * (1 + len(rows)), 64 * scale * n, 3) uint8: the inputs on top, one row
    per reconstruction below, each pixel repeated ``scale`` times."""
    inputs = check_shape("inputs", inputs, (None, 4, 32, 32))
    arrays = [inputs] + [check_shape(f"rows[{i}]", r, inputs.shape) for i, r in enumerate(rows)]
    sheet = [np.concatenate([patch_tile(p) for p in a], 1) for a in arrays]
    return np.kron(np.concatenate(sheet, 0), np.ones((scale, scale, 1), np.uint8))
