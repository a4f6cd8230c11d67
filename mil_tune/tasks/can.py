"""Can (robomimic's PickPlaceCan, robosuite 1.5.2): a Panda picks a can out of one bin and puts it into
its compartment of the other. The can is red or blue; two demonstrators, one worse than the other, and
each demonstrates one colour: RGB lets a policy copy the worse demonstrator on that colour.

Scene. robosuite's ``PickPlaceCan`` (the can only), a Panda with an OSC on position only (dx, dy, dz,
gripper in [-1, 1]). The can stands within ``can_range`` of a point of the first bin; its visual geom is
recoloured solid red or blue (public MuJoCo fields ``geom_matid``, ``geom_rgba``), which changes nothing
else. Each episode starts with the open gripper above the bin, so the hand camera sees the can at once.
Success (robosuite's sparse reward): the can inside its compartment and the gripper away from it.

Modalities:
- ``proprio`` end-effector position and orientation, finger positions: needed.
- ``rgb``     the side and hand cameras (``image_size`` px): where the can is, and its colour: over-specifying.
- ``depth``   the same two cameras' depth (metres, clipped at 2 m): where the can is, blind to colour: needed.
The oracle mask is ``proprio=1, rgb=0, depth=1``.

Demonstrators: one state-feedback law (no hidden phase); ``poor`` is ``good`` with its position commands
scaled by ``poor_speed``. A demo runs to ``demo_limit`` steps and is retried from a new start if it
fails; test and val episodes end at ``horizon``, which ``good`` meets and ``poor`` does not.

Environments (colour -> demonstrator; the colours alternate by episode): in ``train`` red cans are shown
by ``good`` and blue ones by ``poor``; ``val`` swaps the binding; ``test`` scores a policy on both colours.
A policy that reads RGB moves blue cans at ``poor``'s speed and runs out of time; one blind to colour
learns the mean speed, which fits the horizon. Synthesis spawns its workers (a forked renderer hangs).
What was measured and chosen (seed 0): docs/tasks/can.md.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from mil_tune.data import DataConfig, Demo, Modality
from mil_tune.fields import NonNegFloat, PosFloat, PosInt, spec
from mil_tune.tasks import robosuite_common as rc
from mil_tune.tasks.base import Controller, DemoJob, Episode, Task
from mil_tune.tasks.simulators import MUJOCO, ROBOSUITE

CAMERAS = ("agentview", "robot0_eye_in_hand")
COLOURS = {"red": (0.85, 0.08, 0.08, 1.0), "blue": (0.08, 0.15, 0.85, 1.0)}
# colour -> demonstrator, per environment; test draws the colour at random and scores the policy.
BINDINGS = {"train": {"red": "good", "blue": "poor"}, "val": {"red": "poor", "blue": "good"}, "test": {}}
CAN_CENTRE = np.array([0.1, -0.25])          # robosuite's bin1_pos (x, y)
CAN_Z = 0.86                                 # the can's centre when standing in the bin
CARRY_Z, RELEASE_Z = 1.0, 0.92
START_Z = 1.02                               # the gripper starts above the first bin
GAIN = 15.0
MAX_DEPTH = 2.0
CAN_ID = 3                                   # robosuite's object index of the can (its compartment)
PROPRIO = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos")


@spec
class CanOptions:
    n_train: PosInt = 60
    n_val: PosInt = 16
    n_test: PosInt = 16
    horizon: PosInt = 200             # evaluation step limit (test and val episodes)
    demo_limit: PosInt = 600          # a demo's step limit (the poor demonstrator needs more than `horizon`)
    image_size: PosInt = 24
    can_range: NonNegFloat = 0.02     # can x, y uniform in +-can_range around the bin's centre
    poor_speed: PosFloat = 0.35       # the poor demonstrator's position commands, scaled
    action_noise: NonNegFloat = 0.1
    sim_timestep: PosFloat = rc.SIM_TIMESTEP  # MuJoCo's physics step (s): see robosuite_common.make_env
    workers: PosInt = 2


# --- the simulator ----------------------------------------------------------------------------------------
_ENV: Any = None
_ENV_KEY: tuple[int, float] | None = None


def _env(o: CanOptions) -> Any:  # a robosuite environment
    global _ENV, _ENV_KEY
    key = (os.getpid(), o.sim_timestep)
    if key != _ENV_KEY:
        _ENV = rc.make_env("PickPlaceCan", 1.0, cameras=CAMERAS, timestep=o.sim_timestep)
        fast_rendering(_ENV)
        _ENV_KEY = key
    return _ENV


ARM_BODIES = ("robot0_link", "fixed_mount0")  # the arm's links and pedestal (the gripper is drawn)


def fast_rendering(env: Any) -> None:
    """No multisampling, reflections or shadows, and the arm's visual meshes not drawn.

    Software EGL (llvmpipe) pays per triangle: the Panda's link and pedestal meshes are ~175k of the scene's
    ~187k, and a 32 px render of both cameras took 0.5-0.8 s with them, 0.035 s without (measured under
    load ~10). The side camera then does not show the arm (its gripper and fingers are drawn), the hand
    camera sees what it saw. Geoms with alpha 0 are skipped by MuJoCo's renderer; physics is unchanged.
    """
    import mujoco

    model = env.sim.model  # robosuite's wrapper: MuJoCo's model fields, and its name mappings
    model.vis.quality.offsamples = 0
    model.mat_reflectance[:] = 0.0
    model.light_castshadow[:] = 0
    for g in range(model.ngeom):
        body = model.body_id2name(int(model.geom_bodyid[g])) or ""
        if (model.geom_group[g] == 1 and model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH
                and body.startswith(ARM_BODIES)):
            model.geom_rgba[g, 3] = 0.0


def can_geoms(env: Any) -> tuple[int, ...]:
    """The can's visual geoms (the ones a camera sees)."""
    model = env.sim.model
    obj = env.objects[env.object_id]
    return tuple(model.geom_name2id(g) for g in obj.visual_geoms)


