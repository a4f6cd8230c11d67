"""MLflow: one parent run per search, one child run per trial (tag ``mlflow.parentRunId``).

Children are written from the driver by a Tune callback: the epochs a trial reports while it trains,
then, when it ends, every epoch in one batch, each with the time it was trained (MLflow orders a metric's
history by timestamp). The splits are logged as dataset inputs of the parent and of each child. No run is
left RUNNING: `SearchTracking.close` ends the open children and the parent whatever way the search ends,
and a resumed search first ends (KILLED) the children its interrupted attempt left open.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import time
import uuid
from collections import deque
from collections.abc import Sequence
from pathlib import Path
from types import SimpleNamespace
from typing import Any

from mlflow.entities import Dataset as MlflowDataset
from mlflow.entities import DatasetInput, InputTag, Metric, Param
from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient
from ray.tune import Callback

from mil_tune.checks import check_sqlite_store, default_tracking_uri, sqlite_file, store_template
from mil_tune.cli import signals_held
from mil_tune.errors import ConfigError, disk_full
from searchers.plan import NO_VARIANT

EPOCH_METRICS = ("train_loss", "holdout_loss", "best_holdout", "val_loss")
CONTEXTS = {"train": "training", "val": "validation", "test": "test"}
logging.getLogger("mlflow").setLevel(logging.WARNING)  # no "Creating initial MLflow database tables"


class BufferedClient:
    """An MlflowClient whose writes survive a tracking server going away.

    A write that cannot reach the server (connection refused, timeout, HTTP 5xx) is queued, with the time
    it was made, and later writes queue behind it, in order; the queue is sent as soon as the server
    answers again (tried at most every `retry_every_s`, so a dead server costs no time per call). A run
    created while the server is away gets a placeholder id, mapped to the server's id when it is created.
    `flush` waits a while for the server; `unlogged` names the runs with writes still queued. Reads go
    straight to the server. For an HTTP server, MLflow's own retries (up to 4 minutes per call) are off.
    """

    WRITES = ("log_batch", "log_inputs", "log_outputs", "set_tag", "set_terminated", "log_artifact", "update_run")

    def __init__(self, uri: str, retry_every_s: float = 5.0, templates: Path | None = None) -> None:
        if templates is not None:
            seed_sqlite_store(uri, templates)
        if uri.startswith(("http://", "https://")):
            os.environ.setdefault("MLFLOW_HTTP_REQUEST_MAX_RETRIES", "0")
            os.environ.setdefault("MLFLOW_HTTP_REQUEST_TIMEOUT", "5")
        os.environ.setdefault("MLFLOW_SUPPRESS_PRINTING_URL_TO_STDOUT", "true")
        self.raw = MlflowClient(uri)
        self.local = sqlite_file(uri) is not None  # a file this process writes: no signal may cut a write short
        self.retry_every_s = retry_every_s
        self.queue: deque[tuple[str, tuple, dict]] = deque()
        self.ids: dict[str, str] = {}  # placeholder -> the server's run id
        self.names: dict[str, str] = {}  # run ref -> run name (for `unlogged`)
        self.dropped: list[str] = []  # writes the server refused (not a connection problem)
        self.down_until = 0.0
        self.write_s = 0.0  # time spent sending writes: what MLflow costs the search's driver
        self.disk_full = False  # the store's disk is full: `flush` does not wait for it (a resume sends it)

    def __getattr__(self, name: str) -> Any:
        if name in self.WRITES:
            return lambda *args, **kw: self._write(name, args, kw)
        return getattr(self.raw, name)

    def create_run(self, experiment_id: str, run_name: str | None = None, tags: dict | None = None) -> Any:
        ref = f"pending-{uuid.uuid4().hex}"
        self.names[ref] = run_name or ref
        self._write("create_run", (ref, experiment_id), {"run_name": run_name, "tags": tags,
                                                          "start_time": int(time.time() * 1000)})
        return SimpleNamespace(info=SimpleNamespace(run_id=self.ids.get(ref, ref)))

    def resolve(self, ref: str) -> str | None:
        """The server's id of a run (None while it is not created there)."""
        return self.ids.get(ref, None if ref.startswith("pending-") else ref)

    def healthy(self) -> bool:
        return not self.queue and time.time() >= self.down_until

    def away(self) -> bool:
        """The server did not answer the last try, less than `retry_every_s` ago."""
        return time.time() < self.down_until

    def _write(self, method: str, args: tuple, kw: dict) -> None:
        if method == "set_terminated" and "end_time" not in kw:
            kw = {**kw, "end_time": int(time.time() * 1000)}
        self.queue.append((method, args, kw))
        self.pump()

    def _send(self, method: str, args: tuple, kw: dict) -> None:
        t0 = time.perf_counter()
        try:
            with signals_held() if self.local else contextlib.nullcontext():
                self._send_now(method, args, kw)
        finally:
            self.write_s += time.perf_counter() - t0

    def _send_now(self, method: str, args: tuple, kw: dict) -> None:
        if method == "create_run":
            ref, experiment_id = args
            self.ids[ref] = self.raw.create_run(experiment_id, **kw).info.run_id
            self.names[self.ids[ref]] = self.names.get(ref, ref)
            return
        run = self.ids.get(args[0], args[0]) if args and isinstance(args[0], str) else None
        if run is not None and run.startswith("pending-"):
            raise LookupError(run)  # its create_run is still queued (cannot happen: the queue is in order)
        getattr(self.raw, method)(*((run,) + args[1:] if run is not None else args), **kw)

    def pump(self) -> None:
        """Send what is queued, in order, unless the server was found away less than `retry_every_s` ago."""
        if time.time() < self.down_until:
            return
        while self.queue:
            method, args, kw = self.queue[0]
            try:
                self._send(method, args, kw)
            except MlflowException as e:
                if _transient(e):
                    self.down_until = time.time() + self.retry_every_s
                    self.disk_full = disk_full(e) is not None
                    return
                self.dropped.append(f"{method} {self.names.get(str(args[0]), args[0])}: {str(e)[:200]}")
            self.queue.popleft()

    def flush(self, timeout_s: float = 30.0) -> list[str]:
        """Try for up to `timeout_s` to send the queue; the runs whose writes are still not on the server.
        A store whose disk is full is tried once: its writes wait for the resume, not for seconds here."""
        deadline = time.time() + timeout_s
        while self.queue and time.time() < deadline:
            self.down_until = min(self.down_until, time.time())
            self.pump()
            if self.queue and self.disk_full:
                break
            if self.queue:
                time.sleep(min(1.0, max(0.0, deadline - time.time())))
        return self.unlogged()

    def unlogged(self) -> list[str]:
        refs = {str(args[0]) for _, args, _ in self.queue if args}
        return sorted({self.names.get(r, self.names.get(self.ids.get(r, ""), r)) for r in refs})

    def pending(self) -> dict[str, int]:
        """What the queue holds, counted for the console: runs with writes queued, runs not yet created on
        the server, and the metrics, params and artifacts queued."""
        def count(method: str, field: str) -> int:  # entities of `field` in the queued `method` calls
            return sum(len(kw.get(field) or ()) for m, _, kw in self.queue if m == method)

        return {"runs": len(self.unlogged()), "new_runs": sum(m == "create_run" for m, _, _ in self.queue),
                "metrics": count("log_batch", "metrics"), "params": count("log_batch", "params"),
                "artifacts": sum(m == "log_artifact" for m, _, _ in self.queue)}


