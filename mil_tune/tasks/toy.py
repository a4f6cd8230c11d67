"""Toy reach: a 2-D point mass steered to a goal. Generated with numpy in about a second.

Modalities (and why each is there):
- ``proprio``  position and velocity: needed.
- ``goal``     the goal position: needed.
- ``goal_copy`` a marker that sits on the goal in the training environment but at a fixed offset from it
  in the validation and test environments: the spurious shortcut MIL must mask.
- ``distractor`` a per-episode sensor reading unrelated to the task whose distribution shifts between
  environments (think exposure or room temperature): irrelevant, and harmful where it shifts.

The oracle mask is ``proprio=1, goal=1, goal_copy=0, distractor=0``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from mil_tune.data import DataConfig, Demo, Modality
from mil_tune.fields import NonNegFloat, NonNegInt, PosFloat, PosInt, spec
from mil_tune.tasks.base import Controller, Episode, Task
from mil_tune.tasks.base import progress as progress_bar
from mil_tune.tasks.point_mass import clip_norm, point_mass_episode, point_mass_rollout

# Per environment: where the goal marker sits relative to the goal, and the distractor's mean.
ENVIRONMENTS: dict[str, dict[str, np.ndarray]] = {
    "train": {"marker_offset": np.array([0.0, 0.0]), "distractor_mean": np.array([0.0, 0.0, 0.0])},
    "val": {"marker_offset": np.array([0.5, -0.5]), "distractor_mean": np.array([1.5, -1.5, 1.5])},
    "test": {"marker_offset": np.array([-0.5, 0.5]), "distractor_mean": np.array([-1.5, 1.5, 1.5])},
}


@spec
class ToyOptions:
    n_train: PosInt = 100
    n_val: PosInt = 20
    n_test: PosInt = 20
    horizon: PosInt = 30
    max_step: PosFloat = 0.3
    gain: PosFloat = 0.3
    action_noise: NonNegFloat = 0.03
    success_radius: PosFloat = 0.1
    val_augment: NonNegInt = 0  # MIL-aug: noisy rollouts per val demo, from its start, labelled success or failure


class ToyReach(Task):
    """A point mass reaching a goal, with a spurious goal marker and a shifting distractor."""

    name = "toy"
    episodes_apart = True
    Options = ToyOptions
    state_keys = ("pos", "vel")
    failure_replays_option = "val_augment"
    options: ToyOptions

    def data_config(self, root: Path) -> DataConfig:
        return DataConfig(
            splits=self.split_paths(root),
            modalities=(Modality("proprio", ("pos", "vel")), Modality("goal", ("goal",)),
                        Modality("goal_copy", ("goal_marker",)), Modality("distractor", ("distractor",))),
            oracle_mask={"proprio": 1, "goal": 1, "goal_copy": 0, "distractor": 0},
        )

    # --- environment -------------------------------------------------------------------------------
    def _reset(self, rng: np.random.Generator, env: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        pos = rng.uniform(-1.0, 1.0, 2)
        while True:
            goal = rng.uniform(-1.0, 1.0, 2)
            if np.linalg.norm(goal - pos) > 0.4:
                break
        spec = ENVIRONMENTS[env]
        distractor = spec["distractor_mean"] + 0.3 * rng.standard_normal(3)
        return pos, goal, distractor

    def _obs(self, pos: np.ndarray, vel: np.ndarray, goal: np.ndarray, distractor: np.ndarray,
             env: str) -> dict[str, np.ndarray]:
        return {"pos": pos.astype(np.float32), "vel": vel.astype(np.float32), "goal": goal.astype(np.float32),
                "goal_marker": (goal + ENVIRONMENTS[env]["marker_offset"]).astype(np.float32),
                "distractor": distractor.astype(np.float32)}

    def _clip(self, action: np.ndarray) -> np.ndarray:
        return clip_norm(action, self.options.max_step)

    def expert(self, pos: np.ndarray, goal: np.ndarray) -> np.ndarray:
        return self._clip(self.options.gain * (goal - pos))

    def _demo(self, rng: np.random.Generator, env: str, start: tuple, noise: float = 0.0) -> Demo:
        """The expert's demo from `start`; with `noise` > 0, an augmented one: uniform action noise, actions
        recorded as executed."""
        o = self.options
        pos, goal, distractor = start

        def act(at: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            a = self.expert(at, goal)
            # The expert's action is recorded; a perturbed one is executed, so demos cover recoveries.
            executed = self._clip(a + o.action_noise * rng.standard_normal(2))
            if noise > 0:
                executed = self._clip(a + rng.uniform(-noise, noise, 2))
            return (executed if noise > 0 else a), executed

        return point_mass_episode(pos, goal, o.horizon, o.success_radius,
                                  lambda at, vel: self._obs(at, vel, goal, distractor, env), act)

    # --- the template's hooks ----------------------------------------------------------------------
    def split_demos(self, seed: int, split: str, count: int, progress: bool) -> list[Demo]:
        """All demos of a split from one generator (numpy is faster than a worker start)."""
        o = self.options
        rng = self.split_rng(seed, split)
        demos = []
        for _ in progress_bar(range(count), count, f"toy {split}", progress):
            start = self._reset(rng, split)
            demos.append(self._demo(rng, split, start))
            if split == "val":  # the paper's alphas, as fractions of the largest step
                for k in range(o.val_augment):
                    demos.append(self._demo(rng, split, start, noise=(0.1, 0.5, 1.0)[k % 3] * o.max_step))
        return demos

    def split_attrs(self, split: str) -> dict[str, Any]:
        env = ENVIRONMENTS[split]
        return {"marker_offset": env["marker_offset"], "distractor_mean": env["distractor_mean"]}

    def run_episodes(self, controller: Controller, seed: int, env: str, indices: range) -> list[Episode]:
        o = self.options
        rng = self.split_rng(seed, env, 7)
        starts = [self._reset(rng, env) for _ in range(indices.stop)]  # the earlier ones too: same in any chunk
        return [point_mass_rollout(controller, starts[i], o.horizon, o.success_radius, self._clip,
                                   lambda pos, vel, episode: self._obs(pos, vel, episode[1], episode[2], env))
                for i in indices]
