"""Scale-invariant local RGB-D patches (paper, section 3.1).

A patch covers a fixed metric window of ``m`` x ``m`` millimetres (default 50 mm)
around a centre pixel. Its pixel size follows from the depth ``z`` at the centre:
``m / z * fx`` columns and ``m / z * fy`` rows. The window is resampled to
``size`` x ``size`` (default 32) samples, one at the centre of each of the
``size`` x ``size`` cells of the window, by bilinear interpolation.

Values (all in [-1, 1]):

* colour: ``2 * c - 1`` with ``c`` in [0, 1] (uint8 input is divided by 255).
* depth: ``clip((d - z) / m, -1, 1)``: de-meaned by the centre depth, clamped to
  +-m, divided by m.

Holes. A pixel with no depth (0, NaN or negative) counts as *far*: value +1,
exactly as if it were background more than ``m`` behind the centre. This is what
rendered codebook views look like (no depth outside the object), so a depth hole
in a scene and the empty background of a view look the same to the descriptor,
and a hole never pulls a sample towards the centre depth (which 0 or a mean
fill would do). Depth is interpolated over valid pixels only (normalised
bilinear interpolation), then de-meaned and clamped; the fraction of the sample
that falls on holes is blended in as +1. Samples outside the image are holes
(depth +1) with colour value 0 (mid-grey, "no information"); colour is never
altered on depth holes inside the image.

Note on order: the paper clamps before resizing; we interpolate and then clamp,
which is one fused, vectorised ``grid_sample`` call and differs only for samples
that straddle a depth step larger than ``m`` (within one source pixel of a
silhouette). Codebook and scene patches go through the same function, so the
two stay consistent.

Centres with no depth (or outside the image) are skipped: the extraction returns
the indices of the centres it kept.

In-plane rotation. ``inplane_deg = a`` cuts the patch the same view would show if its camera
were turned by ``a`` about its optical axis (``x_cam' = Rz(a) @ x_cam``, :func:`rz`): the metric
sampling grid is turned by ``-a`` about the centre before it is mapped to pixels, so the patch's
content appears turned by ``+a`` (image u right, v down; positive ``a`` turns image x towards
image y). Exact for the patch at the principal point; elsewhere it neglects the change of the
viewing ray, as the local votes do (:mod:`codebook.votes`). ``a = 0`` is the plain cut, bit for
bit.
"""
from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from gen.conventions import check_intrinsics, check_shape
from gen.errors import InputError

PATCH_SIZE = 32
METRIC_SIZE_MM = 50.0
CHANNELS = "RGBD"
NORMALISATION = ("colour 2*c-1, c in [0,1]; depth clip((d - z_centre)/m, -1, 1); "
                 "no depth -> +1 (far); outside image -> colour 0, depth +1")
# Median valid depth below this (mm) means the depth map is almost surely in metres.
METRES_SUSPECT_MM = 10.0


def patch_params(metric_size_mm: float = METRIC_SIZE_MM, size: int = PATCH_SIZE,
                 colour_weight: float = 1.0) -> dict:
    """The patch parameters as a JSON-able dict (stored with weights and codebooks).

    colour_weight: in (0, 1], the factor a descriptor applies to the colour channels before it
    reads a patch (:meth:`codebook.descriptor_base.Descriptor.weigh_colour`); stored only when it
    is not 1, so that files written before it existed keep their parameters."""
    out = {"metric_size_mm": float(metric_size_mm), "size": int(size), "channels": CHANNELS,
           "normalisation": NORMALISATION}
    if float(colour_weight) != 1.0:
        out["colour_weight"] = float(colour_weight)
    return out


