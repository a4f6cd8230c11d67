"""The CLI: an experiment file (or a built-in task's) -> one mask search -> summary.json, plots, MLflow.

    python -m mil_tune.run                                   # configs/bookshelf.yaml
    python -m mil_tune.run --config configs/toy.yaml --set train.max_epochs=30 --searcher random
    python -m mil_tune.run --task toy --rule gauss_southwell
    python -m mil_tune.run --config my_data.yaml --searcher fixed --mask proprio=1,rgb_side=1
    python -m mil_tune.run --resume --output runs/toy-coord_descent-seed0

Flags override the file; `--set section.key=value` overrides any key (applied after the flags).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mil_tune.cli import RERUN, Parser, a_path
from mil_tune.errors import ConfigError

if TYPE_CHECKING:
    from mil_tune.config import Experiment, Provenance
    from mil_tune.pipeline import RunOptions

# flag -> the experiment key it sets
FLAG_KEYS = {"searcher": "search.searcher", "rule": "search.rule", "reuse": "search.reuse",
             "repeats": "search.repeats", "decision": "search.decision",
             "min_repeats": "search.min_repeats", "max_repeats": "search.max_repeats",
             "confidence": "search.confidence", "eps": "search.eps", "max_passes": "search.max_passes",
             "num_samples": "search.num_samples", "mask": "search.mask", "validation": "validation.loss",
             "seed": "seed", "max_concurrent": "resources.max_concurrent", "address": "resources.address",
             "gpus_per_trial": "resources.gpus_per_trial", "tracking_uri": "tracking.uri",
             "experiment": "tracking.experiment", "test_episodes": "evaluation.episodes",
             "max_epochs": "train.max_epochs", "store": "store.enabled"}


def _experiment_flags(p: argparse.ArgumentParser) -> None:
    from mil_tune.config import DEFAULT_GPUS_PER_TRIAL
    from mil_tune.validation import LOSS_NAMES as VALIDATION_LOSSES
    from searchers.registry import DECISIONS, RULES
    from searchers.registry import SEARCHER_NAMES as SEARCHERS

    p.add_argument("--searcher", choices=SEARCHERS)
    p.add_argument("--rule", choices=RULES, help="coordinate rule of coord_descent")
    p.add_argument("--no-reuse", dest="reuse", action="store_const", const=False,
                   help="retrain both masks of every comparison (the paper's 2M trainings a pass)")
    p.add_argument("--no-store", dest="store", action="store_const", const=False,
                   help="train every policy anew (default: reuse trainings from the training store)")
    p.add_argument("--decision", choices=DECISIONS,
                   help="coord_descent: pooled (default): paired tests over training seeds on log losses, "
                        "against the noise pooled over the search's earlier steps; sequential: paired tests of "
                        "each step alone; or the mean of --repeats seeds (mean, with --repeats 1: the paper's one "
                        "draw per mask)")
    p.add_argument("--min-repeats", type=int, help="pooled, sequential: seeds every candidate starts with (default "
                                                   "1 pooled, 2 sequential)")
    p.add_argument("--max-repeats", type=int, help="pooled, sequential: the most seeds a step trains before a tie "
                                                   "(default 3 pooled, 4 sequential)")
    p.add_argument("--confidence", type=float, help="pooled, sequential: level of the paired interval")
    p.add_argument("--repeats", type=int, help="training seeds per mask, compared on the mean (decision mean, "
                                               "and the other searchers)")
    p.add_argument("--eps", type=float, help="convergence: stop when a pass changes the loss by <= eps")
    p.add_argument("--max-passes", type=int)
    p.add_argument("--num-samples", type=int, help="trials for random/optuna (default 2M+1, at most 2^M)")
    p.add_argument("--mask", help="for --searcher fixed: NAME=0|1,... naming every modality")
    p.add_argument("--validation", choices=VALIDATION_LOSSES, help="the outer loss")
    p.add_argument("--seed", type=int, help="fixes data, initialisation and so the mask chosen")
    p.add_argument("--max-concurrent", type=int, help="concurrent trials (default: CPUs Ray sees)")
    p.add_argument("--address", help="Ray cluster address (default: start Ray locally)")
    p.add_argument("--gpus-per-trial", type=float,
                   help=f"GPUs per trial (default {DEFAULT_GPUS_PER_TRIAL:g} where the cluster has GPUs, else 0)")
    p.add_argument("--tracking-uri", help="MLflow tracking URI (default sqlite:///<output>/mlflow.db)")
    p.add_argument("--experiment", help="MLflow experiment name (default mil_tune-<name>)")
    p.add_argument("--test-episodes", type=int, help="closed-loop test episodes")
    p.add_argument("--max-epochs", type=int, help="inner-loop epoch cap")
    p.add_argument("--task-option", action="append", default=[], metavar="KEY=VALUE",
                   help="a task option (e.g. n_train=50); repeatable")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="any key of the experiment (e.g. train.lr=3e-4, policy.head=lstm); repeatable")


def parser() -> argparse.ArgumentParser:
    from mil_tune.config import builtin_experiments

    p = Parser(prog="python -m mil_tune.run", description="Masked Imitation Learning: search the modality "
               "mask with Ray Tune; report the mask, its validation loss and the policy's test success.")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--config", help="an experiment YAML file (default configs/bookshelf.yaml)")
    src.add_argument("--task", choices=builtin_experiments(), help="a built-in experiment: configs/<name>.yaml")
    _experiment_flags(p)
    p.add_argument("--output", type=a_path, help="run directory (default runs/<name>-<searcher>-seed<seed>)")
    p.add_argument("--cache", type=a_path, help="where synthesized datasets are cached (default runs/cache)")
    p.add_argument("--resume", action="store_true", help="continue the interrupted search in --output")
    p.add_argument("--quiet", action="store_true", help="no per-trial progress lines")
    return p


def overrides(args: argparse.Namespace) -> list[tuple[str, Any]]:
    """The experiment keys the flags set, in order: flags, --task-option, then --set."""
    from mil_tune.cli import key_values

    out: list[tuple[str, Any]] = [(key, getattr(args, flag)) for flag, key in FLAG_KEYS.items()
                                  if getattr(args, flag) is not None]
    return out + key_values(args.task_option, "--task-option", "task.options.") + key_values(args.sets, "--set")


# What a resume may change: where Ray runs, and where MLflow records the rest of the search (its first store
# gone for good; `mil-tune sync` then logs the earlier attempts' trials to the new one).
RESUME_KEYS = ("resources.address", "tracking.uri")


def experiment_from_args(args: argparse.Namespace) -> tuple[Experiment, RunOptions]:
    """The experiment and run options the command line asks for."""
    from mil_tune.config import check_task_options, load_experiment
    from mil_tune.pipeline import RunOptions, resume_experiment
    from mil_tune.pipeline.rundir import RUN_STATE
    from mil_tune.report import read_json
    from searchers.registry import BUDGETED

    opts = RunOptions(output=args.output, cache=args.cache, resume=args.resume, quiet=args.quiet)
    changes = overrides(args)
    if args.resume:
        if not args.output:
            raise ConfigError("--resume needs --output DIR (the interrupted search's run directory)")
        if args.config or args.task or any(k not in RESUME_KEYS for k, _ in changes):
            raise ConfigError("--resume continues the search as its experiment.yaml says; pass only --output "
                              "(and --address, --tracking-uri, --cache, --quiet)")
        exp = resume_experiment(Path(args.output).resolve())
        if args.cache is None:  # the cache it started with (run.json, checked just above by resume_experiment)
            opts.cache = read_json(Path(args.output).resolve() / RUN_STATE, "a mil_tune search").get("cache")
        resumed = resume_experiment(Path(args.output).resolve(), changes) if changes else exp
        opts.retrack = resumed.tracking.uri != exp.tracking.uri
        return resumed, opts
    path = experiment_file(args)
    check_task_options(path, args.task_option)
    exp = load_experiment(path, changes)
    if args.num_samples is not None and exp.search.searcher not in BUDGETED:
        # a file's search.num_samples may be there for compare's random and optuna rows; the flag is for this run
        raise ConfigError(f"--num-samples is the budget of the random and optuna searchers; "
                          f"{exp.search.searcher} does not read it")
    return exp, opts


def experiment_file(args: argparse.Namespace) -> str | Path:
    """The file the experiment is read from: --config, the task's built-in one, or a resumed run's."""
    from mil_tune.config import builtin_config
    from mil_tune.pipeline.rundir import EXPERIMENT_FILE
    from mil_tune.tasks import DEFAULT_TASK

    if args.resume and args.output:
        return Path(args.output) / EXPERIMENT_FILE
    return args.config or builtin_config(args.task or DEFAULT_TASK)


def provenance_of(args: argparse.Namespace) -> Provenance:
    """Where the keys of `experiment_from_args(args)` were set: its file or the command line."""
    from mil_tune.config import provenance

    return provenance(experiment_file(args), overrides(args))


def main(argv: list[str] | None = None) -> int:
    from mil_tune.cli import guarded

    args = parser().parse_args(argv)
    where: list[Path] = []  # the run directory, once known

    def body() -> int:
        with provenance_of(args).blamed():
            return search_body()

    def search_body() -> int:
        from mil_tune.checks import preflight, ray_environment
        from mil_tune.pipeline.rundir import locate_run

        exp, opts = experiment_from_args(args)
        ray_environment(exp.resources.address)  # before ray is imported
        where.append(locate_run(exp, opts).path)
        if args.resume and not opts.retrack:
            _check_server_to_resume(exp.tracking.uri)
        preflight(exp, where[0], opts.cache_dir)  # before what imports Ray and MLflow: bad input in seconds
        from mil_tune.pipeline import run_search

        summary = run_search(exp, opts)
        if summary is None:
            return 130  # interrupted: resumable
        if opts.retrack:
            _log_earlier_attempts(where[0], summary["mlflow"]["tracking_uri"])
        return 0

    def hint() -> str:
        """Stopped before the search began (synthesis, Ray's start), there is nothing to resume."""
        from mil_tune.pipeline.rundir import RUN_STATE

        if where and (where[0] / RUN_STATE).exists():
            return f"finished trials are kept. Continue with --resume --output {where[0]}"
        return f"nothing was trained yet; {RERUN}"

    return guarded(body, hint)


def _check_server_to_resume(uri: str | None) -> None:
    """The server a search logs to answers, or the line says how to resume without it (gone for good)."""
    from mil_tune.checks import check_tracking
    from mil_tune.pipeline.rundir import RETRACK_HINT

    if uri is not None and uri.startswith(("http://", "https://")):
        try:
            check_tracking(uri)
        except ConfigError as e:
            raise ConfigError(f"{e}; start it again, or {RETRACK_HINT}") from None


def _log_earlier_attempts(run_dir: Path, uri: str) -> None:
    """A search resumed into another MLflow store logged only its last attempt there: `sync` logs the trials
    of the earlier ones from the run directory. The search has finished either way."""
    from mil_tune.errors import MilTuneError
    from mil_tune.sync import sync_run_dir

    try:
        print(f"mil_tune: the earlier attempts' trials: {sync_run_dir(run_dir).line(uri, run_dir)}", flush=True)
    except MilTuneError as e:
        print(f"mil_tune: the earlier attempts' trials are not in {uri} ({e}); log them with: mil-tune sync "
              f"{run_dir}", file=sys.stderr, flush=True)


if __name__ == "__main__":
    from mil_tune.cli import exit_with

    exit_with(main())
