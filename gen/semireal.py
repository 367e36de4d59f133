"""Semi-real BOP scenes: real RGB frames with ground-truth poses but no depth (such as LM-O's
``test/000002`` in ``../shared/data``), completed into full BOP scenes.

    gen semireal --scene ../shared/data/lmo/test/000002 --models ../shared/data/lmo/models \
        --out out/data/lmo_real_eval --split eval [--frames N] [--seed 0] [--overwrite]

Per frame: the real RGB (re-encoded, unchanged); depth of the annotated objects at their poses
from the z-buffer rasteriser the detector verifies with (:mod:`gen.raster`, equal to Blender's depth
in the tests), nearest surface per pixel; where no object is, the supporting plane under them
(:func:`table_plane`: its normal is the direction along which the objects' lowest points lie at
the most equal height, least median absolute deviation over a coarse-to-fine search of
directions facing the camera; its offset the median of those heights; this assumes the objects
stand on one table, as in LM-O; cut off beyond ``max_depth_mm``, no wall behind); then the
Kinect-v1 sensor model (:func:`gen.sensor.apply_depth`, seeded per frame); masks, mask_visib and
``scene_gt_info.json`` as for generated scenes (:class:`gen.formats.bopwrite.SceneWriter`; the
whole silhouette drawn on three times the image, as bop_toolkit's ``calc_gt_info``, so that
``px_count_all`` and ``visib_fract`` count what the image cuts off: :func:`gen.raster.full_silhouettes`), and
the visible objects' coordinates (``xyz/``, model frame, mm: what retrieval is scored on); the
models with ``models_info.json`` (symmetries included) in ``<out>/models``. Image ids are the
source scene's.

**Split** (``split``): the frames sorted by image id, the first half (rounded up) is ``train``,
the rest ``eval``; ``all`` is every frame (for a detector nothing was trained on). Contiguous
halves, not alternate frames: neighbouring frames of a sequence are near-duplicates, and must
not sit on both sides. ``<out>/split.json`` records the rule and the ids, written once every
frame of the split is. A finished frame is not redone: an interrupted or refused run resumes
(the scene's JSON lists only complete frames).

Conventions: mm; OpenCV camera; ``x_cam = R @ x_model + t``; depth planar, 0 = none.
"""
from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np

from .errors import InputError

DEFAULTS = {"split": "eval", "seed": 0, "max_depth_mm": 2500.0, "frames": None}
SPLITS = ("train", "eval", "all")


def split_ids(ids, split: str) -> list[int]:
    """The image ids of ``split`` (module docstring) among ``ids``."""
    ids = sorted(int(i) for i in ids)
    if split not in SPLITS:
        raise InputError(f"split {split!r}: expected one of {list(SPLITS)}")
    half = (len(ids) + 1) // 2
    return {"train": ids[:half], "eval": ids[half:], "all": ids}[split]


def table_plane(vertices_cam: list[np.ndarray], towards: np.ndarray) -> tuple[np.ndarray, float, float]:
    """(n (3,) unit, d mm, spread mm): the plane n . x = d under posed objects (each (V_i, 3) mm,
    camera frame), n pointing up (the side of ``towards``, a unit vector from the objects to the
    camera). spread: the median absolute deviation of the objects' lowest heights from d."""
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


def _camera_size(scene: Path) -> tuple[int, int] | None:
    """(width, height) from the dataset's camera.json above the scene, if there is one."""
    for p in [scene, *scene.parents][:4]:
        f = p / "camera.json"
        if f.is_file():
            c = json.loads(f.read_text())
            if "width" in c and "height" in c:
                return int(c["width"]), int(c["height"])
    return None


def _load_models(oids, models_dir: Path, scene: Path, out: Path) -> tuple[dict, dict]:
    """({obj_id: (vertices, faces) of the mesh the depth is rendered from}, {obj_id: its convex hull's
    vertices (n, 3) mm}); copies the models and writes models_info.json into ``out/models``."""
    from scipy.spatial import ConvexHull

    from .formats import bop
    from .models import load_model
    from .scenes import symmetries_of
    from .surface import fine_mesh

    models, hulls, infos = {}, {}, {}
    (out / "models").mkdir(parents=True, exist_ok=True)
    for o in oids:
        ply = models_dir / f"obj_{o:06d}.ply"
        if not ply.is_file():
            raise InputError(f"object {o} is annotated in {scene / 'scene_gt.json'} but its model {ply} does not "
                             f"exist; give --models the folder holding obj_{o:06d}.ply")
        m = load_model(ply)
        models[o] = fine_mesh(m.vertices, m.faces)
        hulls[o] = np.asarray(m.vertices, np.float64)[ConvexHull(m.vertices).vertices]   # a lowest point is on it
        infos[o] = dict(bop.models_info_entry(m.vertices), **symmetries_of(m))
        if not (out / "models" / ply.name).exists():
            shutil.copyfile(ply, out / "models" / ply.name)
    bop.write_models_info(out / "models" / "models_info.json", infos)
    return models, hulls