def check_depth_mm(depth, name: str = "depth") -> np.ndarray:
    """Validate a depth map in millimetres and return it with holes set to 0.

    depth: (H, W) float, mm; 0 (or NaN / negative) = invalid.
    Returns (H, W) float32, mm, 0 = invalid. Raises ValueError when the median
    valid depth is below 10 (the map looks like metres: multiply by 1000).
    """
    d = check_shape(name, depth, (None, None), np.float32)
    bad = ~(np.isfinite(d) & (d > 0))
    if bad.any():
        d = np.where(bad, np.float32(0), d)
    valid = d[~bad]
    if valid.size:
        med = float(np.median(valid))
        if med < METRES_SUSPECT_MM:
            raise InputError(
                f"{name}: median valid depth is {med:.4g}, which looks like metres; "
                f"depth must be planar z in millimetres (multiply by 1000)")
    return d


def _colour01(rgb, shape) -> np.ndarray:
    """(H, W, 3) uint8 / uint16 / float in [0, 1] -> (H, W, 3) float32 in [0, 1]."""
    arr = np.asarray(rgb)
    if arr.ndim != 3 or arr.shape[:2] != tuple(shape) or arr.shape[2] != 3:
        raise InputError(f"rgb: expected shape ({shape[0]}, {shape[1]}, 3) to match depth, got {tuple(arr.shape)}")
    if arr.dtype == np.uint8:
        return arr.astype(np.float32) / np.float32(255)
    if arr.dtype == np.uint16:
        return arr.astype(np.float32) / np.float32(65535)
    if not np.issubdtype(arr.dtype, np.floating):
        raise InputError(f"rgb: expected uint8 or float in [0, 1], got dtype {arr.dtype}")
    arr = arr.astype(np.float32, copy=False)
    hi, lo = float(np.nanmax(arr, initial=0.0)), float(np.nanmin(arr, initial=0.0))
    if hi > 1.0 + 1e-3 or lo < -1e-3:
        raise InputError(f"rgb: float colour must lie in [0, 1], got range [{lo:.4g}, {hi:.4g}] "
                         f"(0-255 values? pass uint8 or divide by 255)")
    return np.nan_to_num(arr, nan=0.0)


def centre_points(depth, K, centres) -> tuple[np.ndarray, np.ndarray]:
    """3D camera-frame points of patch centres, skipping centres with no depth.

    depth: (H, W) float32, mm; 0 = invalid. K: (3, 3) intrinsics.
    centres: (N, 2) float or int pixel coordinates (u = column, v = row); the
    depth is read at the nearest pixel, the point is back-projected through the
    exact (u, v).
    Returns (points (M, 3) float64 mm camera frame, kept (M,) int64 indices into
    ``centres``). Centres outside the image or on a hole are skipped.
    """
    d = check_depth_mm(depth)
    K = check_intrinsics(K, d.shape[1], d.shape[0])
    c = check_shape("centres", centres, (None, 2), np.float64)
    return _centre_points(d, K, c)


def _centre_points(d: np.ndarray, K: np.ndarray, c: np.ndarray):
    h, w = d.shape
    iu = np.rint(np.nan_to_num(c[:, 0], nan=-1.0)).astype(np.int64)
    iv = np.rint(np.nan_to_num(c[:, 1], nan=-1.0)).astype(np.int64)
    inside = (iu >= 0) & (iu < w) & (iv >= 0) & (iv < h) & np.isfinite(c).all(axis=1)
    z = np.zeros(len(c), np.float64)
    z[inside] = d[iv[inside], iu[inside]]
    kept = np.flatnonzero(z > 0)
    z = z[kept]
    x = (c[kept, 0] - K[0, 2]) * z / K[0, 0]
    y = (c[kept, 1] - K[1, 2]) * z / K[1, 1]
    return np.stack([x, y, z], axis=1), kept


