"""Where the default job's time goes: the default Bookshelf search (`make run`) split into its phases.

    .venv/bin/python bench/default_job.py [--cache DIR] [--store] [--output DIR] [--baseline KEY=VALUE ...]
                                          [--baseline-tree DIR]

By default the data cache is fresh (so synthesis counts, as on a fresh clone) and the training store is
off (every policy is trained, as on a first run). Phases, from the search's `summary.json` (`timings`)
and each trial's record:
- data: synthesis, loading and checks (and a forward model where the loss needs one);
- Ray start, and opening MLflow (the run directory, the parent run, the dataset inputs);
- the Tuner: per trial, its start-up (the driver's start of the trial to the trainable's first line:
  scheduling, a worker, the context from the object store), its set-up (the data as tensors, the policy,
  the training store), the inner loop (training and the held-out loss), the validation loss (the action
  loss, scored inside the inner loop at each held-out improvement and counted apart), the tail (the
  trainable's end to the driver's record: the checkpoint, the report), and the driver's MLflow writes;
- the closed-loop test, and the report (summary, plots, the MLflow model).
Per-trial figures are sums over trials, which run concurrently: compare them with each other and with
the Tuner's wall time. `--baseline KEY=VALUE` (repeatable, as `mil-tune run --set`) first runs the job
with those changes, in the same process and with its own fresh cache, and prints each phase's ratio
(default / baseline). `--baseline-tree DIR` (a `git worktree` of an older commit) runs the baseline with
that tree's code and configs instead; both jobs then run in fresh interpreters, one after the other. The
tables are printed and written to `<output>/default_job.json`.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

NAME = "default_job"


def trial_sums(trials: list[dict[str, Any]]) -> dict[str, float]:
    """Seconds summed over trials: start-up, set-up, inner loop, validation loss, tail."""
    out = {"startup_s": 0.0, "setup_s": 0.0, "train_s": 0.0, "score_s": 0.0, "tail_s": 0.0}
    for t in trials:
        tm = t.get("timings")
        if not tm:
            continue
        out["startup_s"] += tm["startup_s"]
        out["score_s"] += tm["score_s"]
        # Bookshelf's action loss is scored inside the inner loop (at each held-out improvement)
        out["train_s"] += tm["fit_s"] - tm["score_s"]
        out["setup_s"] += tm["total_s"] - tm["fit_s"]
        out["tail_s"] += t["ended"] - tm["exit"]
    return {k: round(v, 2) for k, v in out.items()}


def run(config: Path | None, cache: Path, output: Path, store: bool, changes: list[tuple[str, Any]]) -> dict[str, Any]:
    """The search of `config` (None: the built-in configs/bookshelf.yaml) with `changes`, and its phases."""
    import mil_tune.run  # noqa: F401  (the CLI's quiet Ray and Tune environment, set before they load)
    from mil_tune.config import builtin_config, load_experiment
    from mil_tune.pipeline import RunOptions, run_search

    exp = load_experiment(config or builtin_config("bookshelf"), [("store.enabled", store), *changes])
    t0 = time.perf_counter()
    summary = run_search(exp, RunOptions(output=str(output / "search"), cache=str(cache), quiet=True))
    assert summary is not None
    wall = time.perf_counter() - t0
    trials = [json.loads(line) for line in (output / "search" / "trials.jsonl").read_text().splitlines()]
    return {"wall_s": round(wall, 2), "phases": summary["timings"], "trials": trial_sums(trials),
            "n_trials": len(trials), "trainings": summary["trainings"], "mask": summary["mask"],
            "test_success": summary["test"]["success_rate"]}


def run_in(tree: Path, cache: Path, output: Path, store: bool, changes: list[tuple[str, Any]]) -> dict[str, Any]:
    """`run` in a fresh interpreter whose `mil_tune` (code and configs/bookshelf.yaml) is `tree`'s: the tree
    leads PYTHONPATH, so Ray's workers and the synthesis processes import it too."""
    tree, cache, output = tree.resolve(), cache.resolve(), output.resolve()  # the child runs in `tree`
    result = output / "result.json"
    code = ("import json, sys; sys.path.insert(0, sys.argv[1]); from pathlib import Path; "
            "import default_job as b; a = json.loads(sys.argv[2]); "
            "r = b.run(Path(a['config']), Path(a['cache']), Path(a['output']), a['store'], "
            "[tuple(c) for c in a['changes']]); Path(a['result']).write_text(json.dumps(r))")
    args = {"config": str(tree / "configs" / "bookshelf.yaml"), "cache": str(cache), "output": str(output),
            "store": store, "changes": changes, "result": str(result)}
    paths = [str(tree), *filter(None, [os.environ.get("PYTHONPATH")])]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(paths)}
    subprocess.run([sys.executable, "-c", code, str(Path(__file__).resolve().parent), json.dumps(args)],
                   check=True, cwd=tree, env=env)
    return dict(json.loads(result.read_text()))


