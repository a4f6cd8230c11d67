"""Square task (robosuite): the expert, the modalities, the train/test difference, MIL-aug labels, determinism."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

from mil_tune.data import load_dataset
from mil_tune.tasks import square as S
from tests.helpers import file_digest

TINY = dict(n_train=3, n_val=2, n_test=1, horizon=260, val_augment=3, workers=1)


@pytest.fixture(scope="module")
def task() -> S.Square:
    return S.Square(**TINY)


@pytest.fixture(scope="module")
def prepared(task, tmp_path_factory):
    cache = tmp_path_factory.mktemp("cache")
    return cache, task.prepare(cache, seed=5, progress=False)


def test_importing_the_tasks_does_not_import_robosuite():
    import subprocess
    import sys

    code = ("import sys, mil_tune.tasks, mil_tune.tasks.square, mil_tune.tasks.can; "
            "print('robosuite' in sys.modules, 'mujoco' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "False"]


@pytest.mark.parametrize("env", ["train", "test"])
def test_expert_succeeds_in_train_and_test(task, env):
    # Measured: 100 % over 20 episodes in each environment (seed 0); 2 here.
    result = task.evaluate(task.expert_controller(), seed=0, episodes=2, env=env)
    assert result.success_rate == 1.0


def test_modalities_and_shapes(task, prepared):
    _, cfg = prepared
    data = load_dataset(cfg)
    assert cfg.names == ("object", "eef_pos", "eef_quat", "eef_vel_ang", "eef_vel_lin", "gripper")
    shapes = {k: f.shape for k, f in data.features.items()}
    assert shapes == {"nut_pos": (3,), "nut_quat": (4,), "robot0_eef_pos": (3,), "robot0_eef_quat": (4,),
                      "robot0_eef_vel_ang": (3,), "robot0_eef_vel_lin": (3,), "robot0_gripper_qpos": (2,),
                      "robot0_gripper_qvel": (2,)}
    assert cfg.oracle() == (1, 1, 0, 0, 0, 1)
    assert data.action_dim == 4
    q = data.train.obs["robot0_eef_quat"]
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-5) and (q[:, 3] >= 0).all()


def test_eef_velocity_matches_finite_differences(task):
    env = S._env(task.options.speeds[0])
    obs = S.reset(env, np.random.default_rng(0), task.options, "train")
    dt = 1.0 / 20
    errs, speeds = [], []
    for _ in range(25):
        nxt, _ = S.step(env, S.expert_action(obs))
        fd = (nxt["robot0_eef_pos"] - obs["robot0_eef_pos"]) / dt
        mid = 0.5 * (nxt["robot0_eef_vel_lin"] + obs["robot0_eef_vel_lin"])
        errs.append(np.linalg.norm(fd - mid))
        speeds.append(np.linalg.norm(fd))
        obs = nxt
    # A control step is 25 physics steps: the mean of the end-point velocities is close to the average one.
    assert max(speeds) > 0.2
    assert np.median(errs) < 0.1 * max(speeds)


def test_train_and_test_robots_differ_only_in_tilt_and_speed(task, prepared):
    _, cfg = prepared
    data = load_dataset(cfg, splits=("train", "test"))
    tr, te = data.splits["train"], data.splits["test"]
    # Wrist tilt: the test robot starts (and stays) rotated by 0.2 rad; in training the orientation's spread
    # over whole demos is ~0.015-0.03 per component (measured on 100 demos).
    q_tr = tr.obs["robot0_eef_quat"][tr.starts]
    q_te = te.obs["robot0_eef_quat"][te.starts]
    assert np.abs(q_te.mean(0) - q_tr.mean(0)).max() > 0.035
    # Speed: the same expert moves slower at test.
    assert np.linalg.norm(te.obs["robot0_eef_vel_lin"], axis=1).max() < 0.8 * np.linalg.norm(
        tr.obs["robot0_eef_vel_lin"], axis=1).max()
    # The nut's start range and the expert's actions are the same law: nut positions overlap.
    assert (np.abs(tr.obs["nut_pos"][tr.starts, :2] - te.obs["nut_pos"][te.starts, :2].mean(0)) < 0.1).all()


def test_val_demos_carry_success_labels_and_shared_starts(prepared):
    _, cfg = prepared
    with h5py.File(cfg.splits["val"]) as f:
        demos = [f["data"][f"demo_{i}"] for i in range(len(f["data"]))]
        assert len(demos) == 2 * (1 + 3)
        assert all("success" in d.attrs for d in demos)
        assert [int(d.attrs["augmented"]) for d in demos] == [0, 1, 1, 1] * 2
        assert [float(d.attrs["alpha"]) for d in demos[1:4]] == [0.005, 0.01, 0.05]
        assert int(demos[0].attrs["success"]) == 1
        for d in demos[1:4]:  # a replay starts where its demo started
            assert np.array_equal(d["obs/robot0_eef_pos"][0], demos[0]["obs/robot0_eef_pos"][0])
            assert np.array_equal(d["obs/nut_pos"][0], demos[0]["obs/nut_pos"][0])
    data = load_dataset(S.Square(**TINY).data_config(Path(cfg.splits["val"]).parent), need_labels=True)
    assert data.val.success is not None and data.val.success.any()  # tiny: the replays may all succeed


def test_same_seed_same_data_whatever_the_workers(prepared, tmp_path):
    _, cfg = prepared
    other = S.Square(**{**TINY, "n_val": 1, "val_augment": 0, "workers": 2})
    root = tmp_path / "w2"
    root.mkdir()
    other.synthesize(root, seed=5, progress=False)
    assert file_digest(root / "train.hdf5") == file_digest(Path(cfg.splits["train"]))
    assert file_digest(root / "test.hdf5") == file_digest(Path(cfg.splits["test"]))


def test_short_search_with_mil_aug(ray_session, prepared, tmp_path):
    """A tiny Square through the whole pipeline with MIL-aug's loss: one cyclic pass, two test episodes."""
    from tests.helpers import search

    cache, _ = prepared
    s = search("square", tmp_path / "run", cache, *[(f"task.options.{k}", v) for k, v in TINY.items()],
               seed=5, train__max_epochs=3, search__rule="cyclic", search__max_passes=1, evaluation__episodes=2)
    assert s["modalities"] == ["object", "eef_pos", "eef_quat", "eef_vel_ang", "eef_vel_lin", "gripper"]
    assert s["validation_loss"] == "dynamics_aug"
    assert s["trainings"] == s["trials"] == 1 + 6  # all ones, then one new mask per bit
    assert all(np.isfinite(t["val_loss"]) for t in s["trial_table"])
    assert s["test"]["episodes"] == 2 and 0.0 <= s["test"]["success_rate"] <= 1.0


def test_an_episode_is_the_same_in_any_chunk(task):
    """The test may run in chunks over several workers (`episodes_apart`): each episode resets fully."""
    from tests.helpers import assert_episodes_apart

    assert_episodes_apart(task, task.expert_controller(), 2)
