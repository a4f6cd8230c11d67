"""Square (robomimic's NutAssemblySquare, robosuite 1.5.2): a Panda picks a square nut up by its handle
and drops it over the square peg. Six low-dimensional modalities; the end-effector orientation and
velocities over-specify the state.

Scene. robosuite's ``NutAssemblySquare`` (round nut removed), a Panda with an OSC on position only: the
action is (dx, dy, dz, gripper) in [-1, 1]; a unit step moves the grip-site goal ``0.05 * speed`` metres,
where ``speed`` belongs to the environment (see below). The gripper keeps the orientation it starts with
(OSC_POSITION holds it). Each episode the nut is placed at x in [-0.13, -0.09], y in [0.11, 0.225] with a
yaw in [-yaw_range, yaw_range] (the handle then lies between the fingers without rotating the gripper).
The peg is 20 mm wide (``peg_half_width``; robosuite's is 32 mm): the nut's 45 mm hole then has about 1 cm
of play each side, where robosuite's leaves 3-6.5 mm, which a BC policy trained on 100 scripted demos did
not reach (seed 0: 0 of 10 test episodes; in 6 it stopped with the nut on the peg's top, 6-10 mm off).
Success (robosuite's sparse reward): the nut around the peg, below 0.87 m, and the gripper away from it.

Modalities (robomimic's keys where they exist; world frame; the grip site is the end effector):
- ``object``      ``nut_pos`` (3), ``nut_quat`` (4, x y z w): needed (where the handle and the nut are).
- ``eef_pos``     ``robot0_eef_pos`` (3): needed.
- ``eef_quat``    ``robot0_eef_quat`` (4, the grip site's, w >= 0): over-specifying.
- ``eef_vel_ang`` ``robot0_eef_vel_ang`` (3, rad/s, ``get_site_xvelr`` of the grip site): over-specifying.
- ``eef_vel_lin`` ``robot0_eef_vel_lin`` (3, m/s, ``get_site_xvelp``): over-specifying.
- ``gripper``     ``robot0_gripper_qpos`` (2), ``robot0_gripper_qvel`` (2): needed (the phase).
The oracle mask is ``object=1, eef_pos=1, eef_quat=0, eef_vel_ang=0, eef_vel_lin=0, gripper=1``: exactly
what the expert reads.

Environments (the over-specification). Each has its own robot: ``speeds`` (the OSC's step per unit
action; think of a different arm's velocity limits) and ``tilts`` (offsets of the three wrist joints at
the start pose, which the position controller then holds: the gripper points down at another angle).
Neither changes what the expert does as a function of the nut, the grip site and the fingers, and the
expert succeeds in all three. They change what the orientation and the velocities read: in training
the wrist is never tilted and the arm moves at speed 1, so a policy that reads them has learnt its actions
as a function of values that the validation and test robots never produce. Default: train speed 1.0,
no tilt; val speed 0.7, tilt (0, 0.25, 0); test speed 0.55, tilt (0.2, 0, 0) (radians on joints 5-7).

Expert (a state-feedback law, no hidden phase: the phase is read off the gripper opening, the nut's height
and its distance to the peg). Open, down a funnel onto the handle (the height above the grasp point grows
with the horizontal distance to it) -> close when the grip site is within 1.2 cm of the grasp point ->
while holding (fingers 1.2-5 cm apart, handle within 3 cm): lift the nut to 1.01 m, move it over the peg,
descending faster as it centres (from 2 cm), and once it is within 8 mm and below 0.96 m open the fingers
while still lowering -> once the nut is down the peg, open and back off upwards. Position commands are
``clip(15 * error, -1, 1)``. The law has no step where the arm stops: an earlier one lowered in steps and
released in place, and BC averaged the two sides of each step into a hover just above the release height
(7 of 10 train-environment episodes ended there). Demos execute the expert's action plus Gaussian noise
on the position dims (``action_noise``) and record the clean action; a demo ends at success (a failed
expert attempt is retried from a new start).

MIL-aug (``val_augment`` > 0): from each val demo's start state, ``val_augment`` open-loop replays of its
executed actions with uniform noise U(-alpha, alpha) on every action dim, alpha cycling through
``aug_alphas`` (the paper's 0.005, 0.01, 0.05, scaled by ``aug_scale``; actions span [-1, 1]), for the
demo's length; each is labelled ``success`` 1/0 by the simulator. Every val demo carries ``success``.

Measured (0.005 s physics step; 2 cores): the expert succeeds 20/20 in train and test and 19/20 in val
(episodes ~114 / 164 / 172 steps); synthesis ~70 s per seed. One BC training (~20-35 s), 20 test
episodes, seed 1: the oracle 110001 13/20, all modalities 1/20. How the design got here (each step
measured with `bench/mask_probe.py` or a closed-loop diagnosis of the failures):

- BC capped at 100 epochs was still improving; converged (patience 40, ~200-350 epochs) the oracle went
  from 0/20 to 12/20 on seed 1.
- robosuite's 32 mm peg: BC stopped with the nut 6-10 mm off the centre on the peg's top (seed 0, 0/10).
  The 20 mm peg: seed 0 18/20, seed 1 4/50, hovering 4-12 mm off at 0.98 m, because a descent that began
  at 8 mm only went down within ~3 mm. Descending from 2 cm (the law above): seed 1 13/20.
- The forward model replaying a val demo's own actions stays within 2 % of the state's variance for 50
  steps and is at 178 % by step 100 (`bench/forward_replay.py`): full-length rollouts ranked the oracle
  3rd-4th of 6 masks by both rollout losses, restarted every 30 steps 1st (seed 0).
- With positions only in the rollout state, the velocities came from the recorded val demo, and the
  rollout loss ranked the masks that read them first (seed 1: 100011, 0/50 at test); with every key
  predicted it ranks the oracle first of 6 (0.0199 against 0.0236-0.0343).
- MIL-aug's distances per-key normalised reached 1e3-1e20 (the exponentials at their cap); in the state's
  units its values are ~0.45-0.97 and rank.
- The forward model fitted in the state's units spent its fit on the velocities: the nut orientation's
  one-step change had R^2 0.22 and the nut position's 0.90 (seed 3's val demos, part of its fit); per dimension
  normalised, 0.76 and 0.98, and every key better. Fresh seeds 6-8: README, Square.
- One training per mask decides most misses: on seed 6's val demos, over three training seeds, a mask's
  rollout loss spreads by 5-18 % and the gaps between masks are of that size (`bench/mask_probe.py
  --repeats 3 --episodes 0`); the action loss ranks the oracle first there (0.065 +- 0.002 against
  0.095-0.199).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from mil_tune.data import DataConfig, Demo, Modality, write_split
from mil_tune.fields import NonNegFloat, NonNegInt, PosFloat, PosInt, spec
from mil_tune.tasks import robosuite_common as rc
from mil_tune.tasks.base import Controller, EvalResult, Task, pool_map

SPLIT_SEEDS = {"train": 0, "val": 1, "test": 2}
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


def _env(speed: float, timestep: float = rc.SIM_TIMESTEP, peg_half_width: float = PEG_HALF_WIDTH):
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


def set_peg_width(env, half_width: float) -> None:
    """The square peg's cross-section (its collision and visual boxes; public MuJoCo `geom_size`)."""
    model = env.sim.model
    for g in range(model.ngeom):
        if model.body_id2name(int(model.geom_bodyid[g])) == "peg1":
            model.geom_size[g, :2] = half_width


