"""Reacher (the paper's MuJoCo task): a two-link planar arm brings its fingertip to a target.

Scene. gymnasium's ``Reacher-v5``: torque actions in [-1, 1]^2, 50 steps of 0.02 s, gymnasium's reward
``-|fingertip - target| - |a|^2`` per step; a policy's score is its mean episode reward. After ``reset``
the start is set through the simulator state: qpos[2:4] is the target's (x, y), qpos[0] the first joint.

Setting 1 (``setting=1``, the paper's targeted shift). The scene turns half a turn about the base between
environments: in train the arm starts at rest and targets lie in the top half (y > 0) of the reachable
annulus; in val and test the arm starts at q1 + pi and targets lie in the bottom half. Five modalities:
``link_angle`` [q2], ``target_angle`` [sin phi, cos phi] (phi: the target's bearing from the first link),
``target_distance`` [r] with per-step noise ``distance_noise``, ``joint_vel`` [qd1, qd2], and the exact
``target_pos`` [tx, ty]. The first four are invariant under the rotation, and so are the dynamics;
``target_pos`` shifts, and with a noisy distance it is the cleanest one in train, so BC takes it as a
shortcut that does not extrapolate. The oracle masks it (11110). ``redundant`` adds a derived
(``sincos``) or copied (``copy``, ``target_copy``) modality.

Setting 2 (``setting=2``, standard Reacher plus RGB): targets anywhere, gymnasium's arm start; modalities
``image`` (a top-down render), ``joint_vel``, ``target_pos`` and ``fingertip_to_target``, the last two from
a tracker with per-step error ``target_noise``. In the train image the target sits on a yellow pad (drawn
at render time: the dynamics are untouched); in val and test the pad lies elsewhere, so the image is a
shortcut in train and a distractor at test. The oracle masks the image (0111).

Expert: inverse kinematics (elbow at q2 >= 0), then PD on the joint errors: a function of (q2, phi, r, qd).
Demos execute it plus Gaussian ``action_noise`` and record the clean action. Success: the fingertip ends
within ``success_radius`` of the target. Setting 2 synthesizes in forked workers, never from a process
that has rendered (Mesa hangs the child); same seed, same bytes whatever the worker count. ``MUJOCO_GL``
defaults to ``egl``. The designs measured, validation fidelity and speed: docs/tasks/reacher.md.
"""

from __future__ import annotations

import atexit
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

import numpy as np

from mil_tune.data import DataConfig, Demo, Modality
from mil_tune.errors import ConfigError
from mil_tune.fields import NonNegFloat, NonNegInt, PosFloat, PosInt, spec
from mil_tune.tasks.base import Controller, DemoJob, EvalResult, Metric, Task
from mil_tune.tasks.simulators import GYMNASIUM, MUJOCO

L1, L2 = 0.1, 0.11                 # link lengths (m), from reacher.xml
TOP_HALF = {"train": True, "val": False, "test": False}   # setting 1: where each environment's targets lie
CAMERA = {"distance": 0.75, "elevation": -90.0, "azimuth": 90.0, "lookat": (0.0, 0.0, 0.0), "trackbodyid": -1}
SIZES = {1: (50, 10, 10), 2: (20, 10, 10)}               # (train, val, test) demos when an option is 0
PAD_RGBA = np.array([0.95, 0.75, 0.1, 1.0], np.float32)  # setting 2's pad: yellow on the grey floor
FLOOR_RGBA = np.array([0.55, 0.6, 0.75, 1.0], np.float32)  # setting 2, image_cue="floor": val/test floor


