"""Bookshelf outcome: does coord_descent mask the spurious top camera, and what does that buy at test time?

Measured, on the default Bookshelf task over `--seeds N` seeds (seed s changes the data and the init):
- coord_descent (default options): test success (summary["test"]["success_rate"]) and whether rgb_top
  ended masked (summary["mask"]["rgb_top"] == 0);
- `--searcher fixed` with all modalities on (rgb_top=1,rgb_side=1,proprio=1): test success;
- the means of each, and the time to synthesize 300 training demonstrations (plus 1 val and 1 test demo;
  `BookshelfReach(n_train=300, n_val=1, n_test=1).synthesize`, default 2 workers), timed first, before
  Ray starts.
Targets printed next to the numbers: coord_descent mean test success >= 90 % and rgb_top masked in
>= 80 % of seeds (4 of 5); fixed all-ones mean test success <= 65 %; 300 demos <= 60 s.

Run from the repository root (2 cores; nothing else heavy at the same time). A coord_descent search
takes ~2-3 min here and a fixed one ~1 min, so 5 seeds take ~20 min (plus data synthesis for new seeds):

    .venv/bin/python bench/bookshelf.py [--seeds 5] [--output runs/bench/bookshelf]

Prints a table and writes the same numbers to <output>/bookshelf.json.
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
from pathlib import Path
from typing import Any

NAME = "bookshelf"
ALL_ON = "rgb_top=1,rgb_side=1,proprio=1"
TARGETS = {"coord_descent_success": 0.90, "rgb_top_masked_fraction": 0.8, "fixed_success_max": 0.65,
           "synthesis_300_s": 60.0}


def time_synthesis(n_train: int) -> dict[str, Any]:
    from mil_tune.tasks.bookshelf import BookshelfReach

    task = BookshelfReach(n_train=n_train, n_val=1, n_test=1)
    with tempfile.TemporaryDirectory(prefix="bench_bookshelf_synth_") as d:
        start = time.perf_counter()
        task.synthesize(Path(d), seed=0, progress=True)
        seconds = time.perf_counter() - start
    return {"n_train": n_train, "n_val": 1, "n_test": 1, "workers": task.options.workers, "seconds": seconds}


def run_one(searcher: str, seed: int, output: Path, cache: Path) -> dict[str, Any]:
    """One search; a row of the JSON (an error is recorded, not raised, so the rest still runs)."""
    from mil_tune.config import builtin_config, load_experiment
    from mil_tune.pipeline import RunOptions, run_search

    out = Path(tempfile.mkdtemp(prefix=f"{searcher}-seed{seed}-", dir=output / "searches"))
    row: dict[str, Any] = {"searcher": searcher, "seed": seed, "output": str(out)}
    try:  # Tune prints its banner to stdout whatever `verbose` is: keep stdout for the table
        with contextlib.redirect_stdout(sys.stderr):
            changes = [("search.searcher", searcher), ("seed", seed)]
            if searcher == "fixed":
                changes.append(("search.mask", ALL_ON))
            exp = load_experiment(builtin_config("bookshelf"), changes)
            s = run_search(exp, RunOptions(output=str(out), cache=str(cache), quiet=True))
    except Exception:
        row["error"] = traceback.format_exc()
        print(f"  {searcher} seed {seed}: FAILED\n{row['error']}", flush=True)
        return row
    if s is None:
        row["error"] = "run_search returned None (interrupted)"
        return row
    row.update(mask=" ".join(f"{n}={b}" for n, b in s["mask"].items()),
               mask_bits="".join(str(b) for b in s["mask"].values()), rgb_top_masked=s["mask"]["rgb_top"] == 0,
               test_success=(s["test"] or {}).get("success_rate"), trainings=s["trainings"], wall_s=s["wall_s"],
               val_loss=s["val_loss"])
    print(f"  {searcher:13s} seed {seed}  mask {row['mask_bits']}  test {_pct(row['test_success'])}  "
          f"trainings {row['trainings']:2d}  wall {row['wall_s']:6.1f} s", flush=True)
    return row


def _pct(x: float | None) -> str:
    return "  -   " if x is None else f"{100 * x:5.1f}%"


def _mean(xs: list[float]) -> float | None:
    return statistics.fmean(xs) if xs else None


def print_seeds(rows: list[dict[str, Any]], seeds: int) -> None:
    """One line per seed: coord_descent's mask and test success beside the fixed all-ones policy's."""
    print(f"\nbookshelf, {seeds} seed(s) (seeds 0..{seeds - 1})")
    print(f"{'seed':>4s}  {'coord_descent mask':20s} {'rgb_top':>8s} {'test':>7s} {'wall s':>7s}   "
          f"{'fixed 111 test':>14s} {'wall s':>7s}")
    for seed in range(seeds):
        c = next((r for r in rows if r["searcher"] == "coord_descent" and r["seed"] == seed), {})
        f = next((r for r in rows if r["searcher"] == "fixed" and r["seed"] == seed), {})
        cm = c.get("mask_bits", "FAILED" if "error" in c else "-")
        top = "-" if "error" in c else ("masked" if c["rgb_top_masked"] else "kept")
        cw = "-" if "error" in c else f"{c['wall_s']:.1f}"
        ft = "FAILED" if "error" in f else _pct(f["test_success"])
        fw = "-" if "error" in f else f"{f['wall_s']:.1f}"
        print(f"{seed:>4d}  {cm:20s} {top:>8s} {_pct(c.get('test_success')):>7s} {cw:>7s}   {ft:>14s} {fw:>7s}")
    print()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5, help="seeds 0..N-1 (default 5)")
    ap.add_argument("--output", type=Path, default=Path(f"runs/bench/{NAME}"))
    ap.add_argument("--cache", type=Path, default=Path("runs/cache"), help="task data cache")
    ap.add_argument("--synth-demos", type=int, default=300, help="training demos in the synthesis timing")
    args = ap.parse_args(argv)
    (args.output / "searches").mkdir(parents=True, exist_ok=True)

    import torch

    torch.set_num_threads(1)  # the driver evaluates policies; trials set their own threads
    synth = time_synthesis(args.synth_demos)
    print(f"  synthesis: {synth['n_train']}+1+1 demos in {synth['seconds']:.1f} s ({synth['workers']} workers)",
          flush=True)

    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    rows: list[dict[str, Any]] = []
    for seed in range(args.seeds):
        rows.append(run_one("coord_descent", seed, args.output, args.cache))
        rows.append(run_one("fixed", seed, args.output, args.cache))

    def ok(searcher: str) -> list[dict[str, Any]]:
        return [r for r in rows if r["searcher"] == searcher and "error" not in r]

    cd, fx = ok("coord_descent"), ok("fixed")
    cd_mean = _mean([r["test_success"] for r in cd])
    fx_mean = _mean([r["test_success"] for r in fx])
    masked = sum(r["rgb_top_masked"] for r in cd)
    need_masked = int(-(-TARGETS["rgb_top_masked_fraction"] * args.seeds // 1))  # ceil: 4 of 5
    checks = {
        "coord_descent_success": cd_mean is not None and cd_mean >= TARGETS["coord_descent_success"],
        "rgb_top_masked": len(cd) == args.seeds and masked >= need_masked,
        "fixed_success": fx_mean is not None and fx_mean <= TARGETS["fixed_success_max"],
        "synthesis": synth["seconds"] <= TARGETS["synthesis_300_s"] * args.synth_demos / 300,
    }

    print_seeds(rows, args.seeds)
    mark = {True: "ok", False: "MISSED"}
    cd_s = "-" if cd_mean is None else f"{100 * cd_mean:.1f}%"
    fx_s = "-" if fx_mean is None else f"{100 * fx_mean:.1f}%"
    lines = [("coord_descent mean test success", cd_s, ">= 90%", "coord_descent_success"),
             ("rgb_top masked (coord_descent)", f"{masked}/{len(cd)}", f">= {need_masked}/{args.seeds}",
              "rgb_top_masked"),
             ("fixed all-ones mean test success", fx_s, "<= 65%", "fixed_success"),
             (f"synthesis, {args.synth_demos} train demos (+1+1)", f"{synth['seconds']:.1f} s", "<= 60 s",
              "synthesis")]
    for label, value, target, key in lines:
        print(f"{label:38s} {value:>8s}   target {target:8s} {mark[checks[key]]}")

    path = args.output / f"{NAME}.json"
    path.write_text(json.dumps({"seeds": args.seeds, "targets": TARGETS, "checks": checks,
                                "coord_descent_mean_test_success": cd_mean, "rgb_top_masked": masked,
                                "fixed_mean_test_success": fx_mean, "synthesis": synth, "runs": rows}, indent=1))
    print(f"\nwritten: {path}")
    return 0 if all("error" not in r for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
