"""One BOP scene folder and its frames: the one frame loader that ``codebook``, ``detect`` and
the benchmarks read BOP data through.

Blender-safe: numpy and the standard library only. Conventions (``gen/conventions.py``, BOP):
depth PNG value * ``depth_scale`` = planar depth in mm, 0 = no measurement; ``cam_K`` row-major
3x3; poses map model to camera, ``x_cam = R @ x_model + t`` with t in mm.

    scene = BopScene("lmo/test/000002")
    for im in scene.image_ids():
        f = scene.frame(im)          # rgb (H, W, 3) uint8, depth (H, W) float32 mm, K (3, 3), ...

The scene's JSON files are read once, when first needed (not once per frame). A frame's
``files`` say which image files it was read from ({'rgb': fingerprint, 'depth': fingerprint},
:func:`file_fingerprint`: size, mtime_ns and sha256 of the bytes decoded), so that a result made
from them can be told from one made from other images in the same place.

Splits: :func:`find_scenes` lists scene folders; :func:`split_of` names the split of one relative to
the root it was found from (``'test'`` for ``root/test/000002``, ``''`` for a split or scene folder
given directly), :func:`scenes_by_id` refuses two scenes of one id in a selection.
"""
from __future__ import annotations

import hashlib
import os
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

    def frame_ids(self) -> list[int]:
        """Sorted ids of every frame ``scene_camera.json`` lists, whether its images exist or not
        (a frame whose file is missing is the detector's to report, not to leave out silently)."""
        return sorted(self.camera)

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
        gt (list as :attr:`gt`), files ({'rgb', 'depth'}: :func:`file_fingerprint` of the bytes
        read), and with ``masks`` mask_visib: list of (H, W) bool per gt instance
        (None where the file is absent). Raises BopError naming the frame for a missing image, an
        8-bit depth image or a depth image of another size than the RGB."""
        if im not in self.camera:
            raise bop.BopError(f"{self.dir}: image {im} is not in scene_camera.json")
        cam = self.camera[im]
        rgb_p, depth_p = self.path("rgb", im), self.path("depth", im)
        for p in (rgb_p, depth_p):
            if not p.is_file():
                raise bop.BopError(f"{p}: missing; frame {im} of {self.dir} needs rgb/ and depth/ images")
        files = {}
        files["rgb"], rgb = _read_hashed(rgb_p)
        rgb = np.repeat(rgb[..., None], 3, 2) if rgb.ndim == 2 else rgb[..., :3]
        files["depth"], raw = _read_hashed(depth_p)
        if raw.ndim != 2:
            raise bop.BopError(f"{depth_p}: expected a single-channel depth PNG, got shape {raw.shape}")
        if raw.dtype != np.uint16:
            raise bop.BopError(f"{depth_p}: an 8-bit depth PNG (values 0..255 cannot hold depth in mm); BOP depth "
                               f"images are 16-bit grey: write the depth as uint16")
        if raw.shape != rgb.shape[:2]:
            raise bop.BopError(f"{depth_p}: depth is {raw.shape[1]}x{raw.shape[0]} but the RGB of frame {im} is "
                               f"{rgb.shape[1]}x{rgb.shape[0]}; a frame's images must have one size")
        out = {"im_id": im, "rgb": rgb, "depth": raw.astype(np.float32) * np.float32(cam["depth_scale"]),
               "K": cam["K"], "gt": self.gt.get(im, []), "files": files}
        if masks:
            out["mask_visib"] = []
            for j in range(len(out["gt"])):
                p = self.path("mask_visib", im, j)
                out["mask_visib"].append(read_png(p) > 0 if p.is_file() else None)
        return out


def find_scenes(root) -> list[Path]:
    """The BOP scene folders at or below ``root`` (folders holding ``scene_camera.json``), sorted.
    Symbolic links to folders are followed (a dataset whose scene or split folders link elsewhere
    is found; each real folder is walked once, so a link back up ends there), and the folders are
    named by the path below ``root``, as found, not resolved."""
    root = Path(root)
    if (root / "scene_camera.json").is_file():
        return [root]
    out, seen = [], set()
    for d, subs, files in os.walk(root, followlinks=True):
        real = os.path.realpath(d)
        if real in seen:
            subs[:] = []
            continue
        seen.add(real)
        if "scene_camera.json" in files:
            out.append(Path(d))
    return sorted(out)


def file_fingerprint(path, stat: os.stat_result | None = None, data: bytes | None = None) -> dict | None:
    """{'size' bytes, 'mtime_ns', 'sha256' hex} of file ``path`` (of ``data``, its bytes, when
    already read, with ``stat`` taken before reading), None where the file is absent."""
    try:
        if data is None:
            with open(path, "rb") as fh:
                stat = os.fstat(fh.fileno())
                data = fh.read()
    except FileNotFoundError:
        return None
    return {"size": int(stat.st_size), "mtime_ns": int(stat.st_mtime_ns), "sha256": hashlib.sha256(data).hexdigest()}


def same_file(path, fp: dict | None) -> bool:
    """Whether file ``path`` is the one of fingerprint ``fp`` (:func:`file_fingerprint`; None: the
    file was absent): the same size and mtime_ns, or, where either changed, the same sha256."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return fp is None
    if fp is None:
        return False
    if int(st.st_size) == fp["size"] and int(st.st_mtime_ns) == fp["mtime_ns"]:
        return True
    now = file_fingerprint(path)
    return now is not None and now["sha256"] == fp["sha256"]