def set_colour(env: Any, colour: str) -> None:
    """A solid colour for the can: its visual geoms drop the texture material and take the rgba."""
    model = env.sim.model
    for g in can_geoms(env):
        model.geom_matid[g] = -1
        model.geom_rgba[g] = COLOURS[colour]


def render(env: Any, size: int) -> dict[str, np.ndarray]:
    """RGB (uint8) and metric depth (float32, H x W x 1) of both cameras, top row first."""
    from robosuite.utils.camera_utils import get_real_depth_map

    out: dict[str, np.ndarray] = {}
    for cam in CAMERAS:
        rgb, depth = env.sim.render(width=size, height=size, camera_name=cam, depth=True)
        depth = np.clip(get_real_depth_map(env.sim, depth), 0.0, MAX_DEPTH)
        out[f"{cam}_image"] = np.ascontiguousarray(rgb[::-1], dtype=np.uint8)
        out[f"{cam}_depth"] = np.ascontiguousarray(depth[::-1], dtype=np.float32).reshape(size, size, 1)
    return out


def can_pos(env: Any) -> np.ndarray:
    obj = env.objects[env.object_id]
    return np.array(env.sim.data.get_body_xpos(obj.root_body))


def observe(env: Any, size: int) -> dict[str, np.ndarray]:
    robot = rc.robot_obs(env)
    obs = {k: robot[k] for k in PROPRIO}
    obs.update(render(env, size))
    return obs


def pre_position(env: Any, target: np.ndarray, steps: int = 40) -> None:
    """Before an episode: drive the open gripper to `target` (not rendered, not recorded)."""
    for _ in range(steps):
        eef = np.array(env.sim.data.get_site_xpos(rc.GRIP_SITE))
        env.step(np.concatenate([np.clip(GAIN * (target - eef), -1.0, 1.0), [-1.0]]))


