"""Square (robomimic's NutAssemblySquare, robosuite 1.5.2): a Panda picks a square nut up by its handle
and drops it over the square peg. Six low-dimensional modalities; the end-effector orientation and
velocities over-specify the state.

Scene. robosuite's ``NutAssemblySquare`` (round nut removed), a Panda with an OSC on position only: the
action is (dx, dy, dz, gripper) in [-1, 1]; a unit step moves the grip-site goal ``0.05 * speed`` metres.
Each episode places the nut at random in a patch of the table with a small yaw. The peg is thinned to
20 mm (``peg_half_width``; robosuite's is 32 mm) so that a BC policy's placement error fits in the hole.
Success (robosuite's sparse reward): the nut around the peg, low, and the gripper away from it.

Modalities (robomimic's keys; world frame; the grip site is the end effector): ``object`` (nut pose),
``eef_pos`` and ``gripper`` (finger positions and velocities) are needed; ``eef_quat``, ``eef_vel_ang``
and ``eef_vel_lin`` over-specify. The oracle mask, 110001, is exactly what the expert reads.

Environments. Each has its own robot: ``speeds`` (the OSC's step per unit action) and ``tilts`` (offsets
of the three wrist joints at the start pose, which the controller then holds). Neither changes what the
expert does as a function of the nut, the grip site and the fingers; both change what the orientation
and velocity sensors read, and training sees one speed and no tilt.

Expert: a state-feedback law with no hidden phase (read off the finger opening, the nut's height and its
distance to the peg): down a funnel onto the handle, close, lift, carry over the peg while descending
faster as it centres, open while still lowering, back off. Demos execute it plus Gaussian noise on the
position dims and record the clean action; a failed attempt is retried from a new start.

MIL-aug (``val_augment`` > 0): open-loop replays of each val demo's executed actions with uniform noise
(alpha cycling through ``aug_alphas``, scaled by ``aug_scale``), each labelled ``success`` 1/0 by the
simulator. How the design got here, seed by seed: docs/tasks/square.md.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from mil_tune.data import DataConfig, Demo, Modality
from mil_tune.fields import NonNegFloat, NonNegInt, PosFloat, PosInt, spec
from mil_tune.tasks import robosuite_common as rc
from mil_tune.tasks.base import Controller, DemoJob, Episode, Task
from mil_tune.tasks.simulators import MUJOCO, ROBOSUITE

PEG_XY = np.array([0.23, 0.10])               # peg1 of robosuite's PegsArena (the square peg)
GRASP_LOCAL = np.array([0.062, 0.0, 0.0])    # grasp point in the nut frame: 8 mm outside the handle site
NUT_X, NUT_Y = (-0.13, -0.09), (0.11, 0.225)
CARRY_Z, DROP_Z, DOWN_Z = 1.01, 0.96, 0.94   # nut heights: carried, released, down the peg
GAIN = 15.0
PEG_HALF_WIDTH = 0.010                       # robosuite's is 0.016: see `SquareOptions.peg_half_width`
CENTRE_XY, RELEASE_XY = 0.02, 0.008   # the descent starts within 2 cm of the peg; release within 8 mm
LOW_DIM_KEYS = ("nut_pos", "nut_quat", "robot0_eef_pos", "robot0_eef_quat", "robot0_eef_vel_ang",
                "robot0_eef_vel_lin", "robot0_gripper_qpos", "robot0_gripper_qvel")


@spec
class SquareOptions:
    n_train: PosInt = 100
    n_val: PosInt = 20
    n_test: PosInt = 20
    horizon: PosInt = 400             # evaluation and demo step limit (300 cut BC policies short)
    yaw_range: NonNegFloat = 0.25     # nut yaw in [-yaw_range, yaw_range] (rad)
    speeds: tuple[PosFloat, PosFloat, PosFloat] = (1.0, 0.7, 0.55)                 # train, val, test
    tilts: tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]] = (
        (0.0, 0.0, 0.0), (0.0, 0.25, 0.0), (0.2, 0.0, 0.0))
    joint_noise: NonNegFloat = 0.02   # start pose noise per joint (rad), every environment
    action_noise: NonNegFloat = 0.1   # executed = expert + N(0, action_noise) on dx, dy, dz
    val_augment: NonNegInt = 0        # MIL-aug: noisy replays per val demo
    aug_alphas: tuple[NonNegFloat, ...] = (0.005, 0.01, 0.05)
    aug_scale: NonNegFloat = 1.0
    sim_timestep: PosFloat = rc.SIM_TIMESTEP  # MuJoCo's physics step (s): see robosuite_common.make_env
    # The peg's half-width (m). robosuite's 16 mm leaves the nut's 22.5 mm hole 3-6.5 mm of play (less with
    # the nut's yaw); our BC policies place the nut to about 5-10 mm, so the peg is thinned to 10 mm.
    peg_half_width: PosFloat = PEG_HALF_WIDTH
    workers: PosInt = 2


def env_index(env: str) -> int:
    return ("train", "val", "test").index(env)


# --- the simulator (one per process and speed) ----------------------------------------------------------
_ENVS: dict[tuple[float, float, float], Any] = {}
_ENVS_PID = -1


def _env(speed: float, timestep: float = rc.SIM_TIMESTEP, peg_half_width: float = PEG_HALF_WIDTH) -> Any:
    global _ENVS_PID
    import os

    if os.getpid() != _ENVS_PID:
        _ENVS.clear()
        _ENVS_PID = os.getpid()
    key = (speed, timestep, peg_half_width)
    if key not in _ENVS:
        _ENVS[key] = rc.make_env("NutAssemblySquare", speed, timestep=timestep)
        set_peg_width(_ENVS[key], peg_half_width)
    return _ENVS[key]


def set_peg_width(env: Any, half_width: float) -> None:
    """The square peg's cross-section (its collision and visual boxes; public MuJoCo `geom_size`)."""
    model = env.sim.model
    for g in range(model.ngeom):
        if model.body_id2name(int(model.geom_bodyid[g])) == "peg1":
            model.geom_size[g, :2] = half_width


