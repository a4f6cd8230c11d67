"""Where the default job's time goes: the default Bookshelf search (`make run`) split into its phases.

    .venv/bin/python bench/default_job.py [--cache DIR] [--store] [--output DIR]

By default the data cache is fresh (so synthesis counts, as on a fresh clone) and the training store is
off (every policy is trained, as on a first run). Phases, from the search's `summary.json` (`timings`)
and each trial's record:
- data: synthesis, loading and checks (and a forward model where the loss needs one);
- Ray start, and opening MLflow (the run directory, the parent run, the dataset inputs);
- the Tuner: per trial, its start-up (the driver's start of the trial to the trainable's first line:
  scheduling, a worker, the context from the object store), the inner loop (training and the held-out
  loss), the validation loss, the tail (the trainable's end to the driver's record: the checkpoint, the
  report), and the driver's MLflow writes;
- the closed-loop test, and the report (summary, plots, the MLflow model).
Per-trial figures are sums over trials, which run concurrently: compare them with each other and with
the Tuner's wall time. The table is printed and written to `<output>/default_job.json`.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any

NAME = "default_job"


def trial_sums(trials: list[dict[str, Any]]) -> dict[str, float]:
    """Seconds summed over trials: start-up, inner loop, validation loss, tail."""
    out = {"startup_s": 0.0, "train_s": 0.0, "score_s": 0.0, "tail_s": 0.0}
    for t in trials:
        tm = t.get("timings")
        if not tm:
            continue
        out["startup_s"] += tm["startup_s"]
        out["score_s"] += tm["score_s"]
        out["train_s"] += tm["total_s"] - tm["score_s"]
        out["tail_s"] += t["ended"] - tm["exit"]
    return {k: round(v, 2) for k, v in out.items()}


def run(cache: Path, output: Path, store: bool) -> dict[str, Any]:
    import mil_tune.run  # noqa: F401  (the CLI's quiet Ray and Tune environment, set before they load)
    from mil_tune.config import builtin_config, load_experiment
    from mil_tune.pipeline import RunOptions, run_search

    exp = load_experiment(builtin_config("bookshelf"), [("store.enabled", store)])
    t0 = time.perf_counter()
    summary = run_search(exp, RunOptions(output=str(output / "search"), cache=str(cache), quiet=True))
    assert summary is not None
    wall = time.perf_counter() - t0
    trials = [json.loads(line) for line in (output / "search" / "trials.jsonl").read_text().splitlines()]
    return {"wall_s": round(wall, 2), "phases": summary["timings"], "trials": trial_sums(trials),
            "n_trials": len(trials), "trainings": summary["trainings"], "mask": summary["mask"],
            "test_success": summary["test"]["success_rate"]}


def show(r: dict[str, Any]) -> None:
    p, t = r["phases"], r["trials"]
    rows = [("data (synthesis, load, checks)", p.get("data_s")), ("Ray start", p.get("ray_start_s")),
            ("MLflow open", p.get("mlflow_open_s")), ("Tuner (wall)", p.get("tune_s")),
            ("  per-trial start-up (sum)", t["startup_s"]), ("  inner loop (sum)", t["train_s"]),
            ("  validation loss (sum)", t["score_s"]), ("  trial tail: checkpoint, report (sum)", t["tail_s"]),
            ("  MLflow writes in the driver", p.get("tune_mlflow_s")), ("closed-loop test", p.get("test_s")),
            ("report (summary, plots, MLflow model)", p.get("report_s")), ("whole search", r["wall_s"])]
    print(f"\ndefault Bookshelf search: {r['n_trials']} trials, {r['trainings']} trainings, mask "
          f"{''.join(str(b) for b in r['mask'].values())}, test success {100 * r['test_success']:.1f}%")
    for label, value in rows:
        print(f"{label:40s} {'-' if value is None else f'{value:8.2f}'} s")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--cache", type=Path, help="a data cache to reuse (default: a fresh one, synthesis included)")
    ap.add_argument("--store", action="store_true", help="use the training store (default off: train everything)")
    ap.add_argument("--output", type=Path, default=Path(f"runs/bench/{NAME}"))
    args = ap.parse_args(argv)
    args.output.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=args.output) as scratch:
        r = run(args.cache or Path(scratch) / "cache", Path(scratch), args.store)
    show(r)
    path = args.output / f"{NAME}.json"
    path.write_text(json.dumps(r, indent=1))
    print(f"\nwritten: {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