@spec
class ReacherOptions:
    setting: Literal[1, 2] = 1      # 1: low-dim, top/bottom shift; 2: image + low-dim, no shift
    n_train: NonNegInt = 0          # 0: the setting's default (setting 1: 50/10/10, setting 2: 20/10/10)
    n_val: NonNegInt = 0
    n_test: NonNegInt = 0
    horizon: PosInt = 50
    image_size: PosInt = 64
    kp: PosFloat = 0.3
    kd: NonNegFloat = 0.06
    action_noise: NonNegFloat = 0.1  # std of the Gaussian noise added to the executed action in demos
    labels: Literal["clean", "executed"] = "clean"  # record the expert's action, or the noisy one executed
    target_split: Literal["auto", "halves", "disc"] = "auto"  # halves: train y > 0, val/test y < 0
    arm_start: Literal["auto", "rotated", "uniform", "standard"] = "auto"  # uniform: q1 on the whole circle
    min_radius: PosFloat = 0.05
    max_radius: PosFloat = 0.2
    success_radius: PosFloat = 0.02
    redundant: Literal["none", "sincos", "copy", "target_copy"] = "none"  # setting 1
    distance_noise: NonNegFloat = 0.02  # setting 1: std (m) of the per-step noise on the observed r
    angle_noise: NonNegFloat = 0.0      # setting 1: std (rad) of the per-step noise on the observed phi
    target_noise: NonNegFloat = 0.03    # setting 2: std (m) of the tracked target's per-step error (both keys)
    tip_noise: NonNegFloat = 0.0        # setting 2: std (m) of per-step noise on fingertip_to_target alone
    image_cue: Literal["none", "pad", "floor"] = "pad"  # setting 2: the pad under the target, or the val/test floor
    pad_radius: PosFloat = 0.05         # setting 2, image_cue="pad": the pad's radius (m)
    workers: PosInt = 2


# --- geometry and the expert --------------------------------------------------------------------------
def wrap(x: float | np.ndarray) -> Any:
    """An angle in [-pi, pi)."""
    return (np.asarray(x) + np.pi) % (2 * np.pi) - np.pi


def inverse_kinematics(target: np.ndarray) -> tuple[float, float]:
    """Joint angles (q1, q2) that put the fingertip on `target`, elbow at q2 >= 0."""
    r2 = float(target[0] ** 2 + target[1] ** 2)
    c2 = np.clip((r2 - L1 ** 2 - L2 ** 2) / (2 * L1 * L2), -1.0, 1.0)
    q2 = float(np.arccos(c2))
    q1 = math.atan2(target[1], target[0]) - math.atan2(L2 * math.sin(q2), L1 + L2 * math.cos(q2))
    return q1, q2


def expert_action(q: np.ndarray, qd: np.ndarray, target: np.ndarray, kp: float, kd: float) -> np.ndarray:
    """PD on the IK joint errors (shoulder error wrapped), clipped to the actuators' range."""
    q1s, q2s = inverse_kinematics(target)
    err = np.array([wrap(q1s - q[0]), q2s - q[1]])
    return np.clip(kp * err - kd * np.asarray(qd), -1.0, 1.0)


def sample_target(rng: np.random.Generator, top: bool | None, lo: float, hi: float) -> np.ndarray:
    """Uniform over the annulus lo <= r <= hi; `top` True: y > 0, False: y < 0, None: the whole disc."""
    while True:
        p = rng.uniform(-hi, hi, 2)
        r = float(np.hypot(*p))
        if lo <= r <= hi and (top is None or (p[1] > 0) == top) and p[1] != 0.0:
            return p


# --- the environment ------------------------------------------------------------------------------------
class Sim:
    """This process's Reacher-v5 (the unwrapped MujocoEnv) and, for images, a mujoco.Renderer on its model."""

    def __init__(self, size: int | None) -> None:
        os.environ.setdefault("MUJOCO_GL", "egl")  # headless; read when the first GL context is made
        import gymnasium as gym
        import mujoco
        from gymnasium.envs.mujoco.reacher_v5 import ReacherEnv

        env = gym.make("Reacher-v5").unwrapped
        assert isinstance(env, ReacherEnv)
        self.env = env
        self.renderer = None
        self.pad: tuple[float, float, float] | None = None   # (x, y, radius) of the rendered pad, if any
        self.ground = mujoco.mj_name2id(self.env.model, mujoco.mjtObj.mjOBJ_GEOM, "ground")
        self.ground_rgba = self.env.model.geom_rgba[self.ground].copy()
        if size:
            self.renderer = mujoco.Renderer(self.env.model, size, size)
            self.camera = mujoco.MjvCamera()  # a free camera straight above the arena
            self.camera.distance, self.camera.elevation = CAMERA["distance"], CAMERA["elevation"]
            self.camera.azimuth, self.camera.lookat[:] = CAMERA["azimuth"], CAMERA["lookat"]

    def render(self) -> np.ndarray:
        import mujoco

        assert self.renderer is not None
        self.renderer.update_scene(self.env.data, self.camera)
        scene = self.renderer.scene
        if self.pad is not None and scene.ngeom < scene.maxgeom:  # drawn only: the model is untouched
            x, y, r = self.pad
            mujoco.mjv_initGeom(scene.geoms[scene.ngeom], mujoco.mjtGeom.mjGEOM_CYLINDER, np.array([r, r, 1e-3]),
                                np.array([x, y, 2e-3]), np.eye(3).ravel(), PAD_RGBA)
            scene.ngeom += 1
        return self.renderer.render()

    def close(self) -> None:
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None
        self.env.close()


