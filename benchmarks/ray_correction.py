"""What the viewing-ray correction of the votes buys: the rotation error of the
modes with and without it, by the object's distance from the image centre.

    .venv/bin/python benchmarks/ray_correction.py [--codebook CB] [--dataset DIR] [--scene 92]

Per frame of a generated ``lm`` scene (default: scene 92 of ``scripts/make_detect_sets.sh``,
8-object codebook of ``benchmarks/codebook_size.py``), the detector runs up to its modes under the
LineMOD protocol (the target object only, no verification), once with and once without the
correction. The target's mode is its strongest mode whose centroid lies within 20 mm of the true
one; its rotation error (degrees) against the ground truth is binned by the distance (px) of the
object's projected centre from the principal point. Printed per bin: targets, how many had such
a mode, the median rotation error, and the share within the 7-degree mean-shift kernel.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._machine import describe  # noqa: E402
from gen.conventions import project  # noqa: E402
from gen.rotations import angle_deg  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
BINS = (0, 50, 100, 150, 1000)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--codebook", default=str(REPO / "benchmarks" / "out" / "codebook" / "cb8"))
    ap.add_argument("--dataset", default=str(REPO / "out" / "data" / "detect"))
    ap.add_argument("--scene", type=int, default=92)
    a = ap.parse_args(argv)
    from benchmarks._scenes import detect_inputs
    from codebook.search import Codebook
    from detect.pipeline import Detector

    sc, book = detect_inputs("benchmarks/ray_correction.py", a.dataset, a.scene, a.codebook)
    print(f"machine: {describe()}")
    cb = Codebook.open(book)
    rows = {True: [], False: []}
    for corr in (True, False):
        det = Detector(cb, conf={"ray_correction": corr, "hypotheses_per_target": 0, "best_per_target": False})
        for im in sc.image_ids():
            f = sc.frame(im)
            K = f["K"]
            for g in sc.gt.get(im, []):
                o = g["obj_id"]
                centre = np.asarray(cb.manifest["objects"][str(o)]["centre"], np.float64)
                c_true = g["R"] @ centre + g["t"]
                uv = project(c_true[None], K)[0]
                r_px = float(np.linalg.norm(uv - K[:2, 2]))
                info: dict = {}
                det(f["rgb"], f["depth"], K, objects=[o], info=info)
                near = [m for m in info["modes"] if m.obj_id == o and np.linalg.norm(m.centroid - c_true) < 20.0]
                err = None
                if near:
                    m = max(near, key=lambda m: m.support)
                    err = float(angle_deg(m.R, g["R"]))
                rows[corr].append((r_px, err))
    print(f"scene {a.scene} of {a.dataset}: {len(rows[True])} targets; the target's strongest mode within 20 mm")
    print(f"{'distance from centre':>22s} {'targets':>8s} | {'with correction: mode, median deg, <7 deg':>44s} | "
          f"{'without: mode, median deg, <7 deg':>36s}")
    for lo, hi in zip(BINS[:-1], BINS[1:]):
        cells = []
        for corr in (True, False):
            sel = [e for r, e in rows[corr] if lo <= r < hi]
            errs = np.array([e for e in sel if e is not None])
            med = f"{np.median(errs):.1f}" if len(errs) else "-"
            within = f"{(errs < 7).sum()}" if len(errs) else "0"
            cells.append(f"{len(errs):>3d} of {len(sel):<3d} {med:>8s} {within:>6s}")
        n = sum(1 for r, _ in rows[True] if lo <= r < hi)
        print(f"{f'{lo}-{hi} px':>22s} {n:8d} | {cells[0]:>44s} | {cells[1]:>36s}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