def _read_hashed(path: Path):
    """(fingerprint, image) of a PNG read once: hashed from the bytes that are decoded (the
    file is read again from the cache by the decoder; a file changed in between is an error)."""
    with open(path, "rb") as fh:
        st = os.fstat(fh.fileno())
        data = fh.read()
    img = read_png(path)
    after = os.stat(path)
    if (after.st_size, after.st_mtime_ns) != (st.st_size, st.st_mtime_ns) or len(data) != st.st_size:
        raise bop.BopError(f"{path}: changed while it was read; read it again when nothing writes it")
    return file_fingerprint(path, st, data), img


def split_of(scene, root) -> str:
    """The split of scene folder ``scene`` found below ``root``: the path of its parent relative to
    ``root`` ('test', 'val', 'lm/test'; '' when ``root`` is the scene or its parent), '/'-separated."""
    for a, b in ((Path(scene).absolute(), Path(root).absolute()), (Path(scene).resolve(), Path(root).resolve())):
        if a == b or a.parent == b:
            return ""
        try:
            return a.parent.relative_to(b).as_posix()
        except ValueError:       # found through a link: compare the resolved paths
            continue
    raise bop.BopError(f"{scene}: not below {root}; give the dataset folder the scene was found in")


def scenes_by_id(root, split: str | None = None, keep=None) -> dict:
    """{scene_id: folder} of the scenes at or below ``root`` (:func:`find_scenes`), of split
    ``split`` only when given (:func:`split_of`), and of those ``keep(folder)`` accepts when given.
    Raises BopError for a folder not named by an integer id, and for two scenes of one id (two
    splits holding the same scene id): the split must be given, so that one split's frames are
    never taken for the other's."""
    out: dict = {}
    for s in find_scenes(root):
        if split is not None and split_of(s, root) != split:
            continue
        if keep is not None and not keep(s):
            continue
        try:
            sid = int(s.name)
        except ValueError:
            raise bop.BopError(f"{s}: a BOP scene folder is named by its id (e.g. 000002)") from None
        if sid in out:
            raise bop.BopError(f"{root}: scene {sid} is in two splits ({out[sid]} and {s}); give the split folder "
                               f"(e.g. {out[sid].parent}) instead of the dataset root")
        out[sid] = s
    return out
