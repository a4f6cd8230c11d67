"""The action heads: the registry matches the config's names, and checkpoints keep loading."""

from __future__ import annotations

import typing

import torch

from mil_tune.policy import (
    ENCODERS,
    HEADS,
    ConvEncoder,
    IdentityEncoder,
    MaskedPolicy,
    MLPEncoder,
    PolicyConfig,
)
from tests.policy.test_masked import FEATS, MODS, batch


def test_every_head_and_encoder_name_of_the_config_is_in_its_registry():
    head = typing.get_type_hints(PolicyConfig)["head"]
    assert set(typing.get_args(head)) == set(HEADS)
    encoders = {typing.get_args(typing.get_type_hints(cls)["type"])[0]
                for cls in (IdentityEncoder, MLPEncoder, ConvEncoder)}
    assert encoders == set(ENCODERS)


def test_an_mlp_policy_keeps_the_parameter_names_its_checkpoints_have():
    names = set(MaskedPolicy(MODS, FEATS, 2, (1, 1)).state_dict())
    assert {"head.0.weight", "head.2.weight", "head.4.bias"} <= names


def test_an_lstm_checkpoint_written_before_heads_were_modules_loads_as_the_same_policy():
    torch.manual_seed(0)
    policy = MaskedPolicy(MODS, FEATS, 2, (1, 1), PolicyConfig(head="lstm", hidden=16))
    old = {}
    for key, value in policy.state_dict().items():  # the names as the old layout wrote them
        key = key.replace("head.out.", "head.").replace("head.lstm.", "lstm.")
        old[key] = value
    assert "lstm.weight_ih_l0" in old and "head.weight" in old
    clone = MaskedPolicy.from_spec(policy.spec(), old)
    seq = {k: v.unsqueeze(1).repeat(1, 4, *([1] * (v.dim() - 1))) for k, v in batch(3).items()}
    assert torch.equal(clone(seq)[0], policy(seq)[0])
