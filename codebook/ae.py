"""Fully connected autoencoder baseline (paper, section 3.2 and Fig. 3, top).

Encoder: 4096 -> hidden -> F, tanh after each layer (the feature is the tanh
output, in [-1, 1]). Decoder: F -> hidden -> 4096, tanh after each layer
(patches are in [-1, 1]). The paper does not give the hidden width; default 1024.
"""
from __future__ import annotations

import torch
from torch import nn

from codebook.descriptor_base import PATCH_SHAPE, Descriptor
from gen.errors import DescriptorError

PATCH_VALUES = PATCH_SHAPE[0] * PATCH_SHAPE[1] * PATCH_SHAPE[2]  # 4096


class AE(Descriptor):
    """AE-F. feature_dim: F. hidden: width of the hidden layer on both sides."""

    architecture = "ae"

    def __init__(self, feature_dim: int = 128, hidden: int = 1024, patch: dict | None = None):
        super().__init__(feature_dim, patch)
        self.hidden = int(hidden)
        if self.hidden < 1:
            raise DescriptorError(f"hidden must be >= 1, got {hidden}")
        self.encoder = nn.Sequential(nn.Linear(PATCH_VALUES, self.hidden), nn.Tanh(),
                                     nn.Linear(self.hidden, self.feature_dim), nn.Tanh())
        self.decoder = nn.Sequential(nn.Linear(self.feature_dim, self.hidden), nn.Tanh(),
                                     nn.Linear(self.hidden, PATCH_VALUES), nn.Tanh())

    def config(self) -> dict:
        return {"feature_dim": self.feature_dim, "hidden": self.hidden}

    def features(self, x: torch.Tensor) -> torch.Tensor:
        return self.encoder(x.reshape(len(x), PATCH_VALUES))

    def decode_features(self, z: torch.Tensor) -> torch.Tensor:
        return self.decoder(z).view((len(z),) + PATCH_SHAPE)
