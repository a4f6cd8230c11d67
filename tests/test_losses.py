"""The outer losses: the forward-model rollouts and MIL-aug's success/failure-augmented score."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from mil_tune.bc import TrainConfig, fit
from mil_tune.data import ValidationSpec, load_dataset
from mil_tune.dynamics import fit_forward_model
from mil_tune.errors import DataError
from mil_tune.losses import augmented_loss, dynamics_loss, rollout
from mil_tune.policy import MaskedPolicy, Normalizer
from mil_tune.tasks import get_task


@pytest.fixture(scope="module")
def augmented(cache_dir):
    cfg = get_task("toy", n_train=60, val_augment=3).prepare(cache_dir, 0, progress=False)
    cfg = dataclasses.replace(cfg, validation=ValidationSpec("dynamics_aug", ("pos", "vel")))
    ds = load_dataset(cfg)
    model, _ = fit_forward_model([ds.train, ds.val], ("pos", "vel"), seed=0)
    return ds, model


def trained(ds, mask):
    torch.manual_seed(0)
    p = MaskedPolicy(ds.config.modalities, ds.features, ds.action_dim, mask, normalizer=Normalizer.fit(ds))
    return fit(p, ds.train, TrainConfig(max_epochs=40, patience=6), 0).policy


def test_augmented_val_split_has_labelled_failures_sharing_starts(augmented):
    ds, _ = augmented
    val = ds.val
    assert val.success is not None and 0 < (~val.success).sum() < val.num_demos
    first = val.obs["pos"][val.starts]
    assert np.allclose(first[0], first[1]) and np.allclose(first[0], first[3])  # a demo and its noisy copies


def test_rollout_starts_at_the_recorded_state_and_follows_the_model(augmented):
    ds, model = augmented
    policy = trained(ds, (1, 1, 0, 0))
    s_bar, states, valid = rollout(policy, model, ds.val)
    assert torch.allclose(s_bar[:, 0], states[:, 0])
    assert s_bar.shape == states.shape and valid.shape == s_bar.shape[:2]


def test_augmented_loss_ranks_the_oracle_first(augmented):
    ds, model = augmented
    losses = {m: augmented_loss(trained(ds, m), model, ds.val) for m in [(1, 1, 1, 1), (1, 1, 0, 0), (0, 1, 0, 0)]}
    assert losses[(1, 1, 0, 0)] < losses[(1, 1, 1, 1)] < losses[(0, 1, 0, 0)]
    assert dynamics_loss(trained(ds, (1, 1, 0, 0)), model, ds.val) < dynamics_loss(trained(ds, (1, 1, 1, 1)),
                                                                                   model, ds.val)


def test_augmented_loss_needs_success_labels(tmp_path):
    import yaml

    from mil_tune.data import DataConfig
    from tests.helpers import write_config

    path = write_config(tmp_path)
    raw = yaml.safe_load(path.read_text())
    raw["validation"] = {"loss": "dynamics_aug", "state_keys": ["eef_pos"]}
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    with pytest.raises(DataError, match="needs a 'success' attribute"):
        load_dataset(DataConfig.from_yaml(path))
