"""The experiment's `validation` section: which loss scores the masks, and the settings of every loss.

One section holds the settings of all the losses, so that one file configures each loss a comparison runs
(MIL's rollouts, MIL-aug's temperatures, MIL-online's episodes) and `--validation NAME` switches losses
without editing the file. Each loss reads only its own settings (`ValidationLoss.settings`).
"""

from __future__ import annotations

import dataclasses
from typing import Literal

from mil_tune.fields import NonNegInt, PosFloat, PosInt, spec
from mil_tune.validation.base import ValidationLoss
from mil_tune.validation.registry import LOSS_NAMES, LOSSES


@spec
class ValidationSpec:
    """`loss`: a name from `mil_tune.validation.LOSSES`. `state_keys`: the proprioceptive obs keys the
    forward model predicts (default: the task's). The rollout losses (`dynamics`, `dynamics_aug`):
    `rollout_window` > 0 restarts the rollouts from the recorded state every that many steps (0: the demo's
    full length, Eq. 5), `score_keys` scores them on some state keys only (default all; the model still
    predicts every one). MIL-aug: temperatures `t1`, `t2`, and `aug_distance` (`state`, Eq. 6's units,
    which the temperatures assume; or `spread`, each key in units of its spread). MIL-online: `episodes`
    per trial in the validation environment."""

    loss: Literal[LOSS_NAMES] = "action"  # type: ignore[valid-type]
    state_keys: tuple[str, ...] = ()
    t1: PosFloat = 0.2
    t2: PosFloat = 1.0
    aug_distance: Literal["state", "spread"] = "state"
    rollout_window: NonNegInt = 0
    score_keys: tuple[str, ...] = ()
    episodes: PosInt = 20

    @property
    def kind(self) -> type[ValidationLoss]:
        """The registry's class of this loss: what it needs (`needs_forward_model`, ...)."""
        return LOSSES[self.loss]

    def build_loss(self) -> ValidationLoss:
        """The chosen loss, with its own settings from this section."""
        cls = self.kind
        return cls(**{k: getattr(self, k) for k in cls.settings})

    def with_loss(self, name: str) -> ValidationSpec:
        """The same settings under another loss (a comparison's method, a study's column)."""
        if name not in LOSSES:
            raise ValueError(f"unknown validation loss {name!r}; choose one of {', '.join(LOSS_NAMES)}")
        return dataclasses.replace(self, loss=name)


__all__ = ["ValidationSpec"]
