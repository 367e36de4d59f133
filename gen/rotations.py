"""Rotations: the one check that a matrix is a rotation, the angle between two rotations, the
in-plane turn between two cameras, and rotations from rotation vectors (Rodrigues).

Blender-safe: imports only numpy. Conventions as in :mod:`gen.conventions` (``x_cam = R @ x_model + t``).
"""
from __future__ import annotations

import numpy as np

from .errors import InputError

ROTATION_TOL = 0.02
"""Largest |R R^T - I| entry a rotation read from a file may have (det R > 0 besides). Annotations
keep a few digits: LM-O's ground truth (``scene_gt.json``) reaches 0.0096, so a tighter bound would
refuse real data; a scaled matrix (|R R^T - I| = 3 at a factor 2) or a reflection (det < 0) stays
far outside it."""


def is_rotation(R) -> bool:
    """Whether ``R`` (3, 3) float is a rotation: finite, R R^T within :data:`ROTATION_TOL` of I in
    every entry, det R > 0. Any other shape is not a rotation (False)."""
    R = np.asarray(R, np.float64)
    if R.shape != (3, 3) or not np.isfinite(R).all():
        return False
    return bool(np.abs(R @ R.T - np.eye(3)).max() <= ROTATION_TOL and np.linalg.det(R) > 0)


def angle_deg(Ra, Rb) -> np.ndarray:
    """The angle of the rotation taking ``Ra`` to ``Rb`` (of Ra^T Rb), degrees in [0, 180].

    Ra (..., 3, 3), Rb (..., 3, 3) float, leading dimensions broadcast (``Ra[:, None]`` against
    ``Rb[None]`` gives every pair without making the pairs' matrices). Returns float64 of the
    broadcast leading shape (a 0-d array for two single rotations). Uses trace(Ra^T Rb) = 1 + 2 cos(angle).
    """
    tr = np.einsum("...ij,...ij->...", np.asarray(Ra, np.float64), np.asarray(Rb, np.float64))
    return np.degrees(np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0)))


def inplane_deg(Ra, Rb) -> np.ndarray:
    """The turn about the camera's optical axis (z) that takes camera ``Rb`` to camera ``Ra``
    (model-to-camera rotations, (..., 3, 3)): the angle of ``Ra @ Rb^T`` read as ``Rz``, degrees in
    (-180, 180], shape (...). Exact when the two cameras see the model from one direction (then
    ``Ra = Rz(angle) @ Rb``); otherwise the z-part of the relative turn."""
    M = np.asarray(Ra, np.float64) @ np.swapaxes(np.asarray(Rb, np.float64), -1, -2)
    return np.degrees(np.arctan2(M[..., 1, 0], M[..., 0, 0]))


def rodrigues(rotvec) -> np.ndarray:
    """Rotations of rotation vectors (axis times angle, rad): ``rotvec`` (..., 3) float. Returns
    (..., 3, 3) float64; a vector shorter than 1e-12 gives the identity."""
    w = np.asarray(rotvec, np.float64)
    if w.shape[-1:] != (3,):
        raise InputError(f"rotvec: expected shape (..., 3), got {w.shape}")
    ang = np.sqrt(np.einsum("...i,...i->...", w, w))
    k = w / np.where(ang > 1e-12, ang, 1.0)[..., None]
    kx = np.zeros(w.shape[:-1] + (3, 3))
    kx[..., 0, 1], kx[..., 0, 2], kx[..., 1, 2] = -k[..., 2], k[..., 1], -k[..., 0]
    kx[..., 1, 0], kx[..., 2, 0], kx[..., 2, 1] = k[..., 2], -k[..., 1], k[..., 0]
    s, c = np.sin(ang)[..., None, None], (1.0 - np.cos(ang))[..., None, None]
    out = np.eye(3) + s * kx + c * (kx @ kx)
    out[ang <= 1e-12] = np.eye(3)
    return out
