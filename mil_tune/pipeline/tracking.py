"""The tracking phase of a search: its MLflow parent run (opened, or reopened on resume), the trial callback,
and the one place that closes them, whatever way the search ends."""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mil_tune.config import Experiment, to_plain
from mil_tune.errors import ConfigError
from mil_tune.pipeline.prepare import Prepared
from mil_tune.pipeline.rundir import EXPERIMENT_FILE, RETRACK_HINT, RunDir, campaign_label
from mil_tune.tracking import (
    RUN_DIR_TAG,
    BufferedClient,
    MlflowTrialRuns,
    artifacts_beside,
    close_parent,
    close_stale_children,
    dataset_inputs,
    default_tracking_uri,
    experiment_id,
    open_parent,
    parent_run_name,
    reopen_parent,
    source_tags,
)


def flat_params(obj: Any, prefix: str = "") -> dict[str, str]:
    """A nested experiment as MLflow params: 'train.lr' -> '0.001'; lists as JSON."""
    out: dict[str, str] = {}
    for k, v in obj.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and v:
            out.update(flat_params(v, key + "."))
        else:
            out[key] = json.dumps(v) if isinstance(v, (list, dict)) else str(v)
    return out


@dataclass
class SearchTracking:
    client: BufferedClient
    uri: str
    experiment_id: str
    parent_id: str
    trial_runs: MlflowTrialRuns
    status: str = "FAILED"  # what the parent run is closed with unless the search says otherwise
    inputs: dict[str, Any] = field(default_factory=dict)
    wait_s: float = 30.0  # how long, in all, the search's end waits for an unreachable server
    monitor: Any = None  # MLflow's system metrics monitor, where `tracking.system_metrics` asks for one

    @property
    def info(self) -> dict[str, str]:
        return {"tracking_uri": self.uri, "experiment_id": self.experiment_id, "parent_run_id": self.parent_id}

    def flush(self) -> list[str]:
        """Wait for writes the tracking server could not take, within what is left of `wait_s` (one budget
        for the whole end of a search, so a dead server costs it `wait_s`, not a wait per flush); the runs
        still not logged."""
        t0 = time.monotonic()
        try:
            return self.client.flush(self.wait_s)
        finally:
            self.wait_s = max(0.0, self.wait_s - (time.monotonic() - t0))

    def close(self) -> None:
        """Stop the system metrics, end the open children (KILLED) and the parent, and send what can be sent
        in what is left of the wait."""
        if self.monitor is not None:
            self.monitor.finish()
            self.monitor = None
        self.trial_runs.close_all("KILLED")
        close_parent(self.client, self.parent_id, self.status)
        wait_s = min(self.wait_s, 10.0)
        if self.client.queue and self.client.away() and wait_s > 0:  # else a stop looks like a hang
            print(f"mil_tune: MLflow at {self.uri} does not answer: waiting up to {wait_s:.3g} s to send what is "
                  "queued (mil_tune.sync sends the rest later)", file=sys.stderr, flush=True)
        self.client.flush(wait_s)
        if self.status != "FINISHED":
            self._end_orphans()

    def _end_orphans(self) -> None:
        """End (KILLED) any child the store still has RUNNING. A stop (Ctrl-C, SIGTERM) raised inside a trial
        run's creation leaves a run that no callback knows of: made before its id came back, or made twice,
        its write still queued when the stop came."""
        from mlflow.exceptions import MlflowException

        parent = self.client.resolve(self.parent_id)
        if parent is None or not self.client.healthy():
            return  # the server is away: a resume ends them (open_tracking)
        try:
            close_stale_children(self.client, self.experiment_id, parent)
        except (MlflowException, OSError):
            return
        self.client.flush(min(self.wait_s, 5.0))


