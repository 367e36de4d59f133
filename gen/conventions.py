"""Units, frames and camera conventions: the one place they are defined.

Blender-safe: imports only numpy.

* Length: millimetres everywhere (on disk, in every public API, and inside the
  Blender scene, whose unit scale is set to 0.001 so that one Blender unit is
  one millimetre; see ``gen/render_views.py``).
* Camera frame: OpenCV, x right, y down, z forward. A pose ``(R, t)`` maps model
  to camera coordinates: ``x_cam = R @ x_model + t`` (t in mm).
* Pixels: OpenCV/BOP convention, the centre of pixel (col u, row v) is at
  continuous image coordinates ``(u, v)``; the image spans ``[-0.5, W - 0.5]``.
* Depth: planar z in mm, 0 = no measurement.
* Intrinsics: 3x3 ``K`` plus width and height. ``K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]``
  with skew ``s = 0`` (Blender cannot render skew).
* Blender's camera looks down its local -z with y up. The flip between the two
  camera frames lives in :data:`_FLIP_YZ`, used only by :func:`blender_object_matrix`
  and :func:`blender_camera_from_pose`. The renderer keeps the camera fixed at the
  Blender origin and moves the model (``blender_object_matrix``); fx != fy is
  rendered with square pixels at focal fx and the scene scaled by fy / fx along
  the camera's y axis (Blender 5 cannot write multilayer EXR with non-square pixels).
"""
from __future__ import annotations

import math

import numpy as np
from .errors import InputError

# Blender's camera axes expressed in the OpenCV camera frame: x_b = x_cv, y_b = -y_cv, z_b = -z_cv.
_FLIP_YZ = np.diag([1.0, -1.0, -1.0])


def check_shape(name: str, array, shape: tuple, dtype=None) -> np.ndarray:
    """Check ``array`` against ``shape`` (None = any size) at a public boundary.

    Raises ValueError naming the argument, the expected and the actual shape.
    Returns the array as ``np.asarray(array, dtype)``.
    """
    arr = np.asarray(array)
    ok = arr.ndim == len(shape) and all(s is None or s == a for s, a in zip(shape, arr.shape))
    if not ok:
        want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        raise InputError(f"{name}: expected shape {want}, got {tuple(arr.shape)}")
    if dtype is not None:
        if np.issubdtype(np.dtype(dtype), np.floating) and not (
            np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)
        ):
            raise InputError(f"{name}: expected a numeric array, got dtype {arr.dtype}")
        arr = arr.astype(dtype, copy=False)
    return arr


def check_intrinsics(K, width: int, height: int) -> np.ndarray:
    """Validate a pinhole K for an image of ``width`` x ``height`` pixels.

    Returns K as (3, 3) float64. Raises ValueError naming the bad value.
    """
    K = check_shape("K", K, (3, 3), np.float64)
    if not np.all(np.isfinite(K)):
        raise InputError(f"K: all entries must be finite, got {K.tolist()}")
    if int(width) <= 0 or int(height) <= 0:
        raise InputError(f"image size must be positive, got width={width} height={height}")
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    if fx <= 0 or fy <= 0:
        raise InputError(f"K: focal lengths must be positive, got fx={fx} fy={fy}")
    if abs(K[0, 1]) > 1e-9 or abs(K[1, 0]) > 1e-9 or abs(K[2, 0]) > 1e-9 or abs(K[2, 1]) > 1e-9 or abs(K[2, 2] - 1) > 1e-9:
        raise InputError(f"K: expected [[fx,0,cx],[0,fy,cy],[0,0,1]] (no skew), got {K.tolist()}")
    if not (-width <= cx <= 2 * width and -height <= cy <= 2 * height):
        raise InputError(f"K: principal point ({cx}, {cy}) is far outside the {width}x{height} image")
    return K


