"""The validation losses by name: every loss name in an experiment, the CLI and the methods comes from here."""

from __future__ import annotations

from mil_tune.validation.action import ActionLoss
from mil_tune.validation.augmented import AugmentedLoss
from mil_tune.validation.base import ValidationLoss
from mil_tune.validation.dynamics import DynamicsLoss
from mil_tune.validation.online import OnlineLoss

LOSSES: dict[str, type[ValidationLoss]] = {c.name: c for c in (ActionLoss, DynamicsLoss, AugmentedLoss, OnlineLoss)}
LOSS_NAMES: tuple[str, ...] = tuple(LOSSES)

__all__ = ["LOSSES", "LOSS_NAMES"]
