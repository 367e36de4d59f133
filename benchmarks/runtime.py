"""The paper's runtime table (section 4, Table 3): the detector's per-stage times on 640 x 480
frames, medians over the frames, beside the paper's (Titan X GPU).

    .venv/bin/python -m benchmarks.runtime [--codebook CB] [--dataset DIR] [--frames 24] [--preset default]

Defaults: the 8-object LM-O codebook of ``benchmarks/codebook_size.py`` (benchmarks/out/codebook/cb8)
and the generated sets of ``scripts/make_detect_sets.sh`` (out/data/detect): scene 93
(``occlusion``: the 8 objects together) searched for all objects, exactly (the codebook's own
index when it is flat, else a flat one built in memory), through IVF (nprobe 32) and through the two fixed-cell indices (``ivfsq``,
``ivffs`` with their defaults: cells of 300, nprobe 12, exact re-ranking), built in memory; scene 92 (``lm``) under the LineMOD
protocol (each frame's one target object, exact search over its entries). The object models are
loaded before timing (a detector loads them once), and one frame is run first to warm up.
Make the inputs first: ``.venv/bin/python benchmarks/codebook_size.py`` and ``bash scripts/make_detect_sets.sh``.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._machine import describe  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
STAGES = ("sampling", "patches_and_descriptor", "knn_and_voting", "filtering", "verification", "total")
PAPER_MS = {"sampling": 0.03, "patches_and_descriptor": 477.3, "knn_and_voting": 61.4, "filtering": 1.6,
            "verification": 130.5, "total": 670.8}
LABELS = {"sampling": "sampling", "patches_and_descriptor": "patches + descriptor", "knn_and_voting":
          "k-NN and voting", "filtering": "vote filtering", "verification": "verification", "total": "total"}


def frames(dataset: Path, scene: int, n: int, linemod: bool, codebook) -> list:
    from benchmarks._scenes import detect_inputs

    sc, _ = detect_inputs("benchmarks/runtime.py", dataset, scene, codebook)
    out = []
    for im in sc.image_ids()[:n]:
        objs = sorted({g["obj_id"] for g in sc.gt.get(im, [])}) if linemod else None
        out.append((sc.frame(im), objs))
    return out


def timings(det, fr: list) -> dict:
    """Median ms per stage over frames ``fr`` [(frame, objects)] after one warm-up frame: the keys of
    the detector's ``info['timings']`` (ours: :data:`STAGES`; LINEMOD's: its own), with the median
    count of 'samples' and 'hypotheses' where the detector reports them."""
    det(fr[0][0]["rgb"], fr[0][0]["depth"], fr[0][0]["K"], objects=fr[0][1])   # warm-up
    per: dict = {}
    for f, objs in fr:
        info: dict = {}
        det(f["rgb"], f["depth"], f["K"], objects=objs, info=info)
        for k, v in info["timings"].items():
            per.setdefault(k, []).append(v)
        for k in ("samples", "hypotheses"):
            if k in info:
                per.setdefault(k, []).append(len(info[k]))
    return {k: float(np.median(v)) for k, v in per.items()}

def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--codebook", default=str(REPO / "benchmarks" / "out" / "codebook" / "cb8"))
    ap.add_argument("--dataset", default=str(REPO / "out" / "data" / "detect"))
    ap.add_argument("--frames", type=int, default=24)
    ap.add_argument("--preset", default="default", help="detector preset (detect.pipeline.PRESETS)")
    a = ap.parse_args(argv)
    from codebook import index as cbindex
    from codebook.search import Codebook
    from detect.pipeline import Detector

    ds = Path(a.dataset)
    occ, lm = frames(ds, 93, a.frames, False, a.codebook), frames(ds, 92, a.frames, True, a.codebook)
    print(f"machine: {describe()}")
    cb = Codebook.open(a.codebook)
    det = Detector(cb, preset=a.preset)
    for o in cb.objects:
        det.model(o)
    print(f"codebook: {a.codebook}: {len(cb.objects)} objects, {len(cb)} entries; preset {a.preset}")
    cols = {}
    features = np.asarray(cb.arrays["features"], np.float32)
    flat = cb.index
    if (cb.manifest.get("index") or {}).get("type") != "flat":   # a codebook built with an approximate index
        flat = cb.index = cbindex.build(features, {"type": "flat"})
    cols["all objects, exact"] = timings(det, occ)
    for name, conf in (("all objects, IVF nprobe 32", {"type": "ivf", "nprobe": 32}),
                       ("all objects, ivfsq (IVF-SQ8)", {"type": "ivfsq"}),
                       ("all objects, ivffs (IVF-PQ4fs)", {"type": "ivffs"})):
        cb.index = cbindex.build(features, conf)   # check_conf fills in the defaults
        cols[name] = timings(det, occ)
    cb.index = flat
    cols["LineMOD protocol (1 object)"] = timings(det, lm)
    names = list(cols)
    print(f"\nmedian ms per frame over {len(occ)} occlusion frames (all objects) and {len(lm)} lm frames (LineMOD)")
    print(f"{'stage':24s} {'paper (Titan X)':>16s} " + " ".join(f"{n:>31s}" for n in names))
    for k in STAGES:
        print(f"{LABELS[k]:24s} {PAPER_MS[k]:16.1f} " + " ".join(f"{cols[n][k]:31.1f}" for n in names))
    for k in ("samples", "hypotheses"):
        print(f"{k + ' (median)':24s} {'':16s} " + " ".join(f"{cols[n][k]:31.0f}" for n in names))
    return 0


if __name__ == "__main__":
    sys.exit(main())