def _new_parent(client: BufferedClient, prepared: Prepared, exp_id: str, nested_in: str | None, run: RunDir,
                tags: dict[str, str]) -> str:
    exp, ds = prepared.experiment, prepared.dataset
    params = {**flat_params(to_plain(exp)), "modalities": ",".join(prepared.names),
              "train_demos": ds.train.num_demos, "val_demos": ds.val.num_demos}
    name = parent_run_name(exp.search.searcher, exp.source, exp.seed, campaign_label(run.path))
    parent = open_parent(client, exp_id, name, nested_in,
                         tags={**tags, "searcher": exp.search.searcher, "task": exp.source, "output": str(run.path),
                               "mlflow.note.content": f"mil_tune search; experiment file {run.path / EXPERIMENT_FILE}"},
                         params=params)
    client.log_artifact(parent, str(run.path / EXPERIMENT_FILE))
    return parent


def check_resumable_store(exp: Experiment, run: RunDir) -> None:
    """Before Ray starts: a resumed search's SQLite store is a database that still holds its parent run (a
    file emptied or replaced since would fail the search after its first trainings). A server is checked
    as the search opens: it may be away for a while, and the client buffers."""
    from mlflow.exceptions import MlflowException
    from mlflow.tracking import MlflowClient

    from mil_tune.checks import check_sqlite_store, sqlite_file

    parent = (run.state.get("mlflow") or {}).get("parent_run_id")
    uri = exp.tracking.uri or default_tracking_uri(run.path)
    db = sqlite_file(uri)
    if not parent or db is None or run.retrack:  # retrack: a store of its own, checked as any new one is
        return
    try:
        check_sqlite_store(uri, f"--resume {run.path}")  # an emptied file is no database either
    except ConfigError as e:
        raise ConfigError(f"{e}; {RETRACK_HINT}") from None
    try:
        MlflowClient(uri).get_run(parent)
    except MlflowException:
        raise ConfigError(f"--resume {run.path}: its MLflow store {db} no longer holds the search's run {parent} "
                          f"(replaced?); put the store back to resume, or {RETRACK_HINT}") from None


def open_tracking(prepared: Prepared, run: RunDir, cache: Path, nested_in: str | None = None) -> SearchTracking:
    """The parent run of this search: created (with the experiment and the datasets), or reopened. A new
    SQLite store starts from the empty one kept under the dataset `cache`."""
    exp = prepared.experiment
    uri = exp.tracking.uri or default_tracking_uri(run.path)
    client = BufferedClient(uri, templates=cache)
    tags = {**source_tags(), RUN_DIR_TAG: str(run.path)}
    # the parent run to reopen: none for a new search, nor for one resumed into another store (retrack)
    saved = run.state.get("mlflow") if run.resume and not run.retrack else None
    if saved:
        exp_id, parent = saved["experiment_id"], saved["parent_run_id"]
        reopen_parent(client, parent)
        close_stale_children(client, exp_id, parent)
    else:
        name = exp.tracking.experiment or f"mil_tune-{exp.source}"
        exp_id = experiment_id(client, name, artifacts_beside(uri))
        parent = _new_parent(client, prepared, exp_id, nested_in, run, tags)
    inputs = dataset_inputs(prepared.dataset.splits, exp.source)
    if not saved:
        client.log_inputs(parent, datasets=list(inputs.values()))
    trial_runs = MlflowTrialRuns(uri, exp_id, parent, prepared.names, [inputs[s] for s in ("train", "val")], tags)
    return SearchTracking(client, uri, exp_id, parent, trial_runs.use(client), inputs=inputs,
                          wait_s=exp.tracking.wait_for_server_s,
                          monitor=system_metrics(uri, parent) if exp.tracking.system_metrics else None)


def system_metrics(uri: str, run_id: str) -> Any:
    """MLflow's system metrics monitor (`system/cpu_utilization_percentage`, memory, disk, network, GPU),
    sampling in a thread of the driver and logging to `run_id` until `finish()`; None while the run has no
    id on the server yet (created while it was away)."""
    from mlflow.system_metrics.system_metrics_monitor import SystemMetricsMonitor

    if run_id.startswith("pending-"):
        return None
    monitor = SystemMetricsMonitor(run_id, resume_logging=True, tracking_uri=uri)
    monitor.start()
    return monitor


__all__ = ["SearchTracking", "flat_params", "open_tracking", "system_metrics"]
