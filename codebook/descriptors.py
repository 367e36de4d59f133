"""Patch descriptors: one interface for the CAE, the AE and PCA, and their weights files.

The interface (encode, decode, reconstruct and the torch path for training) is
:class:`codebook.descriptor_base.Descriptor`'s; this module is the registry of architectures
(:func:`make_descriptor`) and their weights files.

Weights files are safetensors (never pickles). The safetensors metadata holds
(all values are strings): ``format`` = "patchvote-descriptor", ``format_version``,
``architecture``, ``feature_dim``, ``config`` (JSON constructor arguments, e.g.
layer widths), ``patch`` (JSON patch parameters: metric size, 32, channels,
normalisation), ``training`` (free text or JSON describing the training data),
``torch_version``, and optionally ``feature_mean`` (JSON list of F floats: the mean feature
over the training pool, used by ``encode(..., unit=True)``).
"""
from __future__ import annotations

import json
from importlib import resources
from pathlib import Path

import numpy as np
import torch

from codebook.ae import AE
from codebook.cae import CAE
from codebook.descriptor_base import PATCH_SHAPE, RANGE_TOLERANCE, Descriptor, as_patches, count_macs
from codebook.patches import PATCH_SIZE
from codebook.pca import PCA
from gen.conventions import check_shape
from gen.errors import DescriptorError, FormatError
from gen.formats.fileio import atomic_path, sha256_file

# the interface (codebook.descriptor_base) is re-exported: users import it from here
__all__ = ["PATCH_SHAPE", "RANGE_TOLERANCE", "Descriptor", "as_patches", "count_macs", "FORMAT", "FORMAT_VERSION",
           "FEATURE_DIMS", "DEFAULT_WEIGHTS", "architectures", "make_descriptor", "save_descriptor",
           "save_safetensors_atomic", "read_descriptor_metadata", "load_descriptor", "descriptor_record", "describe"]

FORMAT = "patchvote-descriptor"
FORMAT_VERSION = 1
FEATURE_DIMS = (32, 64, 128, 256)  # the paper's choices; others are allowed


def architectures() -> dict:
    """Name -> Descriptor subclass for every known architecture."""
    return {c.architecture: c for c in (CAE, AE, PCA)}


def make_descriptor(architecture: str, feature_dim: int = 128, **config) -> Descriptor:
    """A fresh (randomly initialised / unfitted) descriptor, e.g. make_descriptor('cae', 128)."""
    archs = architectures()
    if architecture not in archs:
        raise DescriptorError(f"unknown architecture {architecture!r}; known: {sorted(archs)}")
    return archs[architecture](feature_dim=feature_dim, **config)


def save_descriptor(model: Descriptor, path, training="") -> Path:
    """Write ``model``'s weights and metadata to a safetensors file, atomically.

    training: free text or a JSON-able dict describing the training data and run.
    Returns the path written.
    """
    path = Path(path)
    tensors = {k: v.detach().cpu().contiguous().clone() for k, v in model.state_dict().items()}
    meta = {
        "format": FORMAT,
        "format_version": str(FORMAT_VERSION),
        "architecture": model.architecture,
        "feature_dim": str(model.feature_dim),
        "config": json.dumps(model.config(), sort_keys=True),
        "patch": json.dumps(model.patch, sort_keys=True),
        "training": training if isinstance(training, str) else json.dumps(training, sort_keys=True),
        "torch_version": torch.__version__,
    }
    if model.feature_mean is not None:
        mean = check_shape("feature_mean", model.feature_mean, (model.feature_dim,), np.float32)
        if not np.isfinite(mean).all():
            raise DescriptorError(f"{path}: model.feature_mean holds non-finite values; not writing it")
        meta["feature_mean"] = json.dumps([float(v) for v in mean])
    path.parent.mkdir(parents=True, exist_ok=True)
    save_safetensors_atomic(tensors, path, meta)
    return path


def save_safetensors_atomic(tensors: dict, path: Path, meta: dict) -> None:
    """Write ``tensors`` with string ``meta`` to ``path`` atomically (:func:`gen.formats.fileio.atomic_path`)."""
    from safetensors.torch import save_file
    with atomic_path(path) as tmp:
        save_file(tensors, tmp, metadata=meta)


