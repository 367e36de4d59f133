"""Render a BOP scene's ground-truth poses and compare the silhouettes with its annotations.

This checks the whole camera and pose convention chain against real data: a
model rendered at ``cam_R_m2c``, ``cam_t_m2c`` with the scene's ``cam_K`` must
cover the box ``bbox_obj`` of ``scene_gt_info.json``.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from gen import presets, views
from gen.errors import InputError
from gen.formats import bop
from gen.formats.bop import mask_bbox
from gen.formats.viewfile import read_view


def box_iou(a, b) -> float:
    """IoU of two (x, y, w, h) boxes, as bop_toolkit's ``iou`` computes it (x + w is the far edge)."""
    ax0, ay0, ax1, ay1 = a[0], a[1], a[0] + a[2], a[1] + a[3]
    bx0, by0, bx1, by1 = b[0], b[1], b[0] + b[2], b[1] + b[3]
    iw, ih = max(0, min(ax1, bx1) - max(ax0, bx0)), max(0, min(ay1, by1) - max(ay0, by0))
    inter = iw * ih
    union = a[2] * a[3] + b[2] * b[3] - inter
    return inter / union if union > 0 else 0.0


def render_scene_gt(scene_dir, models_dir, output, blender=None, overwrite=False, log=None) -> list[dict]:
    """Render every annotated instance of a BOP scene alone at its GT pose.

    Returns one record per instance: im_id, obj_id, gt index, our (x, y, w, h) box of the
    rendered mask (None if not visible), BOP's bbox_obj, IoU, and the views folder and file.
    """
    log = sys.stderr if log is None else log
    scene_dir, models_dir, output = Path(scene_dir), Path(models_dir), Path(output)
    gt = bop.read_scene_gt(scene_dir / "scene_gt.json")
    info = bop.read_scene_gt_info(scene_dir / "scene_gt_info.json")
    cams = bop.read_scene_camera(scene_dir / "scene_camera.json")
    Ks = {tuple(np.round(c["K"], 6).ravel()) for c in cams.values()}
    if len(Ks) != 1:
        raise InputError(f"{scene_dir}: frames use {len(Ks)} different cam_K; expected one")
    K = next(iter(cams.values()))["K"]
    rgb0 = next(iter(sorted((scene_dir / "rgb").glob("*.png"))), None)
    if rgb0 is not None:
        from PIL import Image
        W, H = Image.open(rgb0).size
    else:
        W, H = 640, 480
    per_obj: dict[int, list] = {}
    for im, lst in gt.items():
        for j, e in enumerate(lst):
            per_obj.setdefault(e["obj_id"], []).append((im, j, e))
    # Like bop_toolkit's calc_gt_info: render on a canvas three times the image size so that
    # bbox_obj covers the parts of the object outside the image.
    Kbig = K.copy()
    Kbig[0, 2] += W
    Kbig[1, 2] += H
    records = []
    for oid, items in sorted(per_obj.items()):
        conf = presets.resolve("default", K=Kbig.tolist(), width=3 * W, height=3 * H,
                               poses=[{"R": e["R"].ravel().tolist(), "t": e["t"].tolist()} for _, _, e in items])
        d = views.main(conf, models_dir / f"obj_{oid:06d}.ply", output / f"obj_{oid:06d}", overwrite=overwrite,
                       blender=blender, log=log, obj_id=int(oid))
        for k, (im, j, e) in enumerate(items):
            v = read_view(d / f"{k:06d}.exr", crop=True)
            ours = mask_bbox(v["mask"], (v["box"][0] - W, v["box"][1] - H))
            ref = info[im][j]["bbox_obj"]
            records.append({"im_id": im, "obj_id": oid, "gt_index": j, "ours": ours, "bop": ref,
                            "iou": box_iou(ours, ref) if ours else 0.0, "views": str(d), "file": f"{k:06d}.exr"})
    return records
