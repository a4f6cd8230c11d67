"""Encoders per kind of obs key, in a registry (robomimic's idea): a mask bit multiplies each modality's feature.

``ENCODERS[kind](feature, cfg)`` builds an ``nn.Module`` mapping a batch of that key to ``(B, out_dim)``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import nn

from mil_tune.data import Feature, Kind


@dataclass(frozen=True)
class EncoderConfig:
    """Encoder sizes. `low_dim="identity"` is the paper's choice for state vectors."""

    low_dim: str = "identity"  # identity | mlp
    low_dim_hidden: int = 64
    image_channels: tuple[int, ...] = (16, 16, 32, 32, 64, 64)  # the paper's six-layer CNN
    image_strides: tuple[int, ...] = (2, 1, 2, 1, 2, 1)
    image_feature: int = 64


class Identity(nn.Module):
    def __init__(self, feature: Feature) -> None:
        super().__init__()
        self.out_dim = feature.dim

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x.flatten(1)


class LowDimMLP(nn.Module):
    def __init__(self, feature: Feature, hidden: int) -> None:
        super().__init__()
        self.out_dim = hidden
        self.net = nn.Sequential(nn.Linear(feature.dim, hidden), nn.LeakyReLU(), nn.Linear(hidden, hidden))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x.flatten(1))


class ConvEncoder(nn.Module):
    """The paper's image encoder: a stack of 3x3 convolutions with LeakyReLU, then a linear feature."""

    def __init__(self, feature: Feature, channels: tuple[int, ...], strides: tuple[int, ...], out_dim: int) -> None:
        super().__init__()
        h, w = feature.shape[:2]
        c_in = feature.shape[2] if len(feature.shape) == 3 else 1
        layers: list[nn.Module] = []
        for c, s in zip(channels, strides):
            layers += [nn.Conv2d(c_in, c, 3, stride=s, padding=1), nn.LeakyReLU()]
            c_in = c
            h, w = (h + 2 - 3) // s + 1, (w + 2 - 3) // s + 1
        self.conv = nn.Sequential(*layers)
        self.fc = nn.Linear(c_in * h * w, out_dim)
        self.out_dim = out_dim
        self.scale = 1 / 255.0 if feature.kind is Kind.RGB else 1.0

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() == 3:  # H x W depth
            x = x.unsqueeze(-1)
        x = x.permute(0, 3, 1, 2).float() * self.scale
        return self.fc(self.conv(x).flatten(1))


def _low_dim(feature: Feature, cfg: EncoderConfig) -> nn.Module:
    return Identity(feature) if cfg.low_dim == "identity" else LowDimMLP(feature, cfg.low_dim_hidden)


def _image(feature: Feature, cfg: EncoderConfig) -> nn.Module:
    return ConvEncoder(feature, cfg.image_channels, cfg.image_strides, cfg.image_feature)


ENCODERS: dict[Kind, Callable[[Feature, EncoderConfig], nn.Module]] = {
    Kind.LOW_DIM: _low_dim,
    Kind.RGB: _image,
    Kind.DEPTH: _image,
}
