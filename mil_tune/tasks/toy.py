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

from collections.abc import Callable
from pathlib import Path

import numpy as np

from mil_tune.data import DataConfig, Demo, Modality, write_split
from mil_tune.fields import NonNegFloat, NonNegInt, PosFloat, PosInt, spec
from mil_tune.tasks.base import Controller, EvalResult, Task
from mil_tune.tasks.base import progress as progress_bar

# Per environment: where the goal marker sits relative to the goal, and the distractor's mean.
ENVIRONMENTS: dict[str, dict[str, np.ndarray]] = {
    "train": {"marker_offset": np.array([0.0, 0.0]), "distractor_mean": np.array([0.0, 0.0, 0.0])},
    "val": {"marker_offset": np.array([0.5, -0.5]), "distractor_mean": np.array([1.5, -1.5, 1.5])},
    "test": {"marker_offset": np.array([-0.5, 0.5]), "distractor_mean": np.array([-1.5, 1.5, 1.5])},
}
SPLIT_SEEDS = {"train": 0, "val": 1, "test": 2}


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
    Options = ToyOptions
    state_keys = ("pos", "vel")
    options: ToyOptions

    def data_config(self, root: Path) -> DataConfig:
        return DataConfig(
            splits={s: Path(root) / f"{s}.hdf5" for s in self.splits},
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
        n = float(np.linalg.norm(action))
        return action if n <= self.options.max_step else action * (self.options.max_step / n)

    def expert(self, pos: np.ndarray, goal: np.ndarray) -> np.ndarray:
        return self._clip(self.options.gain * (goal - pos))

    def _demo(self, rng: np.random.Generator, env: str, start: tuple | None = None, noise: float = 0.0) -> Demo:
        """The expert's demo; with `noise` > 0, an augmented one: uniform action noise, actions as executed."""
        o = self.options
        pos, goal, distractor = start if start is not None else self._reset(rng, env)
        pos, goal, distractor = pos.copy(), goal.copy(), distractor.copy()
        vel = np.zeros(2)
        steps: list[dict[str, np.ndarray]] = []
        nexts: list[dict[str, np.ndarray]] = []
        actions, rewards = [], []
        for _ in range(o.horizon):
            obs = self._obs(pos, vel, goal, distractor, env)
            a = self.expert(pos, goal)
            # The expert's action is recorded; a perturbed one is executed, so demos cover recoveries.
            executed = self._clip(a + o.action_noise * rng.standard_normal(2))
            if noise > 0:
                executed = self._clip(a + rng.uniform(-noise, noise, 2))
            pos, vel = pos + executed, executed
            steps.append(obs)
            nexts.append(self._obs(pos, vel, goal, distractor, env))
            actions.append(executed if noise > 0 else a)
            rewards.append(-float(np.linalg.norm(goal - pos)))
        return point_mass_demo(steps, actions, nexts, rewards, success=np.linalg.norm(goal - pos) < o.success_radius)

    def synthesize(self, root: Path, seed: int, progress: bool = True) -> None:
        o = self.options
        sizes = {"train": o.n_train, "val": o.n_val, "test": o.n_test}
        for split, n in sizes.items():
            rng = np.random.default_rng([seed, SPLIT_SEEDS[split]])
            demos = []
            for _ in progress_bar(range(n), n, f"toy {split}", progress):
                start = self._reset(rng, split)
                demos.append(self._demo(rng, split, start))
                if split == "val":  # the paper's alphas, as fractions of the largest step
                    for k in range(o.val_augment):
                        demos.append(self._demo(rng, split, start, noise=(0.1, 0.5, 1.0)[k % 3] * o.max_step))
            env = ENVIRONMENTS[split]
            write_split(Path(root) / f"{split}.hdf5", demos,
                        {"env": split, "task": self.name, "seed": seed,
                         "marker_offset": env["marker_offset"], "distractor_mean": env["distractor_mean"]})

    def evaluate(self, controller: Controller, seed: int, episodes: int, env: str = "test") -> EvalResult:
        rng = np.random.default_rng([seed, SPLIT_SEEDS[env], 7])
        return point_mass_rollouts(
            controller, episodes, self.options.horizon, self.options.success_radius, self._clip,
            start=lambda: self._reset(rng, env),
            observe=lambda pos, vel, episode: self._obs(pos, vel, episode[1], episode[2], env))


def point_mass_rollouts(controller: Controller, episodes: int, horizon: int, success_radius: float,
                        clip: Callable[[np.ndarray], np.ndarray], start: Callable[[], tuple],
                        observe: Callable[[np.ndarray, np.ndarray, tuple], dict[str, np.ndarray]]) -> EvalResult:
    """Closed-loop episodes of a point mass that moves by its (clipped) action each step, as toy and trap
    share: `start()` gives an episode's (position, goal, ...), `observe(pos, vel, episode)` the policy's obs.
    Success: within `success_radius` of the goal at the end; the return is minus the summed distances."""
    successes, returns, dists = 0, [], []
    for _ in range(episodes):
        episode = start()
        pos, goal = episode[0], episode[1]
        vel = np.zeros(2)
        controller.reset()
        ret = 0.0
        for _ in range(horizon):
            a = clip(np.asarray(controller.act(observe(pos, vel, episode)), np.float64).reshape(2))
            pos, vel = pos + a, a
            ret -= float(np.linalg.norm(goal - pos))
        d = float(np.linalg.norm(goal - pos))
        successes += d < success_radius
        returns.append(ret)
        dists.append(d)
    return EvalResult(successes / episodes, episodes, {"final_distance": float(np.mean(dists))},
                      mean_return=float(np.mean(returns)))


def point_mass_demo(steps: list[dict[str, np.ndarray]], actions: list[np.ndarray],
                    nexts: list[dict[str, np.ndarray]], rewards: list[float], success: bool) -> Demo:
    """One point-mass episode (toy, trap) as a Demo: rows stacked, done at the last step, success labelled."""
    return Demo.episode(steps, actions, nexts, rewards, success=int(success))
