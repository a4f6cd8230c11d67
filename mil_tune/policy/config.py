"""The experiment's `policy` section: the network's shape and the encoder each kind of obs key goes through
(robomimic's idea), apart from the torch modules (`encoders`, `masked`) so that reading an experiment does
not import torch.

    policy:
      encoders:
        low_dim: {type: identity}                 # the paper's choice for state vectors; or {type: mlp, hidden: 64}
        rgb: {type: conv, channels: [16, 16, 32, 32, 64, 64], strides: [2, 1, 2, 1, 2, 1], feature: 64}
        depth: {type: conv, channels: [16, 32, 32], strides: [2, 2, 1], feature: 32}
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict
from typing import Annotated, Literal

from pydantic import Field, TypeAdapter, model_validator

from mil_tune.data import Kind
from mil_tune.fields import PosInt, spec


@spec
class IdentityEncoder:
    """The key's values as they are (flattened)."""

    type: Literal["identity"] = "identity"


@spec
class MLPEncoder:
    """Two LeakyReLU layers of `hidden` units."""

    type: Literal["mlp"] = "mlp"
    hidden: PosInt = 64


@spec
class ConvEncoder:
    """The paper's image encoder: 3x3 convolutions with LeakyReLU (one per channel count), then a linear feature."""

    type: Literal["conv"] = "conv"
    channels: tuple[PosInt, ...] = (16, 16, 32, 32, 64, 64)
    strides: tuple[PosInt, ...] = (2, 1, 2, 1, 2, 1)
    feature: PosInt = 64

    @model_validator(mode="after")
    def _same_length(self) -> ConvEncoder:
        if len(self.channels) != len(self.strides) or not self.channels:
            raise ValueError(f"channels ({len(self.channels)}) and strides ({len(self.strides)}) need one entry "
                             "per layer")
        return self


EncoderSpec = Annotated[IdentityEncoder | MLPEncoder | ConvEncoder, Field(discriminator="type")]


@spec
class EncoderConfig:
    """The encoder each kind of key goes through."""

    low_dim: EncoderSpec = IdentityEncoder()
    rgb: EncoderSpec = ConvEncoder()
    depth: EncoderSpec = ConvEncoder()

    def for_kind(self, kind: Kind) -> IdentityEncoder | MLPEncoder | ConvEncoder:
        return getattr(self, kind.value)


@spec
class PolicyConfig:
    """Network shape. `head` names one of `heads.HEADS` (a test keeps the two lists equal): `"mlp"`, the
    paper's three-layer tanh MLP, or `"lstm"`, robomimic's choice for its tasks, over `seq_len`-step windows."""

    head: Literal["mlp", "lstm"] = "mlp"
    hidden: PosInt = 128
    seq_len: PosInt = 10
    encoders: EncoderConfig = EncoderConfig()

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping) -> PolicyConfig:
        return TypeAdapter(cls).validate_python(dict(d))


__all__ = ["ConvEncoder", "EncoderConfig", "EncoderSpec", "IdentityEncoder", "MLPEncoder", "PolicyConfig"]
