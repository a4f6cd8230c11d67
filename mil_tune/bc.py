"""The inner loop: behaviour cloning with the mask fixed (paper, Eq. 2).

L2 loss on actions, Adam, mini-batches, early stopping on a held-out slice of the *training* demos
(patience, with an epoch cap). The validation loss on D_val is only observed, never optimised:
it is computed for the best-so-far weights, so each epoch's `val_loss` is the loss the inner loop
would return if it stopped there.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np
import torch

from mil_tune.data import Split
from mil_tune.policy import MaskedPolicy
from mil_tune.train_config import TrainConfig
from mil_tune.validation.action import action_loss


@dataclass
class EpochLog:
    epoch: int
    train_loss: float
    holdout_loss: float
    best_holdout: float
    best_epoch: int
    val_loss: float | None


@dataclass
class FitResult:
    policy: MaskedPolicy
    epochs: int
    best_epoch: int
    best_holdout: float
    val_loss: float | None
    samples: int
    train_s: float
    history: list[EpochLog] = field(default_factory=list)


def to_tensors(split: Split, keys: list[str], device: torch.device) -> dict[str, torch.Tensor]:
    """Obs keys as tensors (images stay uint8 until the encoder), plus 'actions'."""
    out = {k: torch.as_tensor(split.obs[k]).to(device) for k in keys}
    out["actions"] = torch.as_tensor(split.actions).to(device)
    return out


def split_holdout(split: Split, fraction: float, seed: int) -> tuple[Split, Split | None]:
    """Hold out whole demos (not steps: neighbouring steps would leak)."""
    n_hold = int(round(fraction * split.num_demos)) if split.num_demos >= 2 else 0
    if fraction > 0 and split.num_demos >= 2:
        n_hold = max(1, n_hold)
    if n_hold == 0:
        return split, None
    order = np.random.default_rng(seed).permutation(split.num_demos)
    return (split.select_demos(np.sort(order[n_hold:]), "fit"),
            split.select_demos(np.sort(order[:n_hold]), "holdout"))


def _sample_index(split: Split, cfg: TrainConfig, seq_len: int | None) -> np.ndarray:
    """Row indices of training samples (MLP), or of window starts (LSTM: every window inside a demo)."""
    rows = []
    for s, n in zip(split.starts, split.lengths):
        if seq_len is not None:
            L = min(seq_len, int(n))
            rows.append(np.arange(s, s + n - L + 1, cfg.frame_stride))
        else:
            rows.append(np.arange(s, s + n, cfg.frame_stride))
    return np.concatenate(rows)


def _batch(data: Mapping[str, torch.Tensor], keys: list[str], idx: torch.Tensor,
           seq: int | None) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
    if seq is None:
        return {k: data[k][idx] for k in keys}, data["actions"][idx]
    rows = idx[:, None] + torch.arange(seq, device=idx.device)[None]
    return {k: data[k][rows] for k in keys}, data["actions"][rows]


def bc_loss(policy: MaskedPolicy, obs: Mapping[str, torch.Tensor], actions: torch.Tensor,
            mask: torch.Tensor | None = None) -> torch.Tensor:
    """Mean over samples of ||pi(s) - a||^2."""
    pred = policy(obs, mask=mask)
    if policy.is_recurrent:
        pred = pred[0]
    return ((pred - actions) ** 2).sum(-1).mean()


def fit(policy: MaskedPolicy, train: Split, cfg: TrainConfig, seed: int,
        val_loss: Callable[[MaskedPolicy], float] | None = None,
        on_epoch: Callable[[EpochLog], None] | None = None,
        device: str | torch.device = "cpu") -> FitResult:
    """Train `policy` on `train` until the held-out loss stops improving; return the best weights."""
    device = torch.device(device)
    policy.to(device)
    fit_split, holdout = split_holdout(train, cfg.holdout, seed)
    dropout = cfg.mask_dropout > 0
    keys = policy.active_keys(dropout)  # a masked modality's keys are never loaded
    data = to_tensors(fit_split, keys, device)
    seq = min(policy.seq_len, int(fit_split.lengths.min())) if policy.is_recurrent else None
    index = torch.as_tensor(_sample_index(fit_split, cfg, seq), device=device)
    gen = torch.Generator(device="cpu").manual_seed(seed)
    params = [p for p in policy.parameters() if p.requires_grad]
    opt = torch.optim.Adam(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    n_mod = len(policy.modalities)

    best, best_epoch, best_state, best_val = float("inf"), -1, None, None
    history: list[EpochLog] = []
    samples, start = 0, time.perf_counter()
    for epoch in range(cfg.max_epochs):
        policy.train()
        perm = index[torch.randperm(len(index), generator=gen).to(device)]
        total, count = 0.0, 0
        for i in range(0, len(perm), cfg.batch_size):
            idx = perm[i:i + cfg.batch_size]
            obs, act = _batch(data, keys, idx, seq)
            drop = None
            if dropout:  # MaskDropout: a fresh random mask per sample and update
                drop = (torch.rand(len(idx), n_mod, generator=gen) >= cfg.mask_dropout).float().to(device)
            loss = bc_loss(policy, obs, act, drop)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
            count += len(idx)
        samples += count
        train_loss = total / max(count, 1)
        policy.eval()
        held = action_loss(policy, holdout, device) if holdout is not None else train_loss  # Eq. 2 on held-out demos
        if held < best or best_state is None:
            best, best_epoch = held, epoch
            best_state = copy.deepcopy(policy.state_dict())
            best_val = val_loss(policy) if val_loss is not None else None
        log = EpochLog(epoch, train_loss, held, best, best_epoch, best_val)
        history.append(log)
        if on_epoch is not None:
            on_epoch(log)
        if epoch + 1 >= cfg.min_epochs and epoch - best_epoch >= cfg.patience:
            break
    train_s = time.perf_counter() - start
    assert best_state is not None
    policy.load_state_dict(best_state)
    policy.eval()
    return FitResult(policy, len(history), best_epoch, best, best_val, samples, train_s, history)
