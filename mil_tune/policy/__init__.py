"""The masked policy: encoders per kind, one mask bit per modality, an action head.

The specs (`PolicyConfig`, the encoder specs) import without torch, so that reading an experiment does not
pay torch's import (seconds on a laptop); the modules come from `encoders`, `heads` and `masked` on first use.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from mil_tune.lazy import lazy_exports
from mil_tune.policy.config import ConvEncoder, EncoderConfig, IdentityEncoder, MLPEncoder, PolicyConfig

if TYPE_CHECKING:
    from mil_tune.policy.encoders import ENCODERS, build_encoder, check_encoder
    from mil_tune.policy.heads import HEADS
    from mil_tune.policy.masked import MaskedPolicy, Normalizer, PolicyController

__getattr__ = lazy_exports(__name__, {
    **dict.fromkeys(("ENCODERS", "build_encoder", "check_encoder"), "mil_tune.policy.encoders"),
    "HEADS": "mil_tune.policy.heads",
    **dict.fromkeys(("MaskedPolicy", "Normalizer", "PolicyController"), "mil_tune.policy.masked")})

__all__ = ["ENCODERS", "HEADS", "ConvEncoder", "EncoderConfig", "IdentityEncoder", "MLPEncoder", "MaskedPolicy",
           "Normalizer", "PolicyConfig", "PolicyController", "build_encoder", "check_encoder"]