def reset(env: Any, rng: np.random.Generator, o: CanOptions, colour: str) -> dict[str, np.ndarray]:
    """Can placed and coloured, then the gripper brought above the bin (the hand camera sees the can)."""
    rc.reset_robot(env, rc.home_qpos(env))
    xy = CAN_CENTRE + rng.uniform(-o.can_range, o.can_range, 2)
    obj = env.objects[env.object_id]
    rc.set_free_body(env, obj.joints[0], np.array([xy[0], xy[1], CAN_Z]), rc.yaw_quat_wxyz(rng.uniform(0, 2 * np.pi)))
    set_colour(env, colour)
    start = np.array([*(CAN_CENTRE + rng.uniform(-0.02, 0.02, 2)), START_Z])
    pre_position(env, start)
    return observe(env, o.image_size)


def step(env: Any, action: np.ndarray, size: int) -> tuple[dict[str, np.ndarray], bool]:
    a = np.clip(np.nan_to_num(np.asarray(action, np.float64).reshape(4)), -1.0, 1.0)
    _, reward, _, _ = env.step(a)
    return observe(env, size), bool(reward >= 1.0)


# --- the demonstrators ------------------------------------------------------------------------------------
def _act(target: np.ndarray, eef: np.ndarray, grip: float) -> np.ndarray:
    return np.concatenate([np.clip(GAIN * (target - eef), -1.0, 1.0), [grip]]).astype(np.float32)


def place_target(env: Any) -> np.ndarray:
    """The can's compartment centre (x, y), where both demonstrators put it."""
    return np.array(env.target_bin_placements[CAN_ID][:2])


def speed_of(demonstrator: str, o: CanOptions) -> float:
    return o.poor_speed if demonstrator == "poor" else 1.0


def expert_action(obs: Mapping[str, np.ndarray], can: np.ndarray, goal_xy: np.ndarray,
                  speed: float = 1.0) -> np.ndarray:
    """Pick the can at `can` and place it over `goal_xy`: a function of the state, no hidden phase.
    `speed` scales the position command (the poor demonstrator's), not the gripper's."""
    a = _law(obs, can, goal_xy)
    a[:3] *= speed
    return a


def _law(obs: Mapping[str, np.ndarray], can: np.ndarray, goal_xy: np.ndarray) -> np.ndarray:
    eef = np.asarray(obs["robot0_eef_pos"], np.float64)
    width, d = rc.gripper_width(obs), can - eef
    up = np.array([0.0, 0.0, 1.0])
    near_goal = float(np.linalg.norm(goal_xy - can[:2]))
    if can[2] < RELEASE_Z + 0.02 and can[1] > 0.0:                        # in the goal bin: back off
        return _act(eef + 0.1 * up, eef, -1.0)
    if 0.03 < width < 0.075 and np.linalg.norm(d) < 0.04:                  # holding the can
        exy = goal_xy - can[:2]
        if near_goal < 0.01:
            grip = -1.0 if can[2] < RELEASE_Z + 0.04 else 1.0
            return _act(np.array([eef[0] + exy[0], eef[1] + exy[1], eef[2] - 0.05]), eef, grip)
        lift = eef[2] + (CARRY_Z - can[2])
        xy = eef[:2] + (exy if can[2] > CARRY_Z - 0.05 else 0.0)
        return _act(np.array([xy[0], xy[1], lift]), eef, 1.0)
    if width < 0.03:                                                      # closed on nothing: retry
        return _act(eef + 0.05 * up, eef, -1.0)
    exy_c = float(np.linalg.norm(d[:2]))
    target = can + (0.0 if exy_c < 0.01 else 0.04 if exy_c < 0.02 else 0.1) * up
    close = np.linalg.norm(d) < 0.012 or (width < 0.075 and np.linalg.norm(d) < 0.02)
    return _act(target, eef, 1.0 if close else -1.0)


