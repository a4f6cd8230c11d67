"""Reacher (the paper's MuJoCo task): a two-link planar arm brings its fingertip to a target.

Scene. gymnasium's ``Reacher-v5``: links of 0.1 m and 0.11 m on hinge joints (``joint0`` unlimited,
``joint1`` within +-3 rad), torque actions in [-1, 1]^2 (gear 200), 50 steps of 0.02 s. The reward is
gymnasium's: ``-|fingertip - target| - |a|^2`` per step; a policy's score is its mean episode reward.
After ``reset`` the episode's start is set through the simulator state (``set_state``): qpos[2:4] is the
target's (x, y) in the world and qpos[0] the first joint's angle.

Setting 1 (targeted distribution shift; ``setting=1``). The whole scene turns half a turn about the base
between environments (``arm_start="rotated"``): in train the arm starts at gymnasium's rest pose (q1, q2
within +-0.1 rad) and targets lie in the *top* half (y > 0) of the reachable annulus (``min_radius`` <= r
<= ``max_radius``); in val and test the arm starts at q1 + pi and targets lie in the *bottom* half. Every
quantity measured from the arm has the same distribution in all environments; only the target's Cartesian
position shifts. The target's distance is observed with per-step Gaussian noise (``distance_noise``, 0.02
m, as a range estimate would be; ``angle_noise`` does the same for its bearing), its Cartesian position
exactly (as motion capture would give it).

Why both. Over-specification hurts only where the shifting modality is *predictive* in training: a
shortcut that BC takes because it is cleaner than the invariant route. With noisy distances, |target_pos|
is the cleanest distance in train, and with one rest pose the Cartesian target also tells the bearing at
the start; an MLP fitted on y > 0 does not extrapolate to y < 0. Measured (bench/reacher_probe.py, BC
all-ones vs the oracle 11110, test reward over 50 episodes, mean +- std over seeds 0-2 or 0-4, success in
brackets; 50/10/10 demos):

=====================================  ======================  ======================  =====
design                                 all-ones (BC-NoMask)     oracle 11110            gap
=====================================  ======================  ======================  =====
uniform start, clean (the old default) -4.68 +- 0.46 (74 %)    -4.02 +- 0.13 (100 %)   14 %
rotated, clean                         -3.98 +- 0.20 (87 %)    -3.72 +- 0.13 (100 %)    7 %
uniform, angle_noise 0.3               -6.71 +- 0.67 (21 %)    -4.59 +- 0.25 (58 %)    32 %
rotated, angle_noise 0.2 / 0.3 / 0.5   -6.17 / -7.30 / -9.14   -3.95 / -4.21 / -4.73   36 / 42 / 48 %
                                                               (87 / 66 / 39 %)
uniform, distance_noise 0.02 (5 seeds) -7.43 +- 0.71 (8 %)     -4.31 +- 0.18 (78 %)    42 %
**rotated, distance_noise 0.02**       -7.52 +- 0.58 (10 %)    -3.89 +- 0.15 (88 %)    48 %
(5 seeds; the default)
rotated, distance_noise 0.03 (5)       -7.88 +- 0.69 (9 %)     -4.08 +- 0.18 (65 %)    48 %
rotated, angle 0.2 + distance 0.02     -7.96 +- 0.12 (1 %)     -4.09 +- 0.15 (77 %)    49 %
  the same with 100 train demos        -7.79 +- 0.47 (1 %)     -4.08 +- 0.14 (77 %)    48 %
  the same with action_noise 0         -7.88 +- 0.39 (0 %)     -4.34 +- 0.12 (43 %)    45 %
=====================================  ======================  ======================  =====

Clean, BC mostly ignores ``target_pos`` (it carries nothing the invariant modalities lack); with the
noisy distance it leans on it (lower held-out loss than the oracle's in train, ~30x the oracle's action
loss on val). Distance noise is the cheapest lever for the oracle (its success stays at ~88 %, bearing
noise costs it more); the rotated start adds the bearing shortcut and gives the oracle a fixed start
(gap 48 % vs 42 % with a uniform start). The paper's Table: BC-NoMask -9.16, OracleMask -5.10 (44 %).
``"standard"`` (gymnasium's start in every environment) shifts the target's bearing from the arm too, so
no mask generalizes (clean: BC all-ones -6.2/-5.9, oracle -6.2/-5.6 on two seeds). Five modalities, as
the paper lists them:

- ``link_angle``      (``link_angle``: [q2]) the angle between the two links, raw (joint-limited to +-3
  rad, so it never wraps). Needed: the elbow's error.
- ``target_angle``    (``target_angle``: [sin phi, cos phi]) phi = atan2(ty, tx) - q1, the target's bearing
  from the first link. As sin/cos, because phi wraps at +-pi (a raw wrapped angle jumps by 2 pi there, for
  the policy and for the forward model). Needed: the shoulder's error.
- ``target_distance`` (``target_distance``: [r]) |target|, its distance from the base, plus the per-step
  noise. Needed: the elbow's set point.
- ``joint_vel``       (``joint_vel``: [qd1, qd2]) the joints' angular velocities. Needed: damping.
- ``target_pos``      (``target_pos``: [tx, ty]) the target in Cartesian world coordinates. Redundant with
  the others for the expert and the one whose distribution shifts (y > 0 -> y < 0): it must be masked.

The first four are invariant under a rotation of the whole scene about the base, and the dynamics are
too (the arm moves in a horizontal plane), so a policy of those four trained on top-half targets meets
the same inputs on bottom-half ones. The oracle mask is every modality but ``target_pos``.
``redundant`` adds a fifth/sixth modality: ``"sincos"`` [sin q2, cos q2] (derived from ``link_angle``),
``"copy"`` a second copy of ``target_distance`` (redundant, not shifting), ``"target_copy"`` a second copy
of ``target_pos`` (redundant and shifting; masked by the oracle).

Setting 2 (``setting=2``, "standard Reacher plus RGB"): targets anywhere in the disc in every
environment (``target_split="auto"`` = ``"disc"``), gymnasium's own arm start, and four modalities:

- ``image``  (``image``: ``image_size`` x ``image_size`` x 3 uint8) a top-down render (free camera at
  distance 0.75, elevation -90, azimuth 90: image right is +x, image up is +y). Over-specifying: see
  below. The oracle masks it.
- ``joint_vel`` [qd1, qd2]; ``target_pos`` [tx, ty]; ``fingertip_to_target`` [fx - tx, fy - ty]
  (gymnasium's observation[8:10]). The target comes from a tracker with per-step error ``target_noise``
  (0.03 m), one error shared by both keys (their sum is the exact fingertip); ``tip_noise`` would add
  noise to ``fingertip_to_target`` alone.

The image's cue (``image_cue="pad"``): in the train scene the target sits on a yellow pad of radius
``pad_radius`` (0.05 m; drawn into the scene at render time, so the dynamics are untouched); in val and test
the pad lies at a random place of the annulus, drawn from its own generator (the episode is the same with
or without it). In train the pad is a cleaner target than the tracker's, so a CNN that finds it is a
shortcut; at test it is a distractor. ``"floor"`` instead turns the floor blue-grey in val/test.
Measured (3 seeds, 20/10/10 demos, 32 px; all-ones 1111 vs oracle 0111; how often the val action loss
prefers the oracle):

====================================  ======================  ======================  =====  ==========
design                                all-ones (BC-NoMask)     oracle 0111             gap    action loss
====================================  ======================  ======================  =====  ==========
no cue, exact target (the old one)    -5.46 +- 0.55 (33 %)    -5.19 +- 0.06 (46 %)     5 %   1/3
floor                                 -5.34 +- 0.45 (35 %)    -5.19 +- 0.06 (46 %)     3 %   1/3
pad 0.03                              -6.12 +- 0.40 (19 %)    -5.50 +- 0.05 (40 %)    10 %   2/3
tip_noise 0.02 / + floor / + pad 0.03  -5.51 / -5.49 / -5.85   -5.06 / -5.06 / -5.12   8 / 8 / 12 %  2/3, 3/3, 2/3
target_noise 0.03 + pad 0.03          -6.58 +- 1.28 (13 %)    -5.35 +- 0.22 (19 %)    19 %   2/3
**target_noise 0.03 + pad 0.05**      -8.06 +- 2.22 (9 %)     -5.23 +- 0.43 (20 %)    35 %   2/3
====================================  ======================  ======================  =====  ==========

With an exact low-dim target the CNN's features are all but ignored (a floor of another colour changes
nothing), so the image over-specifies only where it carries a shortcut the low-dim modalities lack. The
gap varies by seed (seed 0: -4.94 vs -4.67, the CNN did not take the pad; seeds 1, 2: -9.9 and -9.3).
The paper's Table: BC-NoMask -12.17, OracleMask -6.23.

Expert. Inverse kinematics with the elbow at q2 >= 0, then a PD law on the joint errors:
``a = clip(kp * (wrap(q1* - q1), q2* - q2) - kd * qd, -1, 1)``. It depends on (q2, phi, r, qd) only,
which is why the first four modalities of setting 1 suffice. Demos execute the expert's action plus
Gaussian noise (``action_noise``, clipped) and record the clean action, so they cover recoveries.
Success: the fingertip ends within ``success_radius`` (0.02 m) of the target.

Validation and state keys. ``state_keys`` (the dynamics losses) are the arm's state as the modalities
hold it: setting 1 ``link_angle, target_angle, joint_vel`` (the target is fixed, so phi turns with -q1 and
the dynamics are rotation invariant; r and the target's position are constants of an episode, so the
recorded values are the rollout's); setting 2 ``fingertip_to_target, joint_vel`` (the policy sees the
recorded images during rollouts). Setting 1's outer loss is the dynamics rollout (Eq. 4-6). Measured, all
31 masks of seed 0 with 2 training repeats each (``mil_tune.studies fidelity``): Spearman rho between the
loss and the test reward -0.62 for the dynamics loss, -0.46 for the action loss (-0.92 online); both rank
the oracle first (-4.02) and 11010 second (-4.92, the noisy distance dropped too). The action loss ranks
the masks that keep the Cartesian target with the joint velocities (11011, 11111: test -6.6 and -6.7, the
4th and 5th best) 29th and 28th of 31, as their per-step errors on val are large while the closed loop
still ends near the target; the rollouts rank them 9th and 16th. In the probe above both
losses prefer the oracle to all-ones on 5 of 5 seeds (rollout loss 3.4 vs 36.3); in the clean designs the
dynamics loss preferred all-ones on 1 of 3 seeds (its error then is dominated by the joint velocities of
the approach, not by the small final offset that separates the two). The forward model, fit on
(s, clean action, s') with the executed noise unexplained, has a held-out one-step error of 0.21 of the
change variance (seed 0; in the state's units, as it was first fitted, an MSE of ~0.33 from the joint
velocities, and the same masks: MIL finds 11110 on seeds 0-4 either way).
Eq. 6 in raw units or per-key normalised (MIL-aug's units) picked the same masks in every probe. Setting
2's outer loss stays the action loss: the rollout loss preferred the oracle on 0-2 of 3 seeds in every
setting-2 design (its state lacks the arm's angles, and the rollouts replay the recorded images).

Sizes and speed (2-core machine shared with other jobs, so timings are noisy). MuJoCo steps at ~30k
steps/s; one 64 px render ~4-5 ms, 32 px ~3 ms (EGL, Mesa llvmpipe). Setting 1 (50/10/10 demos, the
default; the effect is weaker with the paper's 100) synthesizes in ~1 s in-process; setting 2 (20/10/10)
in ~8 s with 2 forked workers. BC (one thread): setting 1 ~3-13 s per mask; setting 2 with the image
~17 s at 32 px and ~1.5 s/epoch at 64 px (too slow for a search: use ``image_size=32``). 50 evaluation
episodes: ~0.3 s (setting 1), ~10-12 s (setting 2, rendering). Forked workers, never after this process
rendered (Mesa hangs the child); same seed, same bytes, whatever the worker count. ``MUJOCO_GL``
defaults to ``egl``.
"""

