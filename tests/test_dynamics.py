"""The forward model of Eq. 4: what it is fitted on."""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from mil_tune.data import Split
from mil_tune.dynamics import fit_forward_model, transitions

KEYS = ("pos", "vel")


def in_millimetres(split: Split) -> Split:
    """The same demos with the position key in mm instead of m."""
    def scale(obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {k: v * np.float32(1000.0) if k == "pos" else v for k, v in obs.items()}
    return dataclasses.replace(split, obs=scale(split.obs), next_obs=scale(split.next_obs))


def test_the_fit_does_not_depend_on_a_key_s_unit(toy_dataset):
    """Each dimension's change is fitted in units of its own spread: written in mm instead of m, the
    model makes the same predictions (a fit in the state's units weighs the position 10^6 times more and
    makes others), and the held-out error, a fraction of the change variance, is the same number."""
    ds = toy_dataset
    metres, err_m = fit_forward_model([ds.train, ds.val], KEYS, seed=0)
    mm, err_mm = fit_forward_model([in_millimetres(ds.train), in_millimetres(ds.val)], KEYS, seed=0)
    assert 0.0 < err_m < 0.3 and abs(err_mm - err_m) < 0.1 * err_m
    s, a, s2 = (torch.as_tensor(x) for x in transitions(ds.val, KEYS)[:3])
    to_mm = torch.tensor([1000.0, 1000.0, 1.0, 1.0])
    with torch.no_grad():
        change_m = metres(s, a) - s
        change_mm = (mm(s * to_mm, a) - s * to_mm) / to_mm
    spread = (s2 - s).std(0)
    # in units of the change spread: 6e-4 here, 2.1 for a fit in the state's units
    assert float(((change_mm - change_m) / spread).abs().max()) < 0.05
