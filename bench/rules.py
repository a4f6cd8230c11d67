"""Which coordinate rule should be the default? Every rule (cyclic, random, gauss_southwell; reuse on) on
every task's experiment file over seeds: how often it ends at the oracle mask, its trainings and their time.

The rules are compared on the same losses. A mask's loss depends on (experiment, seed, mask, repeat) only:
the training seed is the search's seed and the repeat, never the trial (`trainables.train_one`). So for each
(experiment, seed) every mask any rule asks for is trained once, without Ray, and each rule's ask/tell loop
(`searchers.CoordinateDescent`, the algorithm the Tune searcher runs) reads the losses from that table. A
rule's trainings are the masks it asked for; its time is the sum of those trainings' times (one thread each,
sequential), the compute a search with that rule spends, not a Tune run's wall time on k workers.

The default is the rule that finds the oracle most often among the rules whose mean cost (trainings,
relative to the cheapest rule on each task, averaged over tasks) is within 1.5x of the cheapest.

    .venv/bin/python bench/rules.py [--configs toy,bookshelf,reacher_setting1,reacher_setting2,trap]
                                    [--seeds 5] [--workers 2] [--output runs/bench/rules]

Prints the table and the verdict, and writes both to <output>/rules.json. Timings are comparable within one
run on a quiet machine only.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import multiprocessing as mp
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

RULES = ("cyclic", "random", "gauss_southwell")
CONFIGS = ("toy", "trap", "bookshelf", "reacher_setting1", "reacher_setting2")
BUDGET = 1.5


def _algorithm(exp: Any, names: list[str], rule: str) -> Any:
    from searchers.coord_descent import CoordinateDescent

    s = exp.search
    order = None if s.order is None else [names.index(n) for n in s.order]
    return CoordinateDescent(len(names), rule=rule, eps=s.eps, reuse=True, repeats=s.repeats,
                             max_passes=s.max_passes, seed=exp.seed, order=order)


def run_rules(config: str, seed: int, cache: str) -> list[dict[str, Any]]:
    """Every rule on one (experiment, seed), on one table of per-mask losses trained on demand."""
    import torch

    from mil_tune.config import builtin_config, load_experiment
    from mil_tune.pipeline.prepare import prepare
    from trainables import train_one

    torch.set_num_threads(1)
    with contextlib.redirect_stdout(sys.stderr):
        exp = load_experiment(builtin_config(config), [("seed", seed)])
        prepared = prepare(exp, Path(cache), progress=False)
    names, oracle = prepared.names, prepared.oracle
    table: dict[tuple[tuple[int, ...], int], tuple[float, float]] = {}  # (mask, repeat) -> (loss, seconds)

    def loss(mask: tuple[int, ...], repeat: int) -> tuple[float, float]:
        if (mask, repeat) not in table:
            t = train_one(prepared.context, mask, repeat)
            table[mask, repeat] = (t.val_loss, t.seconds)
        return table[mask, repeat]

    rows = []
    for rule in RULES:
        algo, asked = _algorithm(prepared.experiment, names, rule), set()
        while not algo.finished:
            for mask, repeat in algo.ask():
                asked.add((mask, repeat))
                algo.tell(mask, repeat, loss(mask, repeat)[0])
        m = "".join(map(str, algo.mask))
        rows.append({"config": config, "rule": rule, "seed": seed, "mask": m,
                     "found_oracle": oracle is not None and tuple(algo.mask) == tuple(oracle),
                     "trainings": algo.trainings, "train_s": sum(table[k][1] for k in asked)})
        r = rows[-1]
        print(f"  {config:17s} {rule:16s} seed {seed}  mask {m}  oracle {'y' if r['found_oracle'] else 'n'}"
              f"  trainings {r['trainings']:3d}  {r['train_s']:6.1f} s", flush=True)
    return rows


def table(rows: list[dict[str, Any]], configs: list[str]) -> list[dict[str, Any]]:
    out = []
    for config in configs:
        for rule in RULES:
            ok = [r for r in rows if r["config"] == config and r["rule"] == rule]
            out.append({"config": config, "rule": rule, "runs": len(ok),
                        "found_oracle": sum(r["found_oracle"] for r in ok),
                        "trainings": statistics.fmean(r["trainings"] for r in ok) if ok else None,
                        "train_s": statistics.fmean(r["train_s"] for r in ok) if ok else None,
                        "masks": sorted({r["mask"] for r in ok})})
    return out


def verdict(rows: list[dict[str, Any]], configs: list[str]) -> dict[str, Any]:
    """Per rule: oracle found over all runs, and mean cost relative to the cheapest rule on each task."""
    per: dict[str, dict[str, Any]] = {}
    for rule in RULES:
        found, ratios = 0, []
        for config in configs:
            cells = {r: [x["trainings"] for x in rows if x["config"] == config and x["rule"] == r] for r in RULES}
            means = {r: statistics.fmean(v) for r, v in cells.items() if v}
            if rule in means:
                ratios.append(means[rule] / min(means.values()))
            found += sum(x["found_oracle"] for x in rows if x["config"] == config and x["rule"] == rule)
        per[rule] = {"found_oracle": found, "cost_ratio": statistics.fmean(ratios) if ratios else None}
    affordable = [r for r in RULES if per[r]["cost_ratio"] is not None and per[r]["cost_ratio"] <= BUDGET]
    best = max(affordable, key=lambda r: (per[r]["found_oracle"], -per[r]["cost_ratio"]))
    return {"per_rule": per, "default": best, "budget": BUDGET}


def report(cells: list[dict[str, Any]], v: dict[str, Any], seeds: int) -> None:
    print(f"\ncoordinate rules (reuse on), {seeds} seeds each, the same per-mask losses for every rule")
    print(f"{'experiment':18s} {'rule':16s} {'oracle':>7s} {'trainings':>10s} {'train s':>8s}  masks found")
    for c in cells:
        trn = "-" if c["trainings"] is None else f"{c['trainings']:.1f}"
        sec = "-" if c["train_s"] is None else f"{c['train_s']:.0f}"
        print(f"{c['config']:18s} {c['rule']:16s} {c['found_oracle']:>3d}/{c['runs']:<3d} {trn:>10s} {sec:>8s}"
              f"  {', '.join(c['masks'])}")
    print("\nrule             oracle found   mean cost vs the cheapest (trainings)")
    for rule, p in v["per_rule"].items():
        print(f"{rule:16s} {p['found_oracle']:>6d}         {p['cost_ratio']:.2f}x")
    print(f"\ndefault by evidence (most oracles within {BUDGET}x of the cheapest): {v['default']}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--configs", default=",".join(CONFIGS))
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--output", type=Path, default=Path("runs/bench/rules"))
    ap.add_argument("--cache", type=Path, default=Path("runs/cache"))
    args = ap.parse_args(argv)
    configs = [c.strip() for c in args.configs.split(",") if c.strip()]
    args.output.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    jobs = [(c, s) for c in configs for s in range(args.seeds)]
    for c in configs:  # synthesize each task's data once per seed before the workers race for the cache
        for s in range(args.seeds):
            _prepare_data(c, s, str(args.cache))
    with ProcessPoolExecutor(args.workers, mp_context=mp.get_context("spawn")) as pool:
        rows = [r for rs in pool.map(run_rules, *zip(*jobs), [str(args.cache)] * len(jobs)) for r in rs]
    cells, v = table(rows, configs), verdict(rows, configs)
    report(cells, v, args.seeds)
    path = args.output / "rules.json"
    path.write_text(json.dumps({"seeds": args.seeds, "configs": configs, "table": cells, "verdict": v,
                                "runs": rows, "wall_s": time.perf_counter() - t0}, indent=1))
    print(f"written: {path}")
    return 0


def _prepare_data(config: str, seed: int, cache: str) -> None:
    from mil_tune.config import builtin_config, load_experiment
    from mil_tune.pipeline.prepare import make_task

    exp = load_experiment(builtin_config(config), [("seed", seed)])
    task = make_task(exp)
    if task is not None:
        with contextlib.redirect_stdout(sys.stderr):
            task.prepare(Path(cache), seed, progress=False)


if __name__ == "__main__":
    raise SystemExit(main())