from __future__ import annotations

import atexit
import math
import os
from collections.abc import Iterator, Mapping
from dataclasses import asdict
from pathlib import Path
from typing import Any, Literal

import numpy as np

from mil_tune.data import DataConfig, Demo, Modality, write_split
from mil_tune.errors import ConfigError
from mil_tune.fields import NonNegFloat, NonNegInt, PosFloat, PosInt, spec
from mil_tune.tasks.base import Controller, EvalResult, Metric, Task, pool_map

L1, L2 = 0.1, 0.11                 # link lengths (m), from reacher.xml
SPLIT_SEEDS = {"train": 0, "val": 1, "test": 2}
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
    image_cue: Literal["none", "pad", "floor"] = "pad"  # setting 2: what in the image shifts (see the docstring)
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

        self.env = gym.make("Reacher-v5").unwrapped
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
    Options = ReacherOptions
    options: ReacherOptions
    data_version = 1
    metric = Metric("mean_reward", label="test reward", percent=False)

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

    def sizes(self) -> dict[str, int]:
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
        return DataConfig(splits={s: Path(root) / f"{s}.hdf5" for s in self.splits},
                          modalities=self.modalities(), oracle_mask=self.oracle_mask())

    # --- data and evaluation ------------------------------------------------------------------------------
    def synthesize(self, root: Path, seed: int, progress: bool = True) -> None:
        o = self.options
        opts = asdict(o)
        for split, n in self.sizes().items():
            jobs = [(opts, seed, split, i) for i in range(n)]
            workers = min(o.workers, n) if o.setting == 2 else 1  # setting 1 is faster than a process start
            demos = list(_map(jobs, workers, f"reacher {split}", progress))
            write_split(Path(root) / f"{split}.hdf5", demos,
                        {"env": split, "task": self.name, "seed": seed, "setting": o.setting,
                         "target_half": ("top" if TOP_HALF[split] else "bottom") if self.halves else "disc",
                         "arm_start": self.arm_start})

    def evaluate(self, controller: Controller, seed: int, episodes: int, env: str = "test") -> EvalResult:
        o = self.options
        rng = np.random.default_rng([seed, SPLIT_SEEDS[env], 7])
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


