"""The action loss (Eq. 3): the policy's per-step action error on D_val's recorded steps.

The loss modules import torch where they score, not on import: the registry's classes are read with the
experiment, which torch need not slow down."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

from mil_tune.validation.base import ScoringInputs, ValidationLoss

if TYPE_CHECKING:
    import torch

    from mil_tune.data import Split
    from mil_tune.policy import MaskedPolicy


def action_loss(policy: MaskedPolicy, split: Split, device: torch.device | str = "cpu") -> float:
    """Eq. 3: mean over validation steps of ||pi(s; Psi, theta(Psi)) - a||^2."""
    import torch

    from mil_tune.validation.rollouts import predict_actions

    pred = predict_actions(policy, split, device)
    return float(((pred - torch.as_tensor(split.actions)) ** 2).sum(-1).mean())


@dataclass(frozen=True)
class ActionScorer:
    val: Split
    per_epoch: bool = True

    def __call__(self, policy: MaskedPolicy, seed: int, device: torch.device | str = "cpu") -> float:
        return action_loss(policy, self.val, device)


@dataclass(frozen=True)
class ActionLoss(ValidationLoss):
    """`action`: Eq. 3, on any dataset."""

    name: ClassVar[str] = "action"

    def build(self, inputs: ScoringInputs) -> ActionScorer:
        return ActionScorer(inputs.val)


__all__ = ["ActionLoss", "ActionScorer", "action_loss"]
