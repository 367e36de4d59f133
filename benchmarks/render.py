"""Rendering speed and size: 162 views (level 2) of the LM-O driller at 640x480.

    python benchmarks/render.py [--blender PATH] [--level 2] [--obj 8] [--processes N ...]

Prints views per second (Blender's render loop, scene loaded once: with several Blender
processes, from the first one's start of its loop to the last one's end; also the whole command
including Blender's start-up), bytes on disk per view, and the back-projection check, for each
process count given (default: the default, ``gen.views.processes_for``; 1 is the render before
views were split over processes). Targets: >= 20 views/s on 2 CPU cores, < 1 MB/view.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._machine import describe  # noqa: E402
from gen import presets, views  # noqa: E402
from gen.launcher import blender_version  # noqa: E402

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "lmo" / "models"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--blender")
    ap.add_argument("--level", type=int, default=2)
    ap.add_argument("--obj", type=int, default=8)
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--processes", type=int, nargs="+", default=[0], help="Blender processes (0: the default)")
    a = ap.parse_args()
    model = DATA / f"obj_{a.obj:06d}.ply"
    if not model.exists():
        sys.exit(f"render benchmark: {model} not found (needs ../shared/data)")
    print(f"machine: {describe()}")
    print(f"blender: {blender_version(a.blender)}")
    for procs in a.processes:
        run(a, model, procs or None)


def run(a, model: Path, processes: int | None) -> None:
    out = Path(tempfile.mkdtemp(prefix="pv-bench-render-"))
    try:
        conf = presets.resolve("default", level=a.level, threads=a.threads)
        n_proc, threads = views.processes_for(conf, processes)
        t0 = time.time()
        views.main(conf, model, out / "views", blender=a.blender, log=open("/dev/null", "w"), processes=processes)
        wall = time.time() - t0
        p = json.loads((out / "views" / "views.json").read_text())
        n = len(p["views"])
        files = [out / "views" / v["file"] for v in p["views"]]
        nbytes = sum(f.stat().st_size for f in files)
        chk = views.check(out / "views")
        print(f"-- {n_proc} Blender process{'es' if n_proc > 1 else ''}, render threads "
              f"{threads or conf['threads'] or 'all cores'} each")
        print(f"model: {model.name} ({p['model']['faces']} faces), {n} views, level {a.level}, "
              f"{p['width']}x{p['height']}, radius {conf['radii'][0]:g} mm")
        print(f"render loop: {n / p['seconds']:.1f} views/s ({p['seconds']:.2f} s for {n} views)")
        print(f"whole command (prepare + Blender start + render): {n / wall:.1f} views/s ({wall:.2f} s)")
        print(f"disk: {nbytes / n / 1e3:.1f} kB/view mean, {max(f.stat().st_size for f in files) / 1e3:.1f} kB max "
              f"(float32 depth + coordinates, half RGB, ZIP lossless)")
        print(f"check: back-projection error median {chk['median_mm']:.5f} mm, p99 {chk['p99_mm']:.5f} mm, "
              f"max {chk['max_mm']:.5f} mm over {chk['pixels']} pixels; mask == depth>0: {chk['mask_is_depth']}")
    finally:
        shutil.rmtree(out, ignore_errors=True)


if __name__ == "__main__":
    main()