def observe(env: Any) -> dict[str, np.ndarray]:
    data = env.sim.data
    nut = env.nuts[env.nut_id]
    obs = {"nut_pos": np.array(data.get_body_xpos(nut.root_body), np.float32),
           "nut_quat": rc.canonical_quat(np.roll(data.get_body_xquat(nut.root_body), -1)).astype(np.float32)}
    obs.update(rc.robot_obs(env))
    return obs


def reset(env: Any, rng: np.random.Generator, o: SquareOptions, split: str) -> dict[str, np.ndarray]:
    """A fresh episode of environment `split`: start pose (tilt + noise) and nut pose from `rng`."""
    q = rc.home_qpos(env)
    q[4:7] += np.asarray(o.tilts[env_index(split)])
    q += rng.normal(0.0, o.joint_noise, q.shape)
    x, y, yaw = rng.uniform(*NUT_X), rng.uniform(*NUT_Y), rng.uniform(-o.yaw_range, o.yaw_range)
    rc.reset_robot(env, q)
    rc.set_free_body(env, env.nuts[env.nut_id].joints[0], np.array([x, y, 0.83]), rc.yaw_quat_wxyz(yaw))
    return observe(env)


def step(env: Any, action: np.ndarray) -> tuple[dict[str, np.ndarray], bool]:
    a = np.clip(np.nan_to_num(np.asarray(action, np.float64).reshape(4)), -1.0, 1.0)
    _, reward, _, _ = env.step(a)
    return observe(env), bool(reward >= 1.0)


# --- the expert -------------------------------------------------------------------------------------------
def _act(target: np.ndarray, eef: np.ndarray, grip: float) -> np.ndarray:
    return np.concatenate([np.clip(GAIN * (target - eef), -1.0, 1.0), [grip]]).astype(np.float32)


