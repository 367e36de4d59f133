"""The descriptor interface: the :class:`Descriptor` base class that the CAE, the AE and PCA
subclass, the patch checks at its boundary, and the MAC counter.

Interface (every model is a ``torch.nn.Module`` subclass of :class:`Descriptor`):

* ``encode(patches) -> features``: numpy (or torch) (N, 4, 32, 32) float32 in,
  numpy (N, F) float32 out; batched, no autograd.
* ``decode(features) -> patches`` and ``reconstruct(patches) -> patches``: numpy
  (N, 4, 32, 32) float32 out (for the reconstruction benchmark).
* ``features(x)`` / ``decode_features(z)`` / ``forward(x)``: the differentiable
  torch path (forward = reconstruction), for training.

The architectures (``codebook.cae``, ``codebook.ae``, ``codebook.pca``) import this module;
:mod:`codebook.descriptors` imports them (the registry and the weights files), so neither
imports the other back.
"""
from __future__ import annotations

import numpy as np
import torch
from torch import nn

from codebook.patches import PATCH_SIZE, patch_params
from gen.conventions import check_shape
from gen.errors import DescriptorError, InputError

PATCH_SHAPE = (4, PATCH_SIZE, PATCH_SIZE)


class Descriptor(nn.Module):
    """Base class: an encoder (N, 4, 32, 32) -> (N, F) and a decoder back.

    Subclasses set ``architecture``, implement ``features``, ``decode_features``
    and ``config`` (constructor keyword arguments, JSON-able, including
    ``feature_dim``).
    """

    architecture = ""

    def __init__(self, feature_dim: int, patch: dict | None = None):
        super().__init__()
        if int(feature_dim) < 1:
            raise DescriptorError(f"feature_dim must be >= 1, got {feature_dim}")
        self.feature_dim = int(feature_dim)
        self.patch = dict(patch) if patch is not None else patch_params()
        # (F,) float32 mean of the features over the training pool (set by codebook.train), or None
        self.feature_mean: np.ndarray | None = None
        if int(self.patch.get("size", -1)) != PATCH_SIZE:
            raise DescriptorError(f"patch size must be {PATCH_SIZE}, got {self.patch.get('size')}")
        # the colour channels are multiplied by this before the network reads them (1 = as cut)
        self.colour_weight = check_colour_weight(self.patch.get("colour_weight", 1.0), "patch colour_weight")

    def weigh_colour(self, x):
        """(N, 4, 32, 32) float32 patches (numpy or torch) as the network reads them: the colour
        channels times :attr:`colour_weight` (a copy; the input itself when the weight is 1).
        A weight below 1 lowers colour's share of the feature distance against depth's: measured,
        shading and white-balance differences between rendered views and real frames otherwise
        outweigh the surface shape (benchmarks/report/real_rgb.md)."""
        if self.colour_weight == 1.0:
            return x
        y = x.clone() if isinstance(x, torch.Tensor) else np.array(x, np.float32, copy=True)
        y[:, :3] *= self.colour_weight
        return y

    # -- torch path -----------------------------------------------------------------
    def features(self, x: torch.Tensor) -> torch.Tensor:
        """x: (N, 4, 32, 32) float32 tensor in [-1, 1]. Returns (N, F) float32 tensor."""
        raise NotImplementedError

    def decode_features(self, z: torch.Tensor) -> torch.Tensor:
        """z: (N, F) float32 tensor. Returns (N, 4, 32, 32) float32 tensor."""
        raise NotImplementedError

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Reconstruction: (N, 4, 32, 32) -> (N, 4, 32, 32), float32 tensors."""
        return self.decode_features(self.features(x))

    def config(self) -> dict:
        """Constructor keyword arguments (JSON-able), including feature_dim."""
        raise NotImplementedError

    def encoder_macs(self) -> int:
        """Multiply-accumulates of the encoder for one patch."""
        return count_macs(self.features, PATCH_SHAPE)

    # -- numpy path -----------------------------------------------------------------
    def encode(self, patches, batch_size: int = 256, unit: bool = False) -> np.ndarray:
        """patches: (N, 4, 32, 32) float32 (numpy or torch), values in [-1, 1].

        Returns (N, F) float32 numpy: the raw features (the paper's), or with ``unit`` those
        passed through :meth:`normalise`. Deterministic for a given batch_size and thread count.
        """
        x = as_patches("patches", patches)
        z = self._batched(self._weighted(self.features), x, (self.feature_dim,), batch_size)
        return self.normalise(z) if unit else z

    def normalise(self, features) -> np.ndarray:
        """features: (N, F) float32 raw features. Returns (N, F) float32: centred on
        ``feature_mean`` (the training pool's mean feature; zero when the weights carry none) and
        scaled to unit length, so that L2 distances are cosine distances in [0, 2]."""
        z = check_shape("features", features, (None, self.feature_dim), np.float32)
        if self.feature_mean is not None:
            z = z - self.feature_mean
        n = np.linalg.norm(z, axis=1, keepdims=True)
        return (z / np.maximum(n, 1e-12)).astype(np.float32)

    def decode(self, features, batch_size: int = 512) -> np.ndarray:
        """features: (N, F) float32. Returns (N, 4, 32, 32) float32 numpy, in patch units (the
        colour weight undone)."""
        if isinstance(features, torch.Tensor):
            features = features.detach().cpu().numpy()
        z = check_shape("features", features, (None, self.feature_dim), np.float32)
        return self._unweigh(self._batched(self.decode_features, z, PATCH_SHAPE, batch_size))

    def reconstruct(self, patches, batch_size: int = 512) -> np.ndarray:
        """patches: (N, 4, 32, 32) float32. Returns their reconstructions, same shape, float32 numpy,
        in the patches' own units (the colour weight undone)."""
        x = as_patches("patches", patches)
        return self._unweigh(self._batched(self._weighted(self.forward), x, PATCH_SHAPE, batch_size))

    def _weighted(self, fn):
        """fn, reading its (B, 4, 32, 32) torch batch with the colour weighted (batch by batch: no
        copy of the whole input)."""
        return fn if self.colour_weight == 1.0 else (lambda xb: fn(self.weigh_colour(xb)))

    def _unweigh(self, y: np.ndarray) -> np.ndarray:
        """Decoded (N, 4, 32, 32) patches back in patch units (the colour weight undone, in place)."""
        if self.colour_weight != 1.0:
            y[:, :3] /= self.colour_weight
        return y

    def _batched(self, fn, x: np.ndarray, out_shape: tuple, batch_size: int) -> np.ndarray:
        if int(batch_size) < 1:
            raise DescriptorError(f"batch_size must be >= 1, got {batch_size}")
        out = np.empty((len(x),) + tuple(out_shape), np.float32)
        p = next(self.parameters(), None)
        dev = p.device if p is not None else torch.device("cpu")   # the module's device (a GPU after .to('cuda'))
        with torch.inference_mode():
            for i in range(0, len(x), int(batch_size)):
                xb = torch.from_numpy(np.ascontiguousarray(x[i:i + int(batch_size)])).to(dev)
                out[i:i + len(xb)] = fn(xb).float().cpu().numpy()
        return out


def check_colour_weight(w, name: str, error=DescriptorError) -> float:
    """``w`` as a float in (0, 1] (the factor on a patch's colour channels), else ``error`` naming
    ``name`` and the value."""
    if not isinstance(w, (int, float)) or not 0.0 < float(w) <= 1.0:
        raise error(f"{name} must be a number in (0, 1] (1 = colour as cut), got {w!r}")
    return float(w)


RANGE_TOLERANCE = 1e-3  # patches may overshoot [-1, 1] by this much (resampling round-off)


def as_patches(name: str, patches, in_range: bool = True) -> np.ndarray:
    """(N, 4, 32, 32) float32 numpy of finite values, in [-1, 1] (within :data:`RANGE_TOLERANCE`)
    unless ``in_range`` is False, else InputError saying how many patches are off and the range found."""
    if isinstance(patches, torch.Tensor):
        patches = patches.detach().cpu().numpy()
    x = check_shape(name, patches, (None,) + PATCH_SHAPE, np.float32)
    if len(x) == 0:
        return x
    # the common case in two passes that allocate nothing (min and max are NaN where any value is);
    # the count of what is off only when something is
    lo, hi = float(x.min()), float(x.max())
    if (lo >= -1 - RANGE_TOLERANCE and hi <= 1 + RANGE_TOLERANCE) if in_range else (np.isfinite(lo) and np.isfinite(hi)):
        return x
    fin = np.isfinite(x)
    off = ~fin
    if in_range:
        off = off | (np.abs(np.where(fin, x, 0)) > 1 + RANGE_TOLERANCE)
    off = off.any(axis=(1, 2, 3))
    if off.any():
        lo, hi = (float(f(x[fin])) if fin.any() else float("nan") for f in (np.min, np.max))
        n_out = int((fin & (np.abs(np.where(fin, x, 0)) > 1 + RANGE_TOLERANCE)).sum()) if in_range else 0
        raise InputError(f"{name}: {int(off.sum())} of {len(x)} patches are not finite values in "
                         f"{'[-1, 1]' if in_range else 'range'} ({int((~fin).sum())} values NaN or infinite, "
                         f"{n_out} outside [-1, 1]; finite range found [{lo:.4g}, {hi:.4g}]); cut patches with "
                         f"codebook.patches.extract_patches, which normalises them to [-1, 1]")
    return x


def count_macs(fn, input_shape: tuple) -> int:
    """Multiply-accumulates per sample of the Conv2d / ConvTranspose2d / Linear layers
    that ``fn`` (a module or a bound method of one) runs on a (1, *input_shape) input."""
    owner = fn if isinstance(fn, nn.Module) else fn.__self__
    total = [0]

    def hook(mod, inp, out):
        if isinstance(mod, nn.Conv2d):
            k = mod.kernel_size[0] * mod.kernel_size[1] * mod.in_channels // mod.groups
            total[0] += out.numel() * k
        elif isinstance(mod, nn.ConvTranspose2d):
            k = mod.kernel_size[0] * mod.kernel_size[1] * mod.out_channels // mod.groups
            total[0] += inp[0].numel() * k
        elif isinstance(mod, nn.Linear):
            total[0] += out.numel() * mod.in_features

    handles = [m.register_forward_hook(hook) for m in owner.modules()
               if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d, nn.Linear))]
    try:
        with torch.inference_mode():
            fn(torch.zeros((1,) + tuple(input_shape)))
    finally:
        for h in handles:
            h.remove()
    return int(total[0])
