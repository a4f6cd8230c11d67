"""Log to MLflow what a search could not: `python -m mil_tune.sync RUN_DIR`.

A search whose tracking server went away finishes anyway and counts what the server did not take
(`summary.json`'s `mlflow.unlogged`). Once the server is back, this logs it from the run directory, which
holds all of it: every trial's run (its mask, params, per-epoch losses and final values, from
`trials.jsonl`), the search's outcome, files and export (`summary.json`, plots, `export/`) and the chosen
policy's model (its checkpoint).

Nothing is logged twice. A trial's run is found by its tags (`mlflow.parentRunId` of the search's parent
run, `trial_id`; each run also carries `mil_tune.run_dir`), a metric by its key and step, a file by its
path, the model as a model of the parent run; only what is missing is written, so a second sync logs
nothing. A server that does not answer is one line and exit 2, within seconds, and nothing is written.

    python -m mil_tune.sync runs/toy-coord_descent-seed0                  # to the run's own tracking URI
    python -m mil_tune.sync RUN_DIR --tracking-uri http://host:5000       # or another server

A server that lacks the search's parent run (another server, or one that lost its store) gets a parent rebuilt
from the run directory, tagged `mil_tune.source_run_id` with the search's own parent id, so that a second sync
finds it; the run directory keeps naming the search's own server and runs.
"""

from __future__ import annotations

import copy
import json
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mil_tune.cli import Parser, a_path_of, a_value, guarded
from mil_tune.errors import ConfigError
from mil_tune.report import read_json
from mil_tune.summary_file import SUMMARY_FILE, read_summary_file
from searchers.plan import NO_VARIANT

FINAL_STATUSES = ("FINISHED", "FAILED")


@dataclass
class Tally:
    """What a sync logged."""

    created: int = 0  # runs
    closed: int = 0  # runs whose status was set (RUNNING on the server, finished in the records)
    metrics: int = 0
    params: int = 0
    files: int = 0
    model: str | None = None  # the model's id, where this sync logged it
    notes: list[str] = field(default_factory=list)

    def line(self, uri: str, run_dir: Path) -> str:
        """The console's one line: what was logged where, or that nothing was missing."""
        parts = [f"{n} {what}" for n, what in ((self.created, "runs created"), (self.closed, "runs closed"),
                                               (self.metrics, "metrics"), (self.params, "params"),
                                               (self.files, "files")) if n]
        if self.model:
            parts.append(f"the chosen policy's model ({self.model})")
        if not parts:
            return f"mlflow: nothing to log; {uri} has everything of {run_dir}"
        return f"mlflow: logged {', '.join(parts)} to {uri}"


def read_run(run_dir: Path) -> tuple[dict[str, Any], dict[str, Any] | None, list[dict[str, Any]]]:
    """The run's state (run.json, with its MLflow ids), its summary (None while unfinished) and trials."""
    from mil_tune.pipeline.rundir import RUN_STATE, TRIALS_FILE, read_trials

    if not run_dir.is_dir():
        raise ConfigError(f"{run_dir} is not a directory (a search's output directory is)")
    state = read_json(run_dir / RUN_STATE, "a mil_tune search")
    ids = state.get("mlflow")
    if not isinstance(ids, dict) or not {"tracking_uri", "experiment_id", "parent_run_id"} <= set(ids):
        raise ConfigError(f"{run_dir / RUN_STATE} records no MLflow run: the search never opened one")
    if not all(isinstance(ids[k], str) for k in ("tracking_uri", "experiment_id", "parent_run_id")):
        raise ConfigError(f"{run_dir / RUN_STATE}: its 'mlflow' entry's ids are not strings (damaged?)")
    summary = read_summary_file(run_dir, "sync") if (run_dir / SUMMARY_FILE).exists() else None
    return state, summary, read_trials(run_dir / TRIALS_FILE)


def _missing_metrics(client: Any, run_id: str, metrics: Sequence[Any]) -> list[Any]:
    """The metrics whose (key, step) the run lacks on the server."""
    have: set[tuple[str, int]] = set()
    for key in {m.key for m in metrics}:
        have |= {(h.key, h.step) for h in client.get_metric_history(run_id, key)}
    return [m for m in metrics if (m.key, m.step) not in have]


def _log_missing(client: Any, run: Any, metrics: Sequence[Any], params: dict[str, str], tally: Tally) -> None:
    """Log the metrics and params `run` (an MLflow Run) lacks."""
    from mlflow.entities import Param

    todo_m = _missing_metrics(client, run.info.run_id, metrics)
    todo_p = [Param(k, v) for k, v in params.items() if k not in run.data.params]
    if todo_m or todo_p:
        client.log_batch(run.info.run_id, metrics=todo_m, params=todo_p)
    tally.metrics += len(todo_m)
    tally.params += len(todo_p)


