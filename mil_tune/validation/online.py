"""MIL-online: the outer loss from rollouts in the validation environment itself (the paper's upper bound:
it needs a simulator of e_val, which an offline user does not have)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

from mil_tune.validation.base import ScoringInputs, ValidationLoss

if TYPE_CHECKING:
    import torch

    from mil_tune.policy import MaskedPolicy
    from mil_tune.tasks.base import EvalResult, Task


def online_loss(result: EvalResult) -> float:
    """Minus the mean return where the task has a dense reward, else minus the success rate. A success rate
    alone is flat (0 for every mask) wherever no policy succeeds yet, and a flat loss gives coordinate
    descent nothing to descend."""
    return -float(result.mean_return if result.mean_return is not None else result.success_rate)


@dataclass(frozen=True)
class OnlineScorer:
    task: Task
    episodes: int
    per_epoch: bool = False  # rollouts in a simulator are costly: measured once, on the early-stopped policy

    def __call__(self, policy: MaskedPolicy, seed: int, device: torch.device | str = "cpu") -> float:
        from mil_tune.policy import PolicyController

        return online_loss(self.task.evaluate(PolicyController(policy), seed=seed, episodes=self.episodes,
                                              env="val"))


@dataclass(frozen=True)
class OnlineLoss(ValidationLoss):
    """`online`: `episodes` closed-loop episodes in the task's validation environment per trial."""

    name: ClassVar[str] = "online"
    settings: ClassVar[tuple[str, ...]] = ("episodes",)
    needs_env: ClassVar[bool] = True
    episodes: int = 20

    def build(self, inputs: ScoringInputs) -> OnlineScorer:
        if inputs.task is None:
            raise ValueError("the online loss rolls policies out in a task's validation environment")
        return OnlineScorer(inputs.task, self.episodes)


__all__ = ["OnlineLoss", "OnlineScorer", "online_loss"]
