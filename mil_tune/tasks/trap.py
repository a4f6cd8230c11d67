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
field. In val that correction is wrong, so it adds the field's variance to the offset's error: masking
proprio (Psi^0 = 011) has a much lower validation loss than all-ones (111). Cyclic order keeps proprio
off; with proprio off the noisy goal only hurts (011 > 001: it is used to guess the position), and the
shortcut alone (001) beats dropping it (000). 001 is a strict local minimum of single flips (101, 011 and
000 are all worse), while the oracle 110 has the lowest validation loss of all masks. Gauss-Southwell
trains every flip of 111 at once and sees 110 directly. The random rule is trapped when its first bit is
proprio, and finds the oracle when it starts with the shortcut (or with the goal, whose flip 101 loses).

Landscape and endpoints (`bench/trap_probe.py`: configs/trap.yaml, seeds 0-4, every search through
`run_search`; val action loss x 1e3; test success over 100 episodes per mask; wall s on 2 shared cores)::

    mask  val action loss x1e3 (mean ± std)  per seed                        test success
    000    4.095 ± 0.355              3.426  4.330  4.409  4.256  4.053        0.0%
    001    0.980 ± 0.126              0.741  1.105  1.040  0.978  1.036        0.0%
    010    3.309 ± 0.118              3.092  3.416  3.344  3.402  3.290        1.8%
    011    2.265 ± 0.063              2.293  2.305  2.333  2.153  2.244        0.0%
    100    2.067 ± 0.161              1.860  2.346  2.070  2.088  1.973        0.4%
    101    5.677 ± 0.289              5.976  5.451  5.459  5.417  6.080        0.0%
    110    0.396 ± 0.013              0.385  0.410  0.391  0.412  0.382      100.0%  <- oracle
    111    5.457 ± 0.349              5.909  5.132  5.371  5.056  5.817        0.0%

    rule (reuse on)   endpoint per seed        oracle  trainings  wall s  test success
    cyclic            001 001 001 001 001       0/5         5.0    64.1    0.0%
    random            110 001 110 110 001       3/5         4.4    60.2   60.0%
    gauss_southwell   110 110 110 110 110       5/5         6.0    90.2  100.0%

Every seed: L(011) < L(111) (ratio 2.2-2.6) and the oracle lowest (next: 001, 1.9-2.7 x the oracle's).
A rule's trial and the exhaustive search's trial of the same mask had identical losses (same seed).

With `--set validation.loss=dynamics` (Eq. 6 through the forward model; seeds 0-2, x 1e3) the trap is the
same: 110 = 11.8 ± 0.1, 001 = 243 ± 46, 011 = 585 ± 19, 111 = 877 ± 25, 101 = 1017 ± 24, 010 = 569 ± 32,
000 = 989 ± 117, 100 = 910 ± 61; cyclic ends at 001 on 3/3, random at 110 on 2/3, gauss_southwell at 110 on
3/3 (5.0, 4.3 and 6.0 trainings).

What the trap needs (measured with `task.options` overrides, 3-5 seeds each, val action loss x 1e3):
- a noisy goal: with `goal_noise=0` the all-ones policy acts on the exact goal - position and 111 = 0.04
  against 011 = 3.03 (no trap); any noise flips it to the crisp shortcut (`goal_noise=0.04`: 111 = 4.0,
  011 = 2.8). Less noise lowers the oracle's floor but narrows the trap (`goal_noise=0.08`: 110 = 0.28,
  111/011 = 2.1x; 0.15: 110 = 0.68, 111/011 = 2.6x, and 001 only 1.1x the oracle on seed 0); 0.1
  balances the two margins.
- the training room's field: with `bias_amp=0` (the shortcut exact in training) every shortcut user leans
  on it alike, 111 = 1.98, 011 = 1.96, 101 = 1.98, 001 = 2.01 (spread 0.01-0.04), a coin flip for cyclic's
  first comparison. The plainer design (`bias_amp=0, goal_noise=0, scene_shift=1`: val/test scenes moved
  off the training workspace, so proprio's residual uses extrapolate) does not trap either: 111 = 1.98 ±
  0.43 against 011 = 1.86 ± 0.05, and 011 < 111 on 1 seed of 3.

The oracle mask is ``proprio=1, goal=1, shortcut=0``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mil_tune.data import DataConfig, Demo, Modality, write_split
from mil_tune.fields import NonNegFloat, PosFloat, PosInt, spec
from mil_tune.tasks.base import Controller, EvalResult, Task
from mil_tune.tasks.base import progress as progress_bar
from mil_tune.tasks.toy import point_mass_demo, point_mass_rollouts

SPLIT_SEEDS = {"train": 0, "val": 1, "test": 2}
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
            splits={s: Path(root) / f"{s}.hdf5" for s in self.splits},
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
        n = float(np.linalg.norm(action))
        return action if n <= self.options.max_step else action * (self.options.max_step / n)

    def expert(self, pos: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """The demonstrator knows the true goal and position."""
        return self._clip(self.options.gain * (goal - pos))

    def _demo(self, rng: np.random.Generator, env: str) -> Demo:
        o = self.options
        pos, goal = self._reset(rng, env)
        vel = np.zeros(2)
        steps: list[dict[str, np.ndarray]] = []
        nexts: list[dict[str, np.ndarray]] = []
        actions, rewards = [], []
        for _ in range(o.horizon):
            obs = self._obs(rng, pos, vel, goal, env)
            a = self.expert(pos, goal)
            # The expert's action is recorded; a perturbed one is executed, so demos cover recoveries.
            executed = self._clip(a + o.action_noise * rng.standard_normal(2))
            pos, vel = pos + executed, executed
            steps.append(obs)
            nexts.append(self._obs(rng, pos, vel, goal, env))
            actions.append(a)
            rewards.append(-float(np.linalg.norm(goal - pos)))
        return point_mass_demo(steps, actions, nexts, rewards, success=np.linalg.norm(goal - pos) < o.success_radius)

    def synthesize(self, root: Path, seed: int, progress: bool = True) -> None:
        o = self.options
        sizes = {"train": o.n_train, "val": o.n_val, "test": o.n_test}
        for split, n in sizes.items():
            rng = np.random.default_rng([seed, SPLIT_SEEDS[split]])
            demos = [self._demo(rng, split)
                     for _ in progress_bar(range(n), n, f"trap {split}", progress)]
            offset = np.zeros(2) if split == "train" else self.shortcut_bias(np.zeros(2), split)
            write_split(Path(root) / f"{split}.hdf5", demos,
                        {"env": split, "task": self.name, "seed": seed, "shortcut_offset": offset,
                         "shortcut_field_amp": o.bias_amp if split == "train" else 0.0})

    def evaluate(self, controller: Controller, seed: int, episodes: int, env: str = "test") -> EvalResult:
        rng = np.random.default_rng([seed, SPLIT_SEEDS[env], 7])
        return point_mass_rollouts(
            controller, episodes, self.options.horizon, self.options.success_radius, self._clip,
            start=lambda: self._reset(rng, env),
            observe=lambda pos, vel, episode: self._obs(rng, pos, vel, episode[1], env))
