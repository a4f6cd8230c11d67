"""The outer loop's validation losses on D_val, as a registry (`LOSSES`):

- `action`: per-step action L2 (Eq. 3);
- `dynamics`: rollouts through a learned forward model, scored against the recorded states (Eq. 4-6);
- `dynamics_aug`: MIL-aug, those rollouts scored against successful and failed val trajectories;
- `online`: MIL-online, rollouts in the validation environment itself.

    spec = ValidationSpec(loss="dynamics", state_keys=("pos", "vel"))
    scorer = spec.build_loss().build(ScoringInputs(val=dataset.val, forward_model=model))
    loss = scorer(policy, seed=0)

A new loss is one module here (a `ValidationLoss` subclass) registered in `registry.py`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from mil_tune.lazy import lazy_exports
from mil_tune.validation.action import ActionLoss, action_loss
from mil_tune.validation.augmented import AugmentedLoss, augmented_loss
from mil_tune.validation.base import Scorer, ScoringInputs, ValidationLoss
from mil_tune.validation.dynamics import DynamicsLoss, dynamics_loss
from mil_tune.validation.online import OnlineLoss, online_loss
from mil_tune.validation.registry import LOSS_NAMES, LOSSES
from mil_tune.validation.spec import ValidationSpec

if TYPE_CHECKING:
    from mil_tune.validation.rollouts import predict_actions, rollout

__getattr__ = lazy_exports(__name__, dict.fromkeys(("predict_actions", "rollout"), "mil_tune.validation.rollouts"))

__all__ = ["LOSSES", "LOSS_NAMES", "ActionLoss", "AugmentedLoss", "DynamicsLoss", "OnlineLoss", "Scorer",
           "ScoringInputs", "ValidationLoss", "ValidationSpec", "action_loss", "augmented_loss", "dynamics_loss",
           "online_loss", "predict_actions", "rollout"]