_SIM: Sim | None = None
_SIM_KEY: tuple = ()
_GL_PID = -1        # the process that made a GL context: forking it hangs the child's renderer (Mesa)


def _sim(size: int | None) -> Sim:
    """This process's simulator for images of `size` px (None: no renderer); one per process."""
    global _SIM, _SIM_KEY, _GL_PID
    key = (os.getpid(), size)
    if _SIM is not None and key == _SIM_KEY:
        return _SIM
    if _SIM is not None and _SIM_KEY[0] == os.getpid():
        _SIM.close()
    _SIM, _SIM_KEY = Sim(size), key
    if size:
        if os.getpid() != _GL_PID:  # after mujoco.egl's own exit hook (LIFO): free the context first
            atexit.register(close_sim)
        _GL_PID = os.getpid()
    return _SIM


def close_sim() -> None:
    """Release this process's simulator (and its GL context)."""
    global _SIM, _SIM_KEY
    if _SIM is not None and _SIM_KEY[0] == os.getpid():
        _SIM.close()
    _SIM, _SIM_KEY = None, ()


class ReacherTask(Task):
    """Reach a target with a two-link arm; setting 1 masks the shifting Cartesian target, setting 2 the image."""

    name = "reacher"
    simulators = (GYMNASIUM, MUJOCO)
    Options = ReacherOptions
    options: ReacherOptions
    data_version = 1
    metric = Metric("mean_reward", label="test reward", percent=False)
    pool_chunksize = 2

    def __init__(self, **options: Any) -> None:
        super().__init__(**options)
        o = self.options
        if o.setting == 2 and o.redundant != "none":
            raise ConfigError("task 'reacher' option redundant: only setting 1 has redundant modalities")
        if o.min_radius >= o.max_radius or o.max_radius > L1 + L2:
            raise ConfigError(f"task 'reacher' options min_radius < max_radius <= {L1 + L2:.2f} (the arm's reach)")

    # --- what the options resolve to ---------------------------------------------------------------------
    @property
    def state_keys(self) -> tuple[str, ...]:  # type: ignore[override]  # depends on the setting
        if self.options.setting == 1:
            return ("link_angle", "target_angle", "joint_vel")
        return ("fingertip_to_target", "joint_vel")

    @property
    def halves(self) -> bool:
        o = self.options
        return o.target_split == "halves" or (o.target_split == "auto" and o.setting == 1)

    @property
    def arm_start(self) -> str:
        o = self.options
        if o.arm_start != "auto":
            return o.arm_start
        return "rotated" if o.setting == 1 else "standard"

    def split_sizes(self) -> dict[str, int]:
        d = SIZES[self.options.setting]
        o = self.options
        return {"train": o.n_train or d[0], "val": o.n_val or d[1], "test": o.n_test or d[2]}

    def modalities(self) -> tuple[Modality, ...]:
        if self.options.setting == 2:
            return (Modality("image", ("image",)), Modality("joint_vel", ("joint_vel",)),
                    Modality("target_pos", ("target_pos",)),
                    Modality("fingertip_to_target", ("fingertip_to_target",)))
        mods = [Modality(k, (k,)) for k in ("link_angle", "target_angle", "target_distance", "joint_vel",
                                            "target_pos")]
        extra = {"sincos": "link_angle_sincos", "copy": "target_distance_copy", "target_copy": "target_pos_copy"}
        if self.options.redundant != "none":
            k = extra[self.options.redundant]
            mods.append(Modality(k, (k,)))
        return tuple(mods)

    def oracle_mask(self) -> dict[str, int]:
        masked = {"image"} if self.options.setting == 2 else {"target_pos", "target_pos_copy"}
        return {m.name: int(m.name not in masked) for m in self.modalities()}

    def data_config(self, root: Path) -> DataConfig:
        return DataConfig(splits=self.split_paths(root), modalities=self.modalities(),
                          oracle_mask=self.oracle_mask())

    # --- the template's hooks ----------------------------------------------------------------------------
    def synthesis_workers(self) -> int:
        """Setting 1 in-process (faster than a process start). Setting 2 forks its workers, but never from a
        process that has rendered: the child's first render hangs (Mesa's EGL state survives even env.close()),
        and spawn would re-import the caller's __main__, which unguarded scripts do not survive."""
        rendered = os.getpid() == _GL_PID or os.name == "nt"
        return 1 if self.options.setting == 1 or rendered else self.options.workers

    def split_attrs(self, split: str) -> dict[str, Any]:
        half = ("top" if TOP_HALF[split] else "bottom") if self.halves else "disc"
        return {"setting": self.options.setting, "target_half": half, "arm_start": self.arm_start}

    def make_demo(self, job: DemoJob) -> Demo:
        """The PD expert from the episode's start, with its sensor noise and executed-action noise."""
        o = self.options
        rng = job.rng()
        sim = start_episode(self, rng, job.split)
        rows, nexts, actions, rewards = [], [], [], []
        obs = observe(self, sim, rng)
        for _ in range(o.horizon):
            data = sim.env.data
            a = expert_action(data.qpos[:2], data.qvel[:2], data.qpos[2:4], o.kp, o.kd)
            executed = np.clip(a + o.action_noise * rng.standard_normal(2), -1.0, 1.0)
            reward = float(sim.env.step(executed)[1])
            nxt = observe(self, sim, rng)
            rows.append(obs)
            nexts.append({k: nxt[k] for k in self.state_keys})
            actions.append(a if o.labels == "clean" else executed)
            rewards.append(reward)
            obs = nxt
        return Demo.episode(rows, actions, nexts, rewards, success=int(fingertip_distance(sim) < o.success_radius),
                            target=sim.env.data.qpos[2:4].copy())

    # --- evaluation ---------------------------------------------------------------------------------------
    def evaluate(self, controller: Controller, seed: int, episodes: int, env: str = "test") -> EvalResult:
        o = self.options
        rng = self.split_rng(seed, env, 7)
        returns, dists = [], []
        for _ in range(episodes):
            sim = start_episode(self, rng, env)
            controller.reset()
            ret = 0.0
            for _ in range(o.horizon):
                a = np.asarray(controller.act(observe(self, sim, rng)), np.float64).reshape(2)
                a = np.clip(np.nan_to_num(a, nan=0.0), -1.0, 1.0)
                ret += float(sim.env.step(a)[1])
            returns.append(ret)
            dists.append(fingertip_distance(sim))
        dists_a = np.asarray(dists)
        success = float(np.mean(dists_a < o.success_radius))
        details = {"mean_reward": float(np.mean(returns)), "std_reward": float(np.std(returns)),
                   "final_distance": float(dists_a.mean())}
        return EvalResult(success, episodes, details, mean_return=float(np.mean(returns)))

    def expert_controller(self) -> ExpertController:
        return ExpertController(self.options)


