"""A trained policy on disk: its weights and a plain spec (modalities, features, mask, network config).

Loading uses `torch.load(weights_only=True)`: tensors and plain values only, so a file from elsewhere
cannot run code.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch

from mil_tune.policy.masked import MaskedPolicy

POLICY_FILE = "policy.pt"


def save_policy(policy: MaskedPolicy, directory: str | os.PathLike) -> Path:
    path = Path(directory) / POLICY_FILE
    torch.save({"spec": policy.spec(), "state_dict": policy.cpu().state_dict()}, path)
    return path


def load_policy(directory: str | os.PathLike) -> MaskedPolicy:
    """The policy saved in `directory` (a trial's checkpoint directory), in eval mode on the CPU."""
    blob = torch.load(Path(directory) / POLICY_FILE, map_location="cpu", weights_only=True)
    return MaskedPolicy.from_spec(blob["spec"], blob["state_dict"]).eval()
