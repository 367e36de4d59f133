"""Writing BOP scenes and dataset files: the writer side of :mod:`gen.formats.bop`.

Blender-safe: imports only numpy, the standard library and the project's Blender-safe modules
(:mod:`gen.formats.bop`, which itself imports only json/pathlib/numpy, :mod:`gen.conventions`,
:mod:`gen.formats.exr`, :mod:`gen.formats.png`), so the scene renderer can write a scene from inside
Blender's own Python.

A scene folder (bop_toolkit conventions; ids zero-padded to 6 digits in file names):

* ``scene_camera.json``: per image ``cam_K`` (row-major 9), ``depth_scale`` and optionally
  ``cam_R_w2c`` (row-major 9) / ``cam_t_w2c`` (mm).
* ``scene_gt.json``: per image a list of ``obj_id``, ``cam_R_m2c`` (row-major 9), ``cam_t_m2c`` (mm),
  x_cam = R @ x_model + t.
* ``scene_gt_info.json``: per image and instance ``bbox_obj`` (box of the full silhouette, which
  may reach outside the image), ``bbox_visib``, ``px_count_all`` (full silhouette, outside the image
  included), ``px_count_valid`` (silhouette pixels inside the image with non-zero depth, as
  bop_toolkit's ``calc_gt_info``), ``px_count_visib``, ``visib_fract`` = visib / all (0 if all = 0).
  Boxes are [x, y, w, h] with w = x_max - x_min (:func:`gen.formats.bop.mask_bbox`); both boxes are
  [-1, -1, -1, -1] when nothing is visible (as bop_toolkit writes them).
* ``rgb/%06d.png`` uint8 RGB; ``depth/%06d.png`` uint16 = round(depth_mm / depth_scale), 0 = missing;
  ``mask/%06d_%06d.png`` (full silhouette clipped to the image) and ``mask_visib/%06d_%06d.png``
  uint8 0/255, named image id then gt index.
* ``xyz/%06d.exr`` (patchvote's addition): FLOAT ``xyz.X/Y/Z`` model-frame coordinates in mm of the
  visible annotated instance, NaN elsewhere, and UINT ``inst.Y`` = its gt index + 1 (0 = none).
* ``scene_meta.json`` (optional, patchvote's addition): free metadata, e.g. the sensor parameters.

The three BOP JSON files are the source of truth: they are rewritten atomically after a frame's
image files (``scene_camera.json`` last), so an interrupted run leaves JSON that lists only
complete frames; reopening with ``mode='append'`` deletes image files the JSON does not list.
"""
from __future__ import annotations

import json
import re
import shutil
import struct
from pathlib import Path

import numpy as np

from .bop import mask_bbox, write_json, write_models_info
from ..conventions import check_intrinsics, check_shape
from .exr import read_exr, write_exr
from .fileio import atomic_path
from .ply import write_ply
from .png import write_png
from ..errors import InputError

SCENE_JSON = ("scene_gt_info.json", "scene_gt.json", "scene_camera.json")   # in writing order
SCENE_DIRS = ("rgb", "depth", "mask", "mask_visib", "xyz")
META = "scene_meta.json"
_FRAME_FILE = re.compile(r"^(\d{6})(_\d{6})?\.(png|exr)$")
_NO_BOX = [-1, -1, -1, -1]


def encode_depth(depth, depth_scale: float = 1.0) -> np.ndarray:
    """BOP depth PNG values. depth: (H, W) float, mm; 0 = missing. Returns (H, W) uint16 =
    round(depth / depth_scale), at least 1 where depth > 0. Raises ValueError for negative or
    non-finite values, or when the largest depth overflows uint16 (naming the scale to use)."""
    d = check_shape("depth", depth, (None, None), np.float64)
    if not np.all(np.isfinite(d)) or (d < 0).any():
        raise InputError("depth: values must be finite and >= 0 mm (0 = missing)")
    q = np.rint(d / float(depth_scale))
    if q.size and q.max() > 65535:
        need = float(d.max()) / 65535.0
        nice = next(s for s in (0.01, 0.02, 0.05, 0.1, 0.2, 0.25, 0.5, 1.0, 2.0, 5.0, 10.0, 100.0, 1e9) if s >= need)
        raise InputError(f"depth: {float(d.max()):.1f} mm overflows a uint16 PNG at depth_scale {depth_scale:g} "
                         f"(at most {65535 * depth_scale:.1f} mm); use depth_scale >= {need:.4g}, e.g. {nice:g}")
    return np.where(d > 0, np.maximum(q, 1), 0).astype(np.uint16)


def _png_size(path) -> tuple[int, int] | None:
    try:
        with open(path, "rb") as fh:
            head = fh.read(24)
        return struct.unpack(">II", head[16:24]) if len(head) == 24 else None
    except OSError:
        return None


