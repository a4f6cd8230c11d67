"""What does a rollout loss measure? For a finished search (a run directory with `trials.jsonl`), re-score its
trials' policies from their checkpoints (nothing is retrained) through the forward model the search fits, and
print per state key its share of the squared rollout distance, then each mask's loss scored on each key set.

    .venv/bin/python bench/rollout_keys.py runs/compare-square/seed0/MIL-aug \\
        --score all --score nut_pos,nut_quat,robot0_eef_pos,robot0_eef_quat,robot0_gripper_qpos

A key whose share dwarfs the others decides the ranking alone; keys in other units than the rest (velocities
beside positions) weigh in by the choice of units. The masks' test results, where the run's folder has them
(the chosen mask's), are printed beside their ranks: use them to check a choice on other seeds, not to make it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np


def _setup(run: Path, cache: str) -> tuple[Any, Any, Any]:
    from mil_tune.config import load_experiment
    from mil_tune.data import load_dataset
    from mil_tune.dynamics import fit_forward_model
    from mil_tune.pipeline.prepare import data_config, make_task, resolve

    exp = load_experiment(run / "experiment.yaml")
    task = make_task(exp)
    cfg = task.prepare(Path(cache), exp.seed) if task is not None else data_config(exp, None, Path(cache))
    exp = resolve(exp, cfg, task)
    if not exp.validation.kind.needs_forward_model:
        raise SystemExit(f"{run}: validation.loss {exp.validation.loss!r} has no rollouts to score")
    keys = exp.validation.state_keys
    ds = load_dataset(cfg, ("train", "val"), keys, need_labels=exp.validation.kind.needs_labels)
    model, _ = fit_forward_model([ds.train, ds.val], keys, exp.seed)
    return exp, ds, model


def _score(spec: Any, inputs: Any, policy: Any) -> float:
    """The policy's loss under `spec` (a ValidationSpec), built from the registry as a search builds it."""
    return float(spec.build_loss().build(inputs)(policy, 0))


def main(argv: list[str] | None = None) -> int:
    from mil_tune.policy.checkpoint import load_policy
    from mil_tune.validation import ScoringInputs

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run", type=Path, help="a finished search's run directory")
    p.add_argument("--score", action="append", default=[], help="'all' or comma-separated state keys (repeatable)")
    p.add_argument("--cache", default="runs/cache")
    a = p.parse_args(argv)
    exp, ds, model = _setup(a.run, a.cache)
    spec, keys = exp.validation, list(exp.validation.state_keys)
    inputs = ScoringInputs(ds.val, model)
    sets = {s: (() if s == "all" else tuple(s.split(","))) for s in (a.score or ["all"])}
    trials: dict[str, str] = {}
    for line in (a.run / "trials.jsonl").read_text().splitlines():
        t = json.loads(line)
        if t.get("checkpoint"):
            trials.setdefault(t["mask"], t["checkpoint"])
    rows: dict[str, dict[str, float]] = {}
    shares: list[np.ndarray] = []
    for mask, ckpt in sorted(trials.items()):
        policy = load_policy(ckpt)
        per_key = np.array([_score(dataclasses.replace(spec, loss="dynamics", score_keys=(k,)), inputs, policy)
                            for k in keys])
        shares.append(per_key / per_key.sum())
        rows[mask] = {s: _score(dataclasses.replace(spec, score_keys=ks), inputs, policy) for s, ks in sets.items()}
    print(f"{a.run}: {len(rows)} masks; {spec.loss}, window {spec.rollout_window}")
    print("share of the squared rollout distance per key (mean over masks):")
    for k, share in zip(keys, np.mean(shares, 0)):
        print(f"  {k:28s} {share:6.1%}")
    _print_ranks(a.run, rows, list(sets))
    return 0


def _print_ranks(run: Path, rows: dict[str, dict[str, float]], sets: list[str]) -> None:
    summary = json.loads((run / "summary.json").read_text()) if (run / "summary.json").exists() else {}
    chosen = "".join(str(b) for b in summary.get("mask", {}).values())
    metric = summary.get("metric", "")
    test = (summary.get("test") or {}).get(metric)
    ranks = {s: sorted(rows, key=lambda m: rows[m][s]) for s in sets}
    for i, s in enumerate(sets):
        print(f"[{i}] scored on {s}")
    print(f"{'mask':>8} " + " ".join(f"{f'[{i}] loss':>12} {'rank':>4}" for i in range(len(sets))))
    for mask in ranks[sets[0]]:
        note = f"  <- chosen; test {metric} {test:.3g}" if mask == chosen and test is not None else ""
        print(f"{mask:>8} " + " ".join(f"{rows[mask][s]:>12.5g} {ranks[s].index(mask) + 1:>4}" for s in sets)
              + note)


if __name__ == "__main__":
    raise SystemExit(main())
