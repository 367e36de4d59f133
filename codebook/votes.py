"""Local votes of codebook patches and global votes of scene patches (paper, section 3.3).

A codebook entry stores, besides its feature, a *local vote*: the offset from the
patch's 3D centre to the object centroid and the rotation of the object in that
view. Both are expressed in the camera frame of the rendered view:

* ``offset = c - p`` with ``p`` the back-projected centre pixel (mm, camera frame)
  and ``c = R @ model_centre + t`` the object centroid in the camera (``t`` when
  the model centre is the model origin);
* ``rotation = R`` (model -> view camera), stored as a unit quaternion
  ``(w, x, y, z)`` with ``w >= 0``.

At test time a scene patch with 3D centre ``s`` matched to an entry votes for the
centroid ``s + offset`` and the rotation ``R`` (the paper's
``v(s, y) = (t + s, alpha, beta, gamma)``).

Assumption (as in the paper): the scene patch sees the object from the same
viewing direction as the codebook view did, i.e. the object's rotation relative
to the *scene* camera equals the view's ``R``. The offset is not rotated at test
time; an object seen off the optical axis is seen along a slightly different
ray, which shifts the vote by roughly |offset| times the angle between the rays
and is left to mean shift and the pose refinement to absorb.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from codebook.patches import centre_points
from gen.conventions import check_shape
from gen.errors import InputError
from gen.rotations import ROTATION_TOL, is_rotation


class ViewVotes(NamedTuple):
    """Local votes of one rendered view's patches (M = kept centres).

    kept: (M,) int64 indices into the centres passed in.
    points: (M, 3) float64, mm, camera frame: patch 3D centres.
    offsets: (M, 3) float64, mm, camera frame: centroid - point.
    quaternions: (M, 4) float64, unit (w, x, y, z), w >= 0: the view rotation R.
    """
    kept: np.ndarray
    points: np.ndarray
    offsets: np.ndarray
    quaternions: np.ndarray


def quat_from_matrix(R) -> np.ndarray:
    """Rotation matrices -> unit quaternions. R: (..., 3, 3). Returns (..., 4) float64 (w, x, y, z), w >= 0."""
    R = np.asarray(R, np.float64)
    if R.shape[-2:] != (3, 3):
        raise InputError(f"R: expected shape (..., 3, 3), got {R.shape}")
    m = R.reshape(-1, 3, 3)
    tr = np.trace(m, axis1=1, axis2=2)
    # Four candidate forms (Shepperd); take the best conditioned one per matrix.
    cand = np.stack([tr, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=1)
    k = np.argmax(cand, axis=1)
    q = np.empty((len(m), 4))
    for i, (a, b, c) in enumerate(((0, 1, 2), (1, 2, 0), (2, 0, 1))):
        sel = k == i + 1
        r = m[sel]
        s = 2.0 * np.sqrt(np.maximum(1.0 + r[:, a, a] - r[:, b, b] - r[:, c, c], 1e-300))
        q[sel, 0] = (r[:, c, b] - r[:, b, c]) / s
        q[sel, 1 + a] = 0.25 * s
        q[sel, 1 + b] = (r[:, b, a] + r[:, a, b]) / s
        q[sel, 1 + c] = (r[:, c, a] + r[:, a, c]) / s
    sel = k == 0
    r = m[sel]
    s = 2.0 * np.sqrt(np.maximum(1.0 + tr[sel], 1e-300))
    q[sel, 0] = 0.25 * s
    q[sel, 1] = (r[:, 2, 1] - r[:, 1, 2]) / s
    q[sel, 2] = (r[:, 0, 2] - r[:, 2, 0]) / s
    q[sel, 3] = (r[:, 1, 0] - r[:, 0, 1]) / s
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    return q.reshape(R.shape[:-2] + (4,))


def matrix_from_quat(q) -> np.ndarray:
    """Unit quaternions (..., 4) (w, x, y, z) -> rotation matrices (..., 3, 3) float64."""
    q = np.asarray(q, np.float64)
    if q.shape[-1] != 4:
        raise InputError(f"q: expected shape (..., 4), got {q.shape}")
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    R = np.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1)
    return R.reshape(q.shape[:-1] + (3, 3))


def view_votes(depth, K, R, t, centres, obj_coords=None, model_centre=None,
               tol_mm: float = 2.0) -> ViewVotes:
    """Local votes of a rendered view's patches.

    depth: (H, W) float32, mm; 0 = invalid. K: (3, 3). R: (3, 3) model -> camera.
    t: (3,) mm. centres: (N, 2) pixel coordinates (u = column, v = row).
    obj_coords: optional (H, W, 3) float32, mm, model frame, NaN where absent:
    centres without coordinates are skipped, and the coordinates must agree with
    depth and pose (median |R X + t - p| <= tol_mm, else ValueError: wrong pose
    convention or units). model_centre: optional (3,) mm, model frame; default
    the model origin (centroid = t).
    Returns ViewVotes (see there); centres with no depth are skipped.
    """
    R = check_shape("R", R, (3, 3), np.float64)
    t = check_shape("t", np.reshape(np.asarray(t, np.float64), -1), (3,), np.float64)
    if not is_rotation(R):
        raise InputError(f"R: not a rotation matrix (|R R^T - I| > {ROTATION_TOL} or det <= 0)")
    points, kept = centre_points(depth, K, centres)
    if obj_coords is not None:
        d = np.asarray(depth)
        X = check_shape("obj_coords", obj_coords, (d.shape[0], d.shape[1], 3), np.float64)
        c = np.asarray(centres, np.float64)[kept]
        Xc = X[np.rint(c[:, 1]).astype(np.int64), np.rint(c[:, 0]).astype(np.int64)]
        has = np.isfinite(Xc).all(axis=1)
        kept, points, Xc = kept[has], points[has], Xc[has]
        if len(kept):
            err = float(np.median(np.linalg.norm(Xc @ R.T + t - points, axis=1)))
            if err > tol_mm:
                raise InputError(
                    f"obj_coords disagree with depth and pose by {err:.3g} mm (median); expected "
                    f"x_cam = R @ x_model + t with depth, t and coordinates in mm")
    centre = t if model_centre is None else R @ check_shape(
        "model_centre", np.reshape(model_centre, -1), (3,), np.float64) + t
    offsets = centre[None, :] - points
    quats = np.repeat(quat_from_matrix(R)[None, :], len(kept), axis=0)
    return ViewVotes(kept, points, offsets, quats)


def global_votes(points, offsets, quaternions) -> tuple[np.ndarray, np.ndarray]:
    """Global votes of scene patches matched to codebook entries: centroid = s + offset.

    points: (N, 3) float, mm, scene camera frame (patch 3D centres s).
    offsets: (N, 3) or (N, k, 3) float, mm: local votes of the matched entries
    (k neighbours per scene patch). quaternions: (N, 4) or (N, k, 4) (w, x, y, z).
    Returns (centroids (N, 3) or (N, k, 3) float64 mm, quaternions float64 of the
    same leading shape): the rotation vote is the entry's view rotation unchanged
    (same-viewing-direction assumption, see the module docstring).
    """
    s = check_shape("points", points, (None, 3), np.float64)
    o = np.asarray(offsets, np.float64)
    q = np.asarray(quaternions, np.float64)
    if o.ndim == 2:
        o = check_shape("offsets", o, (len(s), 3))
        q = check_shape("quaternions", q, (len(s), 4))
        return s + o, q
    o = check_shape("offsets", o, (len(s), None, 3))
    q = check_shape("quaternions", q, (len(s), o.shape[1], 4))
    return s[:, None, :] + o, q
