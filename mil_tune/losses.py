"""Outer-loop validation losses on D_val.

- `action_loss`: per-step action L2 (Eq. 3).
- `dynamics_loss`: roll the policy out through a learned forward model from each validation initial
  state for that trajectory's length and take the mean squared state distance (Eq. 4-6).
- `augmented_loss`: MIL-aug (S/F), the same rollouts scored against the closest successful and the
  closest failed validation trajectory from the same start.
- `OnlineLoss`: MIL-online, rollouts in the validation environment itself.

Eq. 6 measures states in their own units, as the paper does, and so does MIL-aug by default: its
temperatures (t1 = 0.2, t2 = 1) are set for such distances (positions in metres: small against both, so
exp(L_s / t1) - exp(L_f / t2) ~ L_s / t1 - L_f / t2 + const, a ranking). For a state that mixes units,
`distance="spread"` measures each key in units of its spread (`ForwardModel.key_scale`), the mean over
dimensions; there the distances are of order 1 and more, and the exponentials saturate (measured on
Square: per-start values up to the cap, losses from 1e4 to 1e20).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
import torch

from mil_tune.data import Split
from mil_tune.dynamics import ForwardModel
from mil_tune.policy import MaskedPolicy

if TYPE_CHECKING:
    from mil_tune.config import ValidationSpec
    from mil_tune.tasks.base import EvalResult, Task

EXP_CAP = 50.0  # exp(50) ~ 5e21: MIL-aug's exponentials stay finite (exp overflows a double past ~709)


def _padded(split: Split) -> tuple[np.ndarray, np.ndarray]:
    """(D, Tmax) row indices of each demo's steps (clamped at its end) and the valid-step mask."""
    t = np.arange(int(split.lengths.max()))
    rows = split.starts[:, None] + np.minimum(t[None], split.lengths[:, None] - 1)
    return rows, t[None] < split.lengths[:, None]


def _windows(split: Split, length: int) -> tuple[np.ndarray, np.ndarray]:
    """Each demo cut into consecutive `length`-step windows: (W, length) row indices (clamped) and valid mask."""
    rows, valid = [], []
    for s, n in zip(split.starts, split.lengths):
        for w in range(0, int(n), length):
            t = np.arange(length)
            rows.append(s + np.minimum(w + t, n - 1))
            valid.append(w + t < n)
    return np.stack(rows), np.stack(valid)


def _obs(split: Split, keys: list[str], rows: np.ndarray, device: torch.device) -> dict[str, torch.Tensor]:
    return {k: torch.as_tensor(split.obs[k][rows]).to(device) for k in keys}


