"""The masked policy  pi(s; Psi, theta) = F([Psi[1] G^1(s^1), ..., Psi[M] G^M(s^M)])  (paper, Eq. 1).

Bits are fixed per policy (the outer loop chooses them) unless the mask is `continuous` (the
ContinuousMask baseline) or dropped out per update (MaskDropout). A masked modality's encoder is not
run: 0 * G(s) is a zero vector whatever G computes, and its gradient is zero too.

The LSTM head sees `seq_len`-step windows that start from a zero state, in training and at every use
(scoring a demo, a rollout, closed-loop control): the state is reset every `seq_len` steps, as robomimic
resets its RNN every horizon, so the policy is never run on longer histories than it was trained on.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from mil_tune.data import Dataset, Feature, Kind, Modality
from mil_tune.masks import Mask
from mil_tune.policy.config import PolicyConfig
from mil_tune.policy.encoders import build_encoder
from mil_tune.policy.heads import HEADS, LSTMState, upgrade_lstm_names


def module_name(key: str) -> str:
    """An obs key as a torch module or buffer name, which may not contain '.': LeRobot's features
    (``observation.state``) do. '%' and '.' are percent-escaped, so distinct keys stay distinct and a key
    without either keeps its name (and existing checkpoints their state-dict names)."""
    return key.replace("%", "%25").replace(".", "%2E")



@dataclass(frozen=True)
class Normalizer:
    """Per-key mean/std of low-dim inputs and of actions, from the training split."""

    obs_mean: dict[str, np.ndarray]
    obs_std: dict[str, np.ndarray]
    act_mean: np.ndarray
    act_std: np.ndarray

    @classmethod
    def fit(cls, dataset: Dataset) -> Normalizer:
        tr = dataset.train
        mean, std = {}, {}
        for k, f in dataset.features.items():
            if f.kind is Kind.LOW_DIM:
                mean[k], std[k] = _moments(tr.obs[k])
        act_mean, act_std = _moments(tr.actions)
        return cls(mean, std, act_mean, act_std)


def _moments(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(x, np.float64)  # float32 sums of large values overflow
    return x.mean(0).astype(np.float32), np.maximum(x.std(0), 1e-3).astype(np.float32)


class MaskedPolicy(nn.Module):
    """Encoders per obs key, a bit per modality, and an action head over the masked features.

    >>> policy = MaskedPolicy(modalities, features, action_dim=2, mask=(1, 1, 0, 0))
    >>> action = policy({"pos": pos, "vel": vel, "goal": goal, ...})   # batches of obs keys
    """

    # buffers (register_buffer), declared for the type checker; mean_<key>/std_<key> are read with getattr
    mask: torch.Tensor
    act_mean: torch.Tensor
    act_std: torch.Tensor

    def __init__(self, modalities: Sequence[Modality], features: Mapping[str, Feature], action_dim: int,
                 mask: Mask, config: PolicyConfig | None = None, normalizer: Normalizer | None = None,
                 continuous: bool = False) -> None:
        super().__init__()
        self.config = config or PolicyConfig()
        self.modalities = tuple(modalities)
        self.features = dict(features)
        self.action_dim = action_dim
        if len(mask) != len(self.modalities):
            raise ValueError(f"mask has {len(mask)} bits for {len(self.modalities)} modalities")
        self.register_buffer("mask", torch.tensor(mask, dtype=torch.float32))
        self.continuous = continuous
        # ContinuousMask: sigmoid(logit) in [0, 1], learned with the policy; starts near 1 (all on).
        self.mask_logits = nn.Parameter(torch.full((len(mask),), 2.0)) if continuous else None
        encoders = {k: build_encoder(self.features[k], self.config.encoders) for m in self.modalities for k in m.keys}
        self.encoders = nn.ModuleDict({module_name(k): e for k, e in encoders.items()})
        self.dims = [sum(encoders[k].out_dim for k in m.keys) for m in self.modalities]
        width = sum(self.dims)
        self.head = HEADS[self.config.head](width, self.config.hidden, action_dim)
        if self.is_recurrent:
            self.register_load_state_dict_pre_hook(_lstm_names_before_heads)
        self._register_normalizer(normalizer)

    def _register_normalizer(self, norm: Normalizer | None) -> None:
        action_dim = self.action_dim
        for k, f in self.features.items():
            if f.kind is Kind.LOW_DIM:
                m = norm.obs_mean[k] if norm else np.zeros(f.shape, np.float32)
                s = norm.obs_std[k] if norm else np.ones(f.shape, np.float32)
                self.register_buffer(f"mean_{module_name(k)}", torch.as_tensor(m))
                self.register_buffer(f"std_{module_name(k)}", torch.as_tensor(s))
        self.register_buffer("act_mean", torch.as_tensor(norm.act_mean if norm else np.zeros(action_dim, np.float32)))
        self.register_buffer("act_std", torch.as_tensor(norm.act_std if norm else np.ones(action_dim, np.float32)))

    @property
    def is_recurrent(self) -> bool:
        return bool(self.head.recurrent)

    @property
    def seq_len(self) -> int:
        return self.config.seq_len

    def active_keys(self, dropout: bool = False) -> list[str]:
        """The obs keys the policy reads: its unmasked modalities' (every key where bits are learnt or, with
        `dropout`, drawn per sample). The all-zero mask reads nothing; one small key still carries the batch
        size."""
        bits = self.bits().tolist()
        keys = [k for m, b in zip(self.modalities, bits) if b != 0.0 or dropout or self.continuous for k in m.keys]
        return keys or [min(self.features, key=lambda k: self.features[k].dim)]

    def bits(self) -> torch.Tensor:
        """The mask applied now: fixed bits, or sigmoid(logits) for ContinuousMask."""
        return torch.sigmoid(self.mask_logits) if self.mask_logits is not None else self.mask

    def features_of(self, obs: Mapping[str, torch.Tensor], mask: torch.Tensor | None = None) -> torch.Tensor:
        """[Psi[i] * G^i(s^i)]_i concatenated; `mask` (B, M) overrides the bits (MaskDropout)."""
        bits = self.bits()
        batch = next(iter(obs.values())).shape[0]
        parts = []
        for i, (m, dim) in enumerate(zip(self.modalities, self.dims)):
            if mask is None and not self.continuous and float(bits[i]) == 0.0:
                parts.append(torch.zeros(batch, dim, device=bits.device))
                continue
            feats = []
            for k in m.keys:
                x = obs[k]
                if self.features[k].kind is Kind.LOW_DIM:
                    x = (x.float() - getattr(self, f"mean_{module_name(k)}")) / getattr(self, f"std_{module_name(k)}")
                feats.append(self.encoders[module_name(k)](x))
            f = torch.cat(feats, -1)
            parts.append(f * (mask[:, i:i + 1] if mask is not None else bits[i]))
        return torch.cat(parts, -1)

    def forward(self, obs: Mapping[str, torch.Tensor], mask: torch.Tensor | None = None,
                state: LSTMState | None = None
                ) -> torch.Tensor | tuple[torch.Tensor, LSTMState]:
        """Normalised action for a batch (MLP head), or for (B, T) sequences with the LSTM head.

        Returns the action in data units; the LSTM head also returns its state.
        """
        if not self.is_recurrent:
            return self.head(self.features_of(obs, mask)) * self.act_std + self.act_mean
        b, t = next(iter(obs.values())).shape[:2]
        flat = {k: v.reshape(b * t, *v.shape[2:]) for k, v in obs.items()}
        m = None if mask is None else mask.repeat_interleave(t, 0)
        out, state = self.head(self.features_of(flat, m).reshape(b, t, -1), state)
        return out * self.act_std + self.act_mean, state

    def spec(self) -> dict:
        """What rebuilds this network from a checkpoint."""
        return {"modalities": [[m.name, list(m.keys)] for m in self.modalities],
                "features": {k: [f.kind.value, list(f.shape)] for k, f in self.features.items()},
                "action_dim": self.action_dim, "mask": [int(b) for b in self.mask.tolist()],
                "config": self.config.to_dict(), "continuous": self.continuous}

    @classmethod
    def from_spec(cls, spec: Mapping, state_dict: Mapping[str, torch.Tensor] | None = None) -> MaskedPolicy:
        mods = [Modality(n, tuple(keys)) for n, keys in spec["modalities"]]
        feats = {k: Feature(k, Kind(kind), tuple(shape)) for k, (kind, shape) in spec["features"].items()}
        policy = cls(mods, feats, int(spec["action_dim"]), tuple(spec["mask"]),
                     PolicyConfig.from_dict(spec["config"]), continuous=bool(spec.get("continuous", False)))
        if state_dict is not None:
            policy.load_state_dict(state_dict)
        return policy


def _lstm_names_before_heads(module: nn.Module, state_dict: dict, prefix: str, *_: object) -> None:
    upgrade_lstm_names(state_dict, prefix)


class PolicyController:
    """Runs a MaskedPolicy step by step in an environment (the `Controller` protocol of tasks).

    It reads only its unmasked modalities' keys (`reads`), so a task need not make the others. The LSTM
    head's state starts from zero every `seq_len` steps, as in training.
    """

    def __init__(self, policy: MaskedPolicy, device: str | torch.device = "cpu") -> None:
        self.policy = policy.to(device).eval()
        self.device = torch.device(device)
        self.keys = policy.active_keys()
        self.reads: frozenset[str] | None = frozenset(self.keys)
        self.state = None
        self.steps = 0

    def reset(self) -> None:
        self.state, self.steps = None, 0

    @torch.no_grad()
    def act(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        batch = {k: torch.as_tensor(np.asarray(obs[k])).unsqueeze(0).to(self.device) for k in self.keys}
        if not self.policy.is_recurrent:
            return self.policy(batch)[0].cpu().numpy()
        if self.steps % self.policy.seq_len == 0:
            self.state = None
        self.steps += 1
        a, self.state = self.policy({k: v.unsqueeze(1) for k, v in batch.items()}, state=self.state)
        return a[0, 0].cpu().numpy()
