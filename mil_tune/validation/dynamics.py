"""The dynamics loss (Eq. 4-6): the policy rolled out through a forward model from each val demo's start,
scored by its mean squared distance to the demo's recorded states."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

from mil_tune.validation.base import ScoringInputs, ValidationLoss

if TYPE_CHECKING:
    import torch

    from mil_tune.data import Split
    from mil_tune.dynamics import ForwardModel
    from mil_tune.policy import MaskedPolicy


def dynamics_loss(policy: MaskedPolicy, model: ForwardModel, split: Split, device: torch.device | str = "cpu",
                  window: int = 0, score_keys: Sequence[str] | None = None) -> float:
    """Eq. 6: the mean over D_val's steps of ||s_bar_t - s_t||^2 (`window`: see `rollout`), over the
    dimensions of `score_keys` (default: the whole state; the rollout itself always predicts all of it)."""
    import torch

    from mil_tune.validation.rollouts import rollout, scored, step_distances

    s_bar, states, valid = rollout(policy, model, split, device, window)
    return float(step_distances(*scored(s_bar, states, model, score_keys))[torch.as_tensor(valid)].mean())


@dataclass(frozen=True)
class DynamicsScorer:
    val: Split
    model: ForwardModel
    window: int
    score_keys: tuple[str, ...]
    per_epoch: bool = False  # forward-model rollouts, up to half a training's time if scored at every
    # improvement (Square): measured once, on the early-stopped policy, the same number (tests/trainables)

    def __call__(self, policy: MaskedPolicy, seed: int, device: torch.device | str = "cpu") -> float:
        return dynamics_loss(policy, self.model, self.val, device, self.window, self.score_keys)


def forward_model_of(inputs: ScoringInputs) -> ForwardModel:
    if inputs.forward_model is None:
        raise ValueError("a rollout loss needs the forward model of the state keys")
    return inputs.forward_model


@dataclass(frozen=True)
class DynamicsLoss(ValidationLoss):
    """`dynamics`: Eq. 6 through the forward model of `state_keys`. `rollout_window` > 0 restarts the
    rollouts from the recorded state every that many steps; `score_keys` scores some state keys only."""

    name: ClassVar[str] = "dynamics"
    settings: ClassVar[tuple[str, ...]] = ("rollout_window", "score_keys")
    needs_forward_model: ClassVar[bool] = True
    rollout_window: int = 0
    score_keys: tuple[str, ...] = ()

    def build(self, inputs: ScoringInputs) -> DynamicsScorer:
        return DynamicsScorer(inputs.val, forward_model_of(inputs), self.rollout_window, self.score_keys)


__all__ = ["DynamicsLoss", "DynamicsScorer", "dynamics_loss", "forward_model_of"]
