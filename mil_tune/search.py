"""One search, end to end: data -> forward model (if any) -> Tuner(searcher, trainable, MLflow) -> report.

`run_search` is what `python -m mil_tune.run` calls; tests call it directly.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import re
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mil_tune.bc import TrainConfig
from mil_tune.data import DataConfig, Dataset, ValidationSpec, load_dataset, mask_dict, mask_str, parse_mask
from mil_tune.errors import ConfigError, MilTuneError
from mil_tune.report import plot_mask_history, plot_trial_losses, write_json
from mil_tune.tasks import DEFAULT_TASK, EvalResult, Task, get_task

RUN_STATE = "run.json"


@dataclass
class SearchOptions:
    """Everything a search is configured by (the CLI's flags)."""

    searcher: str = "coord_descent"
    task: str | None = None
    config: str | None = None
    rule: str = "cyclic"
    reuse: bool = True
    repeats: int = 1
    eps: float = 1e-6
    max_passes: int = 5
    num_samples: int | None = None
    mask: str | None = None
    validation: str | None = None
    seed: int = 0
    output: str | None = None
    cache: str | None = None
    max_concurrent: int | None = None
    address: str | None = None
    gpus_per_trial: float | None = None
    tracking_uri: str | None = None
    experiment: str | None = None
    test_episodes: int | None = None
    max_epochs: int | None = None
    task_options: dict[str, Any] = field(default_factory=dict)
    resume: bool = False
    quiet: bool = False
    train_overrides: dict[str, Any] = field(default_factory=dict)
    # Used by mil_tune.compare: explicit trial configs, the online outer loss, nesting in MLflow.
    points: list[dict[str, Any]] | None = None
    online_validation: bool = False
    online_episodes: int = 20
    parent_run_id: str | None = None
    evaluate_all: bool = False

    @property
    def source(self) -> str:
        return Path(self.config).stem if self.config else (self.task or DEFAULT_TASK)


# --- inputs ---------------------------------------------------------------------------------------------
def _coerce_task_options(task_cls: type[Task], raw: Mapping[str, Any]) -> dict[str, Any]:
    fields = {f.name: f for f in dataclasses.fields(task_cls.Options)}
    out = {}
    for k, v in raw.items():
        if k not in fields:  # Task.__init__ names the unknown option and lists the known ones
            out[k] = v
            continue
        default = fields[k].default
        try:
            out[k] = type(default)(v) if not isinstance(v, type(default)) else v
        except (TypeError, ValueError):
            raise ConfigError(f"task option {k}={v!r} is not a {type(default).__name__}") from None
    return out


def resolve_data(opts: SearchOptions, progress: bool = True) -> tuple[DataConfig, Task | None]:
    if opts.config:
        if opts.task_options:
            raise ConfigError("--task-option applies to built-in tasks, not to --config")
        cfg = DataConfig.from_yaml(opts.config)
        task = None
    else:
        from mil_tune.tasks import TASKS

        name = opts.task or DEFAULT_TASK
        if name not in TASKS:
            raise ConfigError(f"unknown task {name!r}; choose one of {', '.join(sorted(TASKS))}")
        task = get_task(name, **_coerce_task_options(TASKS[name], opts.task_options))
        cache = Path(opts.cache or "runs/cache").resolve()
        if opts.mask:  # a wrong mask fails before minutes of synthesis, not after
            parse_mask(opts.mask, task.data_config(cache).names)
        cfg = task.prepare(cache, opts.seed, progress=progress)
    if opts.validation and opts.validation != cfg.validation.loss:
        if opts.validation in ("dynamics", "dynamics_aug"):
            keys = cfg.validation.state_keys or (task.state_keys if task is not None else ())
            if not keys:
                raise ConfigError(f"--validation {opts.validation} needs state_keys in the config's 'validation' "
                                  "section")
            cfg = dataclasses.replace(cfg, validation=ValidationSpec(opts.validation, tuple(keys)))
        else:
            cfg = dataclasses.replace(cfg, validation=ValidationSpec(opts.validation))
    return cfg, task


def resolve_output(opts: SearchOptions) -> Path:
    """A fresh run directory; an existing search there is continued only with --resume, never overwritten."""
    if opts.output:
        out = Path(opts.output).resolve()
        if opts.resume:
            if not (out / RUN_STATE).exists():
                raise ConfigError(f"--resume: {out} holds no search to resume")
            return out
        if (out / RUN_STATE).exists():
            raise ConfigError(f"{out} already holds a search: pass --resume to continue it, or another --output")
        return out
    base = Path("runs").resolve() / f"{opts.source}-{opts.searcher}-seed{opts.seed}"
    if opts.resume:
        if not (base / RUN_STATE).exists():
            raise ConfigError(f"--resume: {base} holds no search to resume (pass --output DIR)")
        return base
    out, k = base, 1
    while (out / RUN_STATE).exists():
        k += 1
        out = base.with_name(f"{base.name}-{k}")
    return out


def train_config_for(task: Task | None, opts: SearchOptions) -> TrainConfig:
    cfg = task.train_config() if task is not None else TrainConfig()
    overrides = dict(opts.train_overrides)
    if opts.max_epochs:
        overrides["max_epochs"] = opts.max_epochs
    return dataclasses.replace(cfg, **overrides)


# --- progress -------------------------------------------------------------------------------------------
def _make_progress(names: list[str], state_file: Path | None, quiet: bool):
    from ray.tune import Callback

    class Progress(Callback):
        """One line per finished trial, and one per outer-step decision of coordinate descent."""

        def __init__(self) -> None:
            self.done = 0
            # On --resume, the steps decided before the interruption were already shown.
            self.steps_shown = (len(json.loads(state_file.read_text())["mask_history"])
                                if state_file is not None and state_file.exists() else 0)
            self.start = time.time()

        def on_trial_complete(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
            self.done += 1
            r = trial.last_result or {}
            if not quiet:
                loss = r.get("val_loss")
                print(f"  [{time.time() - self.start:6.1f}s] trial {self.done:3d}  mask {r.get('mask', '?')}"
                      f" r{r.get('repeat', 0)}  val_loss {loss:.5g}  ({r.get('epoch', 0) + 1} epochs)", flush=True)
            self._decisions()

        def on_trial_error(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
            self.done += 1
            if not quiet:
                mask = trial.config.get("mask", {})
                print(f"  trial {self.done:3d}  mask {''.join(str(mask.get(n, '?')) for n in names)} FAILED "
                      "(counted as an infinite loss)", flush=True)
            self._decisions()

        def _decisions(self) -> None:
            if quiet or state_file is None or not state_file.exists():
                return
            hist = json.loads(state_file.read_text())["mask_history"]
            for step in hist[self.steps_shown:]:
                tried = ", ".join(f"{t['mask']}={_fmt(t['loss'])}" for t in step["tried"])
                print(f"  step {step['step']} (pass {step['pass'] + 1}, bit {'/'.join(step['bits'])}): {tried}"
                      f" -> keep {step['kept']}", flush=True)
            self.steps_shown = len(hist)

    return Progress()


def _fmt(x: float | None) -> str:
    return "inf" if x is None else f"{x:.4g}"


# --- results --------------------------------------------------------------------------------------------
def _trial_index(trial_id: str) -> int:
    m = re.search(r"(\d+)$", trial_id or "")
    return int(m.group(1)) if m else 0


def collect_trials(results: Any, names: list[str]) -> list[dict[str, Any]]:
    rows = []
    for r in results:
        metrics = r.metrics or {}
        if not r.config or "mask" not in r.config:  # a trial Tune created but never started
            continue
        mask = tuple(int(r.config["mask"][n]) for n in names)
        done = bool(metrics.get("done")) and r.error is None
        loss = metrics.get("val_loss") if done else None
        rows.append({"trial_id": metrics.get("trial_id") or Path(r.path).name, "mask": mask_str(mask),
                     "variant": r.config.get("variant", "none"), "method": r.config.get("method"),
                     "end_ts": metrics.get("timestamp"),
                     "repeat": int(r.config.get("repeat", 0)), "val_loss": None if loss is None or not math.isfinite(
                         loss) else float(loss), "trained": done, "error": None if r.error is None else
                     str(r.error).splitlines()[0][:300], "epochs": metrics.get("epoch", -1) + 1,
                     "checkpoint": r.checkpoint.path if (done and r.checkpoint is not None) else None,
                     "continuous_mask": metrics.get("continuous_mask")})
    rows.sort(key=lambda t: _trial_index(t["trial_id"]))
    return rows


def best_by_mean(trials: list[dict[str, Any]]) -> tuple[str | None, float | None, list[dict[str, Any]]]:
    """For the comparison searchers: the mask with the lowest mean loss, and best-so-far steps."""
    by_mask: dict[str, list[float]] = {}
    history, best, best_loss = [], None, math.inf
    for i, t in enumerate(trials):
        loss = t["val_loss"] if t["val_loss"] is not None else math.inf
        by_mask.setdefault(t["mask"], []).append(loss)
        mean = float(np.mean(by_mask[t["mask"]]))
        if mean < best_loss or (best == t["mask"]):
            best, best_loss = t["mask"], mean
        history.append({"step": i, "pass": 0, "bits": "all", "tried": [{"mask": t["mask"], "loss": t["val_loss"]}],
                        "kept": best, "loss": None if math.isinf(best_loss) else best_loss})
    means = {m: float(np.mean(v)) for m, v in by_mask.items()}
    if not means:
        return None, None, history
    final = min(sorted(means), key=lambda m: means[m])
    return final, (None if math.isinf(means[final]) else means[final]), history


def _evaluate_one(task: Task, checkpoint: str, seed: int, episodes: int | None) -> EvalResult:
    import torch

    from mil_tune.policy import PolicyController
    from trainables import load_policy

    torch.set_num_threads(1)
    return task.evaluate(PolicyController(load_policy(checkpoint)), seed=seed, episodes=episodes)


def evaluate_checkpoints(task: Task, checkpoints: list[str], seed: int, episodes: int | None) -> list[EvalResult]:
    """Closed-loop evaluation of saved policies, as concurrent Ray tasks (one CPU each)."""
    import ray

    if len(checkpoints) == 1 or not ray.is_initialized():
        return [_evaluate_one(task, c, seed, episodes) for c in checkpoints]
    remote = ray.remote(num_cpus=1)(_evaluate_one)
    return ray.get([remote.remote(task, c, seed, episodes) for c in checkpoints])


def evaluate_mask(task: Task | None, dataset: Dataset, trials: list[dict[str, Any]], mask: str, seed: int,
                  episodes: int | None) -> dict[str, Any] | None:
    """Closed-loop test success of the chosen mask's policies (one per repeat), or None without a test env."""
    from trainables import load_policy

    ckpts = [t["checkpoint"] for t in trials if t["mask"] == mask and t["checkpoint"]]
    if not ckpts:
        return None
    if task is None:
        if "test" not in dataset.config.splits:
            return None
        from mil_tune.losses import action_loss

        test = load_dataset(dataset.config, ("train", "test")).splits["test"]
        losses = [action_loss(load_policy(c), test) for c in ckpts]
        return {"offline_action_loss": float(np.mean(losses)), "per_repeat": losses, "episodes": test.num_demos}
    per = evaluate_checkpoints(task, ckpts, seed, episodes)
    out = per[0].to_dict()
    out["success_rate"] = float(np.mean([p.success_rate for p in per]))
    out["per_repeat"] = [p.success_rate for p in per]
    return out


# --- the search -----------------------------------------------------------------------------------------
def run_search(opts: SearchOptions) -> dict[str, Any] | None:
    """Run (or resume) one mask search; returns the summary, or None if it was interrupted."""
    import ray
    from mlflow.tracking import MlflowClient
    from ray import tune

    from mil_tune.dynamics import fit_forward_model
    from mil_tune.policy import Normalizer
    from mil_tune.tracking import (
        MlflowTrialRuns,
        close_parent,
        default_tracking_uri,
        experiment_id,
        log_search,
        open_parent,
        reopen_parent,
    )
    from searchers import build_searcher
    from searchers.comparisons import POINTS, SEARCHERS
    from trainables import SearchContext, train_mask

    logging.getLogger("mlflow").setLevel(logging.WARNING)  # no "Creating initial MLflow database tables"
    if opts.searcher not in (*SEARCHERS, POINTS):
        raise ConfigError(f"unknown searcher {opts.searcher!r}; choose one of {', '.join(SEARCHERS)}")
    output = resolve_output(opts)
    if opts.resume:
        saved = json.loads((output / RUN_STATE).read_text())
        if saved.get("status") == "finished":
            raise ConfigError(f"the search in {output} already finished; its summary is {output / 'summary.json'}")
        resume_state = saved
        elapsed_before = float(saved.get("wall_s", 0.0))
        opts = dataclasses.replace(SearchOptions(**saved["options"]), resume=True, output=str(output),
                                   address=opts.address or saved["options"].get("address"))
    if not opts.resume:
        elapsed_before = 0.0
    started = time.time()
    cfg, task = resolve_data(opts, progress=not opts.quiet)
    dataset = load_dataset(cfg)
    names = list(cfg.names)
    fixed = parse_mask(opts.mask, names) if opts.searcher == "fixed" else None
    output.mkdir(parents=True, exist_ok=True)
    train_cfg = train_config_for(task, opts)
    policy_cfg = task.policy_config() if task is not None else None

    if not opts.quiet:
        print(f"mil_tune: {opts.searcher} on {opts.source}: modalities {', '.join(names)}; "
              f"{dataset.train.num_demos} train / {dataset.val.num_demos} val demos; "
              f"validation loss {cfg.validation.loss}; output {output}", flush=True)
    forward = None
    if cfg.validation.uses_dynamics:
        forward, err = fit_forward_model([dataset.train, dataset.val], cfg.validation.state_keys, opts.seed)
        if not opts.quiet:
            print(f"  forward model on {', '.join(cfg.validation.state_keys)}: held-out MSE {err:.3g}", flush=True)
    from mil_tune.policy import PolicyConfig

    online = None
    if opts.online_validation:
        if task is None:
            raise ConfigError("the online validation loss needs a task with a validation environment")
        from mil_tune.losses import OnlineLoss

        online = OnlineLoss(task, opts.online_episodes)
    context = SearchContext(dataset=dataset, policy=policy_cfg or PolicyConfig(), train=train_cfg, seed=opts.seed,
                            normalizer=Normalizer.fit(dataset), forward_model=forward, online_loss=online)

    # MLflow parent run (reopened on --resume).
    tracking_uri = opts.tracking_uri or default_tracking_uri(output)
    client = MlflowClient(tracking_uri)
    exp_name = opts.experiment or f"mil_tune-{opts.source}"
    if opts.resume:
        exp_id, parent_id = resume_state["mlflow"]["experiment_id"], resume_state["mlflow"]["parent_run_id"]
        reopen_parent(client, parent_id)
    else:
        exp_id = experiment_id(client, exp_name, None if opts.tracking_uri else output / "mlartifacts")
        parent_id = open_parent(client, exp_id, f"{opts.searcher}-{opts.source}-seed{opts.seed}", opts.parent_run_id,
                                tags={"searcher": opts.searcher, "task": opts.source, "output": str(output)},
                                params={"searcher": opts.searcher, "task": opts.source, "seed": opts.seed,
                                        "rule": opts.rule, "reuse": opts.reuse, "repeats": opts.repeats,
                                        "eps": opts.eps, "modalities": ",".join(names),
                                        "validation_loss": cfg.validation.loss,
                                        "train_demos": dataset.train.num_demos, "val_demos": dataset.val.num_demos,
                                        "train_config": json.dumps(train_cfg.to_dict()),
                                        "oracle_mask": mask_str(cfg.oracle()) if cfg.oracle() else "none",
                                        "mask_fixed": opts.mask or ""})
    state_file = output / "search_state.json" if opts.searcher == "coord_descent" else None
    mlflow_info = {"tracking_uri": tracking_uri, "experiment_id": exp_id, "parent_run_id": parent_id}
    write_json(output / RUN_STATE, {"status": "running", "options": dataclasses.asdict(opts), "mlflow": mlflow_info})

    trial_runs = MlflowTrialRuns(tracking_uri, exp_id, parent_id, names)
    status = "FAILED"
    try:
        if not ray.is_initialized():
            ray.init(address=opts.address, include_dashboard=False, log_to_driver=False,
                     logging_level=logging.ERROR, configure_logging=True)
        cluster = ray.cluster_resources()
        gpus = opts.gpus_per_trial if opts.gpus_per_trial is not None else (1.0 if cluster.get("GPU", 0) else 0.0)
        concurrent = opts.max_concurrent or max(1, int(cluster.get("CPU", 1)))
        trainable = tune.with_resources(tune.with_parameters(train_mask, context=context),
                                        {"cpu": 1, "gpu": gpus})
        exp_dir = output / "tune" / "search"
        callbacks = [trial_runs, _make_progress(names, state_file, opts.quiet)]
        if opts.resume and tune.Tuner.can_restore(str(exp_dir)):
            tuner = tune.Tuner.restore(str(exp_dir), trainable=trainable, resume_unfinished=True,
                                       resume_errored=False, restart_errored=False)
            # Callbacks hold open clients; give the restored run fresh ones.
            tuner._local_tuner._run_config.callbacks = callbacks
            if not opts.quiet:
                print(f"  resuming the search in {exp_dir}", flush=True)
        else:
            plan = build_searcher(opts.searcher, names, seed=opts.seed, rule=opts.rule, reuse=opts.reuse,
                                  repeats=opts.repeats, eps=opts.eps, max_passes=opts.max_passes,
                                  num_samples=opts.num_samples, fixed_mask=fixed, state_file=state_file,
                                  points=opts.points)
            tuner = tune.Tuner(
                trainable, param_space=plan.param_space,
                tune_config=tune.TuneConfig(search_alg=plan.search_alg, num_samples=plan.num_samples,
                                            max_concurrent_trials=concurrent, reuse_actors=True),
                run_config=tune.RunConfig(name="search", storage_path=str(output / "tune"), verbose=0,
                                          callbacks=callbacks,
                                          failure_config=tune.FailureConfig(max_failures=0, fail_fast=False),
                                          checkpoint_config=tune.CheckpointConfig(num_to_keep=1)))
        results = tuner.fit()
        trials = collect_trials(results, names)
        interrupted = any(not t["trained"] and t["error"] is None for t in trials)
        search_state = json.loads(state_file.read_text()) if state_file and state_file.exists() else None
        if search_state is not None and not search_state["finished"]:
            interrupted = True
        if interrupted:
            status = "KILLED"
            write_json(output / RUN_STATE, {"status": "interrupted", "options": dataclasses.asdict(opts),
                                            "mlflow": mlflow_info,
                                            "wall_s": elapsed_before + time.time() - started})
            print(f"mil_tune: search interrupted; continue with: python -m mil_tune.run --resume --output {output}",
                  file=sys.stderr)
            return None

        if search_state is not None:
            final = mask_str(tuple(search_state["mask"][n] for n in names))
            val_loss, history = search_state["loss"], search_state["mask_history"]
        else:
            final, val_loss, history = best_by_mean(trials)
        if final is None:
            raise MilTuneError("no trial finished: every mask failed to train (see the trials' errors in "
                               f"{exp_dir})")
        if not opts.quiet and task is not None:
            print(f"  evaluating mask {final} closed-loop in the test environment", flush=True)
        if opts.evaluate_all and task is not None:  # every trial's policy (the baselines of mil_tune.compare)
            done = [t for t in trials if t["checkpoint"]]
            for t, res in zip(done, evaluate_checkpoints(task, [t["checkpoint"] for t in done], opts.seed,
                                                         opts.test_episodes)):
                t["test_success"] = res.success_rate
            rates = [t["test_success"] for t in done if t["mask"] == final]
            test = {"success_rate": float(np.mean(rates)), "per_repeat": rates,
                    "episodes": opts.test_episodes or getattr(task.options, "test_episodes", None)}
        else:
            test = evaluate_mask(task, dataset, trials, final, opts.seed, opts.test_episodes)
        final_mask = tuple(int(c) for c in final)
        oracle = cfg.oracle()
        summary = {
            "task": opts.source, "searcher": opts.searcher, "seed": opts.seed, "modalities": names,
            "mask": mask_dict(final_mask, names),
            "oracle_mask": mask_dict(oracle, names) if oracle else None,
            "found_oracle": (final_mask == oracle) if oracle else None,
            "val_loss": val_loss,
            "validation_loss": "online (rollouts in e_val)" if online is not None else cfg.validation.loss,
            "started_at": started,
            "trials": len(trials), "trainings": sum(t["trained"] for t in trials),
            "failed_trials": sum(t["error"] is not None for t in trials),
            "wall_s": round(elapsed_before + time.time() - started, 2), "mask_history": history, "test": test,
            "rule": opts.rule if opts.searcher == "coord_descent" else None,
            "reuse": opts.reuse if opts.searcher == "coord_descent" else None, "repeats": opts.repeats,
            "mlflow": mlflow_info, "output": str(output),
            "trial_table": [{k: t.get(k) for k in ("trial_id", "mask", "repeat", "variant", "method", "val_loss",
                                                   "epochs", "error", "end_ts", "checkpoint", "test_success",
                                                   "continuous_mask")} for t in trials],
        }
        plots = output / "plots"
        plots.mkdir(exist_ok=True)
        made = [plot_mask_history(history, names, plots / "mask_history.png",
                                  f"{opts.searcher} on {opts.source} (seed {opts.seed})"),
                plot_trial_losses(trials, plots / "trial_losses.png")]
        write_json(output / "summary.json", summary)
        log_search(client, parent_id, summary, [output / "summary.json", *[m for m in made if m is not None]])
        write_json(output / RUN_STATE, {"status": "finished", "options": dataclasses.asdict(opts),
                                        "mlflow": mlflow_info})
        status = "FINISHED"
        if not opts.quiet:
            _print_summary(summary)
        return summary
    except KeyboardInterrupt:
        status = "KILLED"
        raise
    finally:
        trial_runs.close_all("KILLED")
        close_parent(client, parent_id, status)


def _print_summary(s: dict[str, Any]) -> None:
    mask = "  ".join(f"{n}={b}" for n, b in s["mask"].items())
    print(f"\nmask found ({s['searcher']}): {mask}")
    if s["oracle_mask"] is not None:
        print(f"oracle mask: {'  '.join(f'{n}={b}' for n, b in s['oracle_mask'].items())}"
              f"  -> {'found' if s['found_oracle'] else 'not found'}")
    print(f"validation loss {_fmt(s['val_loss'])}; {s['trials']} trials, {s['trainings']} trainings, "
          f"{s['wall_s']:.1f} s")
    t = s["test"]
    if t and "success_rate" in t:
        print(f"test success: {100 * t['success_rate']:.1f}% over {t['episodes']} episodes"
              + (f" x {len(t['per_repeat'])} policies" if len(t.get("per_repeat", [])) > 1 else ""))
    elif t:
        print(f"test action loss (offline): {t['offline_action_loss']:.5g}")
    print(f"summary: {s['output']}/summary.json   mlflow: {s['mlflow']['tracking_uri']}")
