"""MLflow's record of a search: the tags MLflow users expect, system metrics when asked for."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import types
from pathlib import Path

import pytest

from mil_tune.pipeline.tracking import SearchTracking, system_metrics

ROOT = Path(__file__).resolve().parents[1]


def test_runs_name_their_program_and_its_git_commit():
    """As `python -m mil_tune.run` sees it (its main file in this repository): MLflow's source tags."""
    program = ROOT / "mil_tune" / "run.py"
    code = (f"import sys, json; sys.argv[0] = {str(program)!r}; from mil_tune.tracking import source_tags; "
            "print(json.dumps(source_tags()))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT,
                         env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert out.returncode == 0, out.stderr[-2000:]
    tags = json.loads(out.stdout.strip().splitlines()[-1])
    head = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, cwd=ROOT).stdout.strip()
    assert tags["mlflow.source.name"] == str(program) and tags["mlflow.source.type"] == "LOCAL"
    assert tags["mlflow.source.git.commit"] == head and tags["mlflow.user"]


class FakeMonitor:
    """Stands in for MLflow's SystemMetricsMonitor (which samples through psutil): records its calls."""

    made: list[FakeMonitor] = []

    def __init__(self, run_id: str, resume_logging: bool = False, tracking_uri: str | None = None) -> None:
        self.run_id, self.uri, self.calls = run_id, tracking_uri, []
        FakeMonitor.made.append(self)

    def start(self) -> None:
        self.calls.append("start")

    def finish(self) -> None:
        self.calls.append("finish")


class Closed:
    """What SearchTracking.close needs of its client and trial callback."""

    def __init__(self) -> None:
        self.calls: list[str] = []
        self.queue: list = []  # nothing waits to be sent

    def away(self) -> bool:
        return False

    def close_all(self, status: str) -> None:
        self.calls.append(f"children {status}")

    def set_terminated(self, run_id: str, status: str) -> None:
        self.calls.append(f"{run_id} {status}")

    def flush(self, timeout_s: float) -> list[str]:
        return []


def test_system_metrics_sample_the_parent_run_until_the_search_closes(monkeypatch):
    # MLflow's monitor module imports psutil, an optional dependency: the fake takes the module's place
    fake_module = types.ModuleType("mlflow.system_metrics.system_metrics_monitor")
    fake_module.SystemMetricsMonitor = FakeMonitor  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "mlflow.system_metrics.system_metrics_monitor", fake_module)
    FakeMonitor.made.clear()
    assert system_metrics("http://127.0.0.1:5000", "pending-abc") is None  # no id on the server yet
    monitor = system_metrics("http://127.0.0.1:5000", "run1")
    assert [(m.run_id, m.uri, m.calls) for m in FakeMonitor.made] == [("run1", "http://127.0.0.1:5000", ["start"])]
    fake = Closed()
    tracking = SearchTracking(fake, "http://127.0.0.1:5000", "1", "run1", fake, status="FINISHED",  # type: ignore[arg-type]
                              monitor=monitor)
    tracking.close()
    assert monitor.calls == ["start", "finish"] and tracking.monitor is None
    assert fake.calls == ["children KILLED", "run1 FINISHED"]


def test_a_new_sqlite_store_is_a_copy_of_one_template_per_mlflow_version(tmp_path):
    """The tables MLflow creates and migrates (seconds) are made once; each new store is a working copy."""
    import mlflow
    from mlflow.tracking import MlflowClient

    from mil_tune.tracking import seed_sqlite_store

    templates = tmp_path / "cache"
    first, second = tmp_path / "a" / "mlflow.db", tmp_path / "b" / "mlflow.db"
    seed_sqlite_store(f"sqlite:///{first}", templates)
    template = templates / f"mlflow-{mlflow.__version__}-empty.db"
    made = template.stat().st_mtime_ns
    seed_sqlite_store(f"sqlite:///{second}", templates)
    assert template.stat().st_mtime_ns == made and sorted(p.name for p in templates.iterdir()) == [template.name]
    client = MlflowClient(f"sqlite:///{second}")
    run = client.create_run(client.create_experiment("x"))
    client.log_metric(run.info.run_id, "m", 1.0)
    assert MlflowClient(f"sqlite:///{second}").get_run(run.info.run_id).data.metrics == {"m": 1.0}
    assert MlflowClient(f"sqlite:///{first}").get_experiment_by_name("x") is None  # copies, not one file
    before = second.read_bytes()
    seed_sqlite_store(f"sqlite:///{second}", templates)  # an existing store is left as it is
    assert second.read_bytes() == before
    seed_sqlite_store("http://127.0.0.1:5000", tmp_path / "unused")  # a server's store is the server's business
    assert not (tmp_path / "unused").exists()


@pytest.mark.parametrize("damage", ["truncated", "garbage"])
def test_a_damaged_template_is_made_anew_not_copied_into_every_new_store(damage, tmp_path):
    """A torn template (a full disk, a kill during its copy) broke every later search on the cache with a
    99-line SQLAlchemy traceback; it holds nothing but MLflow's empty tables, so it is made again."""
    from mlflow.tracking import MlflowClient

    from mil_tune.checks import store_template
    from mil_tune.tracking import seed_sqlite_store
    from tests.helpers import truncated_database

    templates = tmp_path / "cache"
    seed_sqlite_store(f"sqlite:///{tmp_path / 'a.db'}", templates)
    template = store_template(templates)
    template.unlink()
    if damage == "truncated":
        truncated_database(template)
    else:
        template.write_bytes(b"\x00garbage" * 300)
    seed_sqlite_store(f"sqlite:///{tmp_path / 'b.db'}", templates)
    client = MlflowClient(f"sqlite:///{tmp_path / 'b.db'}")
    assert client.get_experiment_by_name("x") is None and client.create_experiment("x")


