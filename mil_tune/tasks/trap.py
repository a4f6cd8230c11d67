"""Trap reach: a 2-D point mass steered to a goal, built so that cyclic coordinate descent is trapped.

The paper's limitation (Algorithm 1 from all-ones, bit by bit, keeping Psi^0 only if strictly better) on a
real task: synthesized demos, BC-trained policies, the project's own `fit` and `action_loss`.

Modalities, in the order the bits are visited:
- ``proprio`` (position, velocity): needed, the expert acts on goal - position.
- ``goal``: needed, but seen by a noisy detector (fresh Gaussian noise of std `goal_noise` every step). A
  policy can act on it (closed-loop the noise averages out), but its per-step action error has a floor.
- ``shortcut`` (``goal_rel``): a relative-goal sensor, noise-free, so a policy that has it prefers it to
  the noisy goal. In the training room it reads goal - position + kappa(position), a smooth distortion field
  (amplitude `bias_amp`, `bias_freq` periods per unit; each axis driven by the other axis's position) that
  proprio lets a policy undo. In the val and test rooms the field is gone and the sensor is off by a
  constant offset instead (`val_offset`, `test_offset`, in opposite directions): the spurious shortcut.

Why it traps. With the shortcut on, a policy leans on it and uses proprio to subtract the training room's
field; in val that correction is wrong, so masking proprio (011) beats all-ones (111) and cyclic order
keeps proprio off. From there the noisy goal only hurts (011 > 001) and the shortcut alone beats dropping
it (001 < 000): 001 is a strict local minimum of single flips, while the oracle 110 has the lowest
validation loss of all masks. Gauss-Southwell trains every flip of 111 at once and sees 110 directly.

The oracle mask is ``proprio=1, goal=1, shortcut=0``. The measured landscape, each rule's endpoints and
what the trap needs (seeds 0-4): docs/tasks/trap.md.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from mil_tune.data import DataConfig, Demo, Modality
from mil_tune.fields import NonNegFloat, PosFloat, PosInt, spec
from mil_tune.tasks.base import Controller, EvalResult, Task
from mil_tune.tasks.base import progress as progress_bar
from mil_tune.tasks.point_mass import clip_norm, point_mass_episode, point_mass_rollout

# The val and test rooms' shortcut offsets point in opposite directions: a policy cannot learn one from the other.
OFFSET_DIRECTION = {"val": np.array([1.0, -1.0]) / np.sqrt(2), "test": np.array([-1.0, 1.0]) / np.sqrt(2)}
FIELD_PHASE = np.array([0.3, 1.1])  # any phase; fixed so the training room's field is the same for every seed


@spec
class TrapOptions:
    n_train: PosInt = 100
    n_val: PosInt = 30
    n_test: PosInt = 30
    horizon: PosInt = 30
    max_step: PosFloat = 0.5
    gain: PosFloat = 0.15
    action_noise: NonNegFloat = 0.03
    goal_noise: NonNegFloat = 0.1  # std of the goal detector's per-step noise
    bias_amp: NonNegFloat = 0.4  # amplitude of the shortcut's distortion field in the training room
    bias_freq: NonNegFloat = 0.5  # its periods per unit of position
    val_offset: NonNegFloat = 0.3  # the shortcut's constant offset in the val room
    test_offset: NonNegFloat = 0.8  # ... and in the test room
    scene_shift: float = 0.0  # val/test starts and goals drawn from the workspace moved this far along x
    success_radius: PosFloat = 0.2


class TrapReach(Task):
    """A point mass reaching a noisily seen goal, with a relative-goal shortcut distorted differently per room."""

    name = "trap"
    Options = TrapOptions
    state_keys = ("pos", "vel")
    options: TrapOptions

    def data_config(self, root: Path) -> DataConfig:
        return DataConfig(
            splits=self.split_paths(root),
            modalities=(Modality("proprio", ("pos", "vel")), Modality("goal", ("goal",)),
                        Modality("shortcut", ("goal_rel",))),
            oracle_mask={"proprio": 1, "goal": 1, "shortcut": 0},
        )

    # --- environment -------------------------------------------------------------------------------
    def shortcut_bias(self, pos: np.ndarray, env: str) -> np.ndarray:
        """What the shortcut sensor adds to goal - position: a field of the position in training (each
        axis driven by the other axis's position), a constant offset in val and test."""
        o = self.options
        if env == "train":
            return o.bias_amp * np.sin(2 * np.pi * o.bias_freq * pos[::-1] + FIELD_PHASE)
        return (o.val_offset if env == "val" else o.test_offset) * OFFSET_DIRECTION[env]

    def _reset(self, rng: np.random.Generator, env: str) -> tuple[np.ndarray, np.ndarray]:
        shift = np.array([0.0 if env == "train" else self.options.scene_shift, 0.0])
        pos = rng.uniform(-1.0, 1.0, 2) + shift
        while True:
            goal = rng.uniform(-1.0, 1.0, 2) + shift
            if np.linalg.norm(goal - pos) > 0.4:
                return pos, goal

    def _obs(self, rng: np.random.Generator, pos: np.ndarray, vel: np.ndarray, goal: np.ndarray,
             env: str) -> dict[str, np.ndarray]:
        seen_goal = goal + self.options.goal_noise * rng.standard_normal(2)
        return {"pos": pos.astype(np.float32), "vel": vel.astype(np.float32), "goal": seen_goal.astype(np.float32),
                "goal_rel": (goal - pos + self.shortcut_bias(pos, env)).astype(np.float32)}

    def _clip(self, action: np.ndarray) -> np.ndarray:
        return clip_norm(action, self.options.max_step)

    def expert(self, pos: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """The demonstrator knows the true goal and position."""
        return self._clip(self.options.gain * (goal - pos))

    def _demo(self, rng: np.random.Generator, env: str) -> Demo:
        o = self.options
        pos, goal = self._reset(rng, env)

        def act(at: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            a = self.expert(at, goal)
            # The expert's action is recorded; a perturbed one is executed, so demos cover recoveries.
            return a, self._clip(a + o.action_noise * rng.standard_normal(2))

        return point_mass_episode(pos, goal, o.horizon, o.success_radius,
                                  lambda at, vel: self._obs(rng, at, vel, goal, env), act)

    # --- the template's hooks ----------------------------------------------------------------------
    def split_demos(self, seed: int, split: str, count: int, progress: bool) -> list[Demo]:
        """All demos of a split from one generator (numpy is faster than a worker start)."""
        rng = self.split_rng(seed, split)
        return [self._demo(rng, split) for _ in progress_bar(range(count), count, f"trap {split}", progress)]

    def split_attrs(self, split: str) -> dict[str, Any]:
        offset = np.zeros(2) if split == "train" else self.shortcut_bias(np.zeros(2), split)
        return {"shortcut_offset": offset, "shortcut_field_amp": self.options.bias_amp if split == "train" else 0.0}

    def evaluate(self, controller: Controller, seed: int, episodes: int, env: str = "test") -> EvalResult:
        """Episodes in order: the sensor noise draws from the stream that draws the starts (not `episodes_apart`)."""
        o = self.options
        rng = self.split_rng(seed, env, 7)
        return self.summarize([point_mass_rollout(controller, self._reset(rng, env), o.horizon, o.success_radius,
                                                  self._clip,
                                                  lambda pos, vel, episode: self._obs(rng, pos, vel, episode[1], env))
                               for _ in range(episodes)])