def _transient(e: MlflowException) -> bool:
    """A connection problem (worth retrying later), not a refusal by the server."""
    import requests

    cause = e.__cause__ or e.__context__
    if isinstance(cause, requests.RequestException | OSError):
        return True
    try:
        return int(e.get_http_status_code()) >= 500
    except (TypeError, ValueError):
        return False


RUN_DIR_TAG = "mil_tune.run_dir"  # with `trial_id`, what names a run across processes (`mil_tune.sync` reads it)


def source_tags() -> dict[str, str]:
    """The tags MLflow's own `start_run` gives a run: user, `mlflow.source.name` (the program) and type, and
    `mlflow.source.git.commit` / `.branch` where the program is in a git repository."""
    from mlflow.tracking.context.registry import resolve_tags

    return {k: str(v) for k, v in resolve_tags({}).items() if k.startswith(("mlflow.source.", "mlflow.user"))}


def seed_sqlite_store(uri: str, templates: Path) -> None:
    """A SQLite store that does not exist yet starts as a copy of an empty one that MLflow created once per
    MLflow version under `templates`: creating and migrating its tables takes about 4 s, a copy milliseconds.
    Both files are written whole and renamed into place, so concurrent searches never see half of one."""
    import shutil

    target = sqlite_file(uri)
    if target is None or target.exists():
        return
    template = store_template(templates)
    try:  # a damaged template (a torn copy, a full disk) would be every later store's damage: make it anew
        check_sqlite_store(f"sqlite:///{template}", "the cache's empty store", must_exist=False)
    except ConfigError:
        if template.is_dir():
            raise
        template.unlink()
    if not template.exists():
        templates.mkdir(parents=True, exist_ok=True)
        scratch = template.with_name(f"{template.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}")
        MlflowClient(f"sqlite:///{scratch}").search_experiments(max_results=1)  # MLflow creates the tables
        os.replace(scratch, template)
    target.parent.mkdir(parents=True, exist_ok=True)
    partial = target.with_name(f"{target.name}.{uuid.uuid4().hex[:8]}")
    shutil.copyfile(template, partial)
    os.replace(partial, target)


