"""The masked policy: a zero bit removes a modality's influence entirely."""

from __future__ import annotations

import torch

from mil_tune.data import Feature, Kind, Modality
from mil_tune.policy import MaskedPolicy, PolicyConfig, PolicyController

MODS = (Modality("proprio", ("pos",)), Modality("cam", ("image",)))
FEATS = {"pos": Feature("pos", Kind.LOW_DIM, (3,)), "image": Feature("image", Kind.RGB, (16, 16, 3))}


def batch(n=5, seed=0):
    g = torch.Generator().manual_seed(seed)
    return {"pos": torch.randn(n, 3, generator=g),
            "image": torch.randint(0, 255, (n, 16, 16, 3), generator=g, dtype=torch.uint8)}


def test_masked_modality_has_no_effect_and_no_gradient():
    torch.manual_seed(0)
    policy = MaskedPolicy(MODS, FEATS, 2, (1, 0))
    a, b = batch(seed=0), batch(seed=0)
    b["image"] = torch.randint(0, 255, b["image"].shape, dtype=torch.uint8)
    assert torch.equal(policy(a), policy(b))
    policy(a).sum().backward()
    assert all(p.grad is None for p in policy.encoders["image"].parameters())


def test_unmasked_modality_matters():
    torch.manual_seed(0)
    policy = MaskedPolicy(MODS, FEATS, 2, (1, 1))
    a, b = batch(seed=0), batch(seed=0)
    b["image"] = 255 - b["image"]
    assert not torch.allclose(policy(a), policy(b))


def test_all_zero_mask_is_a_constant_policy():
    policy = MaskedPolicy(MODS, FEATS, 2, (0, 0))
    out = policy(batch(seed=1))
    assert torch.allclose(out, out[:1].expand_as(out))


def test_lstm_head_and_spec_round_trip():
    torch.manual_seed(0)
    policy = MaskedPolicy(MODS, FEATS, 2, (1, 1), PolicyConfig(head="lstm", hidden=16))
    seq = {k: v.unsqueeze(1).repeat(1, 4, *([1] * (v.dim() - 1))) for k, v in batch(3).items()}
    out, state = policy(seq)
    assert out.shape == (3, 4, 2)
    clone = MaskedPolicy.from_spec(policy.spec(), policy.state_dict())
    assert torch.allclose(clone(seq)[0], out)
    ctrl = PolicyController(clone)
    ctrl.reset()
    step = {k: v[0].numpy() for k, v in batch(1).items()}
    assert ctrl.act(step).shape == (2,)


def test_continuous_mask_is_learnable_and_in_unit_interval():
    policy = MaskedPolicy(MODS, FEATS, 2, (1, 1), continuous=True)
    bits = policy.bits()
    assert bits.requires_grad and ((bits > 0) & (bits < 1)).all()