def read_descriptor_metadata(path) -> dict:
    """The metadata of a descriptor weights file, with ``config``/``patch`` parsed from JSON.

    Raises ValueError when the file is not a (complete) safetensors file written by
    :func:`save_descriptor`.
    """
    meta, _ = _open(Path(path), read_tensors=False)
    return meta


def _open(path: Path, read_tensors: bool):
    from safetensors import safe_open
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such weights file")
    size = path.stat().st_size
    with open(path, "rb") as fh:
        head = fh.read(9)
    n = int.from_bytes(head[:8], "little") if len(head) >= 8 else -1
    if not (len(head) == 9 and head[8:9] == b"{" and 8 + n <= size):
        if len(head) == 9 and head[8:9] == b"{":
            raise DescriptorError(f"{path}: truncated safetensors file (header of {n} bytes, file of "
                             f"{size} bytes)")
        if head[:2] == b"PK" or head[:1] == b"\x80":
            raise DescriptorError(f"{path}: looks like a torch pickle / zip checkpoint; patchvote loads "
                             f"safetensors only (never pickles)")
        raise DescriptorError(f"{path}: not a safetensors file (no safetensors header, {size} bytes)")
    try:
        with safe_open(str(path), framework="pt") as f:
            raw = f.metadata() or {}
            tensors = {k: f.get_tensor(k) for k in f.keys()} if read_tensors else None
    except Exception as e:  # SafetensorError and friends: bad header, truncated data
        raise DescriptorError(f"{path}: not a readable safetensors file (truncated or corrupt?): {e}") from e
    if raw.get("format") != FORMAT:
        raise DescriptorError(f"{path}: not a patchvote descriptor file (metadata 'format' is "
                         f"{raw.get('format')!r}, expected {FORMAT!r})")
    try:
        version = int(raw["format_version"])
        meta = dict(raw, format_version=version, feature_dim=int(raw["feature_dim"]),
                    config=json.loads(raw["config"]), patch=json.loads(raw["patch"]))
        meta["architecture"] = raw["architecture"]
    except (KeyError, ValueError) as e:
        raise DescriptorError(f"{path}: descriptor metadata is incomplete or malformed: {e!r}") from e
    if version > FORMAT_VERSION:
        raise DescriptorError(f"{path}: format_version {version} is newer than this patchvote "
                         f"understands ({FORMAT_VERSION}); upgrade patchvote")
    return meta, tensors


# The descriptor used when none is given: the unseen-object CAE-128, trained on synthetic scenes
# without any of the eight LM-O objects and then fine-tuned with a metric loss on pairs of scene and
# view patches of those same other objects (scripts/make_unseen_training_data.sh and
# scripts/train_unseen_descriptor.sh, see docs/descriptors.md; the pairs' objects painted one flat
# colour each), as package data of codebook. Beside it: cae128_unseen_metric.safetensors, the same
# fine-tune with the objects painted in coloured regions (the default of the morning of 2026-12-25),
# cae128_unseen.safetensors, the same before the fine-tune (the default until 2026-12-25), and
# cae128.safetensors (scripts/train_descriptors.sh, trained with the LM-O meshes in its scenes; the
# default until 2026-12-24). A codebook built with any of them records its path and keeps it.
DEFAULT_WEIGHTS = resources.files("codebook") / "weights" / "cae128_unseen_metric_flat.safetensors"


