"""One BOP scene folder and its frames: the one frame loader that ``codebook``, ``detect`` and
the benchmarks read BOP data through.

Blender-safe: numpy and the standard library only. Conventions (``gen/conventions.py``, BOP):
depth PNG value * ``depth_scale`` = planar depth in mm, 0 = no measurement; ``cam_K`` row-major
3x3; poses map model to camera, ``x_cam = R @ x_model + t`` with t in mm.

    scene = BopScene("lmo/test/000002")
    for im in scene.image_ids():
        f = scene.frame(im)          # rgb (H, W, 3) uint8, depth (H, W) float32 mm, K (3, 3), ...

The scene's JSON files are read once, when first needed (not once per frame).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from . import bop
from .png import read_png


class BopScene:
    """A BOP scene folder (``rgb/``, ``depth/``, ``scene_camera.json``, optional ``scene_gt.json``,
    ``scene_gt_info.json``, ``mask_visib/``, and patchvote's ``xyz/``)."""

    def __init__(self, folder):
        self.dir = Path(folder)
        if not (self.dir / "scene_camera.json").is_file():
            raise bop.BopError(f"{self.dir}: no scene_camera.json; expected a BOP scene folder "
                               f"(rgb/, depth/, scene_camera.json)")
        self._camera: dict | None = None
        self._gt: dict | None = None

    @property
    def camera(self) -> dict:
        """{im_id: {'K': (3, 3) float64, 'depth_scale': float, ...}} (:func:`bop.read_scene_camera`)."""
        if self._camera is None:
            self._camera = bop.read_scene_camera(self.dir / "scene_camera.json")
        return self._camera

    @property
    def gt(self) -> dict:
        """{im_id: [{'obj_id', 'R' (3, 3), 't' (3,) mm}, ...]}; {} without ``scene_gt.json``."""
        if self._gt is None:
            path = self.dir / "scene_gt.json"
            self._gt = bop.read_scene_gt(path) if path.is_file() else {}
        return self._gt

    def image_ids(self, need_depth: bool = True) -> list[int]:
        """Sorted ids of the frames whose RGB (and, with ``need_depth``, depth) PNG exists."""
        return [im for im in sorted(self.camera) if self.path("rgb", im).is_file()
                and (not need_depth or self.path("depth", im).is_file())]

    def path(self, kind: str, im: int, inst: int | None = None) -> Path:
        """The file of frame ``im``: kind 'rgb', 'depth', 'mask', 'mask_visib' (with ``inst``) or 'xyz'."""
        if kind == "xyz":
            return self.dir / "xyz" / f"{im:06d}.exr"
        name = f"{im:06d}.png" if inst is None else f"{im:06d}_{inst:06d}.png"
        return self.dir / kind / name

    def frame(self, im: int, masks: bool = False) -> dict:
        """Frame ``im``: rgb (H, W, 3) uint8, depth (H, W) float32 mm (0 = none), K (3, 3) float64,
        gt (list as :attr:`gt`), and with ``masks`` mask_visib: list of (H, W) bool per gt instance
        (None where the file is absent). Raises BopError naming the frame for a missing image or
        a depth image of another size than the RGB."""
        if im not in self.camera:
            raise bop.BopError(f"{self.dir}: image {im} is not in scene_camera.json")
        cam = self.camera[im]
        rgb_p, depth_p = self.path("rgb", im), self.path("depth", im)
        for p in (rgb_p, depth_p):
            if not p.is_file():
                raise bop.BopError(f"{p}: missing; frame {im} of {self.dir} needs rgb/ and depth/ images")
        rgb = read_png(rgb_p)
        rgb = np.repeat(rgb[..., None], 3, 2) if rgb.ndim == 2 else rgb[..., :3]
        raw = read_png(depth_p)
        if raw.ndim != 2:
            raise bop.BopError(f"{depth_p}: expected a single-channel depth PNG, got shape {raw.shape}")
        if raw.shape != rgb.shape[:2]:
            raise bop.BopError(f"{depth_p}: depth is {raw.shape[1]}x{raw.shape[0]} but the RGB of frame {im} is "
                               f"{rgb.shape[1]}x{rgb.shape[0]}; a frame's images must have one size")
        out = {"im_id": im, "rgb": rgb, "depth": raw.astype(np.float32) * np.float32(cam["depth_scale"]),
               "K": cam["K"], "gt": self.gt.get(im, [])}
        if masks:
            out["mask_visib"] = []
            for j in range(len(out["gt"])):
                p = self.path("mask_visib", im, j)
                out["mask_visib"].append(read_png(p) > 0 if p.is_file() else None)
        return out


def find_scenes(root) -> list[Path]:
    """The BOP scene folders at or below ``root`` (folders holding ``scene_camera.json``), sorted."""
    root = Path(root)
    if (root / "scene_camera.json").is_file():
        return [root]
    return sorted(p.parent for p in root.glob("**/scene_camera.json"))
