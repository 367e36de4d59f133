"""Detection time a frame and memory per object, for codebooks compared side by side.

    .venv/bin/python -m benchmarks.detect --codebook CB [CB ...] --dataset DIR [--scene ID]
                                           [--frames 12] [--rounds 2] [--objects all|named]
                                           [--preset default] [--profile]

Each codebook gets one :class:`detect.pipeline.Detector` (descriptor and object models loaded before
timing, one warm-up frame each); then, ``--rounds`` times, every codebook detects the same frames in
turn, so a drift of the machine's speed (seen here: up to 2x over minutes) falls on all of them
alike. ``--objects all`` looks for every object of the codebook (the BOP 2024 setting, nothing
named); ``named`` gives each frame its annotated objects (the BOP 2019 setting).

Printed, per codebook: entries, bytes on disk a codebook entry and per object (the codebook's
folder: features, votes, index), the resident memory its loading added (codebook, index, descriptor,
object models: /proc/self/status) and that per entry, the median and 90th percentile of the wall-clock seconds a frame (the
``Detector`` call, end to end) and the median ms of each stage (``info['timings']``), the machine and
its load average; with ``--profile``, each stage's sub-steps (``info['profile']``,
:data:`detect.pipeline.PROFILE`). Issue 26's target: a median under 0.4 s a frame for 8 objects on 2
cores.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._machine import describe  # noqa: E402
from benchmarks.runtime import STAGES as _RUNTIME_STAGES  # noqa: E402

STAGES = tuple(s for s in _RUNTIME_STAGES if s != "total")   # the detector's stages, as runtime.py names them


def folder_bytes(path: Path) -> int:
    """Bytes of the files under ``path`` (a codebook's folder)."""
    return sum(p.stat().st_size for p in Path(path).rglob("*") if p.is_file())


def resident_mb() -> float:
    """This process's resident memory, MiB (``VmRSS`` of /proc/self/status; NaN where there is none)."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return float("nan")


def timed(dets: dict, frames: list, rounds: int) -> tuple[dict, dict]:
    """Per detector (``dets`` {name: Detector}) over ``frames`` [(frame, objects)], the detectors
    taken in turn within each round: ({name: (n, 1 + len(STAGES)) float64}: per frame and round,
    seconds end to end and the ms of each stage; {name: {sub-step: (n,) float64 ms}} of
    ``info['profile']``, 0 where a frame had no such step)."""
    out: dict = {n: [] for n in dets}
    prof: dict = {n: [] for n in dets}
    for d in dets.values():                       # warm-up
        f, objs = frames[0]
        d(f["rgb"], f["depth"], f["K"], objects=objs)
    for _ in range(rounds):
        for n, d in dets.items():
            for f, objs in frames:
                info: dict = {}
                t = time.perf_counter()
                d(f["rgb"], f["depth"], f["K"], objects=objs, info=info)
                s = time.perf_counter() - t
                out[n].append([s] + [info["timings"].get(k, np.nan) for k in STAGES])
                prof[n].append(info.get("profile", {}))
    subs = {n: {k: np.array([p.get(k, 0.0) for p in v], np.float64) for k in sorted({k for p in v for k in p})}
            for n, v in prof.items()}
    return {n: np.asarray(v, np.float64) for n, v in out.items()}, subs


def profile_table(times: dict, subs: dict) -> list[str]:
    """Markdown lines: per stage of :data:`detect.pipeline.PROFILE`, its median ms and its
    sub-steps', one column per codebook (``times``, ``subs`` as :func:`timed` returns them)."""
    from detect.pipeline import PROFILE

    names = list(times)
    lines = ["| stage / sub-step | " + " | ".join(f"{n} ms" for n in names) + " |",
             "|---|" + "---|" * len(names)]
    for stage, steps in PROFILE.items():
        col = 1 + STAGES.index(stage)
        lines.append(f"| **{stage}** | " + " | ".join(f"**{np.nanmedian(times[n][:, col]):.1f}**" for n in names)
                     + " |")
        for k in steps:
            lines.append(f"| {k} | " + " | ".join(
                f"{np.median(subs[n][k]):.1f}" if k in subs[n] else "-" for n in names) + " |")
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--codebook", nargs="+", required=True, help="codebook folders, compared in turn")
    ap.add_argument("--dataset", required=True, help="a BOP dataset folder (its test/ scenes)")
    ap.add_argument("--scene", type=int, help="scene id (default: the first)")
    ap.add_argument("--frames", type=int, default=12, help="frames, the scene's first (default 12)")
    ap.add_argument("--rounds", type=int, default=2, help="rounds over the frames (default 2)")
    ap.add_argument("--objects", choices=("all", "named"), default="all",
                    help="all: look for every object (default); named: each frame's annotated ones")
    ap.add_argument("--preset", default="default", help="detector preset (detect.pipeline.PRESETS)")
    ap.add_argument("--profile", action="store_true", help="also the median ms of each stage's sub-steps "
                    "(patch cutting, encoding, search, vote casting, turn screening, ICP, checks, ...)")
    a = ap.parse_args(argv)
    from codebook.search import Codebook
    from detect.pipeline import Detector
    from gen.formats.bopscene import BopScene, find_scenes

    if len(set(a.codebook)) < len(a.codebook):
        ap.error(f"--codebook {' '.join(a.codebook)}: a codebook named twice; name each once")
    if a.frames < 1 or a.rounds < 1:
        ap.error(f"--frames {a.frames} --rounds {a.rounds}: expected whole numbers >= 1")
    scenes = find_scenes(a.dataset)
    if not scenes:
        ap.error(f"--dataset {a.dataset}: no test scene there (expected folders holding scene_camera.json)")
    pick = [s for s in scenes if a.scene is None or Path(s).name.lstrip("0") == str(a.scene).lstrip("0")]
    if not pick:
        ap.error(f"--scene {a.scene}: not in {a.dataset} (it has {', '.join(Path(s).name for s in scenes)})")
    sc = BopScene(pick[0])
    fr, bare = [], 0
    for im in sc.image_ids()[: a.frames]:
        objs = sorted({int(g["obj_id"]) for g in sc.gt.get(im, [])}) if a.objects == "named" else None
        if objs == []:
            bare += 1             # named, but nothing annotated: nothing to look for
            continue
        fr.append((sc.frame(im), objs))
    if not fr:
        ap.error(f"{pick[0]}: no frame to time among its first {a.frames} (readable RGB and depth"
                 + (", and with --objects named an annotated object)" if a.objects == "named" else ")"))
    # imported before the first load, so that no codebook's memory counts them
    import faiss  # noqa: F401
    import torch  # noqa: F401

    from codebook import descriptors  # noqa: F401

    load = os.getloadavg()[0]
    dets, size, ram = {}, {}, {}
    for p in a.codebook:
        before = resident_mb()
        cb = Codebook.open(p)
        missing = sorted({o for _, objs in fr for o in (objs or [])} - set(cb.objects))
        if missing:
            ap.error(f"--codebook {p}: has no object {', '.join(map(str, missing))}, annotated in {pick[0]}; "
                     f"with --objects named every codebook must hold the frames' objects (or use --objects all)")
        d = Detector(cb, preset=a.preset)
        for o in cb.objects:
            d.model(o)
        dets[p] = d
        ram[p] = resident_mb() - before
        size[p] = (len(cb), len(cb.objects), folder_bytes(Path(p)))
    t, subs = timed(dets, fr, a.rounds)
    print(f"machine: {describe()}; load average before loading {load:.2f}")
    print(f"{len(fr)} frames of {pick[0]} x {a.rounds} rounds, objects {a.objects}, preset {a.preset}"
          + (f" ({bare} frames with nothing annotated left out)" if bare else "") + "\n")
    print("| codebook | objects | entries | disk bytes / entry | disk MB / object | MiB resident | RAM bytes / entry | "
          "median s a frame | p90 s | "
          + " | ".join(f"{k} ms" for k in STAGES) + " |")
    print("|---|---|---|---|---|---|---|---|---|" + "---|" * len(STAGES))
    for p, v in t.items():
        n, no, b = size[p]
        med = np.nanmedian(v, axis=0)
        print(f"| {p} | {no} | {n:,} | {b / max(n, 1):.0f} | {b / max(no, 1) / 1e6:.1f} | {ram[p]:.0f} | "
              f"{ram[p] * 2**20 / max(n, 1):.0f} | {med[0]:.3f} | {np.percentile(v[:, 0], 90):.3f} | "
              + " | ".join(f"{m:.0f}" for m in med[1:]) + " |")
    if a.profile:
        print("\nmedian ms of each stage and of its sub-steps (info['profile']; a stage's own small work is "
              "the rest):\n")
        print("\n".join(profile_table(t, subs)))
    print(f"\nload average after {os.getloadavg()[0]:.2f}; MiB resident: what loading the codebook, its detector's "
          f"descriptor and object models added to the process (VmRSS, mapped shard pages included); the process "
          f"at the end: {resident_mb():.0f} MiB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
