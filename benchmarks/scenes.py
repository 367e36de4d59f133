"""Synthetic scenes: speed of an LM-O-style frame and one picture per preset.

    python benchmarks/scenes.py [--blender PATH] [--frames 3] [--out benchmarks/out/scenes]

Renders ``--frames`` frames of each preset (lm, tejani, occlusion) with the 8 LM-O meshes at
640x480, prints seconds per frame (and frames per second) for the 'occlusion' preset with 8
objects, and writes ``<out>/<preset>.png``: RGB | noisy depth | visible masks, for a person to check.
"""
from __future__ import annotations

import argparse
import io
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._machine import describe  # noqa: E402
from gen import scenes  # noqa: E402
from gen.launcher import blender_version  # noqa: E402
from gen.formats.bopscene import BopScene  # noqa: E402
from gen.formats.png import read_png  # noqa: E402
from gen.preview import depth_to_grey, save_png  # noqa: E402

LMO = Path(__file__).resolve().parents[2] / "shared" / "data" / "lmo" / "models"
PALETTE = np.array([[230, 25, 75], [60, 180, 75], [255, 225, 25], [0, 130, 200], [245, 130, 48],
                    [145, 30, 180], [70, 240, 240], [240, 50, 230], [210, 245, 60], [250, 190, 212]], np.uint8)


def picture(d: Path, im: int) -> np.ndarray:
    f = BopScene(d).frame(im, masks=True)
    rgb, dep = f["rgb"], f["depth"]
    g = np.repeat(depth_to_grey(dep)[..., None], 3, 2)
    g[dep == 0] = (255, 0, 0)  # holes in red
    vis = np.zeros_like(rgb)
    for j, m in enumerate(f["mask_visib"]):
        if m is not None:
            vis[m] = PALETTE[j % len(PALETTE)]
    return np.concatenate([rgb, g, vis], 1)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--blender")
    ap.add_argument("--frames", type=int, default=3)
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "out" / "scenes"))
    a = ap.parse_args()
    out = Path(a.out)
    models = {int(p.stem[4:]): p for p in sorted(LMO.glob("obj_*.ply"))}
    if len(models) != 8:
        sys.exit(f"scenes benchmark: expected the 8 LM-O meshes in {LMO}")
    print(f"machine: {describe()}")
    print(f"blender: {blender_version(a.blender)}")
    for k, preset in enumerate(("lm", "tejani", "occlusion")):
        conf = scenes.resolve(preset=preset, frames=a.frames, scene_id=k)
        t0 = time.time()
        d = scenes.main(conf, models, out / "dataset", mode="overwrite", blender=a.blender, log=io.StringIO())
        wall = time.time() - t0
        meta = json.loads((d / "scene_meta.json").read_text())
        per = [sum(f["seconds"].values()) for f in meta["frames"].values()]
        info = json.loads((d / "scene_gt_info.json").read_text())
        vf = [e["visib_fract"] for v in info.values() for e in v]
        holes = np.mean([(read_png(d / "depth" / f"{i:06d}.png") == 0).mean() for i in range(a.frames)])
        print(f"{preset:9s}: {len(vf) / a.frames:.0f} annotated instances/frame, visib_fract mean {np.mean(vf):.2f} "
              f"min {np.min(vf):.2f}; depth holes {100 * holes:.1f} %; render {np.mean(per):.2f} s/frame "
              f"({1 / np.mean(per):.2f} frames/s), whole command incl. Blender start {wall / a.frames:.2f} s/frame")
        f0 = meta["frames"]["0"]["seconds"]
        print("           frame 0 passes: " + ", ".join(f"{k} {v:.2f} s" for k, v in f0.items()))
        save_png(out / f"{preset}.png", picture(d, 0))
    print(f"pictures: {out}/lm.png, tejani.png, occlusion.png (RGB | depth, holes red | visible masks)")


if __name__ == "__main__":
    main()