class SceneWriter:
    """Write one BOP scene frame by frame.

    scene_dir: the scene folder (e.g. ``<dataset>/test/000001``). K: (3, 3) intrinsics of every
    frame; width, height: px. depth_scale: mm per depth-PNG unit (1.0; 0.1 for sub-mm depth).
    mode: 'new' refuses a non-empty folder; 'overwrite' deletes the old scene first (refusing
    to delete files it did not write); 'append' continues after the last image id, refusing a
    scene with other intrinsics, depth scale or image size. flush_every: rewrite the JSON after
    every n-th frame (and at :meth:`close`). png_level: zlib level for the PNGs. meta: dict for
    ``scene_meta.json`` (e.g. ``gen.sensor.resolved()``). Use as a context manager.
    """

    def __init__(self, scene_dir, K, width: int, height: int, depth_scale: float = 1.0, mode: str = "new",
                 flush_every: int = 1, png_level: int = 2, meta: dict | None = None):
        if mode not in ("new", "overwrite", "append"):
            raise InputError(f"mode must be 'new', 'overwrite' or 'append', got {mode!r}")
        self.dir = Path(scene_dir)
        self.K = check_intrinsics(K, width, height)
        self.width, self.height = int(width), int(height)
        self.depth_scale = float(depth_scale)
        if not self.depth_scale > 0:
            raise InputError(f"depth_scale must be positive, got {depth_scale!r}")
        self.flush_every, self.png_level, self.meta = max(1, int(flush_every)), int(png_level), meta
        self.camera, self.gt, self.gt_info = {}, {}, {}
        self._pending = 0
        exists = self.dir.is_dir() and any(self.dir.iterdir())
        if exists and mode == "new":
            raise FileExistsError(f"{self.dir}: scene folder exists and is not empty; pass mode='overwrite' "
                                  f"to replace it or mode='append' to add frames to it")
        if exists and mode == "overwrite":
            self._remove_old()
        if exists and mode == "append":
            self._load_existing()
        for d in SCENE_DIRS:
            (self.dir / d).mkdir(parents=True, exist_ok=True)

    # ------------------------------------------------------------------ opening
    def _remove_old(self):
        known = set(SCENE_JSON) | set(SCENE_DIRS) | {META}
        foreign = sorted(p.name for p in self.dir.iterdir() if p.name not in known and not p.name.startswith(".tmp-"))
        if foreign:
            raise FileExistsError(f"{self.dir}: refusing to overwrite, it holds entries a scene writer does not "
                                  f"write: {', '.join(foreign[:5])}{' ...' if len(foreign) > 5 else ''}")
        for p in self.dir.iterdir():
            shutil.rmtree(p) if p.is_dir() else p.unlink()

    def _load_existing(self):
        try:
            loaded = [json.loads((self.dir / n).read_text()) if (self.dir / n).is_file() else {} for n in SCENE_JSON]
        except json.JSONDecodeError as exc:
            raise InputError(f"{self.dir}: cannot append, a scene JSON file is not valid JSON ({exc})") from exc
        info, gt, cam = ({int(k): v for k, v in d.items()} for d in loaded)
        # scene_camera.json is written last: its ids are the complete frames
        self.camera = dict(sorted(cam.items()))
        missing = [i for i in self.camera if i not in gt or i not in info]
        if missing:
            raise InputError(f"{self.dir}: cannot append, images {missing[:5]} are in scene_camera.json but not "
                             f"in scene_gt.json / scene_gt_info.json")
        self.gt = {i: gt[i] for i in self.camera}
        self.gt_info = {i: info[i] for i in self.camera}
        for i, e in self.camera.items():
            K = np.asarray(e.get("cam_K", []), np.float64).reshape(-1)
            if K.size != 9 or not np.allclose(K.reshape(3, 3), self.K, rtol=1e-9, atol=1e-9):
                raise InputError(f"{self.dir}: cannot append, image {i} has cam_K {K.tolist()} but the new frames "
                                 f"have {self.K.reshape(-1).tolist()}")
            if float(e.get("depth_scale", 1.0)) != self.depth_scale:
                raise InputError(f"{self.dir}: cannot append, image {i} has depth_scale {e.get('depth_scale')} "
                                 f"but the new frames have {self.depth_scale}")
        if self.camera:
            size = _png_size(self.dir / "rgb" / f"{min(self.camera):06d}.png")
            if size is not None and tuple(size) != (self.width, self.height):
                raise InputError(f"{self.dir}: cannot append, existing images are {size[0]}x{size[1]} but the new "
                                 f"frames are {self.width}x{self.height}")
        for d in SCENE_DIRS:          # files of frames the JSON does not list (an interrupted frame)
            for p in (self.dir / d).glob("*") if (self.dir / d).is_dir() else ():
                m = _FRAME_FILE.match(p.name)
                if (m and int(m.group(1)) not in self.camera) or p.name.startswith(".tmp-"):
                    p.unlink()
        self._flush_json()

    @property
    def next_id(self) -> int:
        """Image id the next :meth:`add_frame` gets."""
        return max(self.camera) + 1 if self.camera else 0

    # ------------------------------------------------------------------ frames
    def add_frame(self, rgb, depth, objects, inst, xyz=None, R_w2c=None, t_w2c=None, im_id: int | None = None) -> int:
        """Write one frame; returns its image id: ``im_id`` (at least :attr:`next_id`: ids ascend; a
        scene made from another keeps its ids) or, by default, :attr:`next_id`.

        rgb: (H, W, 3) uint8. depth: (H, W) float, mm, the measured (noisy) depth; 0 = missing.
        objects: the annotated instances, a list of dicts with ``obj_id`` (int), ``R`` (3, 3)
        model -> camera, ``t`` (3,) mm, ``mask`` (h, w) bool full unoccluded silhouette (may be
        larger than the image) and ``mask_offset`` (col, row) of mask[0, 0] in the image (default (0, 0)).
        inst: (H, W) int, gt index + 1 of the instance visible at each pixel, 0 = none; it defines
        mask_visib, which must lie inside the instance's silhouette.
        xyz: (H, W, 3) float, model-frame mm of the visible instance (NaN is written where inst = 0);
        None writes no xyz file. R_w2c (3, 3), t_w2c (3,) mm: optional world -> camera pose.
        """
        H, W = self.height, self.width
        rgb = check_shape("rgb", rgb, (H, W, 3))
        if rgb.dtype != np.uint8:
            raise InputError(f"rgb: expected uint8, got {rgb.dtype}")
        depth_png = encode_depth(check_shape("depth", depth, (H, W)), self.depth_scale)
        inst = check_shape("inst", inst, (H, W))
        if not np.issubdtype(inst.dtype, np.integer):
            raise InputError(f"inst: expected an integer array (gt index + 1), got {inst.dtype}")
        if inst.size and (inst.min() < 0 or inst.max() > len(objects)):
            raise InputError(f"inst: values must lie in 0..{len(objects)} (gt index + 1), got {inst.min()}..{inst.max()}")
        im = self.next_id if im_id is None else int(im_id)
        if im < self.next_id:
            raise InputError(f"{self.dir}: image id {im} is not above the scene's last ({self.next_id - 1}); frames "
                             f"are added in ascending id order")
        gts, infos, masks = [], [], []
        for j, o in enumerate(objects):
            R = check_shape(f"objects[{j}].R", o["R"], (3, 3), np.float64)
            t = check_shape(f"objects[{j}].t", np.reshape(o["t"], -1), (3,), np.float64)
            full = np.asarray(o["mask"]).astype(bool)
            if full.ndim != 2:
                raise InputError(f"objects[{j}].mask: expected (h, w), got shape {full.shape}")
            ox, oy = (int(v) for v in o.get("mask_offset", (0, 0)))
            clip = np.zeros((H, W), bool)
            x0, y0, x1, y1 = max(ox, 0), max(oy, 0), min(ox + full.shape[1], W), min(oy + full.shape[0], H)
            if x1 > x0 and y1 > y0:
                clip[y0:y1, x0:x1] = full[y0 - oy:y1 - oy, x0 - ox:x1 - ox]
            visib = inst == j + 1
            outside = int((visib & ~clip).sum())
            if outside:
                raise InputError(f"objects[{j}] (obj_id {o['obj_id']}): {outside} pixels with inst = {j + 1} lie "
                                 f"outside its silhouette mask")
            n_all, n_vis = int(full.sum()), int(visib.sum())
            infos.append({"bbox_obj": mask_bbox(full, (ox, oy)) if n_vis else list(_NO_BOX),
                          "bbox_visib": mask_bbox(visib) if n_vis else list(_NO_BOX),
                          "px_count_all": n_all, "px_count_valid": int((clip & (depth_png > 0)).sum()),
                          "px_count_visib": n_vis, "visib_fract": n_vis / n_all if n_all else 0.0})
            gts.append({"cam_R_m2c": R.reshape(-1).tolist(), "cam_t_m2c": t.tolist(), "obj_id": int(o["obj_id"])})
            masks.append((clip, visib))
        cam = {"cam_K": self.K.reshape(-1).tolist(), "depth_scale": self.depth_scale}
        if R_w2c is not None:
            cam["cam_R_w2c"] = check_shape("R_w2c", R_w2c, (3, 3), np.float64).reshape(-1).tolist()
            cam["cam_t_w2c"] = check_shape("t_w2c", np.reshape(t_w2c, -1), (3,), np.float64).tolist()
        # image files first, JSON after: the JSON never lists a frame whose files are incomplete
        lv = self.png_level
        write_png(self.dir / "rgb" / f"{im:06d}.png", rgb, level=lv)
        write_png(self.dir / "depth" / f"{im:06d}.png", depth_png, level=lv)
        for j, (clip, visib) in enumerate(masks):
            write_png(self.dir / "mask" / f"{im:06d}_{j:06d}.png", clip.astype(np.uint8) * 255, level=lv)
            write_png(self.dir / "mask_visib" / f"{im:06d}_{j:06d}.png", visib.astype(np.uint8) * 255, level=lv)
        if xyz is not None:
            xyz = check_shape("xyz", xyz, (H, W, 3), np.float32)
            xyz = np.where((inst > 0)[:, :, None], xyz, np.float32(np.nan))
            write_exr(self.dir / "xyz" / f"{im:06d}.exr",
                      {"xyz.X": np.ascontiguousarray(xyz[:, :, 0]), "xyz.Y": np.ascontiguousarray(xyz[:, :, 1]),
                       "xyz.Z": np.ascontiguousarray(xyz[:, :, 2]), "inst.Y": inst.astype(np.uint32)},
                      (W, H), strings={"patchvote.format": "scene-xyz/1", "patchvote.image": str(im)})
        self.camera[im], self.gt[im], self.gt_info[im] = cam, gts, infos
        self._pending += 1
        if self._pending >= self.flush_every:
            self._flush_json()
        return im

    def _flush_json(self):
        for name, data in zip(SCENE_JSON, (self.gt_info, self.gt, self.camera)):
            write_json(self.dir / name, data)
        if self.meta is not None:
            write_json(self.dir / META, self.meta)
        self._pending = 0

    def flush(self):
        """Write the JSON files now."""
        self._flush_json()

    def close(self):
        """Write the JSON files (a writer may be closed more than once)."""
        self._flush_json()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def read_xyz(path) -> tuple[np.ndarray, np.ndarray]:
    """Read ``xyz/%06d.exr``. Returns (xyz (H, W, 3) float32 mm, NaN = none; inst (H, W) uint32,
    gt index + 1, 0 = none), full image size."""
    hdr, ch = read_exr(path)
    x0, y0, x1, y1 = hdr["dataWindow"]
    W, H = hdr["displayWindow"][2] + 1, hdr["displayWindow"][3] + 1
    xyz = np.full((H, W, 3), np.nan, np.float32)
    inst = np.zeros((H, W), np.uint32)
    for k, c in enumerate("XYZ"):
        xyz[y0:y1 + 1, x0:x1 + 1, k] = ch[f"xyz.{c}"]
    inst[y0:y1 + 1, x0:x1 + 1] = ch["inst.Y"]
    return xyz, inst


