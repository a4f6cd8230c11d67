"""The masked policy: encoders per kind, one mask bit per modality, an action head."""

from mil_tune.policy.encoders import (
    ENCODERS,
    ConvEncoder,
    EncoderConfig,
    IdentityEncoder,
    MLPEncoder,
    build_encoder,
    check_encoder,
)
from mil_tune.policy.masked import MaskedPolicy, Normalizer, PolicyConfig, PolicyController

__all__ = ["ENCODERS", "ConvEncoder", "EncoderConfig", "IdentityEncoder", "MLPEncoder", "MaskedPolicy", "Normalizer",
           "PolicyConfig", "PolicyController", "build_encoder", "check_encoder"]
