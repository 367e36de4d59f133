"""The metric loss of descriptor training: scene patches near the view patches of the same point.

Used by :mod:`codebook.train` when its conf names a ``pairs`` file (``codebook pairs``,
:mod:`codebook.pairs`): each step draws ``pair_batch`` pairs, augments the two patches of a pair
alike (the same flips and colour-channel permutation, so that they still show one surface point),
encodes both, and adds ``metric_weight`` times the metric loss to the reconstruction loss.

Features are compared as the codebook compares them: centred and scaled to unit length
(:meth:`codebook.descriptor_base.Descriptor.normalise`). The centre is the mean raw feature of
the step's reconstruction batch (drawn from the pool, whose mean feature the finished weights
carry), held constant for the gradient.

* ``"infonce"``: for scene feature s_i and view features v_j, the cross-entropy of picking v_i
  among the batch's views with logits s_i . v_j / temperature, and the same from the views'
  side (symmetric InfoNCE).
* ``"triplet"``: max(0, |s_i - v_i| - |s_i - v_n| + margin) with v_n the nearest view feature of
  another pair (in-batch hardest negative), averaged over the batch.

Negatives that are not: a pair j of the same object whose view point lies within
``NEAR_MM`` of pair i's is left out of i's negatives (it shows nearly the same surface).
"""
from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np
import torch

from gen.errors import FormatError, InputError

from .descriptors import PATCH_SHAPE

LOSSES = ("infonce", "triplet")
NEAR_MM = 10.0
COLUMNS = ("scene", "view", "view_xyz", "obj_id")


