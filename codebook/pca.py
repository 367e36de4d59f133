"""PCA baseline descriptor: project the 4096 patch values onto the top F principal axes.

``fit`` works in float64: below 4096 patches from the Gram matrix of the centred
data; beyond that it accumulates the mean and covariance over batches (so millions of
patches fit in memory) and takes the covariance's eigenvectors with the F
largest eigenvalues. Each axis's sign is fixed (largest-magnitude entry
positive), so a fit is deterministic. Axes beyond the data's rank (zero
variance) are zero vectors. No whitening.
"""
from __future__ import annotations

import numpy as np
import torch

from codebook.ae import PATCH_VALUES
from codebook.descriptor_base import PATCH_SHAPE, Descriptor, as_patches
from gen.errors import DescriptorError


class PCA(Descriptor):
    """PCA-F. Buffers: mean (4096,), components (F, 4096), explained_variance (F,), float32."""

    architecture = "pca"

    def __init__(self, feature_dim: int = 128, patch: dict | None = None):
        super().__init__(feature_dim, patch)
        if self.feature_dim > PATCH_VALUES:
            raise DescriptorError(f"feature_dim must be <= {PATCH_VALUES} for PCA, got {feature_dim}")
        self.register_buffer("mean", torch.zeros(PATCH_VALUES))
        self.register_buffer("components", torch.zeros(self.feature_dim, PATCH_VALUES))
        self.register_buffer("explained_variance", torch.zeros(self.feature_dim))

    def config(self) -> dict:
        return {"feature_dim": self.feature_dim}

    def fit(self, patches, batch_size: int = 8192, method: str = "auto") -> "PCA":
        """patches: (N, 4, 32, 32) float32, N > F. batch_size: rows per covariance update.

        method: 'gram' (n x n Gram matrix, for N < 4096), 'covariance' (4096 x 4096,
        for any N) or 'auto'. Returns self, fitted (on the patches as it reads them: colour weighted).
        """
        x = self.weigh_colour(as_patches("patches", patches, in_range=False))  # any finite data can be fitted
        n = len(x)
        if n <= self.feature_dim:
            raise DescriptorError(f"patches: PCA-{self.feature_dim} needs more than {self.feature_dim} "
                             f"patches, got {n}")
        if method not in ("auto", "gram", "covariance"):
            raise DescriptorError(f"method must be 'auto', 'gram' or 'covariance', got {method!r}")
        if method == "gram" or (method == "auto" and n < PATCH_VALUES):
            # Few patches: eigenvectors of the n x n Gram matrix of the centred data.
            b = x.reshape(n, PATCH_VALUES).astype(np.float64)
            mean = b.mean(axis=0)
            b -= mean
            w, u = np.linalg.eigh(b @ b.T)
            w, u = w[::-1][: self.feature_dim], u[:, ::-1][:, : self.feature_dim]
            ok = w > max(float(w[0]), 0.0) * 1e-12
            comps = np.zeros((self.feature_dim, PATCH_VALUES))
            comps[ok] = (b.T @ u[:, ok] / np.sqrt(w[ok])).T
            evals = np.where(ok, w, 0.0) / (n - 1)
        else:
            from scipy.linalg import eigh
            s = np.zeros(PATCH_VALUES)
            ss = np.zeros((PATCH_VALUES, PATCH_VALUES))
            for i in range(0, n, int(batch_size)):
                b = x[i:i + int(batch_size)].reshape(-1, PATCH_VALUES).astype(np.float64)
                s += b.sum(axis=0)
                ss += b.T @ b
            mean = s / n
            cov = (ss - n * np.outer(mean, mean)) / (n - 1)
            w, v = eigh(cov, subset_by_index=[PATCH_VALUES - self.feature_dim, PATCH_VALUES - 1])
            comps, evals = v[:, ::-1].T.copy(), w[::-1]
        signs = np.sign(comps[np.arange(len(comps)), np.argmax(np.abs(comps), axis=1)])
        comps *= np.where(signs == 0, 1.0, signs)[:, None]
        self.mean.copy_(torch.from_numpy(mean.astype(np.float32)))
        self.components.copy_(torch.from_numpy(comps.astype(np.float32)))
        self.explained_variance.copy_(torch.from_numpy(np.maximum(evals, 0).astype(np.float32)))
        return self

    def features(self, x: torch.Tensor) -> torch.Tensor:
        return (x.reshape(len(x), PATCH_VALUES) - self.mean) @ self.components.T

    def decode_features(self, z: torch.Tensor) -> torch.Tensor:
        return (z @ self.components + self.mean).view((len(z),) + PATCH_SHAPE)

    def encoder_macs(self) -> int:
        return PATCH_VALUES * self.feature_dim