class ExpertController:
    """The PD expert closed-loop, from setting 1's observations (link_angle, target_angle, ...)."""

    reads = None  # it reads any key

    def __init__(self, options: ReacherOptions) -> None:
        self.o = options

    def reset(self) -> None:
        pass

    def act(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        s, c = (float(v) for v in obs["target_angle"])
        r, q2 = float(obs["target_distance"][0]), float(obs["link_angle"][0])
        # In the frame of the first link: q1 = 0 and the target at bearing phi.
        target = np.array([r * c, r * s])
        return expert_action(np.array([0.0, q2]), np.asarray(obs["joint_vel"], np.float64), target,
                             self.o.kp, self.o.kd)


# --- episodes -------------------------------------------------------------------------------------------
def start_episode(task: ReacherTask, rng: np.random.Generator, split: str) -> Sim:
    """Reset Reacher-v5 (seeded from `rng`), then place the target (and, if uniform, the first joint)."""
    o = task.options
    sim = _sim(o.image_size if o.setting == 2 else None)
    env = sim.env
    reset_seed = int(rng.integers(2 ** 31))
    env.reset(seed=reset_seed)
    top = TOP_HALF[split] if task.halves else None
    target = sample_target(rng, top, o.min_radius, o.max_radius)
    qpos, qvel = env.data.qpos.copy(), env.data.qvel.copy()
    if task.arm_start == "uniform":
        qpos[0] = rng.uniform(-np.pi, np.pi)
    elif task.arm_start == "rotated" and task.halves and not TOP_HALF[split]:
        qpos[0] += np.pi  # the whole scene turned half a turn about the base: bottom-half targets
    qpos[2:4] = target
    env.set_state(qpos, qvel)  # runs mj_forward: body positions are current
    if o.setting == 2:  # the cue's own generator: the episode's other draws do not depend on the cue
        _set_image_cue(task, sim, np.random.default_rng([reset_seed, 5]), split, target)
    return sim


def _set_image_cue(task: ReacherTask, sim: Sim, rng: np.random.Generator, split: str, target: np.ndarray) -> None:
    """Setting 2's image cue: the pad under the target in train and anywhere in val/test; or the floor's
    colour, changed in val/test."""
    o = task.options
    sim.pad = None
    sim.env.model.geom_rgba[sim.ground] = sim.ground_rgba
    if o.image_cue == "pad":
        where = target if split == "train" else sample_target(rng, None, o.min_radius, o.max_radius)
        sim.pad = (float(where[0]), float(where[1]), o.pad_radius)
    elif o.image_cue == "floor" and split != "train":
        sim.env.model.geom_rgba[sim.ground] = FLOOR_RGBA


def fingertip_distance(sim: Sim) -> float:
    return float(np.linalg.norm((sim.env.get_body_com("fingertip") - sim.env.get_body_com("target"))[:2]))


def observe(task: ReacherTask, sim: Sim, rng: np.random.Generator | None = None) -> dict[str, np.ndarray]:
    """The observation keys of the task's setting, from the simulator's state (`rng`: sensor noise)."""
    data = sim.env.data
    q, qd, target = data.qpos[:2].copy(), data.qvel[:2].copy(), data.qpos[2:4].copy()
    f32 = lambda *xs: np.array(xs, np.float32)  # noqa: E731
    if task.options.setting == 2:
        seen = target
        if rng is not None and task.options.target_noise:
            seen = target + task.options.target_noise * rng.standard_normal(2)
        offset = sim.env.get_body_com("fingertip")[:2] - seen
        if rng is not None and task.options.tip_noise:
            offset = offset + task.options.tip_noise * rng.standard_normal(2)
        return {"image": np.ascontiguousarray(sim.render(), np.uint8), "joint_vel": f32(*qd),
                "target_pos": f32(*seen), "fingertip_to_target": f32(*offset)}
    phi = math.atan2(target[1], target[0]) - q[0]
    r = float(np.hypot(*target))
    o = task.options
    q2 = float(q[1])
    if rng is not None and (o.angle_noise or o.distance_noise):
        e = rng.standard_normal(2)
        phi, r = phi + o.angle_noise * e[0], r + o.distance_noise * e[1]
    obs = {"link_angle": f32(q2), "target_angle": f32(math.sin(phi), math.cos(phi)),
           "target_distance": f32(r), "joint_vel": f32(*qd), "target_pos": f32(*target)}
    extra = task.options.redundant
    if extra == "sincos":
        obs["link_angle_sincos"] = f32(math.sin(q[1]), math.cos(q[1]))
    elif extra == "copy":
        obs["target_distance_copy"] = obs["target_distance"].copy()
    elif extra == "target_copy":
        obs["target_pos_copy"] = obs["target_pos"].copy()
    return obs