class ExpertController:
    """A demonstrator as a closed-loop controller (it reads the can's position from the simulator)."""

    reads = None  # it reads any key

    def __init__(self, demonstrator: str, options: CanOptions) -> None:
        self.demonstrator, self.o = demonstrator, options

    def reset(self) -> None:
        pass

    def act(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        env = _env(self.o)
        return expert_action(obs, can_pos(env), place_target(env), speed_of(self.demonstrator, self.o))


def draw_episode(index: int, split: str) -> tuple[str, str]:
    """(colour, demonstrator) of episode `index`; the colours alternate, so every split is half red, half
    blue whatever its size (a coin per episode left 14 of the first 20 test episodes blue). The test
    environment has no demonstrator."""
    colour = ("red", "blue")[index % 2]
    return colour, BINDINGS[split].get(colour, "good")


def _attempt(o: CanOptions, rng: np.random.Generator, colour: str, who: str) -> Demo:
    env = _env(o)
    obs = reset(env, rng, o, colour)
    goal, speed = place_target(env), speed_of(who, o)
    rows, actions, nexts = [], [], []
    ok = False
    for _ in range(o.demo_limit):
        a = expert_action(obs, can_pos(env), goal, speed)
        e = a.copy()
        e[:3] = np.clip(e[:3] + speed * o.action_noise * rng.standard_normal(3), -1.0, 1.0)
        nxt, ok = step(env, e, o.image_size)
        rows.append(obs)
        actions.append(a)
        nexts.append({k: nxt[k] for k in PROPRIO})
        obs = nxt
        if ok:
            break
    return Demo.episode(rows, actions, nexts, colour=colour, demonstrator=who, success=int(ok))


class Can(Task):
    """Pick and place a red or blue can; the colour says which demonstrator showed it."""

    name = "can"
    simulators = (MUJOCO, ROBOSUITE)
    episodes_apart = True
    episode_groups = ("per_colour", tuple(COLOURS))
    Options = CanOptions
    options: CanOptions
    data_version = 4
    state_keys = PROPRIO
    pool_start = "spawn"  # a forked renderer hangs where this process has rendered (see base.pool_map)

    def data_config(self, root: Path) -> DataConfig:
        return DataConfig(
            splits=self.split_paths(root),
            modalities=(Modality("proprio", self.state_keys),
                        Modality("rgb", tuple(f"{c}_image" for c in CAMERAS)),
                        Modality("depth", tuple(f"{c}_depth" for c in CAMERAS))),
            oracle_mask={"proprio": 1, "rgb": 0, "depth": 1},
        )

    # --- the template's hooks ------------------------------------------------------------------------------
    def make_demo(self, job: DemoJob) -> Demo:
        """The episode's demonstrator, retried from a new start until it succeeds (a demo stuck for
        `demo_limit` steps would teach standing still)."""
        colour, who = draw_episode(job.index, job.split)
        for attempt in range(10):
            demo = _attempt(self.options, job.rng(attempt), colour, who)
            if demo.attrs["success"]:
                break
        demo.attrs["attempt"] = attempt
        return demo

    def split_attrs(self, split: str) -> dict[str, Any]:
        return {"binding": str(BINDINGS[split]), "poor_speed": self.options.poor_speed}

    def run_episodes(self, controller: Controller, seed: int, env: str, indices: range) -> list[Episode]:
        o = self.options
        sim = _env(o)
        out = []
        for ep in indices:
            colour, _ = draw_episode(ep, env)
            obs = reset(sim, self.split_rng(seed, env, 7, ep), o, colour)
            controller.reset()
            ok, t = False, 0
            while t < o.horizon and not ok:
                t += 1
                obs, ok = step(sim, controller.act(obs), o.image_size)
            out.append(Episode(ok, group=colour, measures={"mean_length": t}))
        return out

    def expert_controller(self, demonstrator: str = "good") -> ExpertController:
        return ExpertController(demonstrator, self.options)
