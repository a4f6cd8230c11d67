"""Outer-loop validation losses on D_val.

- `action_loss`: per-step action L2 (Eq. 3).
- `dynamics_loss`: roll the policy out through a learned forward model from each validation initial
  state for that trajectory's length and take the mean squared state distance (Eq. 4-6).
"""

from __future__ import annotations

import numpy as np
import torch

from mil_tune.data import Split
from mil_tune.dynamics import ForwardModel
from mil_tune.policy import MaskedPolicy


def _padded(split: Split) -> tuple[np.ndarray, np.ndarray]:
    """(D, Tmax) row indices of each demo's steps (clamped at its end) and the valid-step mask."""
    t = np.arange(int(split.lengths.max()))
    rows = split.starts[:, None] + np.minimum(t[None], split.lengths[:, None] - 1)
    return rows, t[None] < split.lengths[:, None]


@torch.no_grad()
def predict_actions(policy: MaskedPolicy, split: Split, device: torch.device | str = "cpu",
                    batch: int = 2048) -> torch.Tensor:
    """pi(s) for every step of `split` (the LSTM head runs each demo from its start)."""
    device = torch.device(device)
    keys = [k for m in policy.modalities for k in m.keys]
    policy.eval()
    if not policy.is_recurrent:
        out = []
        for i in range(0, len(split), batch):
            obs = {k: torch.as_tensor(split.obs[k][i:i + batch]).to(device) for k in keys}
            out.append(policy(obs).cpu())
        return torch.cat(out)
    rows, valid = _padded(split)
    obs = {k: torch.as_tensor(split.obs[k][rows]).to(device) for k in keys}
    pred, _ = policy(obs)
    return pred.cpu()[torch.as_tensor(valid)]


def action_loss(policy: MaskedPolicy, split: Split, device: torch.device | str = "cpu") -> float:
    """Eq. 3: mean over validation steps of ||pi(s; Psi, theta(Psi)) - a||^2."""
    pred = predict_actions(policy, split, device)
    return float(((pred - torch.as_tensor(split.actions)) ** 2).sum(-1).mean())


@torch.no_grad()
def dynamics_loss(policy: MaskedPolicy, model: ForwardModel, split: Split,
                  device: torch.device | str = "cpu") -> float:
    """Eq. 5-6: s_0 from D_val, s_{t+1} = T(s_t, pi(s_t)), loss = mean ||s_bar_t - s_t||^2.

    Only the state keys are predicted (the paper learns dynamics of proprioception); the policy sees
    the predicted state and, for every other key, the validation trajectory's own observation at t.
    """
    device = torch.device(device)
    policy.eval()
    model = model.to(device).eval()
    keys = [k for m in policy.modalities for k in m.keys]
    rows, valid = _padded(split)
    states = torch.as_tensor(np.concatenate([split.obs[k] for k in model.state_keys], -1)[rows],
                             dtype=torch.float32, device=device)  # (D, T, S)
    s_bar = states[:, 0]
    lstm_state = None
    errors = [torch.zeros(len(rows), device=device)]
    for t in range(rows.shape[1] - 1):
        obs = {k: torch.as_tensor(split.obs[k][rows[:, t]]).to(device) for k in keys}
        for k, sl in model.slices().items():
            if k in obs:
                obs[k] = s_bar[:, sl]
        if policy.is_recurrent:
            a, lstm_state = policy({k: v.unsqueeze(1) for k, v in obs.items()}, state=lstm_state)
            a = a[:, 0]
        else:
            a = policy(obs)
        s_bar = model(s_bar, a)
        errors.append(((s_bar - states[:, t + 1]) ** 2).sum(-1))
    err = torch.stack(errors, 1).cpu()
    v = torch.as_tensor(valid)
    return float(err[v].mean())


class OnlineLoss:
    """MIL-online's outer loss from rollouts in the validation environment (the paper's upper bound: it
    needs a simulator of e_val, which an offline user does not have): minus the mean return where the task
    has a dense reward, else minus the success rate. A success rate alone is flat (0 for every mask) wherever
    no policy succeeds yet, and a flat loss gives coordinate descent nothing to descend."""

    def __init__(self, task, episodes: int = 20) -> None:
        self.task, self.episodes = task, episodes

    def __call__(self, policy: MaskedPolicy, seed: int) -> float:
        from mil_tune.policy import PolicyController

        result = self.task.evaluate(PolicyController(policy), seed=seed, episodes=self.episodes, env="val")
        return -float(result.mean_return if result.mean_return is not None else result.success_rate)