def artifacts_beside(uri: str) -> Path | None:
    """Where a SQLite store's artifacts go: `mlartifacts` beside its file (MLflow's default is ./mlruns in
    whatever folder the command ran from); None for a server, which has its own."""
    from mil_tune.checks import sqlite_file

    db = sqlite_file(uri)
    return db.parent / "mlartifacts" if db is not None else None


def experiment_id(client: MlflowClient | BufferedClient, name: str, artifacts: Path | None = None) -> str:
    """The experiment's id, created on first use (artifacts beside the SQLite store, not in the cwd)."""
    exp = client.get_experiment_by_name(name)
    if exp is not None:
        return exp.experiment_id
    return client.create_experiment(name, artifact_location=artifacts.resolve().as_uri() if artifacts else None)


def as_metric(key: str, value: Any, step: int, ts: int) -> Metric | None:
    """An MLflow metric of a finite number; None for anything else (MLflow stores no NaN or inf here)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return Metric(key, v, ts, step) if math.isfinite(v) else None


def log_flat(client: MlflowClient | BufferedClient, run_id: str, metrics: dict[str, Any] | None = None,
             params: dict[str, Any] | None = None, step: int = 0) -> None:
    ts = int(time.time() * 1000)
    ms = [m for k, v in (metrics or {}).items() if (m := as_metric(k, v, step, ts)) is not None]
    ps = [Param(k, str(v)[:6000]) for k, v in (params or {}).items()]
    if ms or ps:  # MLflow's client splits a batch into requests of the sizes its server accepts
        client.log_batch(run_id, metrics=ms, params=ps)


def dataset_inputs(splits: dict[str, Any], name: str) -> dict[str, DatasetInput]:
    """Each split (a `mil_tune.data.Split`) as an MLflow dataset input: name, content digest, source file."""
    out = {}
    for split, s in splits.items():
        profile = json.dumps({"demos": int(s.num_demos), "steps": int(len(s))})
        ds = MlflowDataset(name=f"{name}-{split}", digest=s.content_digest(), source_type="local",
                           source=json.dumps({"uri": Path(s.path).resolve().as_uri()}), profile=profile)
        out[split] = DatasetInput(ds, tags=[InputTag("mlflow.data.context", CONTEXTS.get(split, split))])
    return out


def epoch_metrics(rows: Sequence[dict[str, Any]]) -> list[Metric]:
    """EPOCH_METRICS of each epoch row (a trial's `history`), stamped with the time it was trained."""
    return [m for row in rows for k in EPOCH_METRICS
            if (m := as_metric(k, row.get(k), int(row.get("epoch", 0)),
                               int(1000 * row.get("time", time.time())))) is not None]


def trial_identity(bits: str, names: Sequence[str], repeat: int, variant: str,
                   trial_id: str) -> tuple[str, dict[str, str]]:
    """A trial's child run name (mask-<bits>-r<repeat>[-variant]) and params: its mask bits, repeat, variant."""
    name = f"mask-{bits}-r{repeat}" + ("" if variant == NO_VARIANT else f"-{variant}")
    params = {**{f"mask.{n}": b for n, b in zip(names, bits)}, "repeat": str(repeat), "variant": str(variant),
              "trial_id": trial_id}
    return name, params


class MlflowTrialRuns(Callback):
    """A child MLflow run per Tune trial: the mask's bits as params, per-epoch losses as metrics."""

    def __init__(self, tracking_uri: str, experiment: str, parent_run_id: str, modalities: Sequence[str],
                 inputs: Sequence[DatasetInput] = (), tags: dict[str, str] | None = None) -> None:
        self.tracking_uri, self.experiment, self.parent = tracking_uri, experiment, parent_run_id
        self.names = list(modalities)
        self.inputs = list(inputs)
        self.tags = dict(tags or {})  # on every child: the source, the run directory
        self.runs: dict[str, str] = {}
        self.logged: dict[str, set[int]] = {}  # epochs already written, per trial
        self._client: BufferedClient | None = None

    def __getstate__(self) -> dict[str, Any]:  # Tune pickles callbacks with the run config: no open client
        return {**self.__dict__, "_client": None}

    @property
    def client(self) -> BufferedClient:
        if self._client is None:
            self._client = BufferedClient(self.tracking_uri)
        return self._client

    def use(self, client: BufferedClient) -> MlflowTrialRuns:
        """Share the search's client (one queue, in order, for the parent's and the children's writes)."""
        self._client = client
        return self

    def on_trial_start(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        if trial.trial_id in self.runs:  # Tune retries a trial whose worker or node was lost: same child run
            self.client.set_tag(self.runs[trial.trial_id], "retries", str(trial.num_failures))
            return
        mask = trial.config.get("mask", {})
        bits = "".join(str(mask.get(n, "?")) for n in self.names)
        repeat, variant = trial.config.get("repeat", 0), trial.config.get("variant", NO_VARIANT)
        name, params = trial_identity(bits, self.names, repeat, variant, trial.trial_id)
        run = self.client.create_run(
            self.experiment, run_name=name,
            tags={**self.tags, "mlflow.parentRunId": self.parent, "trial_id": trial.trial_id, "mask": bits})
        self.runs[trial.trial_id] = run.info.run_id
        self.client.log_batch(run.info.run_id, params=[Param(k, v) for k, v in params.items()])
        if self.inputs:
            self.client.log_inputs(run.info.run_id, datasets=self.inputs)

    def on_trial_result(self, iteration: int, trials: list, trial: Any, result: dict, **info: Any) -> None:
        """Epochs sampled while the trial trains (the trainable throttles them); the rest come at the end."""
        run = self.runs.get(trial.trial_id)
        if run is not None and not result.get("done"):
            self._log_epochs(run, trial.trial_id, [result])

    def _log_epochs(self, run: str, trial_id: str, rows: list[dict]) -> None:
        seen = self.logged.setdefault(trial_id, set())
        metrics = epoch_metrics([row for row in rows if int(row.get("epoch", -1)) not in seen])
        seen.update(int(row.get("epoch", -1)) for row in rows)
        if metrics:
            self.client.log_batch(run, metrics=metrics)

    def _close(self, trial: Any, status: str, result: dict | None = None) -> None:
        run = self.runs.pop(trial.trial_id, None)
        if run is None:
            return
        if result:
            self._log_epochs(run, trial.trial_id, result.get("history", []))
            final = {f"final_{k}": result.get(k) for k in ("val_loss", "best_holdout", "best_epoch",
                                                         "train_samples_per_s")}
            log_flat(self.client, run, final, step=int(result.get("epoch", 0)))
            self.client.set_tag(run, "from_store", str(bool(result.get("from_store"))).lower())
            if result.get("error"):
                status = "FAILED"
                self.client.set_tag(run, "error", str(result["error"])[:5000])
        self.client.set_terminated(run, status)
        self.logged.pop(trial.trial_id, None)

    def on_trial_complete(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        self._close(trial, "FINISHED", trial.last_result)

    def on_trial_error(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        self._close(trial, "FAILED")

    def close_all(self, status: str = "KILLED") -> None:
        """Close children still open (the search was interrupted or failed)."""
        for run in self.runs.values():
            self.client.set_terminated(run, status)
        self.runs.clear()
        self.logged.clear()

    def on_experiment_end(self, trials: list, **info: Any) -> None:
        self.close_all()


def parent_run_name(searcher: str, source: str, seed: int, label: str | None = None) -> str:
    """A search's parent run's name: what the UI lists, for a search and for one `mil_tune.sync` rebuilt.
    `label` names one search of a campaign (`rundir.campaign_label`): MIL and MIL-paper share the rest."""
    name = f"{searcher}-{source}-seed{seed}"
    return f"{label}: {name}" if label else name


def open_parent(client: MlflowClient | BufferedClient, experiment: str, name: str, nested_in: str | None,
                tags: dict[str, str], params: dict[str, Any]) -> str:
    """A search's parent run (itself a child of `nested_in`, a comparison's run, where given)."""
    if nested_in:
        tags = {**tags, "mlflow.parentRunId": nested_in}
    run_id = client.create_run(experiment, run_name=name, tags=tags).info.run_id
    log_flat(client, run_id, params=params)
    return run_id


def close_stale_children(client: MlflowClient | BufferedClient, experiment: str, parent: str) -> int:
    """End (KILLED) the child runs an interrupted attempt left RUNNING; returns how many."""
    stale = client.search_runs([experiment], f"tags.mlflow.parentRunId = '{parent}' and attributes.status = "
                               "'RUNNING'", max_results=10000)
    for run in stale:
        client.set_terminated(run.info.run_id, "KILLED")
    return len(stale)


def outcome_metrics(summary: dict[str, Any]) -> tuple[list[Metric], dict[str, str]]:
    """A search's outcome as its parent run's metrics (the mask, loss and evidence after each outer step, then
    the final mask, loss, counts and test metric) and params (`final_mask`)."""
    names, ts = summary["modalities"], int(time.time() * 1000)
    rows = [({"step_val_loss": step["loss"], **step_evidence(step),
              **{f"mask.{n}": int(step["kept"][j]) for j, n in enumerate(names)}}, i)
            for i, step in enumerate(summary["mask_history"])]
    final = {"val_loss": summary["val_loss"], "trials": summary["trials"], "trainings": summary["trainings"],
             **{f"decisions_{k}": v for k, v in (summary.get("evidence") or {}).items()},
             "from_store": summary.get("from_store", 0),
             "wall_s": summary["wall_s"], **{f"final_mask.{n}": b for n, b in summary["mask"].items()}}
    final.update({f"test_{k}": v for k, v in (summary["test"] or {}).items() if isinstance(v, (int, float))})
    rows.append((final, len(summary["mask_history"])))
    metrics = [m for values, step in rows for k, v in values.items() if (m := as_metric(k, v, step, ts)) is not None]
    return metrics, {"final_mask": "".join(str(summary["mask"][n]) for n in names)}


def log_search(client: MlflowClient | BufferedClient, run_id: str, summary: dict[str, Any],
               artifacts: Sequence[Path]) -> None:
    """The outcome on the parent run (`outcome_metrics`) and its files."""
    metrics, params = outcome_metrics(summary)
    client.log_batch(run_id, metrics=metrics, params=[Param(k, v) for k, v in params.items()])
    for path in artifacts:
        client.log_artifact(run_id, str(path))


def step_evidence(step: dict[str, Any]) -> dict[str, float | None]:
    """A step's evidence as metrics: seeds, decided (1) or not (0), and the closest rival's paired test."""
    c = step.get("closest")
    if step.get("evidence", "untested") == "untested" or c is None:
        return {}
    return {"step_seeds": step["seeds"], "step_decided": float(step["evidence"] == "decided"),
            "step_diff": c["diff"], "step_ci_low": c["ci"][0], "step_ci_high": c["ci"][1], "step_p": c["p"]}


def close_parent(client: Any, run_id: str, status: str) -> None:
    client.set_terminated(run_id, status)


def reopen_parent(client: MlflowClient | BufferedClient, run_id: str) -> None:
    client.update_run(run_id, status="RUNNING")
    client.set_tag(run_id, "resumed", "true")


__all__ = ["EPOCH_METRICS", "RUN_DIR_TAG", "BufferedClient", "MlflowTrialRuns", "artifacts_beside", "as_metric",
           "close_parent",
           "close_stale_children", "dataset_inputs", "default_tracking_uri", "epoch_metrics", "experiment_id",
           "log_flat", "log_search", "open_parent", "outcome_metrics", "parent_run_name",
           "reopen_parent", "seed_sqlite_store", "source_tags", "trial_identity"]