def blender_camera_from_pose(R, t) -> np.ndarray:
    """Blender camera ``matrix_world`` for a model-to-camera pose, model frame = Blender world.

    R: (3, 3) float, rotation model -> OpenCV camera. t: (3,) float, mm.
    Returns (4, 4) float64, Blender camera-to-world (mm).
    """
    R = check_shape("R", R, (3, 3), np.float64)
    t = check_shape("t", np.reshape(t, -1), (3,), np.float64)
    M = np.eye(4)
    M[:3, :3] = R.T @ _FLIP_YZ
    M[:3, 3] = -R.T @ t
    return M


def blender_object_matrix(R, t) -> np.ndarray:
    """Model ``matrix_basis`` for a model-to-camera pose when the Blender camera sits at the origin
    with identity rotation (looking down -z, y up).

    R: (3, 3) float, model -> OpenCV camera. t: (3,) float, mm. Returns (4, 4) float64.
    """
    R = check_shape("R", R, (3, 3), np.float64)
    t = check_shape("t", np.reshape(t, -1), (3,), np.float64)
    M = np.eye(4)
    M[:3, :3] = _FLIP_YZ @ R
    M[:3, 3] = _FLIP_YZ @ t
    return M


def pose_from_blender_camera(matrix_world) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`blender_camera_from_pose`: returns (R (3, 3), t (3,) mm)."""
    M = check_shape("matrix_world", matrix_world, (4, 4), np.float64)
    Rb = M[:3, :3]
    R = (Rb @ _FLIP_YZ).T
    t = -R @ M[:3, 3]
    return R, t


def blender_intrinsics(K, width: int, height: int, sensor_width_mm: float = 36.0) -> dict:
    """Blender camera settings that reproduce an OpenCV K exactly.

    Returns a dict with ``lens`` (mm), ``sensor_width`` (mm), ``sensor_fit``
    ('HORIZONTAL'), ``shift_x``, ``shift_y``, ``resolution_x``, ``resolution_y`` and
    ``y_scale`` = fy / fx: square pixels at focal fx, with the scene scaled by
    ``y_scale`` along the camera's y axis. The OpenCV pixel-centre convention is
    taken into account (+0.5 px).
    """
    K = check_intrinsics(K, width, height)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    return {
        "lens": fx * sensor_width_mm / width,
        "sensor_width": sensor_width_mm,
        "sensor_fit": "HORIZONTAL",
        "shift_x": (width / 2.0 - (cx + 0.5)) / width,
        "shift_y": ((cy + 0.5) - height / 2.0) / width,
        "resolution_x": int(width),
        "resolution_y": int(height),
        "y_scale": fy / fx,
    }


def project(points, K, R=None, t=None, min_z: float | None = 0.0) -> np.ndarray:
    """Project points to pixels: the one pinhole projection, ``u = (fx x + s y) / z + cx``, ``v = fy y / z + cy``.

    points: (..., 3) float mm, camera frame; or model frame when ``R`` (3, 3) and ``t`` (3,) mm are
    given (``x_cam = R @ x_model + t``). K: (3, 3) upper triangular with K[2] = (0, 0, 1); its skew
    s = K[0, 1] is honoured (0 for every camera :func:`check_intrinsics` accepts).
    min_z: points at or nearer than this depth (mm) project to NaN (they have no pixel); None: every
    point is divided by its own z, also behind the camera (as the bop_toolkit does).
    Returns (..., 2) float64 pixel coordinates (u = column, v = row), OpenCV convention.
    """
    P = np.asarray(points, np.float64)
    if P.shape[-1:] != (3,):
        raise InputError(f"points: expected shape (..., 3), got {tuple(P.shape)}")
    K = np.asarray(K, np.float64)
    if R is not None:
        P = P @ np.asarray(R, np.float64).T + np.reshape(np.asarray(t, np.float64), 3)
    z = P[..., 2]
    if min_z is not None:
        z = np.where(z > min_z, z, np.nan)
    with np.errstate(divide="ignore", invalid="ignore"):
        x, y = P[..., 0] / z, P[..., 1] / z
        u = K[0, 0] * x + K[0, 2] if K[0, 1] == 0 else K[0, 0] * x + K[0, 1] * y + K[0, 2]
        return np.stack([u, K[1, 1] * y + K[1, 2]], -1)


def backproject(depth, K, offset=(0, 0)) -> np.ndarray:
    """Back-project a planar depth map to camera-frame points.

    depth: (H, W) float, mm, 0 = invalid. offset: (col, row) of depth[0, 0] in the full image.
    Returns (H, W, 3) float64, mm, camera frame; NaN where depth is 0.
    """
    depth = check_shape("depth", depth, (None, None), np.float64)
    K = np.asarray(K, np.float64)
    h, w = depth.shape
    out = np.empty((h, w, 3), np.float64)     # written in place: no meshgrid or stack temporaries
    z = out[..., 2]
    np.copyto(z, depth)
    z[~(depth > 0)] = np.nan
    np.multiply((np.arange(w) + offset[0] - K[0, 2])[None, :], z, out=out[..., 0])
    out[..., 0] /= K[0, 0]
    np.multiply((np.arange(h) + offset[1] - K[1, 2])[:, None], z, out=out[..., 1])
    out[..., 1] /= K[1, 1]
    return out


def rot_z(angle_rad: float) -> np.ndarray:
    """(3, 3) float64 rotation by ``angle_rad`` about +z (counter-clockwise seen from +z): the
    one rotation about an axis the layouts and view sampling use."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# Plausible bounding-box diagonals of a rigid object, per unit.
