"""The outer losses: the forward-model rollouts and MIL-aug's success/failure-augmented score."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from mil_tune.bc import fit
from mil_tune.data import load_dataset
from mil_tune.dynamics import _demo_holdout, fit_forward_model, key_scales
from mil_tune.errors import DataError
from mil_tune.policy import MaskedPolicy, Normalizer
from mil_tune.tasks import get_task
from mil_tune.train_config import TrainConfig
from mil_tune.validation import augmented_loss, dynamics_loss, rollout


@pytest.fixture(scope="module")
def augmented(cache_dir):
    cfg = get_task("toy", n_train=60, val_augment=3).prepare(cache_dir, 0, progress=False)
    ds = load_dataset(cfg, state_keys=("pos", "vel"), need_labels=True)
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


@pytest.mark.parametrize("distance", ["state", "spread"])
def test_augmented_loss_ranks_the_oracle_first(augmented, distance):
    ds, model = augmented
    masks = [(1, 1, 1, 1), (1, 1, 0, 0), (0, 1, 0, 0)]
    losses = {m: augmented_loss(trained(ds, m), model, ds.val, distance=distance) for m in masks}
    assert losses[(1, 1, 0, 0)] < losses[(1, 1, 1, 1)] < losses[(0, 1, 0, 0)]
    assert dynamics_loss(trained(ds, (1, 1, 0, 0)), model, ds.val) < dynamics_loss(trained(ds, (1, 1, 1, 1)),
                                                                                   model, ds.val)


def test_augmented_loss_needs_success_labels(tmp_path):
    from tests.helpers import dataset_of, write_config

    path = write_config(tmp_path, validation={"loss": "dynamics_aug", "state_keys": ["eef_pos"]})
    with pytest.raises(DataError, match="needs a 'success' attribute"):
        dataset_of(path)


def test_without_a_start_that_both_succeeded_and_failed_the_loss_is_refused_before_training(augmented):
    """Each of MIL-aug's terms compares a rollout with a successful and a failed trajectory from its start:
    with none, every trial would fail on it, so the loss is refused as it is built."""
    from mil_tune.validation import ScoringInputs
    from mil_tune.validation.augmented import AugmentedLoss, check_references

    ds, model = augmented
    check_references(ds.val, model)  # toy's noisy replays: failures beside successes, from the same starts
    only_successes = dataclasses.replace(ds.val, success=np.ones_like(ds.val.success))
    with pytest.raises(DataError, match="no start of the val split .* has both a successful and a failed"):
        AugmentedLoss().build(ScoringInputs(only_successes, model, None))


class Scripted(torch.nn.Module):
    """A forward model that ignores the policy: the rollout is whatever `path(t)` says."""

    def __init__(self, model, path):
        super().__init__()
        self.inner, self.path, self.t = model, path, 0
        self.state_keys, self.key_scale = model.state_keys, model.key_scale

    def slices(self):
        return self.inner.slices()

    def dims(self, keys=None):
        return self.inner.dims(keys)

    def forward(self, s, a):
        self.t += 1
        return self.path(s, self.t)


def test_a_rollout_far_from_every_reference_or_diverged_is_never_better(augmented):
    ds, model = augmented
    policy = trained(ds, (1, 1, 0, 0))
    good = augmented_loss(policy, model, ds.val)
    far = Scripted(model, lambda s, t: s + 1e6)  # L/t1 far beyond exp's range (709): no cap, no overflow
    assert good < augmented_loss(policy, far, ds.val) < math.inf
    nan = Scripted(model, lambda s, t: s * float("nan"))  # diverged: the worst loss there is
    assert augmented_loss(policy, nan, ds.val) == math.inf
    # Starts without both kinds of trajectory are left out; with none at all the loss is refused.
    no_success = dataclasses.replace(ds.val, success=np.zeros_like(ds.val.success))
    with pytest.raises(ValueError, match="success=1"):
        augmented_loss(policy, model, no_success)
    only_first = ds.val.success.copy()
    first_group = np.flatnonzero(np.isclose(ds.val.obs["pos"][ds.val.starts], ds.val.obs["pos"][0]).all(1))
    keep = np.ones_like(only_first)  # every other start: successes only, so no term
    keep[first_group] = only_first[first_group]
    assert math.isfinite(augmented_loss(policy, model, dataclasses.replace(ds.val, success=keep)))
    with pytest.raises(ValueError, match="both a successful and a failed"):
        augmented_loss(policy, model, dataclasses.replace(ds.val, success=np.ones_like(only_first)))
    with pytest.raises(ValueError, match="distance must be"):
        augmented_loss(policy, model, ds.val, distance="metres")


@pytest.mark.parametrize("a,b", [(0.1, 0.3), (3.0, 1.0), (-2.0, -2.5), (5.0, 5.0)])
def test_each_start_term_is_asinh_of_the_papers_difference(a, b):
    from mil_tune.validation.augmented import asinh_of_exp_difference

    assert asinh_of_exp_difference(a, b) == pytest.approx(math.asinh(math.exp(a) - math.exp(b)), rel=1e-12, abs=1e-15)


def test_huge_terms_keep_their_order_without_overflow():
    from mil_tune.validation.augmented import asinh_of_exp_difference

    values = [asinh_of_exp_difference(a, 1.0) for a in (710.0, 800.0, 5e5)]
    assert all(math.isfinite(v) for v in values) and values == sorted(values) and values[0] > 700
    assert asinh_of_exp_difference(1.0, 900.0) == pytest.approx(-(math.log(2) + 900.0))


@pytest.mark.parametrize("score_keys", [None, ("pos",)])
def test_augmented_loss_in_state_units_is_the_papers_formula(augmented, score_keys):
    """Recomputed by hand from the rollout: per start state, L_s and L_f are the mean squared distances (summed
    over the scored state dimensions, no rescaling) to the closest successful and failed paths, and the loss is
    the mean over starts with both kinds of asinh(exp(L_s/t1) - exp(L_f/t2))."""
    from mil_tune.validation.augmented import start_groups

    ds, model = augmented
    policy = trained(ds, (1, 1, 0, 0))
    s_bar, states, valid = rollout(policy, model, ds.val)
    groups = start_groups(states, model.key_scale)
    if score_keys:  # pos is the state's first two dimensions
        s_bar, states = s_bar[..., :2], states[..., :2]
    expected = []
    for members in groups:
        per = {}
        for d in members:
            both = torch.as_tensor(valid[d] & valid[members[0]])
            per[d] = float(((s_bar[members[0]] - states[d]) ** 2).sum(-1).double()[both].mean())
        succ = [x for d, x in per.items() if ds.val.success[d]]
        fail = [x for d, x in per.items() if not ds.val.success[d]]
        if succ and fail:
            expected.append(math.asinh(math.exp(min(succ) / 0.2) - math.exp(min(fail))))
    assert augmented_loss(policy, model, ds.val, score_keys=score_keys) == pytest.approx(float(np.mean(expected)),
                                                                                         rel=1e-6)


def test_scored_keys_split_the_dynamics_loss(augmented):
    """The squared distance is a sum over dimensions: scored per key, the parts add up to the whole, and the
    rollout (which predicts every key either way) is the same."""
    ds, model = augmented
    policy = trained(ds, (1, 1, 0, 0))
    whole = dynamics_loss(policy, model, ds.val)
    pos, vel = (dynamics_loss(policy, model, ds.val, score_keys=[k]) for k in ("pos", "vel"))
    assert pos > 0 and vel > 0 and pos + vel == pytest.approx(whole, rel=1e-9)
    assert dynamics_loss(policy, model, ds.val, score_keys=["vel", "pos"]) == pytest.approx(whole, rel=1e-12)
    assert model.dims(["vel"]).tolist() == [2, 3] and model.dims().tolist() == [0, 1, 2, 3]


def test_state_distances_are_per_key_and_unit_free(augmented):
    """MIL-aug's `spread` distance measures each key in units of its own spread: pos in millimetres instead of
    metres gives the same distances, and a key with a large unit does not drown the others."""
    from mil_tune.validation.rollouts import step_distances

    ds, _ = augmented
    s = np.concatenate([ds.train.obs["pos"], ds.train.obs["vel"]], -1)
    to_mm = np.array([1000.0, 1000.0, 1.0, 1.0])
    scale, scale_mm = key_scales(s, [2, 2]), key_scales(s * to_mm, [2, 2])
    assert np.allclose(scale_mm / scale, to_mm) and scale[0] == scale[1] and scale[2] == scale[3]
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(5, 8, 4)), rng.normal(size=(5, 8, 4))
    d = step_distances(torch.as_tensor(a), torch.as_tensor(b), torch.as_tensor(scale))
    d_mm = step_distances(torch.as_tensor(a * to_mm), torch.as_tensor(b * to_mm), torch.as_tensor(scale_mm))
    assert torch.allclose(d, d_mm)


def test_forward_model_holds_out_whole_demos():
    demo_ids = np.repeat(np.arange(20), 7)
    fit, hold = _demo_holdout(demo_ids, seed=0)
    assert set(demo_ids[fit]).isdisjoint(demo_ids[hold]) and len(set(demo_ids[hold])) == 2
    assert len(fit) + len(hold) == len(demo_ids)


def test_rollout_window_restarts_from_the_recorded_state(augmented):
    ds, model = augmented
    policy = trained(ds, (1, 1, 0, 0))
    s_bar, states, _ = rollout(policy, model, ds.val, window=5)
    assert torch.allclose(s_bar[:, ::5], states[:, ::5])
    free, _, _ = rollout(policy, model, ds.val)
    assert not torch.allclose(free[:, 5], states[:, 5])  # without restarts the rollout has drifted by t = 5
    assert torch.allclose(free[:, :5], s_bar[:, :5])     # and until the first restart the two are one rollout
    assert dynamics_loss(policy, model, ds.val, window=5) < dynamics_loss(policy, model, ds.val)


def test_forward_model_stays_in_the_box_of_its_data(augmented):
    """A state far off the data does not feed a ReLU extrapolation back into the rollout."""
    _, model = augmented
    span = model.s_max - model.s_min
    with torch.no_grad():
        out = model((model.s_max + 1e6 * span)[None], torch.zeros(1, len(model.a_mean)))
    assert torch.isfinite(out).all()
    assert (out <= model.s_max + model.MARGIN * span + 1e-6).all()
    assert (out >= model.s_min - model.MARGIN * span - 1e-6).all()


@pytest.mark.parametrize("loss", ["dynamics", "dynamics_aug"])
def test_a_rollout_loss_on_one_step_val_demos_is_refused_before_anything_starts(loss, tmp_path, capsys):
    """A rollout is scored on the steps after its start: on one-step val demos every mask scored 0, and the
    search kept the first mask it tried (exit 0)."""
    from mil_tune.run import main
    from tests.helpers import demos, write_config

    val = demos(3, t=1, seed=2)
    for demo in val:
        demo.attrs["success"] = 1
    path = write_config(tmp_path / "data", val=val, validation={"loss": loss, "state_keys": ["eef_pos"]})
    out = tmp_path / "out"
    assert main(["--config", str(path), "--output", str(out), "--cache", str(tmp_path / "cache")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"validation loss {loss!r}: every demo of the val split" in err[0], err
    assert "has one step, so no rollout has a step to score" in err[0] and not out.exists()
