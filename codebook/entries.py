"""Cutting one object's codebook entries from its rendered views: patches, local votes, features.

This is the work of one build task (:mod:`codebook.build`); it runs the same way in the
driver, in a local worker process or on a Ray worker, and returns plain arrays (the shard
arrays of :mod:`codebook.shard`). Deterministic: the same views, descriptor and thread count
give bit-identical features (fixed chunking and batch size).

Conventions (``gen/conventions.py``): mm; the view's OpenCV camera; ``x_cam = R @ x_model + t``.
Votes point at the object's ``centre`` (model frame, mm): the look-at point of its views
(``views.json`` ``centre``, the bounding-box centre by default).

In-plane angles (``inplane``, degrees): every view patch is also cut turned by each angle ``a``
(:func:`codebook.patches.extract_patches`), the entry the same view would give with its camera
turned by ``a`` about its optical axis: offset, point and rotation all turned by ``Rz(a)``
(:func:`codebook.patches.rz`), pixel and view id those of the source view. A view's entries are
stored angle by angle in the order given, so one view's entries stay contiguous; an entry's angle
is ``Rz(a) = R_entry @ R_view^T``. ``(0,)`` is the plain codebook.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from gen.errors import ConfError, FormatError, InputError

from .patches import extract_patches, foreground_centres, rz
from .votes import quat_from_matrix, view_votes

ENCODE_BATCH = 256      # patches per encoder batch: fixed, so features do not depend on the views' sizes


def read_views(folder) -> dict:
    """A complete views folder's index (``views.json``, validated by
    :func:`gen.formats.viewfile.read_views_index`); FormatError naming the file otherwise."""
    from gen.formats.viewfile import read_views_index

    index = read_views_index(folder)
    path = Path(folder) / "views.json"
    if "centre" not in index:
        raise FormatError(f"{path}: no 'centre' (the look-at point of the views); re-render the views")
    if not index.get("complete"):
        raise FormatError(f"{path}: the render is incomplete (complete = false); finish it with the same "
                          f"'gen render-views' command first")
    return index


def cut_object(views_dir, descriptor, step: int, metric_size_mm: float, feature_dtype: str = "float32",
               log=None, inplane=(0.0,)) -> dict:
    """Entries of one object from its views folder.

    descriptor: a loaded :class:`codebook.descriptors.Descriptor` (unit features are stored).
    step: grid spacing (pixels) of the patch centres on each view's foreground.
    inplane: the in-plane angles (degrees) each patch is cut at (module docstring).
    Returns {'arrays': shard arrays (see :mod:`codebook.shard`), 'centre': (3,) list mm,
    'diameter': float mm (of the prepared ``model.npz`` beside the views, exactly; without one, of
    the object points the patch centres see, a lower bound within a few mm), 'views_used': int,
    'seconds': {'read_cut': s, 'encode': s}}. Raises InputError when no view
    has a foreground patch, FormatError naming an unreadable view file.
    """
    from gen.formats.viewfile import read_view

    views_dir = Path(views_dir)
    index = read_views(views_dir)
    K = np.asarray(index["K"], np.float64)
    centre = np.asarray(index["centre"], np.float64)
    t0 = time.time()
    enc = _Encoder(descriptor)
    cols = {k: [] for k in ("offsets", "quaternions", "points", "view_ids", "pixels", "patch_px")}
    seen = []   # object coordinates (mm) of the patch centres: the diameter when no model is beside the views
    used = 0
    for v in index["views"]:
        f = views_dir / v["file"]
        try:
            r = read_view(f)
        except (OSError, ValueError) as exc:
            raise FormatError(f"{f}: {exc}; re-render the views (gen render-views resumes)") from exc
        R, t = np.asarray(v["R"], np.float64).reshape(3, 3), np.asarray(v["t"], np.float64)
        c = foreground_centres(r["mask"], step)
        if not len(c):
            continue
        vv = view_votes(r["depth"], K, R, t, c, obj_coords=r["xyz"], model_centre=centre)
        if not len(vv.kept):
            continue
        cc = c[vv.kept]
        A = len(inplane)
        p, kept = extract_patches(r["rgb"], r["depth"], K, np.tile(cc, (A, 1)), metric_size_mm,
                                  inplane_deg=np.repeat(np.asarray(inplane, np.float64), len(cc)))
        a_of, kept = kept // len(cc), kept % len(cc)      # the angle of each patch, its centre
        Ra = np.stack([rz(a) for a in inplane])[a_of]      # (M, 3, 3)
        enc.add(p)
        cols["offsets"].append(np.einsum("nij,nj->ni", Ra, vv.offsets[kept]).astype(np.float32))
        cols["quaternions"].append(quat_from_matrix(Ra @ R).astype(np.float32))
        cols["points"].append(np.einsum("nij,nj->ni", Ra, vv.points[kept]).astype(np.float32))
        cols["view_ids"].append(np.full(len(kept), int(v["id"]), np.int32))
        cols["pixels"].append(cc[kept].astype(np.int32))
        cols["patch_px"].append((metric_size_mm * K[0, 0] / vv.points[kept, 2]).astype(np.float32))
        kept = kept[a_of == 0]
        seen.append(r["xyz"][cc[kept, 1], cc[kept, 0]])
        used += 1
    if not used:
        raise InputError(f"{views_dir}: no view has a foreground patch at step {step}; check that the views show "
                         f"the object (gen check-views) or use a smaller step")
    t1 = time.time()
    feats = enc.finish()
    arrays = {k: np.concatenate(v) for k, v in cols.items()}
    arrays["features"] = feats.astype(feature_dtype)
    if log is not None:
        print(f"  {views_dir.name}: {used} views, {len(feats)} entries", file=log, flush=True)
    enc.seconds += time.time() - t1
    return {"arrays": arrays, "centre": centre.tolist(), "diameter": object_diameter(views_dir, np.concatenate(seen)),
            "views_used": used,
            "seconds": {"read_cut": round(t1 - t0 - enc.during, 3), "encode": round(enc.seconds, 3)}}


class _Encoder:
    """Features of a stream of patches, encoded as they come in batches of :data:`ENCODE_BATCH`
    (the same batches, so the same features, as encoding all the patches at once), so that an
    object's patches (16 KB each, gigabytes for a large object) are never all held at once.
    ``seconds``: time spent encoding; ``during``: the part of it spent inside :meth:`add`."""

    def __init__(self, descriptor):
        self.descriptor = descriptor
        self.pending: list[np.ndarray] = []   # patches not yet encoded, fewer than a batch in all
        self.n = 0
        self.out: list[np.ndarray] = []
        self.seconds = self.during = 0.0

    def add(self, patches: np.ndarray) -> None:
        """patches: (M, 4, 32, 32) float32, in stream order."""
        self.pending.append(patches)
        self.n += len(patches)
        if self.n >= ENCODE_BATCH:
            t = time.time()
            self._encode(self.n // ENCODE_BATCH * ENCODE_BATCH)
            dt = time.time() - t
            self.seconds += dt
            self.during += dt

    def finish(self) -> np.ndarray:
        """(N, F) float32 unit features of every patch added, in order."""
        self._encode(self.n)
        F = self.descriptor.feature_dim
        return np.concatenate(self.out) if self.out else np.zeros((0, F), np.float32)

    def _encode(self, m: int) -> None:
        if not m:
            return
        x = np.concatenate(self.pending) if len(self.pending) > 1 else self.pending[0]
        self.out.append(self.descriptor.encode(x[:m], batch_size=ENCODE_BATCH, unit=True))
        self.pending = [x[m:].copy()] if m < len(x) else []   # a copy: not the whole concatenation kept alive
        self.n = len(x) - m


def object_diameter(views_dir: Path, seen: np.ndarray) -> float:
    """mm: the diameter of ``views_dir/model.npz`` (the prepared model the views were rendered
    from) when there is one, else of ``seen`` (n, 3) object points."""
    from gen.formats.bop import diameter

    model = views_dir / "model.npz"
    if model.is_file():
        from gen.viewplan import read_mesh
        return round(float(diameter(read_mesh(model)["vertices"])), 4)
    seen = np.asarray(seen, np.float64)
    return round(float(diameter(seen[np.isfinite(seen).all(1)])), 4)


def check_step(step) -> int:
    """The grid step as a positive int (ConfError otherwise)."""
    if isinstance(step, bool) or not isinstance(step, (int, np.integer)) or step < 1:
        raise ConfError(f"step={step!r}: expected a positive number of pixels between patch centres")
    return int(step)
