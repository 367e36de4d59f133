"""Semi-real LM-O: real RGB frames with depth rendered from their ground truth (issue 11's "closer
to real data" set; meant to grow into a ``gen`` command, issue 12).

    .venv/bin/python scripts/make_lmo_semireal.py [--scene ../shared/data/lmo/test/000002]
        [--models ../shared/data/lmo/models] [--out out/data/lmo_semireal] [--seed 0] [--frames N]

For every frame of a BOP scene that has real RGB and ground-truth poses but no depth, writes a
full BOP scene (``out/test/<scene id>/``: rgb (the real PNG, copied), depth (uint16 mm,
depth_scale 1), mask, mask_visib, scene_camera.json, scene_gt.json, scene_gt_info.json) and the
models (``out/models``: PLY and models_info.json, symmetries included):

* the depth of the annotated objects at their poses, from the detector's z-buffer rasteriser
  (:func:`detect.rendering.render`, equal to Blender's depth in the tests), nearest surface
  per pixel;
* the supporting plane under them, where no object is: its normal ``n`` is the direction along
  which the objects' lowest points (min over each posed model's vertices of n . x) lie at the
  most equal height (least median absolute deviation, a coarse-to-fine search over directions
  facing the camera), its offset the median of those heights; this assumes the annotated objects
  stand on one table, as in LM-O; the plane is cut off beyond ``--max-depth`` (no wall behind);
* then the Kinect-v1 sensor model (:func:`gen.sensor.apply_depth`, seeded per frame).

The real frames show much the scene does not model (clutter, walls, markers, other objects):
their depth is the plane there, so a detector is tested on real colour with idealised geometry.
The scene's JSON files are written last (atomically), so an interrupted run leaves no folder that
reads as a BOP scene; run it again to redo it (about a second a frame).
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def table_plane(vertices_cam: list[np.ndarray], towards: np.ndarray) -> tuple[np.ndarray, float, float]:
    """(n (3,) unit, d mm, spread mm): the plane n . x = d under posed objects (each (V_i, 3) mm, camera
    frame), n pointing up (the side of ``towards``, a unit vector from the objects to the camera).
    spread: the median absolute deviation of the objects' lowest heights from d."""
    def score(n):
        h = np.array([(v @ n).min() for v in vertices_cam])
        d = float(np.median(h))
        return float(np.median(np.abs(h - d))), d

    best = None
    for width, steps in ((np.radians(80), 33), (np.radians(8), 21), (np.radians(1), 21)):
        centre = towards if best is None else best[2]
        a = np.cross(centre, [1.0, 0, 0] if abs(centre[0]) < 0.9 else [0, 1.0, 0])
        a /= np.linalg.norm(a)
        b = np.cross(centre, a)
        for x in np.linspace(-width, width, steps):
            for y in np.linspace(-width, width, steps):
                n = centre + np.tan(x) * a + np.tan(y) * b
                n /= np.linalg.norm(n)
                s, d = score(n)
                if best is None or s < best[0]:
                    best = (s, d, n)
    s, d, n = best
    return n, d, s


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", default=str(REPO.parent / "shared" / "data" / "lmo" / "test" / "000002"))
    ap.add_argument("--models", default=str(REPO.parent / "shared" / "data" / "lmo" / "models"))
    ap.add_argument("--out", default=str(REPO / "out" / "data" / "lmo_semireal"))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--frames", type=int, help="only the first N frames")
    ap.add_argument("--max-depth", type=float, default=2500.0, help="the plane is cut off beyond this (mm)")
    a = ap.parse_args(argv)

    from detect.rendering import render
    from detect.surface import sample_surface
    from gen import sensor
    from gen.formats import bop
    from gen.formats.fileio import atomic_write_bytes
    from gen.formats.png import read_png, write_png
    from gen.models import load_model
    from gen.scenes import symmetries_of

    scene, mdir, out = Path(a.scene), Path(a.models), Path(a.out)
    cams = bop.read_scene_camera(scene / "scene_camera.json")
    gts = bop.read_scene_gt(scene / "scene_gt.json")
    sid = int(scene.name)
    dst = out / "test" / f"{sid:06d}"
    for sub in ("rgb", "depth", "mask", "mask_visib"):
        (dst / sub).mkdir(parents=True, exist_ok=True)
    (out / "models").mkdir(parents=True, exist_ok=True)
    oids = sorted({g["obj_id"] for v in gts.values() for g in v})
    from scipy.spatial import ConvexHull

    models, infos, hulls = {}, {}, {}
    for o in oids:
        ply = mdir / f"obj_{o:06d}.ply"
        if not ply.is_file():
            sys.exit(f"make_lmo_semireal: object {o} is annotated in {scene} but {ply} does not exist; give --models")
        m = load_model(ply)
        models[o] = sample_surface(m.vertices, m.faces, spacing_mm=3.0)
        hulls[o] = np.asarray(m.vertices, np.float64)[ConvexHull(m.vertices).vertices]   # a lowest point is on it
        infos[o] = dict(bop.models_info_entry(m.vertices), **symmetries_of(m))
        if not (out / "models" / ply.name).exists():
            shutil.copyfile(ply, out / "models" / ply.name)
    bop.write_models_info(out / "models" / "models_info.json", infos)
    frames = sorted(gts)[: a.frames]
    cam_out, gt_out, info_out = {}, {}, {}
    spreads = []
    for n_done, im in enumerate(frames, 1):
        K = cams[im]["K"]
        rgb_src = scene / "rgb" / f"{im:06d}.png"
        rgb = read_png(rgb_src)
        h, w = rgb.shape[:2]
        insts = gts[im]
        posed = [hulls[g["obj_id"]] @ g["R"].T + g["t"] for g in insts]
        up = -np.mean([g["t"] for g in insts], axis=0)
        n, d, spread = table_plane(posed, up / np.linalg.norm(up))
        spreads.append(spread)
        depths = [render(models[g["obj_id"]], g["R"], g["t"], K, (h, w))[0] for g in insts]
        stack = np.stack([np.where(z > 0, z, np.inf) for z in depths])
        near = stack.min(0)
        which = stack.argmin(0)
        uu, vv = np.meshgrid(np.arange(w), np.arange(h))
        ray = np.stack([(uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1], np.ones((h, w))], -1)
        with np.errstate(divide="ignore", invalid="ignore"):
            zt = d / (ray @ n)
        zt = np.where((zt > 0) & (zt < a.max_depth), zt, 0.0)
        clean = np.where(np.isfinite(near), near, zt).astype(np.float32)
        rng = np.random.default_rng([a.seed, sid, im])
        depth = sensor.apply_depth(clean, K, rng)
        cam_out[im] = {"cam_K": K.reshape(-1).tolist(), "depth_scale": 1.0}
        gt_out[im] = [{"cam_R_m2c": g["R"].reshape(-1).tolist(), "cam_t_m2c": np.asarray(g["t"]).tolist(),
                       "obj_id": int(g["obj_id"])} for g in insts]
        info_out[im] = []
        for j, z in enumerate(depths):
            full = z > 0
            vis = full & np.isfinite(near) & (which == j) & (depth > 0)
            info_out[im].append({"bbox_obj": bop.mask_bbox(full) or [-1, -1, -1, -1],
                                 "bbox_visib": bop.mask_bbox(vis) or [-1, -1, -1, -1],
                                 "px_count_all": int(full.sum()), "px_count_visib": int(vis.sum()),
                                 "visib_fract": float(vis.sum() / max(full.sum(), 1))})
            write_png(dst / "mask" / f"{im:06d}_{j:06d}.png", (full * 255).astype(np.uint8))
            write_png(dst / "mask_visib" / f"{im:06d}_{j:06d}.png", (vis * 255).astype(np.uint8))
        write_png(dst / "depth" / f"{im:06d}.png", np.clip(np.rint(depth), 0, 65535).astype(np.uint16))
        shutil.copyfile(rgb_src, dst / "rgb" / f"{im:06d}.png")
        print(f"  [{n_done}/{len(frames)}] frame {im}: {len(insts)} objects, table spread {spread:.1f} mm",
              flush=True)
    for name, data in (("scene_camera.json", cam_out), ("scene_gt.json", gt_out), ("scene_gt_info.json", info_out)):
        atomic_write_bytes(dst / name, json.dumps({str(k): v for k, v in sorted(data.items())}, indent=1).encode())
    print(f"make_lmo_semireal: {len(frames)} frames -> {dst}; the table plane holds the objects' lowest points "
          f"within {np.median(spreads):.1f} mm (median over frames; max {np.max(spreads):.1f} mm)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
