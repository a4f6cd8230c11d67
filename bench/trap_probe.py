"""The trap task's landscape and where each coordinate rule ends on it, through the search pipeline.

For each seed s (seed s changes the data, the network init and the random rule's bit orders):
- an exhaustive search (every mask, one training each, as a trial trains it): the validation loss of every
  mask, and each mask's policy rolled out closed-loop in the test environment;
- coord_descent with rule cyclic, random and gauss_southwell (reuse on): the mask it ends at, whether that
  is the oracle, its trainings and wall time (summary["wall_s"]: data, searches, test rollouts).
A trial's training seed depends on the experiment seed and the repeat only, so a mask trained by a rule's
search is the same training as in the exhaustive one; the probe reports the largest loss difference seen.

Run from the repository root (2 cores; nothing else heavy at the same time):

    .venv/bin/python bench/trap_probe.py [--seeds 5] [--set validation.loss=dynamics] [--output DIR]

Prints the tables and writes the numbers to <output>/trap_probe.json.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

NAME = "trap_probe"
RULES = ("cyclic", "random", "gauss_southwell")
CONFIG = Path("configs/trap.yaml")


def search(changes: list[tuple[str, Any]], seed: int, label: str, output: Path, cache: Path) -> dict[str, Any]:
    """One run_search of configs/trap.yaml with `changes`, quietly, into a fresh folder."""
    from mil_tune.config import load_experiment
    from mil_tune.pipeline import RunOptions, run_search

    out = Path(tempfile.mkdtemp(prefix=f"{label}-seed{seed}-", dir=output / "searches"))
    with contextlib.redirect_stdout(sys.stderr):  # Tune prints its banner to stdout: keep stdout for the tables
        exp = load_experiment(CONFIG, [("seed", seed), *changes])
        summary = run_search(exp, RunOptions(output=str(out), cache=str(cache), quiet=True))
    if summary is None:
        raise RuntimeError(f"{label} seed {seed}: the search was interrupted")
    return summary


def landscape(seed: int, sets: list[tuple[str, Any]], output: Path, cache: Path, episodes: int) -> dict[str, Any]:
    """Every mask's validation loss (an exhaustive search) and its policy's test success."""
    from mil_tune.config import load_experiment
    from mil_tune.pipeline.evaluate import evaluate_policies, policies_of
    from mil_tune.pipeline.prepare import make_task

    s = search([*sets, ("search.searcher", "exhaustive")], seed, "exhaustive", output, cache)
    task = make_task(load_experiment(CONFIG, [("seed", seed), *sets]))
    assert task is not None
    losses, success = {}, {}
    for t in s["trial_table"]:
        losses[t["mask"]] = t["val_loss"]
        ckpts = policies_of(s["trial_table"], t["mask"])
        success[t["mask"]] = evaluate_policies(task, ckpts, seed, episodes)[0].success_rate if ckpts else None
    return {"seed": seed, "losses": losses, "success": success, "wall_s": s["wall_s"],
            "oracle": "".join(str(b) for b in s["oracle_mask"].values())}


def rule_run(rule: str, seed: int, sets: list[tuple[str, Any]], output: Path, cache: Path,
             table: dict[str, float]) -> dict[str, Any]:
    """Where coord_descent with `rule` (reuse on) ends, what it paid, and its path of kept masks."""
    start = time.perf_counter()
    s = search([*sets, ("search.searcher", "coord_descent"), ("search.rule", rule), ("search.reuse", True)],
               seed, rule, output, cache)
    diffs = [abs(t["val_loss"] - table[t["mask"]]) for t in s["trial_table"] if t["val_loss"] is not None]
    return {"rule": rule, "seed": seed, "mask": "".join(str(b) for b in s["mask"].values()),
            "found_oracle": bool(s["found_oracle"]), "trainings": s["trainings"], "wall_s": s["wall_s"],
            "elapsed_s": time.perf_counter() - start, "path": [h["kept"] for h in s["mask_history"]],
            "test_success": (s["test"] or {}).get("success_rate"), "max_loss_diff": max(diffs, default=0.0)}


def _fmt(xs: list[float], scale: float) -> str:
    m = statistics.fmean(xs) * scale
    sd = (statistics.pstdev(xs) if len(xs) > 1 else 0.0) * scale
    return f"{m:6.3f} ± {sd:5.3f}"


def landscape_lines(lands: list[dict[str, Any]], loss: str) -> list[str]:
    """Validation loss per mask (x 1e3, mean ± std over seeds, and each seed's) and test success per mask."""
    oracle = lands[0]["oracle"]
    out = [f"mask  val {loss} loss x1e3 (mean ± std)  per seed{' ' * 24}test success",
           "-" * 92]
    for bits in itertools.product("01", repeat=len(oracle)):
        m = "".join(bits)
        xs = [la["losses"][m] for la in lands]
        per = " ".join(f"{1e3 * x:6.3f}" for x in xs)
        succ = [la["success"][m] for la in lands if la["success"][m] is not None]
        tag = "  <- oracle" if m == oracle else ""
        out.append(f"{m}   {_fmt(xs, 1e3)}             {per:40s}{100 * statistics.fmean(succ):5.1f}%{tag}")
    return out


def rule_lines(runs: list[dict[str, Any]]) -> list[str]:
    out = ["rule (reuse on)   endpoint per seed        oracle  trainings  wall s  test success",
           "-" * 82]
    for rule in RULES:
        rs = [r for r in runs if r["rule"] == rule]
        ends = " ".join(r["mask"] for r in rs)
        succ = [r["test_success"] for r in rs if r["test_success"] is not None]
        out.append(f"{rule:17s} {ends:24s} {sum(r['found_oracle'] for r in rs):>2d}/{len(rs):<2d}  "
                   f"{statistics.fmean(r['trainings'] for r in rs):9.1f}  "
                   f"{statistics.fmean(r['wall_s'] for r in rs):6.1f}  {100 * statistics.fmean(succ):5.1f}%")
    return out


def checks(lands: list[dict[str, Any]]) -> list[str]:
    """Per seed: is the first comparison misleading (011 < 111), and is the oracle the lowest mask?"""
    out = []
    for la in lands:
        L, o = la["losses"], la["oracle"]
        second = sorted((m for m in L if m != o), key=L.get)[0]
        out.append(f"seed {la['seed']}: L(011) < L(111): {L['011'] < L['111']}   oracle lowest: "
                   f"{min(L, key=L.get) == o}   next lowest {second} (+{1e3 * (L[second] - L[o]):.3f}e-3)")
    return out


def parse_sets(items: list[str]) -> list[tuple[str, Any]]:
    out = []
    for item in items:
        key, _, value = item.partition("=")
        out.append((key.strip(), yaml.safe_load(value)))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5, help="seeds 0..N-1 (default 5)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="an experiment key, e.g. validation.loss=dynamics or task.options.bias_amp=0")
    ap.add_argument("--episodes", type=int, default=100, help="test episodes per mask (default 100)")
    ap.add_argument("--output", type=Path, default=Path(f"runs/bench/{NAME}"))
    ap.add_argument("--cache", type=Path, default=Path("runs/cache"), help="task data cache")
    args = ap.parse_args(argv)
    sets = parse_sets(args.set)
    (args.output / "searches").mkdir(parents=True, exist_ok=True)

    import ray
    import torch

    torch.set_num_threads(1)  # the driver rolls policies out; trials set their own threads
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    start = time.perf_counter()
    lands, runs = [], []
    for seed in range(args.seeds):
        la = landscape(seed, sets, args.output, args.cache, args.episodes)
        lands.append(la)
        for rule in RULES:
            r = rule_run(rule, seed, sets, args.output, args.cache, la["losses"])
            runs.append(r)
            print(f"  seed {seed} {rule:16s} -> {r['mask']}  path {' '.join(r['path'])}  "
                  f"trainings {r['trainings']}  wall {r['wall_s']:.1f} s", file=sys.stderr, flush=True)
    loss = dict(sets).get("validation.loss", "action")
    lines = [f"trap probe: {CONFIG} {' '.join(args.set)}; seeds 0..{args.seeds - 1}", "",
             *landscape_lines(lands, loss), "", *rule_lines(runs), "", *checks(lands),
             f"largest |loss difference| between a rule's trial and the exhaustive one of the same mask: "
             f"{max(r['max_loss_diff'] for r in runs):.2e}", f"probe wall time {time.perf_counter() - start:.0f} s"]
    print("\n".join(lines))
    path = args.output / f"{NAME}.json"
    path.write_text(json.dumps({"sets": args.set, "seeds": args.seeds, "landscapes": lands, "runs": runs,
                                "table": lines}, indent=1))
    print(f"\nwritten: {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
