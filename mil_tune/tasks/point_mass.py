"""The point mass that the numpy tasks (toy, trap) steer: it moves by its clipped action each step.

Shared here so that each task module holds only its scene (what its sensors read), its expert and its
options: the demo loop and the closed-loop evaluation are the same physics in both.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from mil_tune.data import Demo
from mil_tune.tasks.base import Controller, Episode

Observe = Callable[[np.ndarray, np.ndarray], dict[str, np.ndarray]]


def clip_norm(action: np.ndarray, max_step: float) -> np.ndarray:
    """`action` scaled down to length `max_step` where it is longer (its direction kept)."""
    n = float(np.linalg.norm(action))
    return action if n <= max_step else action * (max_step / n)


def point_mass_episode(pos: np.ndarray, goal: np.ndarray, horizon: int, success_radius: float, observe: Observe,
                       act: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]) -> Demo:
    """One demo from `pos`: each step `observe(pos, vel)`, then `act(pos)` gives the (recorded, executed)
    actions and the mass moves by the executed one. Rewards are minus the distance to the goal; success:
    within `success_radius` of it at the end. The calls keep this order, so a task's random draws do too."""
    vel = np.zeros(2)
    steps: list[dict[str, np.ndarray]] = []
    nexts: list[dict[str, np.ndarray]] = []
    actions: list[np.ndarray] = []
    rewards: list[float] = []
    for _ in range(horizon):
        obs = observe(pos, vel)
        recorded, executed = act(pos)
        pos, vel = pos + executed, executed
        steps.append(obs)
        nexts.append(observe(pos, vel))
        actions.append(recorded)
        rewards.append(-float(np.linalg.norm(goal - pos)))
    return Demo.episode(steps, actions, nexts, rewards, success=int(np.linalg.norm(goal - pos) < success_radius))


def point_mass_rollout(controller: Controller, episode: tuple, horizon: int, success_radius: float,
                       clip: Callable[[np.ndarray], np.ndarray],
                       observe: Callable[[np.ndarray, np.ndarray, tuple], dict[str, np.ndarray]]) -> Episode:
    """One closed-loop episode from `episode` = (position, goal, ...): `observe(pos, vel, episode)` gives the
    policy's obs, and the mass moves by the policy's `clip`ped action. Success: within `success_radius` of the
    goal at the end; the return is minus the summed distances."""
    pos, goal = episode[0], episode[1]
    vel = np.zeros(2)
    controller.reset()
    ret = 0.0
    for _ in range(horizon):
        a = clip(np.asarray(controller.act(observe(pos, vel, episode)), np.float64).reshape(2))
        pos, vel = pos + a, a
        ret -= float(np.linalg.norm(goal - pos))
    d = float(np.linalg.norm(goal - pos))
    return Episode(d < success_radius, ret, measures={"final_distance": d})