def _holding_action(nut: np.ndarray, eef: np.ndarray) -> np.ndarray:
    """Carry the nut over the peg and drop it. The descent speeds up as the nut centres (no step in the
    law for a BC policy to average into a hover), and the fingers open while it keeps going down."""
    exy = PEG_XY - nut[:2]
    dist = float(np.linalg.norm(exy))
    lift = eef[2] + (CARRY_Z - nut[2])
    if dist < RELEASE_XY and nut[2] < DROP_Z:             # centred and low enough: let go, still lowering
        return _act(np.array([eef[0] + exy[0], eef[1] + exy[1], eef[2] - 0.03]), eef, -1.0)
    if dist > 0.03 and nut[2] < CARRY_Z - 0.035:          # far from the peg and low: lift straight up first
        return _act(np.array([eef[0], eef[1], lift]), eef, 1.0)
    lower = float(np.clip(1.0 - dist / CENTRE_XY, 0.0, 1.0))
    z = (1.0 - lower) * lift + lower * (eef[2] - 0.03)
    return _act(np.array([eef[0] + exy[0], eef[1] + exy[1], z]), eef, 1.0)


def expert_action(obs: Mapping[str, np.ndarray]) -> np.ndarray:
    """The expert: a function of the nut's pose, the grip site's position and the finger opening only."""
    nut, eef = np.asarray(obs["nut_pos"], np.float64), np.asarray(obs["robot0_eef_pos"], np.float64)
    grasp = nut + rc.quat_to_mat(obs["nut_quat"]) @ GRASP_LOCAL
    width, dh = rc.gripper_width(obs), grasp - eef
    up = np.array([0.0, 0.0, 1.0])
    if np.linalg.norm(PEG_XY - nut[:2]) < 0.015 and nut[2] < DOWN_Z:     # down the peg: back off
        return _act(eef + 0.08 * up, eef, -1.0)
    if 0.012 < width < 0.05 and np.linalg.norm(dh) < 0.03:                # holding the handle
        return _holding_action(nut, eef)
    if width < 0.012:                                                     # closed on nothing: retry
        return _act(eef + 0.05 * up, eef, -1.0)
    exy = float(np.linalg.norm(dh[:2]))
    target = grasp + float(np.clip(2.0 * (exy - 0.005), 0.0, 0.06)) * up   # a funnel down onto the handle
    close = np.linalg.norm(dh) < 0.012 or (width < 0.07 and np.linalg.norm(dh) < 0.02)
    return _act(target, eef, 1.0 if close else -1.0)