def phase_rows(r: dict[str, Any]) -> list[tuple[str, float | None]]:
    p, t = r["phases"], r["trials"]
    return [("data (synthesis, load, checks)", p.get("data_s")), ("Ray start", p.get("ray_start_s")),
            ("MLflow open", p.get("mlflow_open_s")), ("Tuner (wall)", p.get("tune_s")),
            ("  per-trial start-up (sum)", t["startup_s"]), ("  set-up: tensors, policy, store (sum)", t["setup_s"]),
            ("  inner loop (sum)", t["train_s"]),
            ("  validation loss (sum)", t["score_s"]), ("  trial tail: checkpoint, report (sum)", t["tail_s"]),
            ("  MLflow writes in the driver", p.get("tune_mlflow_s")), ("closed-loop test", p.get("test_s")),
            ("report (summary, plots, MLflow model)", p.get("report_s")), ("whole search", r["wall_s"])]


def show(r: dict[str, Any], title: str, base: dict[str, Any] | None = None) -> None:
    """The phase table; with `base`, its column and each phase's ratio beside it."""
    print(f"\n{title}: {r['n_trials']} trials, {r['trainings']} trainings, mask "
          f"{''.join(str(b) for b in r['mask'].values())}, test success {100 * r['test_success']:.1f}%")
    if base is not None:
        print(f"{'':40s} {'baseline':>10s} {'this':>10s} {'ratio':>7s}")
    for (label, value), (_, was) in zip(phase_rows(r), phase_rows(base or r), strict=True):
        shown = f"{'-' if value is None else f'{value:8.2f}'} s"
        if base is None:
            print(f"{label:40s} {shown}")
            continue
        ratio = f"{value / was:6.2f}x" if value is not None and was else "      -"
        print(f"{label:40s} {'-' if was is None else f'{was:8.2f} s':>10s} {shown:>10s} {ratio}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--cache", type=Path, help="a data cache to reuse (default: a fresh one, synthesis included)")
    ap.add_argument("--store", action="store_true", help="use the training store (default off: train everything)")
    ap.add_argument("--output", type=Path, default=Path(f"runs/bench/{NAME}"))
    ap.add_argument("--baseline", action="append", default=[], metavar="KEY=VALUE",
                    help="also run the job with this change first, as the baseline of a ratio (repeatable)")
    ap.add_argument("--baseline-tree", type=Path, metavar="DIR",
                    help="also run the job first with the code and configs of DIR, as the baseline")
    args = ap.parse_args(argv)
    from mil_tune.cli import key_values
    from mil_tune.errors import ConfigError

    try:  # a bad change is refused before anything runs
        changes = key_values(args.baseline, "--baseline")
    except ConfigError as e:
        raise SystemExit(f"default_job: {e}") from None
    if args.baseline_tree is not None and not (args.baseline_tree / "mil_tune").is_dir():
        raise SystemExit(f"default_job: --baseline-tree {args.baseline_tree} has no mil_tune/")
    args.output.mkdir(parents=True, exist_ok=True)
    base = None
    with tempfile.TemporaryDirectory(dir=args.output) as scratch:
        tmp = Path(scratch)
        if args.baseline_tree is not None:
            (tmp / "base").mkdir()
            base = run_in(args.baseline_tree, args.cache or tmp / "base-cache", tmp / "base", args.store, changes)
            show(base, f"baseline ({args.baseline_tree}" + "".join(f", {c}" for c in args.baseline) + ")")
            (tmp / "this").mkdir()
            r = run_in(Path(__file__).resolve().parents[1], args.cache or tmp / "cache", tmp / "this", args.store, [])
        else:
            if changes:
                base = run(None, args.cache or tmp / "base-cache", tmp / "base", args.store, changes)
                show(base, "baseline (" + ", ".join(args.baseline) + ")")
            r = run(None, args.cache or tmp / "cache", tmp / "this", args.store, [])
    show(r, "default Bookshelf search", base)
    path = args.output / f"{NAME}.json"
    path.write_text(json.dumps({**r, "baseline": base, "baseline_changes": args.baseline,
                                "baseline_tree": str(args.baseline_tree) if args.baseline_tree else None}, indent=1))
    print(f"\nwritten: {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
