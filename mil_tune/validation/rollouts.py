"""The policy on D_val's steps: its actions (Eq. 3's input) and its rollouts through a forward model (Eq. 5),
shared by the validation losses that score them."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch

from mil_tune.data import Split
from mil_tune.dynamics import ForwardModel
from mil_tune.errors import DataError
from mil_tune.policy import MaskedPolicy


def padded_rows(split: Split) -> tuple[np.ndarray, np.ndarray]:
    """(D, Tmax) row indices of each demo's steps (clamped at its end) and the valid-step mask."""
    t = np.arange(int(split.lengths.max()))
    rows = split.starts[:, None] + np.minimum(t[None], split.lengths[:, None] - 1)
    return rows, t[None] < split.lengths[:, None]


def check_rollout_steps(val: Split, loss: str) -> None:
    """Some val demo has a step after its start: a rollout is scored on the steps that follow it, so on
    one-step demos every mask scored 0 and the search kept the first mask it tried."""
    if int(val.lengths.max(initial=0)) < 2:
        raise DataError(f"validation loss {loss!r}: every demo of the val split ({val.path}) has one step, so no "
                        "rollout has a step to score; give val demos of 2 steps or more, or use the action loss")


def windows(split: Split, length: int) -> tuple[np.ndarray, np.ndarray]:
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


def _keys(policy: MaskedPolicy) -> list[str]:
    return [k for m in policy.modalities for k in m.keys]


@torch.no_grad()
def predict_actions(policy: MaskedPolicy, split: Split, device: torch.device | str = "cpu",
                    batch: int = 2048) -> torch.Tensor:
    """pi(s) for every step of `split`, in order. The LSTM head runs `seq_len`-step windows from a zero
    state, as it was trained, in batches of windows."""
    device = torch.device(device)
    keys = policy.active_keys()  # what the mask drops need not be in `split` (an exported model's input)
    policy.eval()
    if not policy.is_recurrent:
        return torch.cat([policy(_obs(split, keys, np.arange(i, min(i + batch, len(split))), device)).cpu()
                          for i in range(0, len(split), batch)])
    rows, valid = windows(split, policy.seq_len)
    per = max(1, batch // policy.seq_len)
    out = [policy(_obs(split, keys, rows[i:i + per], device))[0].cpu()[torch.as_tensor(valid[i:i + per])]
           for i in range(0, len(rows), per)]
    return torch.cat(out)


def recorded_states(split: Split, state_keys: Sequence[str], rows: np.ndarray,
                    device: torch.device | str = "cpu") -> torch.Tensor:
    """The demos' recorded states over `state_keys`, at the step indices `rows` (D, T): (D, T, S)."""
    return torch.as_tensor(np.concatenate([split.obs[k] for k in state_keys], -1)[rows], dtype=torch.float32,
                           device=device)


@torch.no_grad()
def rollout(policy: MaskedPolicy, model: ForwardModel, split: Split, device: torch.device | str = "cpu",
            window: int = 0) -> tuple[torch.Tensor, torch.Tensor, np.ndarray]:
    """Eq. 5: from each demo's s_0, s_bar_{t+1} = T(s_bar_t, pi(s_bar_t)) for that demo's length.

    `window` > 0 restarts the rollout from the recorded state every `window` steps: for a forward model
    whose own error compounds past that horizon, the full-length rollout measures the model more than the
    policy. Only the state keys are predicted (the paper learns dynamics of proprioception); the policy sees
    the predicted state and, for every other key, the demo's own observation at t. The LSTM head's state
    restarts every `seq_len` steps, as in training.
    Returns the rolled-out states and the recorded ones, both (D, Tmax, S), and the valid-step mask.
    """
    device = torch.device(device)
    policy.eval()
    model = model.to(device).eval()
    keys = _keys(policy)
    rows, valid = padded_rows(split)
    states = recorded_states(split, model.state_keys, rows, device)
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


def step_distances(s_bar: torch.Tensor, states: torch.Tensor, scale: torch.Tensor | None = None) -> torch.Tensor:
    """Squared distance at each step: ||s_bar - s||^2, or with `scale` the mean over dimensions of the
    squared error in units of each key's spread. NaN (a diverged rollout) becomes inf."""
    err = (s_bar - states).double()
    d = (err ** 2).sum(-1) if scale is None else ((err / scale.double()) ** 2).mean(-1)
    return torch.nan_to_num(d, nan=math.inf, posinf=math.inf)


def scored(s_bar: torch.Tensor, states: torch.Tensor, model: ForwardModel,
           keys: Sequence[str] | None) -> tuple[torch.Tensor, torch.Tensor]:
    """The rollout and the recorded states on the dimensions of `keys` (all where None or empty)."""
    if not keys:
        return s_bar, states
    dims = model.dims(keys)
    return s_bar[..., dims], states[..., dims]


__all__ = ["padded_rows", "predict_actions", "recorded_states", "rollout", "scored", "step_distances", "windows"]
