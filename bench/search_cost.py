"""Search cost on the toy task: what each searcher pays (trainings, wall time) for what it finds.

Measured, over `--seeds N` seeds (seed s changes the toy data, the network init and the searcher's RNG):
- for each searcher configuration (coord_descent x rule {cyclic, random, gauss_southwell} x reuse
  {on, off}; random; optuna; exhaustive): how often it ends at the oracle mask
  (summary["found_oracle"]), mean trainings, mean wall time (summary["wall_s"]: data, searches, test
  rollouts) and mean test success;
- wall(concurrent) / wall(sequential): the same coord_descent search (seed 0, rules cyclic and
  gauss_southwell, reuse on) with max_concurrent=1, then with max_concurrent=2, back to back in this
  process (the machine is noisy, so only the ratio means much); both must end at the same mask.

Run from the repository root (2 cores; nothing else heavy at the same time):

    .venv/bin/python bench/search_cost.py [--seeds 5] [--output runs/bench/search_cost] [--quick]

`--quick` is a smoke run: 1 seed, only coord_descent cyclic with reuse, and random, no concurrency ratio.
Prints a table and writes the same numbers to <output>/search_cost.json.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import statistics
import sys
import tempfile
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

NAME = "search_cost"


@dataclass(frozen=True)
class Config:
    """One searcher configuration of the table."""

    label: str
    searcher: str
    rule: str = "cyclic"
    reuse: bool = True
    task: str = "toy"
    extra: tuple[tuple[str, Any], ...] = ()  # further experiment keys ("train.max_epochs", 20)


def configs(quick: bool) -> list[Config]:
    if quick:
        return [Config("coord_descent cyclic reuse", "coord_descent"), Config("random", "random")]
    out = [Config(f"coord_descent {rule} {'reuse' if reuse else 'no-reuse'}", "coord_descent", rule, reuse)
           for rule in ("cyclic", "random", "gauss_southwell") for reuse in (True, False)]
    return out + [Config("random", "random"), Config("optuna", "optuna"), Config("exhaustive", "exhaustive")]


def run_one(cfg: Config, seed: int, output: Path, cache: Path, max_concurrent: int | None = None) -> dict[str, Any]:
    """One search; a row of the JSON (an error is recorded, not raised, so the rest still runs)."""
    from mil_tune.config import builtin_config, load_experiment
    from mil_tune.pipeline import RunOptions, run_search

    out = Path(tempfile.mkdtemp(prefix=f"{cfg.label.replace(' ', '_')}-seed{seed}-", dir=output / "searches"))
    row: dict[str, Any] = {"config": cfg.label, "searcher": cfg.searcher, "rule": cfg.rule, "reuse": cfg.reuse,
                           "seed": seed, "max_concurrent": max_concurrent, "output": str(out)}
    start = time.perf_counter()
    try:  # Tune prints its banner to stdout whatever `verbose` is: keep stdout for the table
        with contextlib.redirect_stdout(sys.stderr):
            changes = [("search.searcher", cfg.searcher), ("search.rule", cfg.rule), ("search.reuse", cfg.reuse),
                       ("seed", seed), ("resources.max_concurrent", max_concurrent), *cfg.extra]
            exp = load_experiment(builtin_config(cfg.task), changes)
            s = run_search(exp, RunOptions(output=str(out), cache=str(cache), quiet=True))
    except Exception:
        row["error"] = traceback.format_exc()
        print(f"  {cfg.label} seed {seed}: FAILED\n{row['error']}", flush=True)
        return row
    row["elapsed_s"] = time.perf_counter() - start
    if s is None:
        row["error"] = "run_search returned None (interrupted)"
        return row
    row.update(mask="".join(str(b) for b in s["mask"].values()), found_oracle=bool(s["found_oracle"]),
               trials=s["trials"], trainings=s["trainings"], wall_s=s["wall_s"],
               test_success=(s["test"] or {}).get("success_rate"))
    print(f"  {cfg.label:35s} seed {seed}  mask {row['mask']}  oracle {'y' if row['found_oracle'] else 'n'}  "
          f"trainings {row['trainings']:3d}  wall {row['wall_s']:6.1f} s  test {_pct(row['test_success'])}",
          flush=True)
    return row


def _pct(x: float | None) -> str:
    return "   -  " if x is None else f"{100 * x:5.1f}%"


def _mean(xs: list[float]) -> float | None:
    return statistics.fmean(xs) if xs else None


def aggregate(rows: list[dict[str, Any]], label: str) -> dict[str, Any]:
    ok = [r for r in rows if r["config"] == label and "error" not in r]
    tests = [r["test_success"] for r in ok if r["test_success"] is not None]
    return {"config": label, "runs": len(ok), "failed": sum(r["config"] == label and "error" in r for r in rows),
            "found_oracle": sum(r["found_oracle"] for r in ok), "mean_trainings": _mean([r["trainings"] for r in ok]),
            "mean_wall_s": _mean([r["wall_s"] for r in ok]), "mean_test_success": _mean(tests)}


def concurrency_runs(output: Path, cache: Path) -> list[dict[str, Any]]:
    """The same searches at max_concurrent 1 and 2, seed 0: what running trials side by side buys."""
    # Exhaustive's 16 trainings are independent: the upper bound of what concurrency can give.
    rules = ("cyclic", "gauss_southwell")
    pairs = [(r, Config(f"coord_descent {r} reuse", "coord_descent", r, True)) for r in rules]
    # A toy training takes about a second, so Tune's per-trial work in the driver dominates there;
    # two Bookshelf trainings of the all-ones mask (about 25 s each) show what concurrency buys.
    bookshelf = Config("bookshelf fixed 111 x2", "fixed", task="bookshelf",
                       extra=(("mask", "rgb_top=1,rgb_side=1,proprio=1"), ("repeats", 2)))
    conc = []
    for rule, cfg in [*pairs, ("exhaustive", Config("exhaustive", "exhaustive")), ("bookshelf x2", bookshelf)]:
        seq = run_one(cfg, 0, output, cache, max_concurrent=1)
        par = run_one(cfg, 0, output, cache, max_concurrent=2)
        ok = "error" not in seq and "error" not in par
        conc.append({"rule": rule, "sequential": seq, "concurrent": par,
                     "ratio": par["wall_s"] / seq["wall_s"] if ok else None,
                     "same_mask": seq.get("mask") == par.get("mask") if ok else None})
    return conc


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5, help="seeds 0..N-1 per configuration (default 5)")
    ap.add_argument("--output", type=Path, default=Path(f"runs/bench/{NAME}"))
    ap.add_argument("--cache", type=Path, default=Path("runs/cache"), help="task data cache")
    ap.add_argument("--quick", action="store_true", help="smoke run: 1 seed, 2 configurations, no concurrency")
    ap.add_argument("--only", help="comma list of configuration labels to run (e.g. 'random'), or 'concurrency' "
                    "for the concurrency ratio alone")
    args = ap.parse_args(argv)
    seeds = 1 if args.quick else args.seeds
    (args.output / "searches").mkdir(parents=True, exist_ok=True)

    import ray
    import torch

    torch.set_num_threads(1)  # the driver evaluates policies; trials set their own threads
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)

    only = {o.strip() for o in args.only.split(",")} if args.only else None
    cfgs = [c for c in configs(args.quick) if only is None or c.label in only]
    rows = [run_one(c, s, args.output, args.cache) for c in cfgs for s in range(seeds)]
    table = [aggregate(rows, c.label) for c in cfgs]

    run_conc = not args.quick and (only is None or "concurrency" in only)
    conc = concurrency_runs(args.output, args.cache) if run_conc else []

    print(f"\nsearch cost on toy, {seeds} seed(s) (seeds 0..{seeds - 1}), 2 concurrent trials")
    print(f"{'configuration':35s} {'oracle':>7s} {'trainings':>10s} {'wall s':>8s} {'test':>7s}")
    for t in table:
        wall = "-" if t["mean_wall_s"] is None else f"{t['mean_wall_s']:.1f}"
        trn = "-" if t["mean_trainings"] is None else f"{t['mean_trainings']:.1f}"
        fail = f"  ({t['failed']} failed)" if t["failed"] else ""
        print(f"{t['config']:35s} {t['found_oracle']:>3d}/{t['runs']:<3d} {trn:>10s} {wall:>8s} "
              f"{_pct(t['mean_test_success']):>7s}{fail}")
    if conc:
        print("\nwall(max_concurrent=2) / wall(max_concurrent=1), coord_descent reuse on, seed 0")
        print(f"{'rule':16s} {'seq s':>7s} {'conc s':>7s} {'ratio':>6s} {'trainings':>9s}  same mask")
        for c in conc:
            if c["ratio"] is None:
                print(f"{c['rule']:16s} failed")
                continue
            s, p = c["sequential"], c["concurrent"]
            print(f"{c['rule']:16s} {s['wall_s']:7.1f} {p['wall_s']:7.1f} {c['ratio']:6.2f} "
                  f"{s['trainings']:>4d}/{p['trainings']:<4d}  {'yes' if c['same_mask'] else 'NO'} "
                  f"({s['mask']} / {p['mask']})")

    path = args.output / (f"{NAME}.json" if only is None else f"{NAME}-{'-'.join(sorted(only))}.json")
    path.write_text(json.dumps({"task": "toy", "seeds": seeds, "quick": args.quick, "table": table,
                                "concurrency": conc, "runs": rows}, indent=1))
    print(f"\nwritten: {path}")
    failed = any("error" in r for r in rows) or any(c["ratio"] is None for c in conc)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
