"""MIL-aug (S/F): the dynamics rollouts scored against the closest successful and the closest failed
validation trajectory from the same start, exp(L_s / t1) - exp(L_f / t2) (the paper's appendix).

Distances are in the state's own units by default, as Eq. 6's are (t1 = 0.2, t2 = 1 are set for such
distances); `aug_distance: spread` measures each key in units of its spread (`ForwardModel.key_scale`).

Kept well conditioned where the paper's numbers are not:
- Each start's term is the paper's, computed in log space, so it never overflows and is never capped. (A
  cap made a rollout far from every reference score exp(cap) - exp(cap) = 0, better than any normal one.)
- The terms are averaged through asinh, the identity to within x^3/6 on small terms and logarithmic on
  large ones. One start far from its references thus cannot swamp the differences on the others, and the
  order of two masks on one start is unchanged.
- Only starts with both a successful and a failed reference have a term. A start with only one kind
  would add exp(L_s / t1) >= 1 and swamp the differences between masks.
- A rollout that diverges (a non-finite state) scores inf, the worst loss there is.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar, Literal

import numpy as np

from mil_tune.errors import DataError
from mil_tune.validation.base import ScoringInputs
from mil_tune.validation.dynamics import DynamicsLoss, forward_model_of

if TYPE_CHECKING:
    import torch

    from mil_tune.data import Split
    from mil_tune.dynamics import ForwardModel
    from mil_tune.policy import MaskedPolicy

Distance = Literal["state", "spread"]


def start_groups(states: torch.Tensor, scale: torch.Tensor) -> list[list[int]]:
    """Demos that share a start state (an original val demo and its noisy copies)."""
    groups: dict[bytes, list[int]] = {}
    for d, start in enumerate(np.round((states[:, 0] / scale).numpy().astype(np.float64), 4)):
        groups.setdefault(start.tobytes(), []).append(d)
    return list(groups.values())


def asinh_of_exp_difference(a: float, b: float) -> float:
    """asinh(exp(a) - exp(b)) without forming either exponential: exact for any finite a, b."""
    if a == b:
        return 0.0
    sign, hi, gap = (1.0, a, a - b) if a > b else (-1.0, b, b - a)
    log_magnitude = hi + math.log(-math.expm1(-gap))  # log|exp(a) - exp(b)|
    if log_magnitude < 20.0:  # asinh is exact here, and exp of it cannot overflow
        return sign * math.asinh(math.exp(log_magnitude))
    return sign * (math.log(2.0) + log_magnitude)  # asinh(x) = log(2x) + O(1/x^2), beyond double precision


def _group_term(per: dict[int, float], success: np.ndarray, t1: float, t2: float) -> float | None:
    """One start's asinh(exp(L_s / t1) - exp(L_f / t2)); None where it lacks either reference."""
    succ = [x for d, x in per.items() if success[d]]
    fail = [x for d, x in per.items() if not success[d]]
    if not succ or not fail:
        return None
    return asinh_of_exp_difference(min(succ) / t1, min(fail) / t2)


def augmented_loss(policy: MaskedPolicy, model: ForwardModel, split: Split, t1: float = 0.2, t2: float = 1.0,
                   device: torch.device | str = "cpu", distance: str = "state", window: int = 0,
                   score_keys: Sequence[str] | None = None) -> float:
    """MIL-aug (S/F), averaged over validation start states.

    D_val holds successful and failed trajectories (demo attribute ``success``) that share start states.
    From each start the policy is rolled out through the forward model; L_s (L_f) is its mean squared
    state distance to the closest successful (failed) trajectory from that start. `distance`: "state"
    (Eq. 6's) or "spread" (per-key normalised), over the dimensions of `score_keys` (default: all).
    A start that lacks a successful or a failed trajectory is left out; a diverged rollout scores inf.
    """
    if split.success is None or not split.success.any():
        raise ValueError("the augmented loss needs validation demos labelled success=1 (and failures)")
    if distance not in ("state", "spread"):
        raise ValueError(f"distance must be 'state' or 'spread', not {distance!r}")
    import torch

    from mil_tune.validation.rollouts import rollout, scored, step_distances

    s_bar, states, valid = rollout(policy, model, split, device, window)
    scale = model.key_scale.cpu()
    groups = start_groups(states, scale)  # on the whole start state, whichever keys are scored
    s_bar, states = scored(s_bar, states, model, score_keys)
    unit = None if distance == "state" else scale[model.dims(score_keys)] if score_keys else scale
    v = torch.as_tensor(valid, dtype=torch.float64)
    terms = []
    for members in groups:
        ref = members[0]  # the members share their start state: one rollout serves them all
        per = {d: float((step_distances(s_bar[ref], states[d], unit) * v[d] * v[ref]).nansum()
                        / (v[d] * v[ref]).sum()) for d in members}
        if not all(math.isfinite(x) for x in per.values()):
            return math.inf  # diverged: never better than a finite rollout
        term = _group_term(per, split.success, t1, t2)
        if term is not None:
            terms.append(term)
    if not terms:
        raise ValueError("the augmented loss needs starts with both a successful and a failed val trajectory")
    return float(np.mean(terms))


def check_references(val: Split, model: ForwardModel) -> None:
    """Before any training: some start of the val split has both a successful and a failed trajectory. Each
    start's term compares a rollout with both, so without one every trial would fail on its loss."""
    from mil_tune.validation.rollouts import padded_rows, recorded_states

    rows, _ = padded_rows(val)
    starts = recorded_states(val, model.state_keys, rows[:, :1])  # start_groups reads step 0 only
    assert val.success is not None  # the data's checks asked for labels (`needs_labels`)
    if not any(len({int(val.success[d]) for d in members}) == 2
               for members in start_groups(starts, model.key_scale.cpu())):
        raise DataError(f"validation loss 'dynamics_aug': no start of the val split ({val.path}) has both a "
                        "successful and a failed trajectory, which each of its terms compares a rollout with (a "
                        "task makes such replays with its val_augment option)")


@dataclass(frozen=True)
class AugmentedScorer:
    val: Split
    model: ForwardModel
    loss: AugmentedLoss
    per_epoch: bool = False  # forward-model rollouts, up to half a training's time if scored at every
    # improvement (Square): measured once, on the early-stopped policy, the same number (tests/trainables)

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
        model = forward_model_of(inputs)
        check_references(inputs.val, model)
        return AugmentedScorer(inputs.val, model, self)


__all__ = ["AugmentedLoss", "AugmentedScorer", "asinh_of_exp_difference", "augmented_loss", "check_references",
           "start_groups"]
