"""Action heads F: what maps the masked features [Psi[1] G^1(s^1), ..., Psi[M] G^M(s^M)] to an action.

`HEADS` holds them by the name `policy.head` gives. Each is built from (feature width, hidden units, action
dimension) and says whether it is `recurrent`:
- `mlp`, the paper's three-layer tanh MLP, maps a batch of feature vectors to actions;
- `lstm`, robomimic's choice for its tasks, maps (B, T) feature sequences and a state to actions and the
  next state.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import torch
from torch import nn

LSTMState = tuple[torch.Tensor, torch.Tensor]


class MLPHead(nn.Sequential):
    """Linear-tanh-linear-tanh-linear."""

    recurrent = False

    def __init__(self, width: int, hidden: int, action_dim: int) -> None:
        super().__init__(nn.Linear(width, hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh(),
                         nn.Linear(hidden, action_dim))


class LSTMHead(nn.Module):
    """One LSTM layer of `hidden` units, then a linear layer to the action."""

    recurrent = True

    def __init__(self, width: int, hidden: int, action_dim: int) -> None:
        super().__init__()
        self.lstm = nn.LSTM(width, hidden, batch_first=True)
        self.out = nn.Linear(hidden, action_dim)

    def forward(self, z: torch.Tensor, state: LSTMState | None = None) -> tuple[torch.Tensor, LSTMState]:
        y, state = self.lstm(z, state)
        return self.out(y), state


HEADS: dict[str, Callable[[int, int, int], nn.Module]] = {"mlp": MLPHead, "lstm": LSTMHead}


def upgrade_lstm_names(state_dict: dict[str, Any], prefix: str = "") -> None:
    """Rename, in place, an LSTM policy's parameters as checkpoints wrote them before heads were modules of
    their own (`lstm.*` and `head.{weight,bias}`), so that stored and exported policies still load."""
    old: Mapping[str, str] = {f"{prefix}head.weight": f"{prefix}head.out.weight",
                              f"{prefix}head.bias": f"{prefix}head.out.bias"}
    for key in list(state_dict):
        if key in old:
            state_dict[old[key]] = state_dict.pop(key)
        elif key.startswith(f"{prefix}lstm."):
            state_dict[f"{prefix}head.{key[len(prefix):]}"] = state_dict.pop(key)


__all__ = ["HEADS", "LSTMHead", "LSTMState", "MLPHead", "upgrade_lstm_names"]