def _demo_job(args: tuple[dict[str, Any], int, str, int]) -> Demo:
    opts, seed, env, index = args
    task = ReacherTask(**opts)
    o = task.options
    rng = np.random.default_rng([seed, SPLIT_SEEDS[env], index])
    sim = start_episode(task, rng, env)
    rows, nexts, actions, rewards = [], [], [], []
    obs = observe(task, sim, rng)
    for _ in range(o.horizon):
        data = sim.env.data
        a = expert_action(data.qpos[:2], data.qvel[:2], data.qpos[2:4], o.kp, o.kd)
        executed = np.clip(a + o.action_noise * rng.standard_normal(2), -1.0, 1.0)
        reward = float(sim.env.step(executed)[1])
        nxt = observe(task, sim, rng)
        rows.append(obs)
        nexts.append({k: nxt[k] for k in task.state_keys})
        actions.append(a if o.labels == "clean" else executed)
        rewards.append(reward)
        obs = nxt
    return Demo.episode(rows, actions, nexts, rewards, success=int(fingertip_distance(sim) < o.success_radius),
                        target=sim.env.data.qpos[2:4].copy())


def _map(jobs: list[Any], workers: int, desc: str, progress: bool) -> Iterator[Demo]:
    # Daemonic processes may not have children. A child forked after this process rendered hangs in its
    # first render (measured: Mesa's EGL state survives even env.close()); spawn would re-import the
    # caller's __main__, which unguarded scripts do not survive. So: fork before any render, else in-process.
    in_process = os.getpid() == _GL_PID or os.name == "nt"
    return pool_map(_demo_job, jobs, 1 if in_process else workers, desc, progress, chunksize=2)