def observe(env) -> dict[str, np.ndarray]:
    data = env.sim.data
    nut = env.nuts[env.nut_id]
    obs = {"nut_pos": np.array(data.get_body_xpos(nut.root_body), np.float32),
           "nut_quat": rc.canonical_quat(np.roll(data.get_body_xquat(nut.root_body), -1)).astype(np.float32)}
    obs.update(rc.robot_obs(env))
    return obs


def reset(env, rng: np.random.Generator, o: SquareOptions, split: str) -> dict[str, np.ndarray]:
    """A fresh episode of environment `split`: start pose (tilt + noise) and nut pose from `rng`."""
    q = rc.home_qpos(env)
    q[4:7] += np.asarray(o.tilts[env_index(split)])
    q += rng.normal(0.0, o.joint_noise, q.shape)
    x, y, yaw = rng.uniform(*NUT_X), rng.uniform(*NUT_Y), rng.uniform(-o.yaw_range, o.yaw_range)
    rc.reset_robot(env, q)
    rc.set_free_body(env, env.nuts[env.nut_id].joints[0], np.array([x, y, 0.83]), rc.yaw_quat_wxyz(yaw))
    return observe(env)


def step(env, action: np.ndarray) -> tuple[dict[str, np.ndarray], bool]:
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

    def reset(self) -> None:
        pass

    def act(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        return expert_action(obs)


# --- demos (run in worker processes) ----------------------------------------------------------------------
def _rollout(env, start_rng_seed: list[int], o: SquareOptions, split: str, policy, noise_rng,
             limit: int) -> tuple[list, list, list, list, bool]:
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


def _demo_job(args: tuple[dict[str, Any], int, str, int]) -> list[Demo]:
    """Demo `index` of `split` (the expert, retried until it succeeds), then its MIL-aug replays."""
    opts, seed, split, index = args
    o = SquareOptions(**opts)
    env = _env(o.speeds[env_index(split)], o.sim_timestep, o.peg_half_width)

    def noisy_expert(obs, t, rng):
        a = expert_action(obs)
        e = a.copy()
        e[:3] = np.clip(e[:3] + o.action_noise * rng.standard_normal(3), -1.0, 1.0)
        return a, e

    for attempt in range(10):
        start = [seed, SPLIT_SEEDS[split], index, attempt]
        rows, rec, exe, nexts, ok = _rollout(env, start, o, split, noisy_expert,
                                             np.random.default_rng([*start, 1]), o.horizon)
        if ok:
            break
    demos = [_to_demo(rows, rec, nexts, ok, {"attempt": attempt, "augmented": 0, "alpha": 0.0})]
    if split == "val":
        demos += _augmented(env, o, split, start, exe)
    return demos


def _augmented(env, o: SquareOptions, split: str, start: list[int], executed: list) -> list[Demo]:
    """Open-loop replays of a val demo's executed actions with uniform noise (MIL-aug's S/F data)."""
    out = []
    for k in range(o.val_augment):
        alpha = o.aug_alphas[k % len(o.aug_alphas)] * o.aug_scale
        rng = np.random.default_rng([*start, 2, k])

        def replay(obs, t, r, alpha=alpha):
            a = np.clip(executed[t] + r.uniform(-alpha, alpha, 4), -1.0, 1.0).astype(np.float32)
            return a, a

        rows, rec, _, nexts, ok = _rollout(env, start, o, split, replay, rng, len(executed))
        out.append(_to_demo(rows, rec, nexts, ok, {"augmented": 1, "alpha": alpha}))
    return out


class Square(Task):
    """Pick the square nut up and drop it over the peg; wrist tilt and arm speed differ by environment."""

    name = "square"
    Options = SquareOptions
    options: SquareOptions
    data_version = 4
    # The dynamics losses' state: every key. A key outside it is read from the val demo at step t
    # (losses.rollout), and a recorded velocity tells the policy what the demo did next: with positions only,
    # the rollout loss ranked the masks that read the velocities first (seed 1: 100011, 0 % at test).
    state_keys = LOW_DIM_KEYS

    def data_config(self, root: Path) -> DataConfig:
        return DataConfig(
            splits={s: Path(root) / f"{s}.hdf5" for s in self.splits},
            modalities=(Modality("object", ("nut_pos", "nut_quat")), Modality("eef_pos", ("robot0_eef_pos",)),
                        Modality("eef_quat", ("robot0_eef_quat",)),
                        Modality("eef_vel_ang", ("robot0_eef_vel_ang",)),
                        Modality("eef_vel_lin", ("robot0_eef_vel_lin",)),
                        Modality("gripper", ("robot0_gripper_qpos", "robot0_gripper_qvel"))),
            oracle_mask={"object": 1, "eef_pos": 1, "eef_quat": 0, "eef_vel_ang": 0, "eef_vel_lin": 0,
                         "gripper": 1},
        )

    def synthesize(self, root: Path, seed: int, progress: bool = True) -> None:
        o = self.options
        sizes = {"train": o.n_train, "val": o.n_val, "test": o.n_test}
        opts = asdict(o)
        for split, n in sizes.items():
            jobs = [(opts, seed, split, i) for i in range(n)]
            demos = [d for ds in pool_map(_demo_job, jobs, o.workers, f"square {split}", progress) for d in ds]
            i = env_index(split)
            write_split(Path(root) / f"{split}.hdf5", demos,
                        {"env": split, "task": self.name, "seed": seed, "speed": o.speeds[i],
                         "tilt": np.array(o.tilts[i]), "val_augment": o.val_augment if split == "val" else 0})

    def evaluate(self, controller: Controller, seed: int, episodes: int, env: str = "test") -> EvalResult:
        o = self.options
        sim = _env(o.speeds[env_index(env)], o.sim_timestep, o.peg_half_width)
        successes, returns, lengths = 0, [], []
        for ep in range(episodes):
            obs = reset(sim, np.random.default_rng([seed, SPLIT_SEEDS[env], 7, ep]), o, env)
            controller.reset()
            ret, ok, steps = 0.0, False, 0
            while steps < o.horizon and not ok:
                steps += 1
                obs, ok = step(sim, controller.act(obs))
                ret -= float(np.linalg.norm(np.r_[PEG_XY, 0.86] - obs["nut_pos"]))
            successes += int(ok)
            returns.append(ret)
            lengths.append(steps)
        return EvalResult(successes / episodes, episodes, {"mean_length": float(np.mean(lengths))},
                          mean_return=float(np.mean(returns)))

    def expert_controller(self) -> ExpertController:
        return ExpertController()
