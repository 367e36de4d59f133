"""Reconstruction error of PCA, AE and CAE at F = 32, 64, 128, 256 on held-out patches,
and a picture of reconstructions like the paper's figure.

    python benchmarks/reconstruction.py [--weights out/weights] [--test out/data/test]

Held-out patches come from scenes the training never saw (scripts/make_training_data.sh:
scenes 90-91, seed 1, sensor model on). Prints the MSE (normalised units, [-1, 1]) over all
channels, colour and depth, and writes benchmarks/out/reconstruction.png: for 8 patches,
rows = input, PCA, AE, CAE at F=128; colour left, depth right.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._descriptors import ARCHS, DATA, DIMS, WEIGHTS, available  # noqa: E402
from benchmarks._machine import describe  # noqa: E402
from codebook import pool  # noqa: E402
from codebook.descriptors import load_descriptor  # noqa: E402
from codebook.picture import reconstruction_sheet  # noqa: E402
from gen.preview import save_png  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--weights", default=str(WEIGHTS))
    ap.add_argument("--test", default=str(DATA / "test"))
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "out"))
    a = ap.parse_args()
    torch.set_num_threads(2)
    out = Path(a.out)
    held = pool.main({"patches_per_frame": 250, "seed": 7}, [a.test], out / "heldout_patches.npy")
    x = np.load(held)
    models = available(Path(a.weights))
    print(f"machine: {describe()}")
    print(f"held-out patches: {len(x)} from {a.test} (scenes never seen in training)")
    print(f"{'MSE':8s}" + "".join(f"{'F=' + str(f):>22s}" for f in DIMS))
    print(f"{'':8s}" + "".join(f"{'all / colour / depth':>22s}" for _ in DIMS))
    recon = {}
    for arch in ARCHS:
        row = f"{arch.upper():8s}"
        for f in DIMS:
            if (arch, f) not in models:
                row += f"{'(not trained)':>22s}"
                continue
            r = load_descriptor(models[(arch, f)]).reconstruct(x)
            recon[(arch, f)] = r
            e = (r - x) ** 2
            row += f"{e.mean():>10.4f} {e[:, :3].mean():.4f} {e[:, 3].mean():.4f}"
        print(row)
    pick = np.random.default_rng(0).choice(len(x), 8, replace=False)
    rows = [recon[(arch, 128)][pick] for arch in ARCHS if (arch, 128) in recon]
    save_png(out / "reconstruction.png", reconstruction_sheet(x[pick], rows))
    print(f"picture: {out / 'reconstruction.png'} (rows: input, " + ", ".join(
        a.upper() + "-128" for a in ARCHS if (a, 128) in recon) + "; colour | depth)")


if __name__ == "__main__":
    main()
