"""Which coordinate rule should be the default? Every rule (cyclic, random, gauss_southwell; reuse on) on
every task's experiment file over seeds: how often it ends at the oracle mask, its trainings and wall time.

The default is the rule that finds the oracle most often among the rules whose mean cost (trainings,
relative to the cheapest rule on each task, averaged over tasks) is within 1.5x of the cheapest.

    .venv/bin/python bench/rules.py [--configs toy,bookshelf,reacher_setting1,reacher_setting2,trap]
                                    [--seeds 5] [--output runs/bench/rules]

Run it on a quiet machine: the wall times are only comparable within one run. Prints the table and the
verdict, and writes both to <output>/rules.json.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import statistics
import sys
import tempfile
import traceback
from pathlib import Path
from typing import Any

RULES = ("cyclic", "random", "gauss_southwell")
CONFIGS = ("toy", "bookshelf", "reacher_setting1", "reacher_setting2", "trap")
BUDGET = 1.5


def run_one(config: str, rule: str, seed: int, output: Path, cache: Path) -> dict[str, Any]:
    """One search; a row (an error is recorded, not raised, so the rest still runs)."""
    from mil_tune.config import builtin_config, load_experiment
    from mil_tune.pipeline import RunOptions, run_search

    out = Path(tempfile.mkdtemp(prefix=f"{config}-{rule}-seed{seed}-", dir=output))
    row: dict[str, Any] = {"config": config, "rule": rule, "seed": seed, "output": str(out)}
    try:
        with contextlib.redirect_stdout(sys.stderr):  # Tune's banner: keep stdout for the table
            exp = load_experiment(builtin_config(config), [("search.searcher", "coord_descent"),
                                                           ("search.rule", rule), ("search.reuse", True),
                                                           ("seed", seed)])
            s = run_search(exp, RunOptions(output=str(out), cache=str(cache), quiet=True))
    except Exception:
        row["error"] = traceback.format_exc()
        print(f"  {config} {rule} seed {seed}: FAILED\n{row['error']}", flush=True)
        return row
    row.update(mask="".join(str(b) for b in s["mask"].values()), found_oracle=bool(s["found_oracle"]),
               trainings=s["trainings"], wall_s=s["wall_s"], test=(s["test"] or {}).get(s["metric"]),
               metric=s["metric"])
    print(f"  {config:17s} {rule:16s} seed {seed}  mask {row['mask']}  oracle {'y' if row['found_oracle'] else 'n'}"
          f"  trainings {row['trainings']:3d}  wall {row['wall_s']:6.1f} s  test {row['test']}", flush=True)
    return row


def table(rows: list[dict[str, Any]], configs: list[str]) -> list[dict[str, Any]]:
    out = []
    for config in configs:
        for rule in RULES:
            ok = [r for r in rows if r["config"] == config and r["rule"] == rule and "error" not in r]
            tests = [r["test"] for r in ok if r["test"] is not None]
            out.append({"config": config, "rule": rule, "runs": len(ok),
                        "found_oracle": sum(r["found_oracle"] for r in ok),
                        "trainings": statistics.fmean(r["trainings"] for r in ok) if ok else None,
                        "wall_s": statistics.fmean(r["wall_s"] for r in ok) if ok else None,
                        "test": statistics.fmean(tests) if tests else None,
                        "masks": sorted({r["mask"] for r in ok})})
    return out


def verdict(rows: list[dict[str, Any]], configs: list[str]) -> dict[str, Any]:
    """Per rule: oracle found over all runs, and mean cost relative to the cheapest rule on each task."""
    per: dict[str, dict[str, Any]] = {}
    for rule in RULES:
        found, ratios = 0, []
        for config in configs:
            cells = {r: [x["trainings"] for x in rows if x["config"] == config and x["rule"] == r
                         and "error" not in x] for r in RULES}
            means = {r: statistics.fmean(v) for r, v in cells.items() if v}
            if rule in means:
                ratios.append(means[rule] / min(means.values()))
            found += sum(x["found_oracle"] for x in rows if x["config"] == config and x["rule"] == rule
                         and "error" not in x)
        per[rule] = {"found_oracle": found, "cost_ratio": statistics.fmean(ratios) if ratios else None}
    affordable = [r for r in RULES if per[r]["cost_ratio"] is not None and per[r]["cost_ratio"] <= BUDGET]
    best = max(affordable, key=lambda r: (per[r]["found_oracle"], -per[r]["cost_ratio"]))
    return {"per_rule": per, "default": best, "budget": BUDGET}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--configs", default=",".join(CONFIGS))
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--output", type=Path, default=Path("runs/bench/rules"))
    ap.add_argument("--cache", type=Path, default=Path("runs/cache"))
    args = ap.parse_args(argv)
    configs = [c.strip() for c in args.configs.split(",") if c.strip()]
    args.output.mkdir(parents=True, exist_ok=True)

    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    rows = [run_one(c, r, s, args.output, args.cache) for c in configs for s in range(args.seeds) for r in RULES]
    cells, v = table(rows, configs), verdict(rows, configs)
    print(f"\ncoordinate rules (reuse on), {args.seeds} seeds each, 2 concurrent trials")
    print(f"{'experiment':18s} {'rule':16s} {'oracle':>7s} {'trainings':>10s} {'wall s':>8s} {'test':>9s}  masks")
    for c in cells:
        trn = "-" if c["trainings"] is None else f"{c['trainings']:.1f}"
        wall = "-" if c["wall_s"] is None else f"{c['wall_s']:.0f}"
        test = "-" if c["test"] is None else f"{c['test']:.3f}"
        print(f"{c['config']:18s} {c['rule']:16s} {c['found_oracle']:>3d}/{c['runs']:<3d} {trn:>10s} {wall:>8s} "
              f"{test:>9s}  {', '.join(c['masks'])}")
    print("\nrule             oracle found   mean cost vs the cheapest (trainings)")
    for rule, p in v["per_rule"].items():
        print(f"{rule:16s} {p['found_oracle']:>6d}         {p['cost_ratio']:.2f}x")
    print(f"\ndefault by evidence (most oracles within {BUDGET}x of the cheapest): {v['default']}")
    path = args.output / "rules.json"
    path.write_text(json.dumps({"seeds": args.seeds, "configs": configs, "table": cells, "verdict": v,
                                "runs": rows}, indent=1))
    print(f"written: {path}")
    return 1 if any("error" in r for r in rows) else 0


if __name__ == "__main__":
    raise SystemExit(main())
