"""Seeded procedural vertex colours for colourless meshes (the unseen-object descriptor's training
objects: LineMOD's geometry-only meshes in ``../shared/data/lm_extra_models``).

Usage::

    .venv/bin/python scripts/paint_meshes.py --models ../shared/data/lm_extra_models/*.ply \
        --out out/data/painted --seed 0 [--style fields|flat]

Each mesh ``obj_NNNNNN.ply`` is written to ``OUT/obj_NNNNNN.ply`` with per-vertex sRGB colours.
``--style fields`` (the default; the first-stage training objects): a palette of 2-4 random
colours (hue uniform, saturation 0.15-0.9, value 0.2-0.95) blended by smooth random fields over
the model's surface (sums of four 3D sinusoids with wavelengths of 0.1-0.6 of the model's
diameter, softmax with a random sharpness, so regions range from soft gradients to sharp-edged
patches), plus 3 % per-vertex noise. ``--style flat`` (the metric fine-tune's objects, which
matched real frames better: ``benchmarks/report/failures.md``): one colour per mesh (hue
uniform, saturation 0.1-0.9, value 0.3-0.95), its brightness varied by 3 % per vertex, like the
LM-O objects' own mostly single-coloured surfaces. Mesh ``i`` (in the order given) is painted
from ``numpy.random.default_rng([seed, i])``; the same inputs give the same bytes.
Nothing of the eight LM-O objects' appearance enters: only the geometry of the given meshes.
"""
from __future__ import annotations

import argparse
import colorsys
from pathlib import Path

import numpy as np

from gen.models import Model, load_model, save_ply


def paint(vertices: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Vertex colours for ``vertices`` (N, 3) float64, mm: (N, 3) float32 sRGB in [0, 1]."""
    v = np.asarray(vertices, np.float64)
    centre = (v.max(0) + v.min(0)) / 2
    diameter = float(np.linalg.norm(v.max(0) - v.min(0)))
    k = int(rng.integers(2, 5))
    palette = np.array([colorsys.hsv_to_rgb(rng.uniform(), rng.uniform(0.15, 0.9), rng.uniform(0.2, 0.95))
                        for _ in range(k)], np.float64)
    fields = np.zeros((len(v), k))
    for j in range(k):
        for _ in range(4):
            d = rng.normal(size=3)
            d /= np.linalg.norm(d)
            wavelength = rng.uniform(0.1, 0.6) * diameter
            fields[:, j] += np.sin(2 * np.pi * (v - centre) @ d / wavelength + rng.uniform(0, 2 * np.pi))
    sharp = rng.uniform(1.0, 8.0)
    w = np.exp(sharp * (fields - fields.max(1, keepdims=True)))
    w /= w.sum(1, keepdims=True)
    colours = w @ palette + rng.normal(0, 0.03, (len(v), 3))
    return np.clip(colours, 0, 1).astype(np.float32)


def paint_flat(vertices: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One seeded colour for ``vertices`` (N, 3), 3 % brightness noise: (N, 3) float64 sRGB in [0, 1]."""
    colour = np.array(colorsys.hsv_to_rgb(rng.uniform(0, 1), rng.uniform(0.1, 0.9), rng.uniform(0.3, 0.95)))
    shade = 1 + rng.normal(0, 0.03, (len(vertices), 1))
    return np.clip(colour[None] * shade, 0, 1)


STYLES = {"fields": paint, "flat": paint_flat}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--models", nargs="+", required=True, help="mesh files (colours, if any, are replaced)")
    ap.add_argument("--out", required=True, help="folder for the painted PLY files (same names)")
    ap.add_argument("--seed", type=int, default=0, help="mesh i is painted from default_rng([seed, i]) (default 0)")
    ap.add_argument("--style", choices=sorted(STYLES), default="fields",
                    help="fields: 2-4 colours in smooth random regions (default); flat: one colour a mesh")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    for i, path in enumerate(a.models):
        m = load_model(path, units="mm")
        colours = STYLES[a.style](m.vertices, np.random.default_rng([a.seed, i]))
        dst = save_ply(Model(m.vertices, m.faces, colours, str(path)), out / Path(path).with_suffix(".ply").name)
        print(f"{path} -> {dst}: {len(m.vertices)} vertices painted ({a.style})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
