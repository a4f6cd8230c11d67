"""Reacher task: the top/bottom split, each modality against the simulator, the expert, determinism, images."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from mil_tune.data import load_dataset
from mil_tune.data.spec import Kind
from mil_tune.tasks import reacher as R
from mil_tune.tasks.reacher import ReacherTask
from tests.helpers import split_digests

SMALL1 = dict(setting=1, n_train=6, n_val=3, n_test=3)
SMALL2 = dict(setting=2, n_train=3, n_val=2, n_test=1, image_size=32)


def test_importing_the_tasks_does_not_import_mujoco():
    code = ("import sys, mil_tune.tasks, mil_tune.tasks.reacher; "
            "print(any(m in sys.modules for m in ('mujoco', 'gymnasium')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


# Setting 2 first: its determinism test forks workers, which is only done before this process renders.
def test_setting2_same_seed_same_bytes_whatever_the_workers(tmp_path):
    ReacherTask(**SMALL2, workers=1).synthesize(tmp_path / "a", seed=5, progress=False)
    ReacherTask(**SMALL2, workers=2).synthesize(tmp_path / "b", seed=5, progress=False)
    assert split_digests(tmp_path / "a") == split_digests(tmp_path / "b")
    cfg = ReacherTask(**SMALL2).data_config(tmp_path / "a")
    ds = load_dataset(cfg, ("train", "val", "test"))
    assert ds.features["image"].kind is Kind.RGB and ds.features["image"].shape == (32, 32, 3)
    assert ds.train.obs["image"].dtype == np.uint8 and ds.train.num_demos == 3
    task = ReacherTask(**SMALL2)
    assert cfg.oracle() == (0, 1, 1, 1) and task.state_keys == ("fingertip_to_target", "joint_vel")
    with h5py.File(tmp_path / "a" / "train.hdf5", "r") as f:   # next_obs: the state keys, for the forward model
        assert set(f["data/demo_0/next_obs"]) == set(task.state_keys)


def test_setting2_image_is_top_down_and_follows_the_target():
    task = ReacherTask(setting=2, image_cue="none")   # the camera alone; the cue has its own test
    sim = R.start_episode(task, np.random.default_rng(0), "test")
    img = R.observe(task, sim)["image"]
    assert img.shape == (64, 64, 3) and img.dtype == np.uint8
    env = sim.env
    qpos, qvel = env.data.qpos.copy(), env.data.qvel.copy()
    images = []
    targets = ((-0.15, 0.0), (0.0, 0.15), (0.0, -0.15))   # off the arm, which starts along +x
    for target in targets:
        qpos[2:4] = target
        env.set_state(qpos, qvel)
        images.append(R.observe(task, sim)["image"].astype(int))
    for i in range(3):
        for j in range(i + 1, 3):
            assert (images[i] != images[j]).any()
    # Image right is +x, image up is +y. The target is darker than the floor: where an image is darker than
    # the one with the target elsewhere, its target is.
    for k, (x, y) in enumerate(targets):
        darker = (images[k] - images[(k + 1) % 3]).sum(-1)
        row, col = np.unravel_index(np.argmin(darker), darker.shape)
        assert darker[row, col] < -150
        assert np.sign(round((col - 31.5) / 8)) == np.sign(x) and np.sign(round((31.5 - row) / 8)) == np.sign(y)


def test_setting2_image_cues():
    """pad: drawn under the target in train, elsewhere in val/test (the model is untouched: same episode);
    floor: another colour in val/test, restored for train."""
    plain, pad = ReacherTask(setting=2, image_size=32, image_cue="none"), ReacherTask(setting=2, image_size=32)
    for split in ("train", "test"):
        sim = R.start_episode(plain, np.random.default_rng(3), split)
        assert sim.pad is None
        qpos, without = sim.env.data.qpos.copy(), R.observe(plain, sim)["image"].astype(int)
        sim = R.start_episode(pad, np.random.default_rng(3), split)
        np.testing.assert_array_equal(sim.env.data.qpos, qpos)        # the cue changes nothing else
        x, y, radius = sim.pad
        assert radius == pad.options.pad_radius
        assert np.allclose((x, y), qpos[2:4]) == (split == "train")
        assert pad.options.min_radius <= math.hypot(x, y) <= pad.options.max_radius
        img = R.observe(pad, sim)["image"].astype(int)
        yellow = lambda im: int(((im[..., 0] > 150) & (im[..., 1] > 110) & (im[..., 2] < 90)).sum())  # noqa: E731
        assert yellow(without) == 0 and yellow(img) >= 4
    floor = ReacherTask(setting=2, image_size=32, image_cue="floor")
    rgba = lambda sim: sim.env.model.geom_rgba[sim.ground].copy()  # noqa: E731
    grey = rgba(R.start_episode(floor, np.random.default_rng(0), "train"))
    np.testing.assert_allclose(rgba(R.start_episode(floor, np.random.default_rng(0), "val")), R.FLOOR_RGBA)
    np.testing.assert_allclose(rgba(R.start_episode(floor, np.random.default_rng(0), "train")), grey)


def test_setting2_target_noise_is_one_tracker_error():
    """target_noise: the observed target is off by one error that both target keys share, so their sum is
    still the fingertip; tip_noise perturbs fingertip_to_target alone."""
    task = ReacherTask(setting=2, image_size=32, target_noise=0.03)
    sim = R.start_episode(task, np.random.default_rng(1), "train")
    rng, errors = np.random.default_rng(2), []
    for _ in range(50):
        obs = R.observe(task, sim, rng)
        tip = sim.env.get_body_com("fingertip")[:2]
        np.testing.assert_allclose(obs["target_pos"] + obs["fingertip_to_target"], tip, atol=1e-6)
        errors.append(obs["target_pos"] - sim.env.data.qpos[2:4])
    assert 0.02 < np.std(errors) < 0.04
    clean = R.observe(task, sim)   # no generator, no noise
    np.testing.assert_allclose(clean["target_pos"], sim.env.data.qpos[2:4], atol=1e-6)


def test_setting2_modalities_against_the_simulator():
    task = ReacherTask(setting=2)
    sim = R.start_episode(task, np.random.default_rng(3), "val")
    rng = np.random.default_rng(4)
    for _ in range(10):
        gym_obs = sim.env.step(rng.uniform(-1, 1, 2))[0]   # gymnasium's own observation
        obs = R.observe(task, sim)
        np.testing.assert_allclose(obs["fingertip_to_target"], gym_obs[8:10], atol=1e-6)
        np.testing.assert_allclose(obs["target_pos"], gym_obs[4:6], atol=1e-6)
        np.testing.assert_allclose(obs["joint_vel"], gym_obs[6:8], rtol=1e-6, atol=1e-5)


def test_setting1_split_targets_top_and_bottom(tmp_path):
    task = ReacherTask(**SMALL1)
    cfg = task.prepare(tmp_path, seed=1, progress=False)
    ds = load_dataset(cfg, ("train", "val", "test"))
    for split, top in (("train", True), ("val", False), ("test", False)):
        t = ds.splits[split].obs["target_pos"]
        assert ((t[:, 1] > 0) if top else (t[:, 1] < 0)).all(), split
        r = np.hypot(t[:, 0], t[:, 1])
        assert (r >= task.options.min_radius - 1e-6).all() and (r <= task.options.max_radius + 1e-6).all()
        with h5py.File(cfg.splits[split], "r") as f:
            assert f["data"].attrs["target_half"] == ("top" if top else "bottom")
    rng = np.random.default_rng(0)
    assert all(R.sample_target(rng, True, 0.05, 0.2)[1] > 0 for _ in range(500))
    assert all(R.sample_target(rng, False, 0.05, 0.2)[1] < 0 for _ in range(500))
    # Evaluation environments too.
    for split, sign in (("train", 1), ("test", -1), ("val", -1)):
        sim = R.start_episode(task, np.random.default_rng(9), split)
        assert sign * sim.env.data.qpos[3] > 0
    assert cfg.oracle() == (1, 1, 1, 1, 0)
    assert set(task.state_keys) <= set(cfg.keys)
    assert ds.train.num_demos == 6 and set(ds.train.lengths) == {50}
    assert np.abs(ds.train.actions).max() <= 1.0


def test_setting1_rotated_start_keeps_the_bearing_and_shifts_the_target():
    """Train: the arm starts near q1 = 0; val/test: near pi, with bottom-half targets. The target's bearing
    from the first link (what the policy needs) then has one range in every environment; only the world
    position shifts."""
    task = ReacherTask(setting=1)
    assert task.arm_start == "rotated"
    for split, rest in (("train", 0.0), ("val", math.pi), ("test", math.pi)):
        rng = np.random.default_rng(11)
        for _ in range(30):
            qpos = R.start_episode(task, rng, split).env.data.qpos
            assert abs(R.wrap(qpos[0] - rest)) <= 0.1 + 1e-9, split
            phi = R.wrap(math.atan2(qpos[3], qpos[2]) - qpos[0] - math.pi / 2) + math.pi / 2  # in [-pi/2, 3pi/2)
            assert -0.1 - 1e-9 <= phi <= math.pi + 0.1 + 1e-9, split


def test_setting1_distance_noise_leaves_the_cartesian_target_exact(tmp_path):
    """The target's distance is observed with per-step noise (std `distance_noise`); its world position is
    exact. Without noise the two agree to float precision."""
    for noise, root in ((0.02, tmp_path / "noisy"), (0.0, tmp_path / "clean")):
        task = ReacherTask(**SMALL1, distance_noise=noise)
        ds = load_dataset(task.prepare(root, seed=1, progress=False), ("train", "val"))
        for split in (ds.train, ds.val):
            err = split.obs["target_distance"][:, 0] - np.hypot(*split.obs["target_pos"].T)
            if noise:
                assert abs(err.mean()) < 0.005 and 0.015 < err.std() < 0.025
            else:
                np.testing.assert_allclose(err, 0.0, atol=1e-6)
            for s, n in zip(split.starts, split.lengths):   # the target never moves within a demo
                assert np.ptp(split.obs["target_pos"][s:s + n], axis=0).max() == 0.0


def test_setting1_modalities_against_the_simulator():
    task = ReacherTask(setting=1, redundant="sincos")
    sim = R.start_episode(task, np.random.default_rng(2), "test")
    env, rng = sim.env, np.random.default_rng(5)
    for _ in range(20):
        gym_obs = env.step(rng.uniform(-1, 1, 2))[0]
        obs = R.observe(task, sim)
        env.set_state(env.data.qpos.copy(), env.data.qvel.copy())  # body positions lag mj_step by a substep
        q1, q2 = env.data.qpos[:2]
        target = env.get_body_com("target")[:2]
        np.testing.assert_allclose(target, env.data.qpos[2:4], atol=1e-9)     # qpos[2:4] is the target
        np.testing.assert_allclose(obs["target_pos"], target, atol=1e-6)
        np.testing.assert_allclose(obs["link_angle"], [q2], atol=1e-6)
        np.testing.assert_allclose(gym_obs[[0, 2]], [math.cos(q1), math.sin(q1)], atol=1e-9)
        # The target's bearing seen from the first link: rotate the target into that link's frame.
        link = env.get_body_com("body1")[:2] - env.get_body_com("body0")[:2]
        cross, dot = link[0] * target[1] - link[1] * target[0], link @ target
        phi = math.atan2(cross, dot)
        np.testing.assert_allclose(obs["target_angle"], [math.sin(phi), math.cos(phi)], atol=1e-5)
        np.testing.assert_allclose(obs["target_distance"], [np.linalg.norm(target)], atol=1e-6)
        np.testing.assert_allclose(obs["joint_vel"], gym_obs[6:8], rtol=1e-6, atol=1e-5)
        np.testing.assert_allclose(obs["link_angle_sincos"], [math.sin(q2), math.cos(q2)], atol=1e-6)


def test_inverse_kinematics_puts_the_fingertip_on_the_target():
    task = ReacherTask(setting=1)
    sim = R.start_episode(task, np.random.default_rng(0), "train")
    env = sim.env
    rng = np.random.default_rng(1)
    for _ in range(20):
        target = R.sample_target(rng, None, 0.05, 0.2)
        q1, q2 = R.inverse_kinematics(target)
        assert q2 >= 0
        qpos = env.data.qpos.copy()
        qpos[:4] = (q1, q2, *target)
        env.set_state(qpos, np.zeros(4))
        assert R.fingertip_distance(sim) < 1e-6


@pytest.mark.parametrize("env", ["test", "val", "train"])
def test_expert_reward(env):
    task = ReacherTask(setting=1, distance_noise=0.0)   # the expert from clean observations
    res = task.evaluate(task.expert_controller(), seed=0, episodes=20, env=env)
    # Measured (rotated start): test -3.59 over 100 episodes; these 20 (seed 0): test -3.91, val -3.94, train
    # -3.64. 100 % success everywhere. (From observations with distance_noise=0.02: test -4.60, 100 %.)
    assert res.mean_return > -5.0 and res.success_rate == 1.0, res
    assert res.details["mean_reward"] == res.mean_return and res.episodes == 20


def test_still_policy_is_poor():
    class Still:
        def reset(self):
            pass

        def act(self, obs):
            return np.zeros(2)

    res = ReacherTask(setting=1).evaluate(Still(), seed=0, episodes=10)
    assert res.success_rate == 0.0 and res.mean_return < -7.0


def test_setting1_same_seed_same_data(tmp_path):
    task = ReacherTask(**SMALL1)
    task.synthesize(tmp_path / "a", seed=2, progress=False)
    ReacherTask(**SMALL1).synthesize(tmp_path / "b", seed=2, progress=False)
    task.synthesize(tmp_path / "c", seed=3, progress=False)
    a, b, c = (split_digests(tmp_path / x) for x in "abc")
    assert a == b and a["train"] != c["train"]
    e1 = task.evaluate(task.expert_controller(), seed=4, episodes=3)
    e2 = task.evaluate(task.expert_controller(), seed=4, episodes=3)
    assert e1.mean_return == e2.mean_return


@pytest.mark.parametrize("redundant,extra,bit", [("sincos", "link_angle_sincos", 1),
                                                 ("copy", "target_distance_copy", 1),
                                                 ("target_copy", "target_pos_copy", 0)])
def test_redundant_modalities(redundant, extra, bit):
    task = ReacherTask(setting=1, redundant=redundant)
    cfg = task.data_config(Path("/nonexistent"))
    assert cfg.names[-1] == extra and cfg.oracle() == (1, 1, 1, 1, 0, bit)


def test_bad_options():
    from mil_tune.errors import ConfigError

    for bad, message in ((dict(setting=3), "option setting: Input should be 1 or 2"),
                         (dict(redundant="nope"), "option redundant"), (dict(setting=2, redundant="sincos"),
                                                                         "only setting 1"),
                         (dict(target_split="left"), "option target_split"), (dict(arm_start="nope"), "arm_start"),
                         (dict(max_radius=0.5), "the arm's reach"), (dict(image_cue="hat"), "image_cue")):
        with pytest.raises(ConfigError, match=message):
            ReacherTask(**bad)
