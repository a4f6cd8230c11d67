"""The CLI: a data config (task or YAML) -> Tuner(searcher, masked-BC trainable, MLflow) -> summary.json, plots.

    python -m mil_tune.run --searcher coord_descent --task toy
    python -m mil_tune.run --searcher fixed --mask proprio=1,goal=1,goal_copy=0,distractor=0
    python -m mil_tune.run --config my_data.yaml --searcher coord_descent --rule gauss_southwell
    python -m mil_tune.run --resume --output runs/toy-coord_descent-seed0
"""

from __future__ import annotations

import argparse
import os
import sys

# Quieter, leaner Tune: no TensorBoard/CSV loggers, no per-trial stdout fan-in.
os.environ.setdefault("TUNE_DISABLE_AUTO_CALLBACK_LOGGERS", "1")
os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")
os.environ.setdefault("TUNE_MAX_PENDING_TRIALS_PG", "64")
os.environ.setdefault("RAY_DEDUP_LOGS", "0")
os.environ.setdefault("PYTHONWARNINGS", "ignore::DeprecationWarning")

from mil_tune.errors import ConfigError, MilTuneError  # noqa: E402
from mil_tune.search import SearchOptions, run_search  # noqa: E402


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2 (argparse prints usage too)
        print(f"mil_tune: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def parser() -> argparse.ArgumentParser:
    from mil_tune.tasks import TASKS
    from searchers import RULES, SEARCHERS

    p = _Parser(prog="python -m mil_tune.run", description="Masked Imitation Learning: search the modality "
                "mask with Ray Tune; report the mask, its validation loss and the policy's test success.")
    p.add_argument("--searcher", default="coord_descent", choices=SEARCHERS)
    src = p.add_mutually_exclusive_group()
    src.add_argument("--task", choices=sorted(TASKS), help="a built-in task that synthesizes its data (default: "
                     "bookshelf where available, else toy)")
    src.add_argument("--config", help="YAML data config for your own robomimic-style HDF5 files")
    p.add_argument("--rule", default="cyclic", choices=RULES, help="coordinate rule of coord_descent")
    p.add_argument("--no-reuse", dest="reuse", action="store_false",
                   help="retrain both masks of every comparison (the paper's 2M trainings a pass)")
    p.add_argument("--repeats", type=int, default=1, help="training seeds per mask (compared on the mean)")
    p.add_argument("--eps", type=float, default=1e-6, help="convergence: stop when a pass changes the loss by <= eps")
    p.add_argument("--max-passes", type=int, default=5)
    p.add_argument("--num-samples", type=int, help="trials for random/optuna (default min(2^M, 4M))")
    p.add_argument("--mask", help="for --searcher fixed: NAME=0|1,... naming every modality")
    p.add_argument("--validation", choices=["action", "dynamics", "dynamics_aug"],
                   help="override the task's validation loss (dynamics_aug: MIL-aug, needs success labels in D_val)")
    p.add_argument("--seed", type=int, default=0, help="fixes data, initialisation and so the mask chosen")
    p.add_argument("--output", help="run directory (default runs/<task>-<searcher>-seed<seed>)")
    p.add_argument("--cache", help="where synthesized datasets are cached (default runs/cache)")
    p.add_argument("--max-concurrent", type=int, help="concurrent trials (default: CPUs Ray sees)")
    p.add_argument("--address", help="Ray cluster address (default: start Ray locally)")
    p.add_argument("--gpus-per-trial", type=float, help="GPUs per trial (default 1 when the cluster has GPUs)")
    p.add_argument("--tracking-uri", help="MLflow tracking URI (default sqlite:///<output>/mlflow.db)")
    p.add_argument("--experiment", help="MLflow experiment name (default mil_tune-<task>)")
    p.add_argument("--test-episodes", type=int, help="closed-loop test episodes")
    p.add_argument("--max-epochs", type=int, help="inner-loop epoch cap")
    p.add_argument("--task-option", action="append", default=[], metavar="KEY=VALUE",
                   help="override a task option (e.g. n_train=50); repeatable")
    p.add_argument("--resume", action="store_true", help="continue the interrupted search in --output")
    p.add_argument("--quiet", action="store_true", help="no per-trial progress lines")
    return p


def parse_task_options(items: list[str]) -> dict[str, str]:
    """`--task-option KEY=VALUE`, repeatable; values are typed later against the task's options."""
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise ConfigError(f"--task-option {item!r} is not KEY=VALUE")
        out[key.strip()] = value.strip()
    return out


def options_from_args(args: argparse.Namespace) -> SearchOptions:
    task_options = parse_task_options(args.task_option)
    if args.repeats < 1:
        raise ConfigError("--repeats must be at least 1")
    if args.searcher == "fixed" and not args.mask:
        raise ConfigError("--searcher fixed needs --mask NAME=0|1,... naming every modality")
    if args.mask and args.searcher != "fixed":
        raise ConfigError("--mask is only for --searcher fixed")
    if args.repeats > 1 and args.searcher in ("random", "optuna"):
        raise ConfigError("--repeats applies to coord_descent, exhaustive and fixed")
    return SearchOptions(
        searcher=args.searcher, task=args.task, config=args.config, rule=args.rule, reuse=args.reuse,
        repeats=args.repeats, eps=args.eps, max_passes=args.max_passes, num_samples=args.num_samples,
        mask=args.mask, validation=args.validation, seed=args.seed, output=args.output, cache=args.cache,
        max_concurrent=args.max_concurrent, address=args.address, gpus_per_trial=args.gpus_per_trial,
        tracking_uri=args.tracking_uri, experiment=args.experiment, test_episodes=args.test_episodes,
        max_epochs=args.max_epochs, task_options=task_options, resume=args.resume, quiet=args.quiet)


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        summary = run_search(options_from_args(args))
    except MilTuneError as e:
        print(f"mil_tune: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("mil_tune: interrupted; finished trials are kept. Continue with --resume --output DIR",
              file=sys.stderr)
        return 130
    return 0 if summary is not None else 130  # interrupted: resumable


if __name__ == "__main__":
    sys.exit(main())