def main(conf: dict, scene, models_dir, output, overwrite: bool = False, log=None) -> Path:
    """Write the semi-real scene of ``scene`` (a BOP scene folder with rgb/, scene_camera.json and
    scene_gt.json) into the BOP dataset ``output`` (``output/test/<scene id>``); returns that
    scene folder. conf: :data:`DEFAULTS` keys (an unknown one is a ConfError naming it)."""
    from . import sensor
    from .conf import merge
    from .conventions import backproject, check_intrinsics
    from .formats import bop
    from .formats.bopwrite import SceneWriter
    from .formats.fileio import atomic_write_bytes
    from .formats.png import read_png
    from .raster import full_silhouettes, render_many

    log = sys.stderr if log is None else log
    c = merge(DEFAULTS, conf, "semireal")
    scene, models_dir, out = Path(scene), Path(models_dir), Path(output)
    for f in ("scene_camera.json", "scene_gt.json"):
        if not (scene / f).is_file():
            raise InputError(f"{scene}: no {f}; expected a BOP scene folder with rgb/, scene_camera.json and "
                             f"scene_gt.json")
    cams = bop.read_scene_camera(scene / "scene_camera.json")
    gts = bop.read_scene_gt(scene / "scene_gt.json")
    ids = split_ids(gts, c["split"])[: c["frames"]]
    if not ids:
        raise InputError(f"{scene}: split {c['split']!r} holds no frame ({len(gts)} annotated)")
    sid = int(scene.name)
    size = _camera_size(scene)
    w, h = size or read_png(scene / "rgb" / f"{ids[0]:06d}.png").shape[1::-1]
    K0 = check_intrinsics(cams[ids[0]]["K"], w, h)
    models, hulls = _load_models(sorted({g["obj_id"] for i in ids for g in gts[i]}), models_dir, scene, out)
    dst = out / "test" / f"{sid:06d}"
    mode = "overwrite" if overwrite else ("append" if (dst / "scene_camera.json").is_file() else "new")
    spreads = []
    with SceneWriter(dst, K0, w, h, mode=mode, meta={"semireal": {**c, "source": str(scene.resolve())}}) as wr:
        for n_done, im in enumerate(ids, 1):
            if im in wr.camera:
                continue
            rgb_path = scene / "rgb" / f"{im:06d}.png"
            rgb = read_png(rgb_path)
            if rgb.shape[:2] != (h, w):
                raise InputError(f"{rgb_path}: {rgb.shape[1]}x{rgb.shape[0]}, but the camera says {w}x{h}; every "
                                 f"frame of a scene must have the camera's size")
            K = check_intrinsics(cams[im]["K"], w, h)
            if not np.allclose(K, K0):
                raise InputError(f"{scene / 'scene_camera.json'}: image {im} has another K than image {ids[0]}; "
                                 f"a scene here has one camera")
            insts = gts[im]
            for j, g in enumerate(insts):
                z = (hulls[g["obj_id"]] @ g["R"].T + g["t"])[:, 2]
                if (z <= 1.0).any():
                    raise InputError(f"{scene}: image {im}, annotation {j} (object {g['obj_id']}): its pose puts the "
                                     f"model behind the camera (nearest point z = {z.min():.1f} mm); poses must map "
                                     f"model to camera, t in mm")
            depths, _ = render_many([models[g["obj_id"]] for g in insts], [g["R"] for g in insts],
                                    [g["t"] for g in insts], K, (h, w))
            for j, (g, z) in enumerate(zip(insts, depths)):
                if not (z > 0).any():
                    raise InputError(f"{scene}: image {im}, annotation {j} (object {g['obj_id']}): the model lies "
                                     f"outside the image at its pose (t = {np.round(g['t'], 1).tolist()} mm)")
            posed = [hulls[g["obj_id"]] @ g["R"].T + g["t"] for g in insts]
            up = -np.mean([g["t"] for g in insts], axis=0)
            n, d, spread = table_plane(posed, up / np.linalg.norm(up))
            spreads.append(spread)
            stack = np.where(depths > 0, depths, np.inf)
            near, which = stack.min(0), stack.argmin(0)
            ray = backproject(np.ones((h, w)), K)       # each pixel's ray at z = 1
            with np.errstate(divide="ignore", invalid="ignore"):
                zt = d / (ray @ n)
            zt = np.where((zt > 0) & (zt < c["max_depth_mm"]), zt, 0.0)
            clean = np.where(np.isfinite(near), near, zt).astype(np.float32)
            depth = sensor.apply_depth(clean, K, np.random.default_rng([int(c["seed"]), sid, im]))
            inst = np.where(np.isfinite(near) & (depth > 0), which + 1, 0).astype(np.int32)
            # object coordinates of the visible surface (as generated scenes have them): the rendered
            # point, back into its model's frame
            pts = ray * np.where(np.isfinite(near), near, 0.0)[..., None]
            xyz = np.full((h, w, 3), np.nan, np.float32)
            for j, g in enumerate(insts):
                on = inst == j + 1
                xyz[on] = (pts[on] - g["t"]) @ g["R"]
            # the whole silhouettes, the image's cut included: px_count_all and visib_fract as BOP counts them
            full = full_silhouettes([models[g["obj_id"]] for g in insts], [g["R"] for g in insts],
                                    [g["t"] for g in insts], K, (h, w))
            wr.add_frame(rgb[..., :3].astype(np.uint8), depth, [{"obj_id": g["obj_id"], "R": g["R"], "t": g["t"],
                                                               "mask": m, "mask_offset": off}
                                                              for g, (m, off) in zip(insts, full)],
                         inst, xyz=xyz, im_id=im)
            print(f"gen semireal: [{n_done}/{len(ids)}] image {im}: {len(insts)} objects, table spread "
                  f"{spread:.1f} mm", file=log, flush=True)
    # last: it lists the split's frames, so it exists only once they all do
    atomic_write_bytes(out / "split.json", json.dumps(
        {"source": str(scene.resolve()), "split": c["split"], "rule": "image ids sorted; the first half (rounded "
         "up) is train, the rest eval; all = every frame", "image_ids": ids}, indent=1).encode())
    if spreads:
        print(f"gen semireal: {len(spreads)} frames -> {dst}; the table plane holds the objects' lowest points within "
              f"{np.median(spreads):.1f} mm (median over frames; max {np.max(spreads):.1f} mm)", file=log)
    return dst