def trial_content(record: dict[str, Any], names: Sequence[str]) -> tuple[str, dict[str, str], list[Any], str]:
    """A trial record's child run as the search logs it: name, params, metrics, final status."""
    from mil_tune.tracking import as_metric, epoch_metrics, trial_identity

    name, params = trial_identity(record["mask"], names, int(record.get("repeat", 0)),
                                  str(record.get("variant", NO_VARIANT)), record["trial_id"])
    history = record.get("history") or []
    metrics = epoch_metrics(history)
    if record.get("trained"):
        step, ts = max(0, int(record.get("epochs", 1)) - 1), int(1000 * float(record.get("ended") or time.time()))
        final = {"final_val_loss": record.get("val_loss"), "final_best_epoch": record.get("best_epoch"),
                 "final_train_samples_per_s": record.get("train_samples_per_s"),
                 "final_best_holdout": history[-1].get("best_holdout") if history else None}
        metrics += [m for k, v in final.items() if (m := as_metric(k, v, step, ts)) is not None]
    return name, params, metrics, "FAILED" if record.get("error") else "FINISHED"


def sync_trial(client: Any, exp_id: str, parent: str, record: dict[str, Any], existing: Any, names: Sequence[str],
               tags: dict[str, str], tally: Tally) -> None:
    """One trial's child run: created if missing, completed if not, left alone if the server has it all."""
    name, params, metrics, status = trial_content(record, names)
    run_tags = {**tags, "mlflow.parentRunId": parent, "trial_id": record["trial_id"], "mask": record["mask"],
                "from_store": str(bool(record.get("from_store"))).lower()}
    if record.get("error"):
        run_tags["error"] = str(record["error"])[:5000]
    run = existing
    if run is None:
        run = client.create_run(exp_id, run_name=name, tags={**run_tags, "mil_tune.synced": "true"},
                                start_time=int(1000 * float(record.get("started") or time.time())))
        tally.created += 1
    else:  # the tags a trial's end sets (from_store, error), where that end did not reach the server
        for key, value in run_tags.items():
            if key not in run.data.tags:
                client.set_tag(run.info.run_id, key, value)
    _log_missing(client, run, metrics, params, tally)
    if run.info.status not in FINAL_STATUSES:
        client.set_terminated(run.info.run_id, status, end_time=int(1000 * float(record.get("ended") or time.time())))
        tally.closed += existing is not None


def sync_children(client: Any, exp_id: str, parent: str, trials: Sequence[dict[str, Any]], names: Sequence[str],
                  tags: dict[str, str], tally: Tally) -> None:
    """Every recorded trial's child run, matched to the parent's children on the server by `trial_id`."""
    runs = client.search_runs([exp_id], f"tags.mlflow.parentRunId = '{parent}'", max_results=50000)
    by_trial = {r.data.tags.get("trial_id"): r for r in runs}
    for record in trials:
        if record.get("trial_id"):
            sync_trial(client, exp_id, parent, record, by_trial.get(record["trial_id"]), names, tags, tally)


def _chosen_checkpoint(summary: dict[str, Any], run_dir: Path) -> str | None:
    """The checkpoint of the chosen mask's first repeat, as the search logged its model from (under `run_dir`
    where the folder was moved or copied)."""
    from mil_tune.pipeline.evaluate import policies_of
    from mil_tune.pipeline.rundir import local_checkpoint

    ckpts = policies_of(summary.get("trial_table") or [], "".join(str(b) for b in summary["mask"].values()))
    return local_checkpoint(ckpts[0], run_dir) if ckpts else None


def sync_model(client: Any, uri: str, exp_id: str, parent: str, summary: dict[str, Any], tally: Tally,
               run_dir: Path) -> None:
    """The chosen policy's model: kept if the summary's model, or a READY model of the parent run, is on the
    server; logged from its checkpoint otherwise (the summary then names it)."""
    from mlflow.exceptions import MlflowException

    from mil_tune.mlflow_model import log_policy_model
    from mil_tune.policy.checkpoint import POLICY_FILE

    known = summary["mlflow"].get("model_id")
    if known:
        try:
            if str(client.get_logged_model(known).status) == "READY":
                return
        except MlflowException:
            pass
    ready = [m for m in client.search_logged_models([exp_id], filter_string=f"source_run_id = '{parent}'")
             if str(m.status) == "READY"]
    if ready:
        summary["mlflow"]["model_id"] = ready[0].model_id
        return
    checkpoint = _chosen_checkpoint(summary, run_dir)
    if checkpoint is None:
        tally.notes.append("no checkpoint of the chosen mask: no model logged")
        return
    if "://" not in checkpoint and not (Path(checkpoint) / POLICY_FILE).is_file():  # tune/ deleted, not copied
        tally.notes.append(f"the chosen mask's checkpoint {checkpoint} is gone: no model logged")
        return
    with _policy_dir(checkpoint) as policy_dir:
        summary["mlflow"]["model_id"] = tally.model = log_policy_model(client, uri, exp_id, parent, policy_dir)