def check_conf(c: dict) -> None:
    """Refuse metric settings of a train conf out of range: InputError naming key and value."""
    if c["metric_loss"] not in LOSSES:
        raise InputError(f"conf: metric_loss must be one of {list(LOSSES)}, got {c['metric_loss']!r}")
    checks = (("metric_weight", lambda v: v > 0, "> 0 (the factor on the metric loss beside reconstruction)"),
              ("temperature", lambda v: 0 < v <= 10, "in (0, 10] (InfoNCE's logit scale, unit features)"),
              ("margin", lambda v: 0 < v <= 2, "in (0, 2] (the triplet margin between unit features)"))
    for k, ok, want in checks:
        v = c[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not ok(v):
            raise InputError(f"conf: {k} must be {want}, got {v!r}")
    v = c["pair_batch"]
    if isinstance(v, bool) or not isinstance(v, int) or v < 2:
        raise InputError(f"conf: pair_batch must be a whole number >= 2 (in-batch negatives need two pairs), "
                         f"got {v!r}")


def open_pairs(path) -> dict:
    """The pairs file (``codebook pairs``): {column: array} of :data:`COLUMNS`, checked; FormatError
    or InputError naming the file otherwise."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"conf pairs: {p} is not a file; mine one with codebook pairs")
    try:
        z = np.load(p, allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise FormatError(f"conf pairs: {p} is not a readable .npz of pairs ({exc}); mine it again with "
                          f"codebook pairs") from None
    if not isinstance(z, np.lib.npyio.NpzFile):
        raise FormatError(f"conf pairs: {p} holds one array, not the .npz of codebook pairs ({', '.join(COLUMNS)})")
    with z:
        missing = [k for k in COLUMNS if k not in z.files]
        if missing:
            raise FormatError(f"conf pairs: {p} lacks the columns {missing}; expected a pairs file of codebook "
                              f"pairs ({', '.join(COLUMNS)})")
        cols = {k: z[k] for k in COLUMNS}
    n = len(cols["scene"])
    for k in ("scene", "view"):
        a = cols[k]
        if a.shape[1:] != PATCH_SHAPE or a.dtype != np.float32 or len(a) != n:
            raise FormatError(f"conf pairs: {p} column {k!r} is {a.shape} {a.dtype}, expected ({n}, 4, 32, 32) float32")
        if not np.isfinite(a).all() or np.abs(a).max(initial=0) > 1 + 1e-3:
            raise FormatError(f"conf pairs: {p} column {k!r} holds values outside [-1, 1] or NaN; mine it again")
    if cols["view_xyz"].shape != (n, 3) or cols["obj_id"].shape != (n,):
        raise FormatError(f"conf pairs: {p}: view_xyz {cols['view_xyz'].shape} and obj_id {cols['obj_id'].shape} "
                          f"do not match {n} pairs")
    if n < 2:
        raise InputError(f"conf pairs: {p} holds {n} pair(s); the metric loss needs at least 2 (mine more frames)")
    return cols


def file_id(path) -> dict:
    """{"path", "sha256", "pairs"} of a pairs file, for the training record."""
    p = Path(path)
    h = hashlib.sha256()
    with open(p, "rb") as fh:   # in chunks: a pairs file may be hundreds of MB
        for block in iter(lambda: fh.read(1 << 22), b""):
            h.update(block)
    with np.load(p, allow_pickle=False) as z:
        n = int(len(z["obj_id"]))
    return {"path": str(p.resolve()), "sha256": h.hexdigest(), "pairs": n}


def draw_pairs(pairs: dict, rng: np.random.Generator, n: int, augment: bool):
    """(scene (n, 4, 32, 32), view (n, 4, 32, 32), same (n, n) bool: pairs that are not negatives
    of each other), n pairs drawn with replacement; with ``augment`` each pair's two patches get the
    same random flips and colour-channel permutation."""
    idx = rng.integers(0, len(pairs["scene"]), n)
    s, v = pairs["scene"][idx].copy(), pairs["view"][idx].copy()
    if augment:
        fh, fv = rng.random(n) < 0.5, rng.random(n) < 0.5
        perm = np.argsort(rng.random((n, 3)), axis=1)[:, :, None, None]
        for x in (s, v):
            x[fh] = x[fh, :, :, ::-1]
            x[fv] = x[fv, :, ::-1, :]
            x[:, :3] = np.take_along_axis(x[:, :3], perm, axis=1)
    xyz, obj = pairs["view_xyz"][idx], pairs["obj_id"][idx]
    same = (obj[:, None] == obj[None]) & (np.linalg.norm(xyz[:, None] - xyz[None], axis=2) < NEAR_MM)
    return np.ascontiguousarray(s), np.ascontiguousarray(v), same


def unit(z: torch.Tensor, centre: torch.Tensor) -> torch.Tensor:
    """Features centred on ``centre`` and scaled to unit length, as the codebook stores them."""
    z = z - centre
    return z / z.norm(dim=1, keepdim=True).clamp_min(1e-12)


def loss(s: torch.Tensor, v: torch.Tensor, same: torch.Tensor, kind: str, temperature: float,
         margin: float) -> torch.Tensor:
    """The metric loss of unit scene features ``s`` and view features ``v`` (n, F), row i of both a
    pair; ``same`` (n, n) bool marks pairs left out of each other's negatives (diagonal included)."""
    n = len(s)
    eye = torch.eye(n, dtype=torch.bool, device=s.device)
    off = same.to(s.device) & ~eye
    sim = s @ v.T
    if kind == "infonce":
        logits = (sim / temperature).masked_fill(off, float("-inf"))
        target = torch.arange(n, device=s.device)
        return 0.5 * (torch.nn.functional.cross_entropy(logits, target)
                      + torch.nn.functional.cross_entropy(logits.T, target))
    dist = (2.0 - 2.0 * sim).clamp_min(0).add(1e-12).sqrt()          # unit vectors: |a - b|^2 = 2 - 2 a.b
    pos = dist.diagonal()
    neg = dist.masked_fill(off | eye, float("inf")).min(dim=1).values
    ok = torch.isfinite(neg)                                          # a row whose every other pair is "same"
    hinge = torch.relu(pos - neg + margin)
    return torch.where(ok, hinge, torch.zeros_like(hinge)).mean()
