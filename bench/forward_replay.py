"""How far can the forward model be trusted? Replay each val demo's recorded actions through it, open loop
from the demo's first state, and print the squared state error against the recorded states per horizon,
also as a fraction of the state's variance (summed over dimensions). Where that fraction grows past a few
per cent, a rollout scores the model's drift more than the policy: `validation.rollout_window` restarts
the rollouts from the recorded state before it.

    .venv/bin/python bench/forward_replay.py --config configs/square.yaml --seed 0

The model is the one a search fits (train + val demos, the experiment's `validation.state_keys`).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

if TYPE_CHECKING:
    from mil_tune.data import Split
    from mil_tune.dynamics import ForwardModel

HORIZONS = (1, 2, 5, 10, 20, 30, 50, 100, 150, 200, 300)


def replay_errors(model: ForwardModel, split: Split, keys: Sequence[str]) -> np.ndarray:
    """Mean over demos of ||s_hat_t - s_t||^2 at each step t, s_hat replaying the recorded actions."""
    from mil_tune.validation.rollouts import padded_rows

    rows, valid = padded_rows(split)
    states = torch.as_tensor(np.concatenate([split.obs[k] for k in keys], -1)[rows])
    actions = torch.as_tensor(split.actions[rows])
    out, s = [], states[:, 0]
    with torch.no_grad():
        for t in range(rows.shape[1]):
            v = torch.as_tensor(valid[:, t])
            out.append(float(((s - states[:, t]) ** 2).sum(-1)[v].mean()))
            s = model(s, actions[:, t])
    return np.asarray(out)


def main(argv: list[str] | None = None) -> int:
    from mil_tune.config import load_experiment
    from mil_tune.data import load_dataset
    from mil_tune.dynamics import fit_forward_model
    from mil_tune.pipeline.prepare import make_task, resolve

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", required=True)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    exp = load_experiment(a.config, [("seed", a.seed)])
    task = make_task(exp)
    if task is None:
        raise SystemExit("forward_replay: the experiment needs a built-in task (a `task:` section)")
    cfg = task.prepare(Path("runs/cache"), exp.seed)
    exp = resolve(exp, cfg, task)
    keys = exp.validation.state_keys
    ds = load_dataset(cfg, ("train", "val"), keys)
    t0 = time.perf_counter()
    model, held = fit_forward_model([ds.train, ds.val], keys, exp.seed)
    variance = float(np.concatenate([ds.train.obs[k] for k in keys], -1).var(0).sum())
    errors = replay_errors(model, ds.val, keys)
    print(f"{exp.source} seed {exp.seed}: state {', '.join(keys)}; one-step held-out error {held:.3g} "
          "of the change variance; "
          f"state variance {variance:.4g}; fitted in {time.perf_counter() - t0:.0f} s")
    print(f"{'horizon':>8} {'sq. error':>10} {'/ variance':>11}")
    for h in (h for h in HORIZONS if h < len(errors)):
        print(f"{h:>8} {errors[h]:>10.3g} {errors[h] / variance:>10.1%}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
