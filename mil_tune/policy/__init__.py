"""The masked policy: encoders per kind, one mask bit per modality, an action head."""

from mil_tune.policy.encoders import ENCODERS, EncoderConfig
from mil_tune.policy.masked import MaskedPolicy, Normalizer, PolicyConfig, PolicyController

__all__ = ["ENCODERS", "EncoderConfig", "MaskedPolicy", "Normalizer", "PolicyConfig", "PolicyController"]
