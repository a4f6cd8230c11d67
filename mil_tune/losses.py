"""Outer-loop validation losses on D_val.

- `action_loss`: per-step action L2 (Eq. 3).
- `dynamics_loss`: roll the policy out through a learned forward model from each validation initial
  state for that trajectory's length and take the mean squared state distance (Eq. 4-6).
- `augmented_loss`: MIL-aug (S/F), the same rollouts scored against the closest successful and the
  closest failed validation trajectory.
"""

from __future__ import annotations

import math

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
def rollout(policy: MaskedPolicy, model: ForwardModel, split: Split,
            device: torch.device | str = "cpu") -> tuple[torch.Tensor, torch.Tensor, np.ndarray]:
    """Eq. 5: from each demo's s_0, s_bar_{t+1} = T(s_bar_t, pi(s_bar_t)) for that demo's length.

    Only the state keys are predicted (the paper learns dynamics of proprioception); the policy sees
    the predicted state and, for every other key, the demo's own observation at t.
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
        obs = {k: torch.as_tensor(split.obs[k][rows[:, t]]).to(device) for k in keys}
        for k, sl in model.slices().items():
            if k in obs:
                obs[k] = s_bar[-1][:, sl]
        if policy.is_recurrent:
            a, lstm_state = policy({k: v.unsqueeze(1) for k, v in obs.items()}, state=lstm_state)
            a = a[:, 0]
        else:
            a = policy(obs)
        s_bar.append(model(s_bar[-1], a))
    return torch.stack(s_bar, 1).cpu(), states.cpu(), valid


def dynamics_loss(policy: MaskedPolicy, model: ForwardModel, split: Split,
                  device: torch.device | str = "cpu") -> float:
    """Eq. 6: the mean over D_val's steps of ||s_bar_t - s_t||^2."""
    s_bar, states, valid = rollout(policy, model, split, device)
    return float(((s_bar - states) ** 2).sum(-1)[torch.as_tensor(valid)].mean())


def augmented_loss(policy: MaskedPolicy, model: ForwardModel, split: Split, t1: float = 0.2, t2: float = 1.0,
                   device: torch.device | str = "cpu") -> float:
    """MIL-aug (S/F): exp(L_s / t1) - exp(L_f / t2), averaged over validation start states.

    D_val holds successful and failed trajectories (demo attribute ``success``) that share start states.
    From each start the policy is rolled out through the forward model; L_s (L_f) is its mean squared
    state distance to the closest successful (failed) trajectory from that start. Near success is
    rewarded, near failure penalised, and far from both is not the smallest loss (t1 < t2).
    """
    if split.success is None:
        raise ValueError("the augmented loss needs a 'success' attribute on the validation demos")
    s_bar, states, valid = rollout(policy, model, split, device)
    v = torch.as_tensor(valid, dtype=torch.float32)
    groups: dict[bytes, list[int]] = {}
    for d, start in enumerate(np.round(states[:, 0].numpy(), 5)):
        groups.setdefault(start.tobytes(), []).append(d)
    losses = []
    for members in groups.values():
        ref = members[0]  # the members share their start state: one rollout serves them all
        per = [float((((s_bar[ref] - states[d]) ** 2).sum(-1) * v[d]).sum() / v[d].sum()) for d in members]
        succ = [x for x, d in zip(per, members) if split.success[d]]
        fail = [x for x, d in zip(per, members) if not split.success[d]]
        loss = math.exp(min(succ) / t1) if succ else math.exp(1.0 / t1)
        if fail:
            loss -= math.exp(min(fail) / t2)
        losses.append(loss)
    return float(np.mean(losses))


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
