"""The inner loop: it learns, stops early on the held-out demos, and a seed fixes it."""

from __future__ import annotations

import numpy as np
import torch

from mil_tune.bc import fit, split_holdout
from mil_tune.dynamics import fit_forward_model
from mil_tune.policy import MaskedPolicy, Normalizer
from mil_tune.train_config import TrainConfig
from mil_tune.validation import action_loss, dynamics_loss

FAST = TrainConfig(max_epochs=40, patience=5)


def make(ds, mask, seed=0):
    torch.manual_seed(seed)
    return MaskedPolicy(ds.config.modalities, ds.features, ds.action_dim, mask, normalizer=Normalizer.fit(ds))


def test_holdout_is_whole_demos(toy_dataset):
    fit_split, hold = split_holdout(toy_dataset.train, 0.1, 0)
    assert hold.num_demos == 10 and fit_split.num_demos == 90
    assert len(fit_split) + len(hold) == len(toy_dataset.train)


def test_fit_learns_and_is_seeded(toy_dataset):
    ds = toy_dataset
    untrained = action_loss(make(ds, (1, 1, 0, 0)), ds.val)
    r1 = fit(make(ds, (1, 1, 0, 0)), ds.train, FAST, seed=3, val_loss=lambda p: action_loss(p, ds.val))
    r2 = fit(make(ds, (1, 1, 0, 0)), ds.train, FAST, seed=3, val_loss=lambda p: action_loss(p, ds.val))
    assert r1.val_loss < 0.1 * untrained
    assert r1.val_loss == r2.val_loss and r1.epochs == r2.epochs
    assert r1.history[-1].best_epoch == r1.best_epoch
    # The returned weights are the best held-out epoch's, whose val loss was recorded.
    assert abs(action_loss(r1.policy, ds.val) - r1.val_loss) < 1e-9


def test_early_stopping_stops_before_the_cap(toy_dataset):
    ds = toy_dataset
    r = fit(make(ds, (0, 0, 0, 0)), ds.train, TrainConfig(max_epochs=200, patience=3), seed=0)
    assert r.epochs < 200 and r.epochs - 1 - r.best_epoch == 3


def test_validation_losses_rank_the_oracle_above_all_ones(toy_dataset):
    """The shortcut is real: on D_val both outer losses prefer the oracle mask by a wide margin."""
    ds = toy_dataset
    model, err = fit_forward_model([ds.train, ds.val], ("pos", "vel"), seed=0)
    assert err < 0.3  # of the change variance: the demos' executed action noise (~0.2) is not in their actions
    oracle = fit(make(ds, (1, 1, 0, 0)), ds.train, FAST, seed=0).policy
    all_ones = fit(make(ds, (1, 1, 1, 1)), ds.train, FAST, seed=0).policy
    assert action_loss(oracle, ds.val) * 5 < action_loss(all_ones, ds.val)
    assert dynamics_loss(oracle, model, ds.val) * 5 < dynamics_loss(all_ones, model, ds.val)


def test_mask_dropout_trains(toy_dataset):
    ds = toy_dataset
    r = fit(make(ds, (1, 1, 1, 1)), ds.train, TrainConfig(max_epochs=5, mask_dropout=0.5), seed=0)
    assert r.epochs == 5 and torch.isfinite(torch.tensor(r.best_holdout))


def _lstm(ds, seq_len=8):
    from mil_tune.policy import PolicyConfig

    torch.manual_seed(0)
    return MaskedPolicy(ds.config.modalities, ds.features, ds.action_dim, (1, 1, 0, 0),
                        PolicyConfig(head="lstm", hidden=32, seq_len=seq_len), normalizer=Normalizer.fit(ds))


def test_lstm_head_trains_on_windows(toy_dataset):
    ds = toy_dataset
    policy = _lstm(ds)
    before = action_loss(policy, ds.val)
    r = fit(policy, ds.train, TrainConfig(max_epochs=25, patience=25, lr=3e-3), seed=0,
            val_loss=lambda p: action_loss(p, ds.val))
    assert r.epochs == 25 and r.val_loss < 0.5 * before


def test_lstm_is_scored_and_run_as_it_is_trained(toy_dataset):
    """Scoring a demo (batched windows) and closed-loop control (step by step) give the same actions:
    both restart the LSTM state every seq_len steps, as the training windows start from a zero state."""
    from mil_tune.policy import PolicyController
    from mil_tune.validation import predict_actions

    ds = toy_dataset
    policy = _lstm(ds, seq_len=7)  # 30-step demos: windows of 7, 7, 7, 7, 2
    demos = ds.val.select_demos([0, 1, 2])
    batched = predict_actions(policy, demos, batch=14).numpy()
    ctrl = PolicyController(policy)
    stepped = []
    for d in range(demos.num_demos):
        ctrl.reset()
        for t in range(demos.starts[d], demos.starts[d] + demos.lengths[d]):
            stepped.append(ctrl.act({k: v[t] for k, v in demos.obs.items()}))
    assert batched.shape == (len(demos), ds.action_dim)
    assert np.allclose(batched, np.stack(stepped), atol=1e-5)
    # A window boundary matters: carrying the state across it would change the actions.
    carried = policy({k: torch.as_tensor(v[:30]).unsqueeze(0) for k, v in demos.obs.items()})[0][0].detach()
    assert not np.allclose(carried.numpy()[7:], batched[7:30], atol=1e-4)