UNIT_RANGES = {"mm": (20.0, 5000.0), "m": (0.02, 5.0)}


def detect_units(vertices, name: str = "model") -> str:
    """Guess whether vertex coordinates are in millimetres or metres from the extent.

    vertices: (N, 3) float. Returns 'mm' or 'm'. Raises ValueError naming ``name``
    when the bounding-box diagonal fits neither range (then pass the units explicitly).
    """
    v = np.asarray(vertices, np.float64)
    diag = float(np.linalg.norm(v.max(0) - v.min(0)))
    for unit, (lo, hi) in UNIT_RANGES.items():
        if lo <= diag <= hi:
            return unit
    raise InputError(
        f"{name}: bounding-box diagonal {diag:g} fits neither millimetres "
        f"({UNIT_RANGES['mm'][0]:g}-{UNIT_RANGES['mm'][1]:g}) nor metres "
        f"({UNIT_RANGES['m'][0]:g}-{UNIT_RANGES['m'][1]:g}); pass --units mm or --units m")


def unit_scale(units: str) -> float:
    """Factor that converts ``units`` ('mm', 'm', 'cm') to millimetres."""
    scales = {"mm": 1.0, "cm": 10.0, "m": 1000.0}
    if units not in scales:
        raise InputError(f"units must be one of {sorted(scales)}, got {units!r}")
    return scales[units]


def hsv_to_rgb(h, s, v) -> np.ndarray:
    """Colours (n, 3) float64 in [0, 1] from hue h (n,) in turns and saturation, value (n,) or scalars."""
    h = (h % 1.0) * 6.0
    i = np.floor(h).astype(int) % 6
    fr = h - np.floor(h)
    p, q, t = v * (1 - s), v * (1 - s * fr), v * (1 - s * (1 - fr))
    lut = [(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)]
    out = np.zeros((len(h), 3))
    for k, (r, g, b) in enumerate(lut):
        m = i == k
        out[m] = np.stack([np.broadcast_to(r, h.shape)[m], np.broadcast_to(g, h.shape)[m],
                           np.broadcast_to(b, h.shape)[m]], 1)
    return out


def srgb_to_linear(c):
    """sRGB-encoded values in [0, 1] -> linear (IEC 61966-2-1)."""
    c = np.asarray(c, np.float32)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).astype(np.float32)


def linear_to_srgb(c):
    """Linear values -> sRGB-encoded, clipped to [0, 1]."""
    c = np.clip(np.asarray(c, np.float32), 0.0, 1.0)
    return np.where(c <= 0.0031308, c * 12.92, 1.055 * np.power(c, 1 / 2.4) - 0.055).astype(np.float32)
