"""MIL-aug (S/F): the dynamics rollouts scored against the closest successful and the closest failed
validation trajectory from the same start, exp(L_s / t1) - exp(L_f / t2) (the paper's appendix).

Distances are in the state's own units by default, as Eq. 6's are: the temperatures (t1 = 0.2, t2 = 1)
are set for such distances (positions in metres: small against both, so the difference of exponentials
is close to L_s / t1 - L_f / t2 + const, a ranking). For a state that mixes units, `aug_distance: spread`
measures each key in units of its spread (`ForwardModel.key_scale`), the mean over dimensions; there the
distances are of order 1 and more, and the exponentials saturate (measured on Square).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar, Literal

import numpy as np
import torch

from mil_tune.data import Split
from mil_tune.dynamics import ForwardModel
from mil_tune.policy import MaskedPolicy
from mil_tune.validation.base import ScoringInputs
from mil_tune.validation.dynamics import DynamicsLoss, forward_model_of
from mil_tune.validation.rollouts import rollout, scored, step_distances

EXP_CAP = 50.0  # exp(50) ~ 5e21: the exponentials stay finite (exp overflows a double past ~709)
Distance = Literal["state", "spread"]


def start_groups(states: torch.Tensor, scale: torch.Tensor) -> list[list[int]]:
    """Demos that share a start state (an original val demo and its noisy copies)."""
    groups: dict[bytes, list[int]] = {}
    for d, start in enumerate(np.round((states[:, 0] / scale).numpy().astype(np.float64), 4)):
        groups.setdefault(start.tobytes(), []).append(d)
    return list(groups.values())


def _group_loss(per: dict[int, float], success: np.ndarray, t1: float, t2: float) -> float | None:
    """One start's exp(L_s / t1) - exp(L_f / t2); None where the start has no successful trajectory."""
    succ = [x for d, x in per.items() if success[d]]
    if not succ:
        return None
    fail = [x for d, x in per.items() if not success[d]]
    loss = math.exp(min(min(succ) / t1, EXP_CAP))
    if fail:
        loss -= math.exp(min(min(fail) / t2, EXP_CAP))
    return loss


def augmented_loss(policy: MaskedPolicy, model: ForwardModel, split: Split, t1: float = 0.2, t2: float = 1.0,
                   device: torch.device | str = "cpu", distance: str = "state", window: int = 0,
                   score_keys: Sequence[str] | None = None) -> float:
    """MIL-aug (S/F), averaged over validation start states.

    D_val holds successful and failed trajectories (demo attribute ``success``) that share start states.
    From each start the policy is rolled out through the forward model; L_s (L_f) is its mean squared
    state distance to the closest successful (failed) trajectory from that start. `distance`: "state"
    (Eq. 6's) or "spread" (per-key normalised), over the dimensions of `score_keys` (default: all).
    A start with no successful trajectory has no L_s and is left out; a diverged rollout is infinitely far;
    the exponents are capped at EXP_CAP so the loss stays finite.
    """
    if split.success is None or not split.success.any():
        raise ValueError("the augmented loss needs validation demos labelled success=1 (and failures)")
    if distance not in ("state", "spread"):
        raise ValueError(f"distance must be 'state' or 'spread', not {distance!r}")
    s_bar, states, valid = rollout(policy, model, split, device, window)
    scale = model.key_scale.cpu()
    groups = start_groups(states, scale)  # on the whole start state, whichever keys are scored
    s_bar, states = scored(s_bar, states, model, score_keys)
    unit = None if distance == "state" else scale[model.dims(score_keys)] if score_keys else scale
    v = torch.as_tensor(valid, dtype=torch.float64)
    losses = []
    for members in groups:
        ref = members[0]  # the members share their start state: one rollout serves them all
        per = {d: float((step_distances(s_bar[ref], states[d], unit) * v[d] * v[ref]).nansum()
                        / (v[d] * v[ref]).sum()) for d in members}
        loss = _group_loss(per, split.success, t1, t2)
        if loss is not None:
            losses.append(loss)
    return float(np.mean(losses))


@dataclass(frozen=True)
class AugmentedScorer:
    val: Split
    model: ForwardModel
    loss: AugmentedLoss
    per_epoch: bool = True

    def __call__(self, policy: MaskedPolicy, seed: int, device: torch.device | str = "cpu") -> float:
        s = self.loss
        return augmented_loss(policy, self.model, self.val, s.t1, s.t2, device, s.aug_distance, s.rollout_window,
                              s.score_keys)


@dataclass(frozen=True)
class AugmentedLoss(DynamicsLoss):
    """`dynamics_aug`: MIL-aug, on val demos labelled success=0|1, with temperatures `t1`, `t2` and the
    distance `aug_distance` ("state" or "spread"); the rollouts as `dynamics` makes them."""

    name: ClassVar[str] = "dynamics_aug"
    settings: ClassVar[tuple[str, ...]] = ("rollout_window", "score_keys", "t1", "t2", "aug_distance")
    needs_labels: ClassVar[bool] = True
    t1: float = 0.2
    t2: float = 1.0
    aug_distance: Distance = "state"

    def build(self, inputs: ScoringInputs) -> AugmentedScorer:  # type: ignore[override]
        return AugmentedScorer(inputs.val, forward_model_of(inputs), self)


__all__ = ["EXP_CAP", "AugmentedLoss", "AugmentedScorer", "augmented_loss", "start_groups"]
