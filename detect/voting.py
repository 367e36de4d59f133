"""6D votes of scene patches matched to codebook entries (paper, section 3.3), with the vote
corrected for the viewing ray.

Conventions (``gen/conventions.py``): mm, the scene camera's OpenCV frame, ``x_cam = R @ x_model + t``.
A codebook entry holds its patch's 3D centre ``p`` in its view's camera frame, the offset ``o``
from there to the object centroid and the view rotation ``R_v`` (:mod:`codebook.shard`). A scene
patch with 3D centre ``s`` matched to it votes for

* without ray correction (the paper): centroid ``s + o``, rotation ``R_v``;
* with it: centroid ``s + C o``, rotation ``C R_v``, where ``C`` is the smallest rotation taking
  the entry's ray ``p / |p|`` onto the scene patch's ray ``s / |s|``. A view shows its patch along
  that view's ray; a camera turned about its centre by ``C`` sees the same surface along the
  scene's ray with the same local appearance, so the object's pose relative to the scene
  camera is the view's turned by ``C``.

The vote's weight is ``exp(-d / weight_scale)`` for a feature distance ``d`` below ``tau``
(the paper: ``exp(-d)``, tau = 10 on raw CAE-128 features; the codebook's unit features have
distances in [0, 2]).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from gen.conventions import check_shape

from . import checks


class Votes(NamedTuple):
    """V votes; every array has V rows.

    centroids: (V, 3) float64, mm, scene camera frame (the object's centre point, the look-at
    point of its views). rotations: (V, 3, 3) float64, model -> scene camera. weights: (V,)
    float64 > 0. obj_ids: (V,) int32. samples: (V,) int64, the scene sample that cast it.
    entry_ids: (V,) int64, the codebook entry it came from. distances: (V,) float32.
    """
    centroids: np.ndarray
    rotations: np.ndarray
    weights: np.ndarray
    obj_ids: np.ndarray
    samples: np.ndarray
    entry_ids: np.ndarray
    distances: np.ndarray

    def take(self, idx) -> "Votes":
        return Votes(*(a[idx] for a in self))

    def __len__(self) -> int:  # noqa: D105
        return int(len(self.weights))


def ray_rotations(a, b) -> np.ndarray:
    """(N, 3, 3) float64: the smallest rotation taking each unit ray ``a[i]`` onto ``b[i]``
    (Rodrigues about ``a x b``); a, b: (N, 3) float, any length (normalised here)."""
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    a = a / np.linalg.norm(a, axis=1, keepdims=True)
    b = b / np.linalg.norm(b, axis=1, keepdims=True)
    v = np.cross(a, b)
    c = np.einsum("ni,ni->n", a, b)
    vx = np.zeros((len(a), 3, 3))
    vx[:, 0, 1], vx[:, 0, 2], vx[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    vx[:, 1, 0], vx[:, 2, 0], vx[:, 2, 1] = v[:, 2], -v[:, 1], v[:, 0]
    # R = I + [v]x + [v]x^2 / (1 + c); rays within a hemisphere of each other (always so for a camera)
    f = 1.0 / np.maximum(1.0 + c, 1e-9)
    return np.eye(3)[None] + vx + vx @ vx * f[:, None, None]


def cast_votes(points, hits, tau: float, weight_scale: float = 1.0, ray_correction: bool = True) -> Votes:
    """Votes of M scene samples from their k codebook neighbours.

    points: (M, 3) float, mm, scene camera frame (the samples' 3D centres). hits: the
    :class:`codebook.search.Hits` of their features ((M, k) each). Neighbours at distance ``tau``
    or more, or missing (entry id -1), cast no vote.
    """
    from codebook.votes import matrix_from_quat

    checks.check_conf({"tau": tau, "weight_scale": weight_scale})
    s = check_shape("points", points, (None, 3), np.float64)
    M, k = hits.distances.shape
    if M != len(s):
        raise ValueError(f"hits: {M} rows for {len(s)} points")
    keep = (hits.entry_ids >= 0) & (hits.distances < tau)
    qi, ki = np.nonzero(keep)
    d = hits.distances[qi, ki]
    o = hits.offsets[qi, ki].astype(np.float64)
    Rv = matrix_from_quat(hits.quaternions[qi, ki])
    sp = s[qi]
    if ray_correction and len(qi):
        C = ray_rotations(hits.points[qi, ki], sp)
        o = np.einsum("nij,nj->ni", C, o)
        Rv = C @ Rv
    return Votes(sp + o, Rv, np.exp(-d.astype(np.float64) / weight_scale), hits.obj_ids[qi, ki].astype(np.int32),
                 qi.astype(np.int64), hits.entry_ids[qi, ki].astype(np.int64), d.astype(np.float32))