@torch.no_grad()
def predict_actions(policy: MaskedPolicy, split: Split, device: torch.device | str = "cpu",
                    batch: int = 2048) -> torch.Tensor:
    """pi(s) for every step of `split`, in order. The LSTM head runs `seq_len`-step windows from a zero
    state, as it was trained, in batches of windows."""
    device = torch.device(device)
    keys = [k for m in policy.modalities for k in m.keys]
    policy.eval()
    if not policy.is_recurrent:
        return torch.cat([policy(_obs(split, keys, np.arange(i, min(i + batch, len(split))), device)).cpu()
                          for i in range(0, len(split), batch)])
    rows, valid = _windows(split, policy.seq_len)
    per = max(1, batch // policy.seq_len)
    out = [policy(_obs(split, keys, rows[i:i + per], device))[0].cpu()[torch.as_tensor(valid[i:i + per])]
           for i in range(0, len(rows), per)]
    return torch.cat(out)


def action_loss(policy: MaskedPolicy, split: Split, device: torch.device | str = "cpu") -> float:
    """Eq. 3: mean over validation steps of ||pi(s; Psi, theta(Psi)) - a||^2."""
    pred = predict_actions(policy, split, device)
    return float(((pred - torch.as_tensor(split.actions)) ** 2).sum(-1).mean())


@torch.no_grad()
def rollout(policy: MaskedPolicy, model: ForwardModel, split: Split, device: torch.device | str = "cpu",
            window: int = 0) -> tuple[torch.Tensor, torch.Tensor, np.ndarray]:
    """Eq. 5: from each demo's s_0, s_bar_{t+1} = T(s_bar_t, pi(s_bar_t)) for that demo's length.

    `window` > 0 restarts the rollout from the recorded state every `window` steps: for a forward model
    whose own error compounds past that horizon (replaying a demo's recorded actions drifts away from its
    states), the full-length rollout measures the model more than the policy.

    Only the state keys are predicted (the paper learns dynamics of proprioception); the policy sees
    the predicted state and, for every other key, the demo's own observation at t. The LSTM head's state
    restarts every `seq_len` steps, as in training.
    Returns the rolled-out states and the recorded ones, both (D, Tmax, S), and the valid-step mask.
    """
    device = torch.device(device)
    policy.eval()
    model = model.to(device).eval()
    keys = [k for m in policy.modalities for k in m.keys]
    rows, valid = _padded(split)
    states = torch.as_tensor(np.concatenate([split.obs[k] for k in model.state_keys], -1)[rows],
                             dtype=torch.float32, device=device)
    s_bar = [states[:, 0]]
    lstm_state = None
    for t in range(rows.shape[1] - 1):
        if window and t and t % window == 0:
            s_bar[-1] = states[:, t]
        obs = _obs(split, keys, rows[:, t], device)
        for k, sl in model.slices().items():
            if k in obs:
                obs[k] = s_bar[-1][:, sl]
        if policy.is_recurrent:
            if t % policy.seq_len == 0:
                lstm_state = None
            a, lstm_state = policy({k: v.unsqueeze(1) for k, v in obs.items()}, state=lstm_state)
            a = a[:, 0]
        else:
            a = policy(obs)
        s_bar.append(model(s_bar[-1], a))
    return torch.stack(s_bar, 1).cpu(), states.cpu(), valid


def _step_distances(s_bar: torch.Tensor, states: torch.Tensor, scale: torch.Tensor | None = None) -> torch.Tensor:
    """Squared distance at each step: ||s_bar - s||^2, or with `scale` the mean over dimensions of the
    squared error in units of each key's spread. NaN (a diverged rollout) becomes inf."""
    err = (s_bar - states).double()
    d = (err ** 2).sum(-1) if scale is None else ((err / scale.double()) ** 2).mean(-1)
    return torch.nan_to_num(d, nan=math.inf, posinf=math.inf)


def _scored(s_bar: torch.Tensor, states: torch.Tensor, model: ForwardModel,
            keys: Sequence[str] | None) -> tuple[torch.Tensor, torch.Tensor]:
    """The rollout and the recorded states on the dimensions of `keys` (all where None)."""
    if not keys:
        return s_bar, states
    dims = model.dims(keys)
    return s_bar[..., dims], states[..., dims]


def dynamics_loss(policy: MaskedPolicy, model: ForwardModel, split: Split, device: torch.device | str = "cpu",
                  window: int = 0, score_keys: Sequence[str] | None = None) -> float:
    """Eq. 6: the mean over D_val's steps of ||s_bar_t - s_t||^2 (`window`: see `rollout`), over the
    dimensions of `score_keys` (default: the whole state; the rollout itself always predicts all of it)."""
    s_bar, states, valid = rollout(policy, model, split, device, window)
    return float(_step_distances(*_scored(s_bar, states, model, score_keys))[torch.as_tensor(valid)].mean())


def _start_groups(states: torch.Tensor, scale: torch.Tensor) -> list[list[int]]:
    """Demos that share a start state (an original val demo and its noisy copies)."""
    groups: dict[bytes, list[int]] = {}
    for d, start in enumerate(np.round((states[:, 0] / scale).numpy().astype(np.float64), 4)):
        groups.setdefault(start.tobytes(), []).append(d)
    return list(groups.values())


def augmented_loss(policy: MaskedPolicy, model: ForwardModel, split: Split, t1: float = 0.2, t2: float = 1.0,
                   device: torch.device | str = "cpu", distance: str = "state", window: int = 0,
                   score_keys: Sequence[str] | None = None) -> float:
    """MIL-aug (S/F): exp(L_s / t1) - exp(L_f / t2), averaged over validation start states.

    D_val holds successful and failed trajectories (demo attribute ``success``) that share start states.
    From each start the policy is rolled out through the forward model; L_s (L_f) is its mean squared
    state distance to the closest successful (failed) trajectory from that start. Near success is
    rewarded, near failure penalised, and far from both is not the smallest loss (t1 < t2). `distance`:
    "state" (Eq. 6's, the default) or "spread" (per-key normalised; see the module docstring), over the
    dimensions of `score_keys` (default: the whole state).
    Well defined for any input: a start with no successful trajectory has no L_s and is left out; a diverged
    rollout is infinitely far; the exponents are capped at EXP_CAP so the loss stays finite.
    """
    if split.success is None or not split.success.any():
        raise ValueError("the augmented loss needs validation demos labelled success=1 (and failures)")
    if distance not in ("state", "spread"):
        raise ValueError(f"distance must be 'state' or 'spread', not {distance!r}")
    s_bar, states, valid = rollout(policy, model, split, device, window)
    scale = model.key_scale.cpu()
    groups = _start_groups(states, scale)  # on the whole start state, whichever keys are scored
    s_bar, states = _scored(s_bar, states, model, score_keys)
    unit = None if distance == "state" else scale[model.dims(score_keys)] if score_keys else scale
    v = torch.as_tensor(valid, dtype=torch.float64)
    losses = []
    for members in groups:
        ref = members[0]  # the members share their start state: one rollout serves them all
        per = {d: float((_step_distances(s_bar[ref], states[d], unit) * v[d] * v[ref]).nansum()
                        / (v[d] * v[ref]).sum()) for d in members}
        succ = [x for d, x in per.items() if split.success[d]]
        if not succ:
            continue
        fail = [x for d, x in per.items() if not split.success[d]]
        loss = math.exp(min(min(succ) / t1, EXP_CAP))
        if fail:
            loss -= math.exp(min(min(fail) / t2, EXP_CAP))
        losses.append(loss)
    return float(np.mean(losses))


def rollout_loss(policy: MaskedPolicy, model: ForwardModel, split: Split, spec: ValidationSpec,
                 device: torch.device | str = "cpu") -> float:
    """The experiment's rollout loss on `split`: MIL-aug's (`dynamics_aug`) or Eq. 6's (`dynamics`), with the
    spec's window, scored keys and (MIL-aug) temperatures and distance."""
    if spec.loss == "dynamics_aug":
        return augmented_loss(policy, model, split, spec.t1, spec.t2, device, spec.aug_distance,
                              spec.rollout_window, spec.score_keys)
    return dynamics_loss(policy, model, split, device, spec.rollout_window, spec.score_keys)


class OnlineLoss:
    """MIL-online's outer loss from rollouts in the validation environment (the paper's upper bound: it
    needs a simulator of e_val, which an offline user does not have): minus the mean return where the task
    has a dense reward, else minus the success rate. A success rate alone is flat (0 for every mask) wherever
    no policy succeeds yet, and a flat loss gives coordinate descent nothing to descend."""

    def __init__(self, task: Task, episodes: int = 20) -> None:
        self.task, self.episodes = task, episodes

    def __call__(self, policy: MaskedPolicy, seed: int) -> float:
        from mil_tune.policy import PolicyController

        return online_loss(self.task.evaluate(PolicyController(policy), seed=seed, episodes=self.episodes,
                                              env="val"))


def online_loss(result: EvalResult) -> float:
    """MIL-online's loss of a result in e_val: minus the mean return, else minus the success rate."""
    return -float(result.mean_return if result.mean_return is not None else result.success_rate)
