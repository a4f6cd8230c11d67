"""What a validation loss is: an outer-loop score of a trained policy on D_val, lower is better.

A loss is a frozen dataclass that carries its own settings (read from the experiment's `validation`
section: `settings` names them), declares what it needs from the prepared data, and builds a `Scorer`
from it. The scorer travels to every trial with the search's context.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar, Protocol

if TYPE_CHECKING:
    import torch

    from mil_tune.data import Split
    from mil_tune.dynamics import ForwardModel
    from mil_tune.policy import MaskedPolicy
    from mil_tune.tasks.base import Task


@dataclass(frozen=True)
class ScoringInputs:
    """What a loss may build its scorer from: D_val, the forward model (where the loss needs one) and the
    task, whose validation environment MIL-online rolls out in (None for your own data)."""

    val: Split
    forward_model: ForwardModel | None = None
    task: Task | None = None


class Scorer(Protocol):
    """A built validation loss: `scorer(policy, seed, device)` is the policy's loss on D_val.
    `per_epoch`: cheap enough to be logged every epoch (the action loss; a rollout, in a simulator or through
    the forward model, is not)."""

    @property
    def per_epoch(self) -> bool: ...  # read-only: a frozen dataclass's field satisfies it

    def __call__(self, policy: MaskedPolicy, seed: int, device: torch.device | str = "cpu") -> float: ...


class ValidationLoss(abc.ABC):
    """One entry of the registry (`mil_tune.validation.LOSSES`). Subclasses are frozen dataclasses whose
    fields are their settings, with the names of the `validation` section's keys."""

    name: ClassVar[str]
    settings: ClassVar[tuple[str, ...]] = ()
    needs_forward_model: ClassVar[bool] = False  # rollouts through the forward model of `state_keys`
    needs_labels: ClassVar[bool] = False  # val demos labelled success=0|1
    needs_env: ClassVar[bool] = False  # a simulator of the validation environment

    @abc.abstractmethod
    def build(self, inputs: ScoringInputs) -> Scorer:
        """The scorer of this loss on the prepared data."""


__all__ = ["Scorer", "ScoringInputs", "ValidationLoss"]
