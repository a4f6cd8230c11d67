"""Reacher task-design probe: a few masks per seed, trained in-process, scored by every loss.

For each seed: synthesize the task's data (options from the experiment file, overridden by `--opt k=v`),
fit the forward model of `--state-keys` once, then for each mask of `--masks` train BC (the file's `train`
and `policy` sections) and report the val action loss (Eq. 3), the dynamics loss (Eq. 6, raw units, and
per-key normalised), the val online reward (20 episodes) and the test reward (50 episodes) with success.
No Ray, no search: the design question is "how far apart are the oracle and all-ones, and do the offline
losses rank them as the test does?". Prints one line per (seed, mask) and a per-mask mean at the end.

    .venv/bin/python bench/reacher_probe.py --config configs/reacher_setting1.yaml --seeds 3 \
        --masks 11111,11110 --opt angle_noise=0.3 [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml


def _opts(pairs: list[str]) -> dict[str, Any]:
    out = {}
    for p in pairs:
        k, v = p.split("=", 1)
        out[k] = yaml.safe_load(v)
    return out


def probe_seed(exp: Any, options: dict[str, Any], seed: int, masks: list[str], state_keys: list[str],
               cache: Path, episodes: int) -> list[dict[str, Any]]:
    from mil_tune.bc import fit
    from mil_tune.data import load_dataset
    from mil_tune.dynamics import fit_forward_model
    from mil_tune.policy import MaskedPolicy, Normalizer, PolicyController
    from mil_tune.tasks.reacher import ReacherTask
    from mil_tune.validation import action_loss, dynamics_loss, rollout
    from mil_tune.validation.rollouts import step_distances

    task = ReacherTask(**options)
    t0 = time.perf_counter()
    cfg = task.prepare(cache, seed, progress=False)
    synth_s = time.perf_counter() - t0
    ds = load_dataset(cfg, ("train", "val", "test"), state_keys=state_keys)
    norm = Normalizer.fit(ds)
    forward, fmse = (fit_forward_model([ds.train, ds.val], state_keys, seed) if state_keys else (None, None))
    rows = []
    for bits in masks:
        mask = tuple(int(b) for b in bits)
        torch.manual_seed(seed)
        policy = MaskedPolicy(cfg.modalities, ds.features, ds.action_dim, mask, exp.policy, norm)
        t1 = time.perf_counter()
        res = fit(policy, ds.train, exp.train, seed)
        train_s = time.perf_counter() - t1
        row: dict[str, Any] = {"seed": seed, "mask": bits, "epochs": res.epochs, "train_s": train_s,
                               "synth_s": synth_s, "fwd_mse": fmse, "holdout": res.best_holdout,
                               "action": action_loss(policy, ds.val)}
        if forward is not None:
            row["dynamics"] = dynamics_loss(policy, forward, ds.val)
            s_bar, states, valid = rollout(policy, forward, ds.val)
            d = step_distances(s_bar, states, forward.key_scale.cpu())
            row["dyn_norm"] = float(d[torch.as_tensor(valid)].mean())
        ctrl = PolicyController(policy)
        v = task.evaluate(ctrl, seed=seed, episodes=20, env="val")
        t = task.evaluate(ctrl, seed=seed, episodes=episodes)
        row.update(val_reward=v.mean_return, test_reward=t.mean_return, test_success=t.success_rate)
        rows.append(row)
        print(f"seed {seed} mask {bits}  ep {res.epochs:3d} ({train_s:4.1f} s)  hold {res.best_holdout:.4f}  "
              f"act {row['action']:.4f}  dyn {row.get('dynamics', float('nan')):8.4f}  "
              f"dynN {row.get('dyn_norm', float('nan')):7.4f}  val {v.mean_return:6.2f}  "
              f"test {t.mean_return:6.2f} ({100 * t.success_rate:3.0f} %)", flush=True)
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--config", default="configs/reacher_setting1.yaml")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--seed0", type=int, default=0)
    ap.add_argument("--masks", default="11111,11110")
    ap.add_argument("--opt", action="append", default=[], help="task option k=v (repeatable)")
    ap.add_argument("--set", action="append", default=[], help="experiment change a.b=v (repeatable)")
    ap.add_argument("--state-keys", default=None, help="comma-separated; default: the file's")
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--cache", type=Path, default=None)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    from mil_tune.config import load_experiment

    torch.set_num_threads(1)
    exp = load_experiment(Path(args.config), [(k, yaml.safe_load(v)) for k, v in
                                              (s.split("=", 1) for s in args.set)])
    if exp.task is None:
        raise SystemExit("reacher_probe: the experiment needs a built-in task (a `task:` section)")
    options = {**exp.task.options, **_opts(args.opt)}
    keys = exp.validation.state_keys if args.state_keys is None else [k for k in args.state_keys.split(",") if k]
    masks = args.masks.split(",")
    cache = args.cache or Path(tempfile.mkdtemp(prefix="reacher_probe_"))
    print(f"options {options}  state keys {list(keys)}", flush=True)
    rows = []
    for seed in range(args.seed0, args.seed0 + args.seeds):
        rows += probe_seed(exp, options, seed, masks, list(keys), cache, args.episodes)
    print("\nmean over seeds:")
    for m in masks:
        rs = [r for r in rows if r["mask"] == m]
        f = {k: statistics.fmean([r[k] for r in rs]) for k in ("action", "dynamics", "dyn_norm", "val_reward",
                                                                 "test_reward", "test_success", "train_s")
             if all(r.get(k) is not None for r in rs)}
        sd = statistics.pstdev([r["test_reward"] for r in rs])
        print(f"  {m}  act {f['action']:.4f}  dyn {f.get('dynamics', np.nan):.4f}  dynN {f.get('dyn_norm', np.nan):.4f}"
              f"  val {f['val_reward']:6.2f}  test {f['test_reward']:6.2f} +- {sd:.2f}  "
              f"({100 * f['test_success']:.0f} %)  train {f['train_s']:.1f} s")
    for s in sorted({r["seed"] for r in rows}):
        by_mask = {r["mask"]: r for r in rows if r["seed"] == s}
        picks = {k: min(by_mask, key=lambda m: by_mask[m][k]) for k in ("action", "dynamics", "dyn_norm")
                 if k in by_mask[masks[0]]}
        print(f"  seed {s}: best by " + ", ".join(f"{k} {m}" for k, m in picks.items())
              + f", by test {max(by_mask, key=lambda m: by_mask[m]['test_reward'])}")
    if args.json:
        args.json.write_text(json.dumps({"options": options, "rows": rows}, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