class ExpertController:
    """The scripted expert as a closed-loop controller."""

    reads = None  # it reads any key

    def reset(self) -> None:
        pass

    def act(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        return expert_action(obs)


# --- demos (run in worker processes) ----------------------------------------------------------------------
def _rollout(env: Any, start_rng_seed: list[int], o: SquareOptions, split: str,
             policy: Callable[[Mapping[str, np.ndarray], int, np.random.Generator], tuple[np.ndarray, np.ndarray]],
             noise_rng: np.random.Generator, limit: int) -> tuple[list, list, list, list, bool]:
    """From the start drawn by `start_rng_seed`: (obs, recorded actions, executed, next states, success)."""
    obs = reset(env, np.random.default_rng(start_rng_seed), o, split)
    rows, recorded, executed, nexts = [], [], [], []
    success = False
    for t in range(limit):
        a_rec, a_exe = policy(obs, t, noise_rng)
        nxt, success = step(env, a_exe)
        rows.append(obs)
        recorded.append(a_rec)
        executed.append(a_exe)
        nexts.append(nxt)
        obs = nxt
        if success:
            break
    return rows, recorded, executed, nexts, success


def _to_demo(rows: list, actions: list, nexts: list, success: bool, attrs: dict[str, Any]) -> Demo:
    rewards = np.zeros(len(rows), np.float32)
    rewards[-1] = float(success)
    return Demo.episode(rows, actions, nexts, rewards, **attrs, success=int(success))


def _augmented(env: Any, o: SquareOptions, split: str, start: list[int], executed: list) -> list[Demo]:
    """Open-loop replays of a val demo's executed actions with uniform noise (MIL-aug's S/F data)."""
    out = []
    for k in range(o.val_augment):
        alpha = o.aug_alphas[k % len(o.aug_alphas)] * o.aug_scale
        rng = np.random.default_rng([*start, 2, k])

        def replay(obs: Mapping[str, np.ndarray], t: int, r: np.random.Generator,
                   alpha: float = alpha) -> tuple[np.ndarray, np.ndarray]:
            a = np.clip(executed[t] + r.uniform(-alpha, alpha, 4), -1.0, 1.0).astype(np.float32)
            return a, a

        rows, rec, _, nexts, ok = _rollout(env, start, o, split, replay, rng, len(executed))
        out.append(_to_demo(rows, rec, nexts, ok, {"augmented": 1, "alpha": alpha}))
    return out


class Square(Task):
    """Pick the square nut up and drop it over the peg; wrist tilt and arm speed differ by environment."""

    name = "square"
    simulators = (MUJOCO, ROBOSUITE)
    episodes_apart = True
    Options = SquareOptions
    options: SquareOptions
    data_version = 4
    # The dynamics losses' state: every key. A key outside it is read from the val demo at step t
    # (losses.rollout), and a recorded velocity tells the policy what the demo did next: with positions only,
    # the rollout loss ranked the masks that read the velocities first (seed 1: 100011, 0 % at test).
    state_keys = LOW_DIM_KEYS
    failure_replays_option = "val_augment"

    def data_config(self, root: Path) -> DataConfig:
        return DataConfig(
            splits=self.split_paths(root),
            modalities=(Modality("object", ("nut_pos", "nut_quat")), Modality("eef_pos", ("robot0_eef_pos",)),
                        Modality("eef_quat", ("robot0_eef_quat",)),
                        Modality("eef_vel_ang", ("robot0_eef_vel_ang",)),
                        Modality("eef_vel_lin", ("robot0_eef_vel_lin",)),
                        Modality("gripper", ("robot0_gripper_qpos", "robot0_gripper_qvel"))),
            oracle_mask={"object": 1, "eef_pos": 1, "eef_quat": 0, "eef_vel_ang": 0, "eef_vel_lin": 0,
                         "gripper": 1},
        )

    # --- the template's hooks ------------------------------------------------------------------------------
    def make_demo(self, job: DemoJob) -> list[Demo]:
        """The expert, retried from a new start until it succeeds, then (val only) its MIL-aug replays."""
        o = self.options
        env = _env(o.speeds[env_index(job.split)], o.sim_timestep, o.peg_half_width)

        def noisy_expert(obs: Mapping[str, np.ndarray], t: int,
                         rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
            a = expert_action(obs)
            e = a.copy()
            e[:3] = np.clip(e[:3] + o.action_noise * rng.standard_normal(3), -1.0, 1.0)
            return a, e

        for attempt in range(10):
            start = job.entropy(attempt)
            rows, rec, exe, nexts, ok = _rollout(env, start, o, job.split, noisy_expert,
                                                 np.random.default_rng([*start, 1]), o.horizon)
            if ok:
                break
        demos = [_to_demo(rows, rec, nexts, ok, {"attempt": attempt, "augmented": 0, "alpha": 0.0})]
        if job.split == "val":
            demos += _augmented(env, o, job.split, start, exe)
        return demos

    def split_attrs(self, split: str) -> dict[str, Any]:
        o, i = self.options, env_index(split)
        return {"speed": o.speeds[i], "tilt": np.array(o.tilts[i]),
                "val_augment": o.val_augment if split == "val" else 0}

    def run_episodes(self, controller: Controller, seed: int, env: str, indices: range) -> list[Episode]:
        o = self.options
        sim = _env(o.speeds[env_index(env)], o.sim_timestep, o.peg_half_width)
        out = []
        for ep in indices:
            obs = reset(sim, self.split_rng(seed, env, 7, ep), o, env)
            controller.reset()
            ret, ok, steps = 0.0, False, 0
            while steps < o.horizon and not ok:
                steps += 1
                obs, ok = step(sim, controller.act(obs))
                ret -= float(np.linalg.norm(np.r_[PEG_XY, 0.86] - obs["nut_pos"]))
            out.append(Episode(ok, ret, measures={"mean_length": steps}))
        return out

    def expert_controller(self) -> ExpertController:
        return ExpertController()
