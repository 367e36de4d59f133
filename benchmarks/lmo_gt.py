"""Real-data convention check: render LM-O scene 2's ground-truth poses, compare with bbox_obj,
and write overlay pictures of the rendered silhouettes on the real RGB frames.

    python benchmarks/lmo_gt.py [--blender PATH] [--out benchmarks/out/lmo_gt]

Prints the IoU of our silhouette box with BOP's ``bbox_obj`` (min, median, per object) and
writes ``<out>/overlay_<im_id>.png`` (green: BOP box; magenta: our box; tint: silhouettes).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._machine import describe  # noqa: E402
from gen.preview import overlay, save_png  # noqa: E402
from benchmarks._silhouettes import render_scene_gt  # noqa: E402
from gen.formats.viewfile import read_view  # noqa: E402

LMO = Path(__file__).resolve().parents[2] / "shared" / "data" / "lmo"
COLORS = [(0, 255, 0), (255, 80, 80), (80, 160, 255), (255, 220, 0), (0, 255, 255), (255, 0, 255), (255, 140, 0),
          (180, 255, 120)]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--blender")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "out" / "lmo_gt"))
    ap.add_argument("--frames", type=int, default=99, help="how many overlay pictures to write")
    a = ap.parse_args()
    scene = LMO / "test" / "000002"
    out = Path(a.out)
    recs = render_scene_gt(scene, LMO / "models", out / "renders", blender=a.blender, log=open("/dev/null", "w"))
    ious = np.array([r["iou"] for r in recs])
    print(f"machine: {describe()}")
    print(f"{len(recs)} instances in {len({r['im_id'] for r in recs})} frames: IoU(ours, bbox_obj) "
          f"min {ious.min():.3f}, median {np.median(ious):.3f}, below 0.9: {(ious < 0.9).sum()}")
    for oid in sorted({r["obj_id"] for r in recs}):
        v = np.array([r["iou"] for r in recs if r["obj_id"] == oid])
        print(f"  obj {oid:2d}: {len(v):3d} instances, IoU min {v.min():.3f} median {np.median(v):.3f}")
    from PIL import Image
    ims = sorted({r["im_id"] for r in recs})[: a.frames]
    for im in ims:
        rgb = np.asarray(Image.open(scene / "rgb" / f"{im:06d}.png").convert("RGB"))
        H, W = rgb.shape[:2]
        img = rgb
        for r in [r for r in recs if r["im_id"] == im]:
            v = read_view(Path(r["views"]) / r["file"], crop=True)
            mask = np.zeros((3 * H, 3 * W), bool)
            x0, y0, x1, y1 = v["box"]
            mask[y0:y1 + 1, x0:x1 + 1] = v["mask"]
            img = overlay(img, mask[H:2 * H, W:2 * W], r["bop"], r["ours"], COLORS[r["obj_id"] % len(COLORS)])
        save_png(out / f"overlay_{im:06d}.png", img)
    print(f"overlays: {len(ims)} pictures in {out}")


if __name__ == "__main__":
    main()
