"""Convolutional autoencoder descriptor (paper, section 3.2 and Fig. 3).

Encoder: 5x5 convolutions with (channel-wise) PReLU, one 2x2 max-pool after the
first convolution, a fully connected bottleneck of F values: the feature, linear
(``feature_activation="none"``, the default of the class) or through tanh
(``"tanh"``, as the paper's AE does; the shipped weights use it). Convolutions are
unpadded ("valid"), so the map shrinks 32 -> 28 -> (pool) 14 -> 10 -> 6 and the bottleneck reads
``widths[-1] * 6 * 6`` values.

Decoder: fully connected F -> d1 * 6 * 6 with PReLU, "full" 5x5
convolutions (padding 4) 6 -> 10 -> 14 with PReLU, a learned 2x2 up-convolution
(ConvTranspose2d, stride 2) 14 -> 28 with PReLU, and a last full 5x5 convolution
28 -> 32 to 4 channels (linear output). Its widths ``decoder_widths`` = (d1, d2, d3) are
independent of the encoder's: the decoder only runs in training and in the reconstruction
benchmark, so it can be wide without slowing the features down (None = the default).

Default widths: encoder (8, 16, 32), about 1.56 M multiply-accumulates per patch, chosen so
that it encodes well over 20,000 patches/s on two CPU cores (benchmarks/encode.py); decoder
(64, 64, 32). The paper's exact widths are not given in its text. Measured on our training
patches (benchmarks/report/descriptors.md): with a narrow decoder (mirroring the encoder) or a
third encoder layer of 16 the CAE stays for thousands of steps at a loss near 0.02, where it
reconstructs luminance and depth but no chroma; the wide decoder and 32 channels before the
bottleneck leave that plateau within a few hundred steps.

Initialisation: He et al. (2015, the PReLU paper), normal with std = gain / sqrt(fan_in), gain
for PReLU's initial slope 0.25 (1 for the linear bottleneck and output), zero biases. PyTorch's
default (kaiming-uniform with a = sqrt(5)) shrinks the signal by ~2x per layer over these nine
layers and, measured, halves the early learning speed.
"""
from __future__ import annotations

import math

import torch
from torch import nn

from codebook.descriptor_base import Descriptor
from gen.errors import DescriptorError

DEFAULT_WIDTHS = (8, 16, 32)
DEFAULT_DECODER_WIDTHS = (64, 64, 32)
FEATURE_ACTIVATIONS = ("none", "tanh")


class CAE(Descriptor):
    """CAE-F. feature_dim: F. widths: (c1, c2, c3) channels of the three encoder convolutions.
    decoder_widths: (d1, d2, d3) channels of the decoder (None = DEFAULT_DECODER_WIDTHS).
    feature_activation: "none" (linear features) or "tanh" (features in (-1, 1)).

    ``channels_last`` (runtime switch, not stored): run the convolutions in NHWC,
    which is faster on CPUs with oneDNN; features agree with NCHW to float rounding.
    """

    architecture = "cae"

    def __init__(self, feature_dim: int = 128, widths=DEFAULT_WIDTHS, patch: dict | None = None,
                 decoder_widths=None, feature_activation: str = "none"):
        super().__init__(feature_dim, patch)
        if feature_activation not in FEATURE_ACTIVATIONS:
            raise DescriptorError(f"feature_activation must be one of {FEATURE_ACTIVATIONS}, got {feature_activation!r}")
        self.feature_activation = feature_activation
        widths = tuple(int(w) for w in widths)
        if len(widths) != 3 or min(widths) < 1:
            raise DescriptorError(f"widths must be three positive channel counts, got {widths}")
        dec = tuple(int(w) for w in (decoder_widths or DEFAULT_DECODER_WIDTHS))
        if len(dec) != 3 or min(dec) < 1:
            raise DescriptorError(f"decoder_widths must be three positive channel counts, got {dec}")
        self.widths, self.decoder_widths = widths, dec
        c1, c2, c3 = widths
        d1, d2, d3 = dec
        f = self.feature_dim
        self.encoder = nn.Sequential(
            nn.Conv2d(4, c1, 5), nn.PReLU(c1),          # 32 -> 28
            nn.MaxPool2d(2),                            # 28 -> 14
            nn.Conv2d(c1, c2, 5), nn.PReLU(c2),         # 14 -> 10
            nn.Conv2d(c2, c3, 5), nn.PReLU(c3),         # 10 -> 6
        )
        self.bottleneck = nn.Linear(c3 * 36, f)
        self.expand = nn.Sequential(nn.Linear(f, d1 * 36), nn.PReLU(d1 * 36))
        self.decoder = nn.Sequential(
            nn.Conv2d(d1, d2, 5, padding=4), nn.PReLU(d2),   # 6 -> 10
            nn.Conv2d(d2, d3, 5, padding=4), nn.PReLU(d3),   # 10 -> 14
            nn.ConvTranspose2d(d3, d3, 2, stride=2), nn.PReLU(d3),  # 14 -> 28
            nn.Conv2d(d3, 4, 5, padding=4),                  # 28 -> 32
        )
        self.channels_last = True
        init_he(self)

    def config(self) -> dict:
        return {"feature_dim": self.feature_dim, "widths": list(self.widths),
                "decoder_widths": list(self.decoder_widths), "feature_activation": self.feature_activation}

    def features(self, x: torch.Tensor) -> torch.Tensor:
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        z = self.bottleneck(self.encoder(x).flatten(1))
        return torch.tanh(z) if self.feature_activation == "tanh" else z

    def decode_features(self, z: torch.Tensor) -> torch.Tensor:
        h = self.expand(z).view(-1, self.decoder_widths[0], 6, 6)
        if self.channels_last:
            h = h.contiguous(memory_format=torch.channels_last)
        return self.decoder(h).contiguous()


def init_he(model: nn.Module) -> None:
    """He-normal initialisation of every convolution and linear layer of ``model`` (in place):
    std = gain / sqrt(fan_in) with the leaky-ReLU gain for slope 0.25 where a PReLU follows, 1
    otherwise; biases zero. fan_in of a transposed convolution counts the inputs that reach one
    output: in_channels * k * k / (stride * stride)."""
    mods = [m for m in model.modules() if not isinstance(m, nn.Sequential) and m is not model]
    for i, m in enumerate(mods):
        if not isinstance(m, (nn.Conv2d, nn.ConvTranspose2d, nn.Linear)):
            continue
        prelu = i + 1 < len(mods) and isinstance(mods[i + 1], nn.PReLU)
        gain = nn.init.calculate_gain("leaky_relu", 0.25) if prelu else 1.0
        if isinstance(m, nn.Linear):
            fan_in = m.in_features
        else:
            k = m.kernel_size[0] * m.kernel_size[1]
            fan_in = m.in_channels * k
            if isinstance(m, nn.ConvTranspose2d):
                fan_in = max(fan_in // (m.stride[0] * m.stride[1]), 1)
        nn.init.normal_(m.weight, 0.0, gain / math.sqrt(fan_in))
        nn.init.zeros_(m.bias)