def rz(angle_deg: float) -> np.ndarray:
    """(3, 3) float64: the rotation by ``angle_deg`` degrees about the camera's optical axis (z),
    ``[[c, -s, 0], [s, c, 0], [0, 0, 1]]``: x turns towards y (image u towards v)."""
    a = np.deg2rad(float(angle_deg))
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def extract_patches(rgb, depth, K, centres, metric_size_mm: float = METRIC_SIZE_MM,
                    size: int = PATCH_SIZE, inplane_deg: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Cut scale-invariant RGB-D patches around pixel centres (vectorised, no per-patch loop).

    rgb: (H, W, 3) uint8, or float in [0, 1]. depth: (H, W) float32, mm; 0 = invalid.
    K: (3, 3) intrinsics. centres: (N, 2) pixel coordinates (u = column, v = row).
    metric_size_mm: window side m in mm. size: samples per side. inplane_deg: the in-plane
    rotation of the cut, degrees (module docstring; 0 = the plain patch): one angle, or (N,) float
    one per centre.
    Returns (patches (M, 4, size, size) float32 in [-1, 1], channels R, G, B, D;
    kept (M,) int64 indices of the centres that had depth). See the module
    docstring for holes and borders. Raises ValueError for depth in metres and
    for bad shapes (naming the argument).
    """
    d = check_depth_mm(depth)
    h, w = d.shape
    K = check_intrinsics(K, w, h)
    c = check_shape("centres", centres, (None, 2), np.float64)
    patches, kept, _ = cut_checked(rgb, d, K, c, metric_size_mm, size, inplane_deg)
    return patches, kept


def cut_checked(rgb, d: np.ndarray, K: np.ndarray, c: np.ndarray, metric_size_mm: float = METRIC_SIZE_MM,
                size: int = PATCH_SIZE, inplane_deg: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`extract_patches` of a depth map and K already validated (by :func:`check_depth_mm`,
    ``check_intrinsics``: a detector checks its frame once) and centres (N, 2) float64; also returns
    the centres' 3D points. Returns (patches (M, 4, size, size) float32, kept (M,) int64,
    points (M, 3) float64 mm camera frame, as :func:`centre_points`)."""
    h, w = d.shape
    col = _colour01(rgb, (h, w))
    if not metric_size_mm > 0:
        raise InputError(f"metric_size_mm must be positive, got {metric_size_mm}")
    if int(size) < 1:
        raise InputError(f"size must be >= 1, got {size}")
    size = int(size)
    ang = np.broadcast_to(np.asarray(inplane_deg, np.float64), (len(c),)) if np.ndim(inplane_deg) == 0 else \
        check_shape("inplane_deg", inplane_deg, (len(c),), np.float64)
    if not np.isfinite(ang).all():
        raise InputError(f"inplane_deg must be finite angles in degrees, got {np.asarray(inplane_deg)[~np.isfinite(ang)][:3]}")
    pts, kept = _centre_points(d, K, c)
    ang = None if not ang.any() else ang[kept]
    n = len(kept)
    img = torch.empty((1, 4, h, w), dtype=torch.float32)
    torch.sub(torch.from_numpy(col).permute(2, 0, 1), 0.5, out=img[0, :3]).mul_(2.0)  # 2c - 1
    dt = torch.from_numpy(d)
    img[0, 3] = dt
    valid = (dt > 0).to(torch.float32)[None, None]
    if n <= _CHUNK:
        return _sample(img, valid, K, c[kept], pts[:, 2], float(metric_size_mm), size, ang).numpy(), kept, pts
    out = np.empty((n, 4, size, size), np.float32)
    for i in range(0, n, _CHUNK):
        j = min(n, i + _CHUNK)
        out[i:j] = _sample(img, valid, K, c[kept[i:j]], pts[i:j, 2], float(metric_size_mm), size,
                           None if ang is None else ang[i:j]).numpy()
    return out, kept, pts


# Patches per grid_sample call: bounds the temporaries (about 20 KB per patch) for large N.
_CHUNK = 8192


def _sample(img, valid, K, c, z, m: float, size: int, ang=None) -> torch.Tensor:
    """Resample (n, 4, size, size) patches. img: (1, 4, H, W) [2c-1, depth mm]; valid: (1, 1, H, W);
    ang: None (no turn) or (n,) float64 degrees, each patch's in-plane angle."""
    n, (h, w) = len(c), img.shape[2:]
    # Sample offsets at cell centres of the metric window, in pixels per patch.
    g = (np.arange(size) + 0.5) / size - 0.5
    if ang is None:
        us = c[:, :1] + (m * K[0, 0] / z)[:, None] * g  # (n, S) columns
        vs = c[:, 1:] + (m * K[1, 1] / z)[:, None] * g  # (n, S) rows
        # grid_sample, align_corners=False: pixel centre u maps to (2u + 1) / W - 1.
        gx = torch.from_numpy(((2.0 * us + 1.0) / w - 1.0).astype(np.float32))
        gy = torch.from_numpy(((2.0 * vs + 1.0) / h - 1.0).astype(np.float32))
        grid = torch.stack(torch.broadcast_tensors(gx[:, None, :], gy[:, :, None]), dim=-1)
    else:
        # the metric grid (rows gy, columns gx) turned by -a, then mapped to pixels per patch
        a = np.deg2rad(ang)[:, None, None]
        gxx, gyy = np.meshgrid(g, g)                                   # (S, S): [row, column]
        rx = np.cos(a) * gxx + np.sin(a) * gyy                         # (n, S, S)
        ry = -np.sin(a) * gxx + np.cos(a) * gyy
        us = c[:, 0, None, None] + (m * K[0, 0] / z)[:, None, None] * rx
        vs = c[:, 1, None, None] + (m * K[1, 1] / z)[:, None, None] * ry
        grid = torch.from_numpy(np.stack([(2.0 * us + 1.0) / w - 1.0, (2.0 * vs + 1.0) / h - 1.0],
                                         axis=-1).astype(np.float32))
    with torch.no_grad():
        out = F.grid_sample(img.expand(n, 4, h, w), grid, mode="bilinear",
                            padding_mode="zeros", align_corners=False)
        wv = F.grid_sample(valid.expand(n, 1, h, w), grid, mode="bilinear",
                           padding_mode="zeros", align_corners=False)[:, 0]
        # Depth: normalised interpolation over valid pixels (dep / wv), de-mean by the
        # centre depth, clamp, then blend the hole fraction (1 - wv) as +1:
        # ((a - 1) * wv + 1). Where wv = 0, dep = 0 too, so a = -1 and the result is +1.
        dep = out[:, 3]
        zt = torch.from_numpy(z.astype(np.float32))[:, None, None]
        a = dep.div(wv.clamp(min=1e-6)).sub_(zt).mul_(1.0 / m).clamp_(-1.0, 1.0)
        torch.addcmul(torch.ones((), dtype=torch.float32), a.sub_(1.0), wv, out=dep)
    return out


def grid_centres(depth, step: int = 8) -> np.ndarray:
    """Regular grid of test-time centres (paper: step 8 px), skipping pixels with no depth.

    depth: (H, W) float32, mm; 0 = invalid. step: grid spacing in pixels; the
    grid starts at step // 2 in both directions.
    Returns (N, 2) int64 pixel coordinates (u = column, v = row), row-major order.
    """
    d = check_depth_mm(depth)
    return grid_in(d > 0, step)


def foreground_centres(mask, step: int = 4) -> np.ndarray:
    """Dense centres on a rendered view's object: grid pixels inside the mask.

    mask: (H, W) bool (nonzero = object). step: grid spacing in pixels, grid
    anchored at step // 2 (the same grid for every view).
    Returns (N, 2) int64 pixel coordinates (u = column, v = row), row-major order.
    """
    m = check_shape("mask", mask, (None, None))
    return grid_in(m.astype(bool), step)


def grid_in(keep: np.ndarray, step: int) -> np.ndarray:
    """(N, 2) int64 (u, v) of the grid points (every ``step`` px from ``step // 2``) where the
    (H, W) bool ``keep`` is set, row-major order."""
    step = int(step)
    if step < 1:
        raise InputError(f"step must be >= 1 pixel, got {step}")
    o = step // 2
    sub = keep[o::step, o::step]
    iv, iu = np.nonzero(sub)
    return np.stack([iu * step + o, iv * step + o], axis=1).astype(np.int64)
