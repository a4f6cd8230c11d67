"""trainables.masked_bc: a trial's mask from its config, the training seed, and one mask's training on the
toy task (a few epochs, in this process: no Ray)."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

from mil_tune.pipeline.prepare import prepare
from tests.helpers import experiment
from trainables import VARIANTS, SearchContext, build_policy, train_one

EPOCHS = 3


@pytest.fixture(scope="module")
def context(cache_dir) -> SearchContext:
    """The toy task's context as a search builds it (`prepare`), with a 3-epoch inner loop. The one place this
    file builds a SearchContext."""
    return prepare(experiment("toy", train__max_epochs=EPOCHS, train__min_epochs=1, store__enabled=False), cache_dir,
                   progress=False).context


def _config(names, bits, **extra) -> dict:
    return {"mask": dict(zip(names, bits)), "repeat": 0, "variant": "none", **extra}


# --- mask_of -------------------------------------------------------------------------------------------------
def test_mask_of_reads_the_bits_in_modality_order(context):
    names = list(context.names)
    assert len(names) >= 3
    bits = tuple(i % 2 for i in range(len(names)))
    shuffled = dict(reversed(list(zip(names, bits))))  # the config's own key order does not matter
    assert context.mask_of({"mask": shuffled}) == bits
    assert context.mask_of(_config(names, ["1"] * len(names))) == (1,) * len(names)  # bits as ints
    assert all(type(b) is int for b in context.mask_of({"mask": shuffled}))


def test_mask_of_ignores_keys_that_are_not_modalities(context):
    names = list(context.names)
    config = _config(names, [1] * len(names))
    config["mask"]["lidar"] = 0
    assert context.mask_of(config) == (1,) * len(names)


def test_mask_of_names_the_modality_without_a_bit(context):
    names = list(context.names)
    config = _config(names, [1] * len(names))
    del config["mask"][names[1]]
    with pytest.raises(ValueError, match=f"no bit for modality '{names[1]}'"):
        context.mask_of(config)
    with pytest.raises(ValueError, match=f"no bit for modality '{names[0]}'"):
        context.mask_of({"repeat": 0})


# --- training_seed ----------------------------------------------------------------------------------------------
def test_training_seed_depends_on_the_seed_and_the_repeat_only(context):
    seeds = [context.training_seed(r) for r in range(5)]
    assert seeds == [context.training_seed(r) for r in range(5)]  # the same for every mask and every call
    assert len(set(seeds)) == 5  # a new seed per repeat
    other = dataclasses.replace(context, seed=context.seed + 1)
    assert [other.training_seed(r) for r in range(5)] != seeds
    assert all(isinstance(s, int) and 0 <= s < 2 ** 32 for s in seeds)


# --- build_policy ------------------------------------------------------------------------------------------------
def test_build_policy_fixed_bits(context):
    mask = tuple([1, 0] + [1] * (len(context.names) - 2))
    policy = build_policy(context, mask)
    assert policy.mask_logits is None
    assert policy.bits().tolist() == [float(b) for b in mask]
    assert not any(p is policy.mask for p in policy.parameters())


def test_build_policy_continuous_has_learnable_bits(context):
    n = len(context.names)
    policy = build_policy(context, (1,) * n, variant="continuous")
    assert isinstance(policy.mask_logits, torch.nn.Parameter) and policy.mask_logits.requires_grad
    assert any(p is policy.mask_logits for p in policy.parameters())
    bits = policy.bits()
    assert bits.shape == (n,) and bool(((bits > 0) & (bits < 1)).all())
    bits.sum().backward()
    assert policy.mask_logits.grad is not None and bool((policy.mask_logits.grad != 0).all())


def test_build_policy_dropout_keeps_fixed_bits(context):
    assert build_policy(context, (1,) * len(context.names), variant="dropout").mask_logits is None


# --- train_one ---------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def all_on(context):
    return (1,) * len(context.names)


@pytest.fixture(scope="module")
def trained_twice(context, all_on):
    return train_one(context, all_on, repeat=0), train_one(context, all_on, repeat=0)


def test_train_one_is_deterministic_for_the_same_mask_and_repeat(trained_twice):
    a, b = trained_twice
    assert math.isfinite(a.val_loss) and a.val_loss == b.val_loss
    assert a.fit.epochs == b.fit.epochs and a.fit.best_epoch == b.fit.best_epoch
    sa, sb = a.policy.state_dict(), b.policy.state_dict()
    assert sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


def test_train_one_stays_in_the_epoch_budget(trained_twice):
    a, _ = trained_twice
    assert 1 <= a.fit.epochs <= EPOCHS and 0 <= a.fit.best_epoch < a.fit.epochs
    assert a.seconds > 0


def test_train_one_reports_every_epoch(context, all_on, trained_twice):
    logs = []
    again = train_one(context, all_on, repeat=0, on_epoch=logs.append)
    assert [log.epoch for log in logs] == list(range(again.fit.epochs))
    assert again.val_loss == trained_twice[0].val_loss  # watching does not change the training


def test_another_repeat_is_another_training(context, all_on, trained_twice):
    other = train_one(context, all_on, repeat=1)
    assert other.val_loss != trained_twice[0].val_loss


def test_train_mask_dropout_is_maskdropouts_rate_and_no_other_trainings(context, all_on, trained_twice):
    rate = dataclasses.replace(context, train=dataclasses.replace(context.train, mask_dropout=0.3))
    assert train_one(rate, all_on, repeat=0).val_loss == trained_twice[0].val_loss  # MIL's training is unchanged
    assert train_one(rate, all_on, variant="dropout").val_loss != train_one(context, all_on, variant="dropout").val_loss


def test_train_one_rejects_an_unknown_variant(context, all_on):
    with pytest.raises(ValueError, match="unknown training variant 'bogus'") as e:
        train_one(context, all_on, variant="bogus")
    assert all(v in str(e.value) for v in VARIANTS)


def test_train_one_continuous_learns_the_bits(context, all_on):
    trained = train_one(context, all_on, variant="continuous")
    assert trained.policy.mask_logits is not None and math.isfinite(trained.val_loss)
    start = torch.full((len(all_on),), 2.0)
    assert not torch.equal(trained.policy.mask_logits.detach(), start)  # the bits moved with the policy


def test_a_rollout_loss_scored_once_equals_the_loss_scored_at_every_improvement(cache_dir):
    """The forward-model losses are measured once, on the early-stopped policy, not at every improvement
    (up to half of a Square training): the number a search compares must be the same either way."""
    ctx = prepare(experiment("toy", train__max_epochs=8, store__enabled=False, validation__loss="dynamics"),
                  cache_dir, progress=False).context
    assert not ctx.scorer.per_epoch
    mask = (1,) * len(ctx.names)
    logs: list = []
    once = train_one(ctx, mask, repeat=0, on_epoch=logs.append)
    every = train_one(dataclasses.replace(ctx, scorer=dataclasses.replace(ctx.scorer, per_epoch=True)), mask, 0)
    assert math.isfinite(once.val_loss) and once.val_loss == every.val_loss
    assert once.fit.best_epoch == every.fit.best_epoch and once.fit.best_epoch > 0  # it improved more than once
    assert all(log.val_loss is None for log in logs)
    sa, sb = once.policy.state_dict(), every.policy.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)


def test_two_searches_sharing_a_store_train_a_policy_once(context, all_on, tmp_path):
    """Two runs started together on one cache each trained every policy (24 and 23 trainings, the same
    numbers): the second to ask for a key now waits for the first's training and reads it from the store."""
    import threading

    shared = dataclasses.replace(context, store_uri=str(tmp_path / "policies"))
    results: list = []
    workers = [threading.Thread(target=lambda: results.append(train_one(shared, all_on, repeat=0)))
               for _ in range(2)]
    for w in workers:
        w.start()
    for w in workers:
        w.join(timeout=300)
    assert sorted(r.from_store for r in results) == [False, True]
    assert results[0].val_loss == results[1].val_loss
    assert not list((tmp_path / "policies" / ".claims").iterdir())  # no lock file left behind