def test_a_stopped_search_ends_the_trial_runs_its_stop_left_unknown(tmp_path):
    """A stop raised inside a trial run's creation leaves a child no callback knows of (made before its id came
    back, or made twice): closing an interrupted search ends every child still RUNNING under its parent."""
    from mlflow.tracking import MlflowClient

    from mil_tune.tracking import BufferedClient, MlflowTrialRuns

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    client = BufferedClient(uri)
    exp = client.create_experiment("x")
    parent = client.create_run(exp, run_name="parent").info.run_id
    children = MlflowTrialRuns(uri, exp, parent, ["a", "b"]).use(client)
    known = client.create_run(exp, run_name="known", tags={"mlflow.parentRunId": parent}).info.run_id
    children.runs["trial-1"] = known
    orphan = MlflowClient(uri).create_run(exp, run_name="orphan", tags={"mlflow.parentRunId": parent}).info.run_id
    other = MlflowClient(uri).create_run(exp, run_name="another search's").info.run_id
    SearchTracking(client, uri, exp, parent, children, status="KILLED").close()
    status = {r.info.run_id: r.info.status for r in MlflowClient(uri).search_runs([exp])}
    assert status == {parent: "KILLED", known: "KILLED", orphan: "KILLED", other: "RUNNING"}


def test_a_tracking_store_on_a_full_disk_is_tried_once_at_the_end_not_waited_for(tmp_path):
    """Closing a search on a full disk retried MLflow's SQLite writes every second for 10 s, each retry a
    200-line SQLAlchemy traceback: a full store is tried once, and its writes wait for the resume."""
    import sqlite3

    from mlflow.exceptions import MlflowException

    from mil_tune.tracking import BufferedClient

    class FullStore:
        calls = 0

        def log_batch(self, *args, **kwargs):
            FullStore.calls += 1
            try:
                raise sqlite3.OperationalError("database or disk is full")
            except sqlite3.OperationalError as e:
                raise MlflowException("(sqlite3.OperationalError) database or disk is full") from e

    client = BufferedClient(f"sqlite:///{tmp_path / 'mlflow.db'}", retry_every_s=0.0)
    client.raw = FullStore()
    client.log_batch("run-1", metrics=[])
    assert client.flush(timeout_s=5.0) == ["run-1"]
    assert FullStore.calls == 2  # the write itself, and the flush's one try


def test_writes_the_server_refuses_are_in_the_summary_and_said(tmp_path):
    """A write MLflow refuses (not a connection problem) was dropped without a word: a search whose every
    param was refused ended with exit 0 and a summary that listed nothing as unlogged."""
    from mlflow.entities import Param

    from mil_tune.pipeline.search import publish, refused_line
    from mil_tune.tracking import BufferedClient, MlflowTrialRuns

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    client = BufferedClient(uri)
    exp = client.create_experiment("x", artifact_location=(tmp_path / "artifacts").as_uri())
    parent = client.create_run(exp, run_name="parent").info.run_id
    client.log_batch(parent, params=[Param("seed", "0")])
    client.log_batch(parent, params=[Param("seed", "1")])  # MLflow: "Changing param values is not allowed"
    tracking = SearchTracking(client, uri, exp, parent, MlflowTrialRuns(uri, exp, parent, ["a"]).use(client))
    session = types.SimpleNamespace(run=types.SimpleNamespace(path=tmp_path), tracking=tracking)
    summary = {"mlflow": {"tracking_uri": uri}}
    publish(session, summary, has_policy=False)
    written = json.loads((tmp_path / "summary.json").read_text())["mlflow"]
    assert written["refused"]["count"] == 1 and "log_batch parent" in written["refused"]["first"][0]
    assert "unlogged" not in written
    line = refused_line(summary)
    assert line is not None and line.startswith(f"mlflow: {uri} refused 1 write, not logged (the first: ")
    assert refused_line({"mlflow": {"tracking_uri": uri}}) is None


def test_closing_a_search_says_it_waits_for_a_server_that_is_away(tmp_path, capsys):
    """A SIGTERM with the server down took 10 s to exit, with nothing said while it waited."""
    from mil_tune.tracking import BufferedClient, MlflowTrialRuns

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    client = BufferedClient(uri, retry_every_s=60)
    exp = client.create_experiment("x", artifact_location=(tmp_path / "artifacts").as_uri())
    parent = client.create_run(exp, run_name="parent").info.run_id
    tracking = SearchTracking(client, uri, exp, parent, MlflowTrialRuns(uri, exp, parent, ["a"]).use(client),
                              status="KILLED", wait_s=0.5)
    tracking.close()
    assert capsys.readouterr().err == ""  # the server answers: nothing to say
    client.down_until = time.time() + 60  # found away on the last try
    client.log_batch(parent, metrics=[])
    tracking.close()
    assert capsys.readouterr().err == (f"mil_tune: MLflow at {uri} does not answer: waiting up to 0.5 s to send what "
                                       "is queued (mil_tune.sync sends the rest later)\n")
