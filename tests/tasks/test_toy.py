"""The toy task: its splits differ where they should, its expert succeeds, and BC-NoMask falls for the shortcut."""

from __future__ import annotations

import numpy as np
import torch

from mil_tune.bc import fit
from mil_tune.policy import MaskedPolicy, Normalizer, PolicyController
from mil_tune.tasks import get_task
from mil_tune.train_config import TrainConfig


def test_splits_shift_the_spurious_marker_and_distractor(toy_dataset):
    tr, va = toy_dataset.train, toy_dataset.val
    assert np.allclose(tr.obs["goal_marker"], tr.obs["goal"])  # the shortcut is exact in training
    assert np.allclose(va.obs["goal_marker"] - va.obs["goal"], [0.5, -0.5], atol=1e-6)
    assert abs(tr.obs["distractor"].mean() - 0.0) < 0.2 and abs(va.obs["distractor"].mean() - 0.5) < 0.2


def test_same_seed_same_data(tmp_path):
    a = get_task("toy", n_train=5, n_val=2, n_test=2).prepare(tmp_path / "a", 7, progress=False)
    b = get_task("toy", n_train=5, n_val=2, n_test=2).prepare(tmp_path / "b", 7, progress=False)
    assert a.splits["train"].read_bytes() != b"" and (
        a.splits["train"].parent.name == b.splits["train"].parent.name)
    from mil_tune.data import load_dataset

    da, db = load_dataset(a), load_dataset(b)
    assert all(np.array_equal(da.train.obs[k], db.train.obs[k]) for k in da.train.obs)


def test_cache_skips_synthesis(tmp_path, monkeypatch):
    task = get_task("toy", n_train=5, n_val=2, n_test=2)
    task.prepare(tmp_path, 0, progress=False)
    monkeypatch.setattr(task, "synthesize", lambda *a, **k: (_ for _ in ()).throw(AssertionError("re-synthesized")))
    task.prepare(tmp_path, 0, progress=False)


def test_expert_succeeds():
    task = get_task("toy")

    class Expert:
        def reset(self):
            pass

        def act(self, obs):
            return task.expert(obs["pos"].astype(float), obs["goal"].astype(float))

    assert task.evaluate(Expert(), seed=0, episodes=50).success_rate == 1.0


def test_bc_nomask_clearly_worse_than_oracle(toy_dataset):
    task = get_task("toy")
    ds = toy_dataset
    rates = {}
    for mask in [(1, 1, 1, 1), (1, 1, 0, 0)]:
        torch.manual_seed(0)
        policy = MaskedPolicy(ds.config.modalities, ds.features, ds.action_dim, mask, normalizer=Normalizer.fit(ds))
        fit(policy, ds.train, TrainConfig(max_epochs=60, patience=8), seed=0)
        rates[mask] = task.evaluate(PolicyController(policy), seed=0, episodes=50).success_rate
    assert rates[(1, 1, 0, 0)] >= 0.9 and rates[(1, 1, 1, 1)] <= 0.2, rates