def _policy_dir(checkpoint: str) -> Any:
    """A checkpoint as a local directory: itself where it is one, else through Tune (remote storage)."""
    import contextlib

    if Path(checkpoint).is_dir():
        return contextlib.nullcontext(checkpoint)
    from ray import tune

    return tune.Checkpoint(checkpoint).as_directory()


def _artifacts(run_dir: Path) -> list[tuple[Path, str | None]]:
    """The parent run's files: (local path, artifact folder), as a search logs them."""
    from mil_tune.export import EXPORT_DIR

    files: list[tuple[Path, str | None]] = [(run_dir / n, None) for n in ("experiment.yaml", "summary.json")]
    files += [(p, None) for p in sorted((run_dir / "plots").glob("*.png"))]
    files += [(p, EXPORT_DIR) for p in sorted((run_dir / EXPORT_DIR).glob("*")) if p.is_file()]
    return [(p, folder) for p, folder in files if p.is_file()]


def sync_parent(client: Any, parent: str, run_dir: Path, summary: dict[str, Any], tally: Tally) -> None:
    """The outcome's metrics and params, the files the parent lacks, and its status, from the summary."""
    from mil_tune.tracking import outcome_metrics

    run = client.get_run(parent)
    metrics, params = outcome_metrics(summary)
    _log_missing(client, run, metrics, params, tally)
    listed: dict[str | None, set[str]] = {}
    for path, folder in _artifacts(run_dir):
        if folder not in listed:
            listed[folder] = {a.path for a in client.list_artifacts(parent, folder)}
        if (f"{folder}/{path.name}" if folder else path.name) not in listed[folder]:
            client.log_artifact(parent, str(path), folder)
            tally.files += 1
    if run.info.status not in FINAL_STATUSES:
        client.set_terminated(parent, "FINISHED")
        tally.closed += 1


SOURCE_RUN_TAG = "mil_tune.source_run_id"  # a parent that sync rebuilt on another server: the search's own id


def find_parent(client: Any, ids: dict[str, str], run_dir: Path, summary: dict[str, Any] | None,
                tally: Tally) -> Any:
    """The search's parent run on the server; on a server that never had it (another server, or one that lost
    its store), the one an earlier sync rebuilt there, or a new one rebuilt from the run directory."""
    from mlflow.exceptions import MlflowException

    try:
        return client.get_run(ids["parent_run_id"])
    except MlflowException:
        pass
    rebuilt = client.search_runs([e.experiment_id for e in client.search_experiments()],
                                 f"tags.`{SOURCE_RUN_TAG}` = '{ids['parent_run_id']}'", max_results=1)
    if rebuilt:
        return rebuilt[0]
    if summary is None:
        raise ConfigError(f"{ids['tracking_uri']} has no run {ids['parent_run_id']}, the search's parent run, and "
                          f"{run_dir} has no summary.json to rebuild it from: sync to the server the search "
                          "logged to (--tracking-uri), or finish the search first (--resume)")
    tally.created += 1
    return client.get_run(rebuild_parent(client, ids, run_dir, summary))


def rebuild_parent(client: Any, ids: dict[str, str], run_dir: Path, summary: dict[str, Any]) -> str:
    """A parent run for the search on a server that lacks it: in the experiment a search would log to, with
    the experiment's params and file, tagged with the search's own parent id so a second sync finds it."""
    from mil_tune.config import load_experiment, to_plain
    from mil_tune.pipeline.rundir import EXPERIMENT_FILE, campaign_label
    from mil_tune.pipeline.tracking import flat_params
    from mil_tune.tracking import (
        RUN_DIR_TAG,
        artifacts_beside,
        experiment_id,
        open_parent,
        parent_run_name,
        source_tags,
    )

    exp = load_experiment(run_dir / EXPERIMENT_FILE)
    exp_id = experiment_id(client, exp.tracking.experiment or f"mil_tune-{summary['task']}",
                           artifacts_beside(ids["tracking_uri"]))
    tags = {**source_tags(), RUN_DIR_TAG: str(run_dir), SOURCE_RUN_TAG: ids["parent_run_id"],
            "searcher": str(summary["searcher"]), "task": str(summary["task"]), "output": str(run_dir),
            "mlflow.note.content": f"mil_tune search, rebuilt by mil_tune.sync from {run_dir}"}
    params = {**flat_params(to_plain(exp)), "modalities": ",".join(summary["modalities"])}
    name = parent_run_name(summary["searcher"], summary["task"], summary["seed"], campaign_label(run_dir))
    parent = open_parent(client, exp_id, name, None, tags=tags, params=params)
    client.log_artifact(parent, str(run_dir / EXPERIMENT_FILE))
    return parent


