"""The masked policy: encoders per kind, one mask bit per modality, an action head.

The specs (`PolicyConfig`, the encoder specs) import without torch, so that reading an experiment does not
pay torch's import (seconds on a laptop); the modules come from `encoders` and `masked` on first use.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

from mil_tune.policy.config import ConvEncoder, EncoderConfig, IdentityEncoder, MLPEncoder, PolicyConfig

if TYPE_CHECKING:
    from mil_tune.policy.encoders import ENCODERS, build_encoder, check_encoder
    from mil_tune.policy.masked import MaskedPolicy, Normalizer, PolicyController

_LAZY = {"ENCODERS": "encoders", "build_encoder": "encoders", "check_encoder": "encoders",
         "MaskedPolicy": "masked", "Normalizer": "masked", "PolicyController": "masked"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(import_module(f"mil_tune.policy.{_LAZY[name]}"), name)
    raise AttributeError(f"module 'mil_tune.policy' has no attribute {name!r}")


__all__ = ["ENCODERS", "ConvEncoder", "EncoderConfig", "IdentityEncoder", "MLPEncoder", "MaskedPolicy", "Normalizer",
           "PolicyConfig", "PolicyController", "build_encoder", "check_encoder"]
