"""Can task (robosuite): colour changes RGB only, the colour-demonstrator bindings, modalities, the expert,
determinism."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import h5py
import numpy as np
import pytest

from mil_tune.data import load_dataset
from mil_tune.tasks import can as C
from tests.helpers import file_digest

TINY = dict(n_train=2, n_val=1, n_test=1, horizon=15, workers=1)


@pytest.fixture(scope="module")
def task() -> C.Can:
    return C.Can(**TINY)


@pytest.fixture(scope="module")
def prepared(task, tmp_path_factory):
    cache = tmp_path_factory.mktemp("cache")
    return cache, task.prepare(cache, seed=4, progress=False)


def test_colour_changes_rgb_but_not_depth(task):
    env = C._env(task.options)
    red = C.reset(env, np.random.default_rng(1), task.options, "red")
    blue = C.reset(env, np.random.default_rng(1), task.options, "blue")
    for cam in C.CAMERAS:
        assert np.array_equal(red[f"{cam}_depth"], blue[f"{cam}_depth"])
    assert not np.array_equal(red["agentview_image"], blue["agentview_image"])
    # Where the views differ, the red can has more red than the blue one and less blue.
    for cam in C.CAMERAS:
        r, b = red[f"{cam}_image"].astype(int), blue[f"{cam}_image"].astype(int)
        diff = (r != b).any(-1)
        assert (r[diff][:, 0] > b[diff][:, 0]).mean() > 0.9 and (b[diff][:, 2] > r[diff][:, 2]).mean() > 0.9
    for k in ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos"):
        assert np.array_equal(red[k], blue[k])


def test_bindings_per_environment():
    for split, expected in (("train", {"red": "good", "blue": "poor"}), ("val", {"red": "poor", "blue": "good"})):
        seen = Counter(C.draw_episode(i, split) for i in range(40))
        assert {c: w for c, w in seen} == expected
        assert Counter(c for c, _ in seen.elements()) == {"red": 20, "blue": 20}
    test = Counter(C.draw_episode(i, "test")[0] for i in range(41))
    assert test == {"red": 21, "blue": 20}


def test_poor_demonstrator_is_the_good_one_slowed():
    o = C.CanOptions()
    obs = {"robot0_eef_pos": np.array([0.1, -0.25, 1.0]), "robot0_gripper_qpos": np.array([0.04, -0.04])}
    can, goal = np.array([0.15, -0.2, 0.86]), np.array([0.1, 0.3])
    good = C.expert_action(obs, can, goal, C.speed_of("good", o))
    poor = C.expert_action(obs, can, goal, C.speed_of("poor", o))
    assert np.abs(good[:3]).max() > 0.1
    assert np.allclose(poor[:3], o.poor_speed * good[:3]) and poor[3] == good[3]


def test_modalities_and_shapes(prepared):
    _, cfg = prepared
    data = load_dataset(cfg)
    assert cfg.names == ("proprio", "rgb", "depth") and cfg.oracle() == (1, 0, 1)
    kinds = {k: (f.kind.value, f.shape) for k, f in data.features.items()}
    s = TINY.get("image_size", C.CanOptions().image_size)
    for cam in C.CAMERAS:
        assert kinds[f"{cam}_image"] == ("rgb", (s, s, 3)) and kinds[f"{cam}_depth"] == ("depth", (s, s, 1))
    assert kinds["robot0_eef_pos"] == ("low_dim", (3,)) and kinds["robot0_gripper_qpos"] == ("low_dim", (2,))
    depth = data.train.obs["agentview_depth"]
    assert float(depth.min()) > 0.3 and float(depth.max()) <= C.MAX_DEPTH
    with h5py.File(cfg.splits["train"]) as f:
        for d in f["data"].values():
            assert C.BINDINGS["train"][d.attrs["colour"]] == d.attrs["demonstrator"]


def test_same_seed_same_data_whatever_the_workers(prepared, tmp_path):
    _, cfg = prepared
    root = tmp_path / "w2"
    root.mkdir()
    C.Can(**{**TINY, "n_val": 1, "n_test": 1, "workers": 2}).synthesize(root, seed=4, progress=False)
    assert file_digest(root / "train.hdf5") == file_digest(Path(cfg.splits["train"]))


def test_good_expert_meets_the_horizon_and_the_poor_one_does_not():
    # Measured over 6 episodes: see the module docstring; one each here (rendering is the slow part).
    task = C.Can(horizon=200)
    good = task.evaluate(task.expert_controller("good"), seed=0, episodes=1, env="test")
    poor = task.evaluate(task.expert_controller("poor"), seed=0, episodes=1, env="test")
    assert good.success_rate == 1.0 and good.details["mean_length"] < 150
    assert poor.success_rate == 0.0 and poor.details["mean_length"] == 200


def test_short_search(ray_session, prepared, tmp_path):
    """A tiny Can through the whole pipeline (both cameras' RGB and depth, the conv encoders): one cyclic
    pass and two test episodes."""
    from tests.helpers import search

    cache, _ = prepared
    s = search("can", tmp_path / "run", cache, *[(f"task.options.{k}", v) for k, v in TINY.items()],
               seed=4, train__max_epochs=2, search__rule="cyclic", search__max_passes=1, evaluation__episodes=2)
    assert s["modalities"] == ["proprio", "rgb", "depth"]
    assert s["trainings"] == s["trials"] == 1 + 3
    assert all(np.isfinite(t["val_loss"]) for t in s["trial_table"])
    assert s["test"]["episodes"] == 2 and set(s["test"]["per_colour"]) == {"red", "blue"}


def test_an_episode_is_the_same_in_any_chunk(task):
    """The test may run in chunks over several workers (`episodes_apart`): each episode resets fully."""
    from tests.helpers import assert_episodes_apart

    assert_episodes_apart(task, task.expert_controller(), 2)