def load_descriptor(path=None, architecture: str | None = None, feature_dim: int | None = None,
                    patch_size: int = PATCH_SIZE, metric_size_mm: float | None = None) -> Descriptor:
    """Load a descriptor saved by :func:`save_descriptor` (safetensors only).

    path: a weights file, or None for the shipped default, the unseen-object CAE-128 (:data:`DEFAULT_WEIGHTS`).

    architecture / feature_dim / metric_size_mm: when given, the file must match
    (ValueError otherwise); patch_size must always match the file's patch size.
    Raises ValueError naming the problem for a truncated, foreign or mismatched
    file (missing / unexpected keys, wrong shapes or dtypes).
    Returns the model in eval mode; its features are bit-identical to the saved model's.
    """
    if path is None:
        if not DEFAULT_WEIGHTS.is_file():
            raise FileNotFoundError(f"the default descriptor weights {DEFAULT_WEIGHTS} are missing from this "
                                    f"patchvote: in a checkout, train them with scripts/train_unseen_descriptor.sh "
                                    f"(INSTALL=1); "
                                    f"an installed copy lacks its package data, reinstall it; or pass a weights file")
        with resources.as_file(DEFAULT_WEIGHTS) as p:  # a real file even from a zipped install
            return load_descriptor(p, architecture=architecture, feature_dim=feature_dim, patch_size=patch_size,
                                   metric_size_mm=metric_size_mm)
    path = Path(path)
    meta, tensors = _open(path, read_tensors=True)
    arch, fdim, patch = meta["architecture"], meta["feature_dim"], meta["patch"]
    if architecture is not None and arch != architecture:
        raise DescriptorError(f"{path}: holds architecture {arch!r}, expected {architecture!r}")
    if feature_dim is not None and fdim != int(feature_dim):
        raise DescriptorError(f"{path}: holds feature dimension F={fdim}, expected F={feature_dim}")
    if int(patch.get("size", -1)) != int(patch_size):
        raise DescriptorError(f"{path}: trained on {patch.get('size')}x{patch.get('size')} patches, "
                         f"expected {patch_size}x{patch_size}")
    if metric_size_mm is not None and float(patch.get("metric_size_mm", -1)) != float(metric_size_mm):
        raise DescriptorError(f"{path}: trained on {patch.get('metric_size_mm')} mm patches, "
                         f"expected {metric_size_mm} mm")
    config = dict(meta["config"])
    if int(config.get("feature_dim", fdim)) != fdim:
        raise DescriptorError(f"{path}: metadata feature_dim {fdim} disagrees with config {config}")
    config["feature_dim"] = fdim
    try:
        model = make_descriptor(arch, patch=patch, **config)
    except (TypeError, ValueError) as e:
        raise DescriptorError(f"{path}: config {config} does not fit architecture {arch!r}: {e}") from e
    want = model.state_dict()
    missing = sorted(set(want) - set(tensors))
    unexpected = sorted(set(tensors) - set(want))
    if missing or unexpected:
        raise DescriptorError(f"{path}: weights do not match {arch} (F={fdim}, config {config}): "
                         f"missing {missing}, unexpected {unexpected}")
    for k, v in want.items():
        if tuple(tensors[k].shape) != tuple(v.shape) or tensors[k].dtype != v.dtype:
            raise DescriptorError(f"{path}: tensor {k!r} is {tuple(tensors[k].shape)} {tensors[k].dtype}, "
                             f"{arch} expects {tuple(v.shape)} {v.dtype}")
    for k, v in tensors.items():
        if v.is_floating_point() and not bool(torch.isfinite(v).all()):
            n = int((~torch.isfinite(v)).sum())
            raise DescriptorError(f"{path}: tensor {k!r} holds {n} NaN or infinite values of {v.numel()}; the "
                                  f"weights are broken (a diverged training run?): train again or use other weights")
    model.load_state_dict(tensors, strict=True)
    if "feature_mean" in meta:
        try:
            mean = np.asarray(json.loads(meta["feature_mean"]), np.float32)
        except (ValueError, TypeError) as e:
            raise DescriptorError(f"{path}: metadata feature_mean is not a JSON list of numbers: {e}") from e
        if mean.shape != (fdim,) or not np.isfinite(mean).all():
            raise DescriptorError(f"{path}: metadata feature_mean must hold {fdim} finite numbers, "
                             f"got shape {mean.shape}" + ("" if np.isfinite(mean).all() else " with non-finite values"))
        model.feature_mean = mean
    return model.eval()


def descriptor_record(weights) -> dict:
    """The codebook manifest's descriptor record of a weights file (None: the shipped default):
    :func:`describe` of it, after checking that it carries the feature mean unit features need."""
    path = Path(weights) if weights else DEFAULT_WEIGHTS
    model = load_descriptor(path)
    if model.feature_mean is None:
        raise FormatError(f"{path}: the weights carry no feature mean, so their unit features are undefined; "
                          f"re-finish the training run (codebook train) to add it")
    return describe(model, path)


def describe(model: Descriptor, path) -> dict:
    """The descriptor record (codebook manifest keys: architecture, feature_dim, patch, features,
    sha256, weights) of a loaded descriptor ``model`` read from ``path``."""
    return {"architecture": model.architecture, "feature_dim": int(model.feature_dim), "patch": model.patch,
            "features": "unit", "sha256": sha256_file(path), "weights": str(Path(path).resolve())}