def sync_run_dir(run_dir: Path, uri: str | None = None) -> Tally:
    """Log to MLflow every run, metric, file and the model of the search in `run_dir` that its tracking
    server (or `uri`) lacks; the summary then names the model and lists nothing as unlogged."""
    from mlflow.tracking import MlflowClient

    from mil_tune.checks import check_sqlite_store, check_tracking
    from mil_tune.report import write_json
    from mil_tune.tracking import RUN_DIR_TAG

    state, summary, trials = read_run(run_dir)
    if state.get("status") == "running":
        raise ConfigError(f"the search in {run_dir} is running (or was killed: resume it with --resume first); "
                          "sync a finished or interrupted search")
    ids = {**state["mlflow"], **({"tracking_uri": uri} if uri else {})}
    check_tracking(ids["tracking_uri"])
    # A new store is made only where the search can be rebuilt in it (its summary); a damaged one is refused.
    check_sqlite_store(ids["tracking_uri"], str(run_dir), must_exist=summary is None)
    _no_retries(ids["tracking_uri"])
    client = MlflowClient(ids["tracking_uri"])
    tally = Tally()
    parent = find_parent(client, ids, run_dir, summary, tally)
    exp_id = parent.info.experiment_id  # on another server, not the one run.json names
    names = list(summary["modalities"]) if summary else parent.data.params.get("modalities", "").split(",")
    tags = {k: v for k, v in parent.data.tags.items() if k.startswith(("mlflow.source.", "mlflow.user"))}
    sync_children(client, exp_id, parent.info.run_id, trials, names, {**tags, RUN_DIR_TAG: str(run_dir)}, tally)
    if summary is not None:
        own_server = ids["tracking_uri"] == state["mlflow"]["tracking_uri"]
        # The summary names the search's own server's runs and model: another server's are not written into it.
        sync_model(client, ids["tracking_uri"], exp_id, parent.info.run_id,
                   summary if own_server else copy.deepcopy(summary), tally, run_dir)
        stale = {k: summary["mlflow"].pop(k) for k in ("unlogged", "unlogged_counts", "model_error")
                 if k in summary["mlflow"] and own_server}
        if own_server and (stale or tally.model):
            write_json(run_dir / "summary.json", summary)
            tally.files += _replace_summary(client, parent.info.run_id, run_dir)
        sync_parent(client, parent.info.run_id, run_dir, summary, tally)
    return tally


def _replace_summary(client: Any, parent: str, run_dir: Path) -> int:
    """Upload the summary again where the server holds an older one (it listed what was unlogged)."""
    if "summary.json" in {a.path for a in client.list_artifacts(parent)}:
        client.log_artifact(parent, str(run_dir / "summary.json"))
        return 1
    return 0


def _no_retries(uri: str) -> None:
    """Fail fast against an HTTP server, as a search does (MLflow would retry a call for minutes)."""
    if uri.startswith(("http://", "https://")):
        os.environ.setdefault("MLFLOW_HTTP_REQUEST_MAX_RETRIES", "0")
        os.environ.setdefault("MLFLOW_HTTP_REQUEST_TIMEOUT", "10")


def main(argv: list[str] | None = None) -> int:
    """`python -m mil_tune.sync RUN_DIR [--tracking-uri URI]`: one line saying what was logged."""
    parser = Parser(prog="python -m mil_tune.sync", description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dir", type=a_path_of, help="a search's output directory (it holds run.json, trials.jsonl)")
    parser.add_argument("--tracking-uri", type=a_value, help="log there instead of the search's own tracking URI")
    args = parser.parse_args(argv)

    def body() -> int:
        run_dir = args.run_dir.resolve()
        tally = sync_run_dir(run_dir, args.tracking_uri)
        uri = args.tracking_uri or json.loads((run_dir / "run.json").read_text())["mlflow"]["tracking_uri"]
        print(tally.line(uri, run_dir))
        for note in tally.notes:
            print(f"  {note}")
        return 0

    return guarded(body)


if __name__ == "__main__":
    from mil_tune.cli import exit_with

    exit_with(main())