# --------------------------------------------------------------------------- dataset files
def write_dataset_info(root, camera: dict, models: dict | None = None, models_info: dict | None = None) -> Path:
    """Write a BOP dataset's ``camera.json`` and ``models/`` beside its scene folders.

    camera: {'K': (3, 3), 'width', 'height', 'depth_scale' (default 1.0)}.
    models: {obj_id: path to a PLY in mm (copied to models/obj_%06d.ply) or a dict with
    'vertices' (N, 3) mm, 'faces' (M, 3) and optional 'colors' (N, 3) uint8 or float 0..1 (written)}.
    models_info: {obj_id: {'diameter': mm, 'min_x', ..., 'size_z', ...}} -> models/models_info.json.
    Returns the root folder.
    """
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    K = check_intrinsics(camera["K"], camera["width"], camera["height"])
    write_json(root / "camera.json", {"cx": float(K[0, 2]), "cy": float(K[1, 2]),
                                      "depth_scale": float(camera.get("depth_scale", 1.0)),
                                      "fx": float(K[0, 0]), "fy": float(K[1, 1]),
                                      "height": int(camera["height"]), "width": int(camera["width"])})
    if models or models_info:
        (root / "models").mkdir(exist_ok=True)
    for oid, m in sorted((models or {}).items()):
        dst = root / "models" / f"obj_{int(oid):06d}.ply"
        if isinstance(m, dict):
            write_ply(dst, m["vertices"], m["faces"], m.get("colors"))
        else:
            with atomic_path(dst) as tmp:
                shutil.copyfile(m, tmp)
    if models_info:
        write_models_info(root / "models" / "models_info.json", models_info)
    return root
