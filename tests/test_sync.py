"""A tracking server that goes away, with a real `mlflow server` on loopback: the search finishes, says
what was not logged, and `python -m mil_tune.sync` logs it once the server is back, once."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path
from typing import Any

import pytest
from mlflow.tracking import MlflowClient
from ray.tune import Callback

from mil_tune.sync import main as sync
from tests.helpers import experiment

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}


class Server:
    """`mlflow server` on 127.0.0.1 over one SQLite store, reached through a loopback relay that is cut and
    restored at will: to the client the server goes away (connections refused, those open reset) and comes
    back at the same address, and the server itself starts once (a start takes 10-20 s here)."""

    def __init__(self, root: Path) -> None:
        self.db, self.root = root / "mlflow.db", root
        self.backend_port, self.port = _free_port(), _free_port()
        self.proc: subprocess.Popen | None = None
        self.listener: socket.socket | None = None
        self.open: list[socket.socket] = []
        self.lock = threading.Lock()

    @property
    def uri(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self, timeout: float = 120) -> None:
        """Serve at `uri`: the first call starts the server, later ones restore the relay."""
        if self.proc is None:
            self._start_backend(timeout)
        listener = socket.socket()
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind(("127.0.0.1", self.port))
        listener.listen(16)
        self.listener = listener
        threading.Thread(target=self._accept, args=(listener,), daemon=True).start()

    def stop(self) -> None:
        """Cut the relay: new connections are refused and open ones reset."""
        with self.lock:
            listener, self.listener, conns, self.open = self.listener, None, self.open, []
        for sock in ([listener] if listener else []) + conns:
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_RDWR)
            sock.close()

    def close(self) -> None:
        self.stop()
        if self.proc is not None and self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()

    def _start_backend(self, timeout: float) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "mlflow", "server", "--backend-store-uri", f"sqlite:///{self.db}",
             "--default-artifact-root", (self.root / "artifacts").as_uri(), "--host", "127.0.0.1", "--port",
             str(self.backend_port), "--workers", "1"], env={**ENV, "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"},
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        deadline = time.time() + timeout
        while time.time() < deadline:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{self.backend_port}/health", timeout=2):
                    return
            except OSError:
                time.sleep(0.5)
        pytest.fail("the MLflow server did not start")

    def _accept(self, listener: socket.socket) -> None:
        while True:
            try:
                client, _ = listener.accept()
            except OSError:  # the relay was cut
                return
            backend = socket.create_connection(("127.0.0.1", self.backend_port))
            with self.lock:
                if self.listener is not listener:
                    client.close(), backend.close()
                    return
                self.open += [client, backend]
            for src, dst in ((client, backend), (backend, client)):
                threading.Thread(target=_pump, args=(src, dst), daemon=True).start()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _pump(src: socket.socket, dst: socket.socket) -> None:
    with contextlib.suppress(OSError):
        while data := src.recv(65536):
            dst.sendall(data)
    with contextlib.suppress(OSError):
        dst.shutdown(socket.SHUT_WR)


class Outages(Callback):
    """Runs in the search's driver, after its MLflow callback: stops the server once the first trial has
    been logged, starts it again after the third (the queue is then resent mid-search), notes what the
    server holds after the fifth and stops it for good, so the rest of the search, its report and its model
    are not logged."""

    def __init__(self, server: Server) -> None:
        self.server, self.completed, self.seen_at_fifth = server, [], {}

    def __getstate__(self) -> dict:  # Tune saves its callbacks with the experiment: no process handle
        return {"completed": self.completed}

    def on_trial_complete(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        self.completed.append(trial.trial_id)
        if len(self.completed) == 1:
            self.server.stop()
        elif len(self.completed) == 3:
            started = time.time()
            self.server.start()
            time.sleep(max(0.0, 6.0 - (time.time() - started)))  # past the client's 5 s retry pause
        elif len(self.completed) == 5:
            client = MlflowClient(self.server.uri)
            exp = client.get_experiment_by_name("mil_tune-toy")
            runs = client.search_runs([exp.experiment_id], max_results=100) if exp else []
            self.seen_at_fifth = {r.data.tags.get("trial_id"): r.info.status for r in runs}
            self.server.stop()


def _children(client: MlflowClient, summary: dict) -> list:
    info = summary["mlflow"]
    return client.search_runs([info["experiment_id"]], f"tags.mlflow.parentRunId = '{info['parent_run_id']}'",
                              max_results=100)


def _histories(client: MlflowClient, runs: list) -> dict[str, int]:
    return {f"{r.info.run_id}/{k}": len(client.get_metric_history(r.info.run_id, k)) for r in runs
            for k in ("train_loss", "val_loss", "final_val_loss")}


def test_a_search_whose_server_went_away_says_so_and_sync_logs_the_rest_once(ray_session, cache_dir, tmp_path,
                                                                            capsys):
    from mil_tune.pipeline import RunOptions, run_search

    server = Server(tmp_path)
    server.start()
    out, outages = tmp_path / "run", Outages(server)
    try:
        exp = experiment("toy", tracking__uri=server.uri, tracking__wait_for_server_s=2.0, store__enabled=False,
                         train__max_epochs=20, train__patience=20, search__decision="mean",
                         evaluation__episodes=20)
        summary = run_search(exp, RunOptions(output=str(out), cache=str(cache_dir)), callbacks=[outages])
        console = capsys.readouterr().out
        assert summary is not None and summary["trials"] >= 6
        counts = summary["mlflow"]["unlogged_counts"]
        assert counts["model"] == 1 and counts["runs"] >= summary["trials"] - 5 + 1  # the later trials, the parent
        assert 0 < counts["new_runs"] <= summary["trials"] - 5 and counts["metrics"] > 0
        tail = console.strip().splitlines()[-1]
        assert tail.startswith(f"mlflow: {server.uri} did not take {counts['runs']} runs") and "model" in tail
        assert tail.endswith(f"python -m mil_tune.sync {out}")
        # the 2nd and 3rd ended while the server was away, and were resent once it was back
        assert all(outages.seen_at_fifth.get(t) == "FINISHED" for t in outages.completed[:5]), outages.seen_at_fifth

        start = time.time()  # the server is still away: one line, exit 2, within seconds, nothing written
        before = (out / "summary.json").read_bytes()
        assert sync([str(out)]) == 2 and time.time() - start < 15
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "no MLflow server answers" in err, err
        assert (out / "summary.json").read_bytes() == before

        server.start()
        _sync_logs_the_rest_once(out, summary, counts, MlflowClient(server.uri), capsys)
    finally:
        server.close()
    _sync_to_another_store(out, summary, tmp_path / "other.db", capsys)
    _sync_a_moved_folder(out, tmp_path, capsys)


def _sync_a_moved_folder(out: Path, tmp_path: Path, capsys) -> None:
    """A run folder moved elsewhere logs its model from its own checkpoints (the records name the old
    folder's); with its tune/ deleted, sync logs the rest, says the checkpoint is gone and closes the parent,
    where it ended in a FileNotFoundError traceback and left the parent RUNNING."""
    import shutil

    moved = tmp_path / "moved"
    out.rename(moved)
    for store, gone in ((tmp_path / "third.db", False), (tmp_path / "fourth.db", True)):
        if gone:
            shutil.rmtree(moved / "tune")
        assert sync([str(moved), "--tracking-uri", f"sqlite:///{store}"]) == 0
        logged = capsys.readouterr().out
        assert ("is gone: no model logged" in logged) == gone and ("the chosen policy's model" in logged) != gone
        client = MlflowClient(f"sqlite:///{store}")
        runs = client.search_runs([e.experiment_id for e in client.search_experiments()], "")
        assert runs and {r.info.status for r in runs} == {"FINISHED"}


def _sync_logs_the_rest_once(out: Path, summary: dict, counts: dict, client: MlflowClient, capsys) -> None:
    """The server is back: sync logs every run, metric, file and the model it lacked, and a second sync nothing."""
    assert sync([str(out)]) == 0
    logged = capsys.readouterr().out
    assert f"{counts['new_runs']} runs created" in logged and "the chosen policy's model" in logged, logged
    children = _children(client, summary)
    want = sorted(t["trial_id"] for t in summary["trial_table"])
    assert sorted(r.data.tags["trial_id"] for r in children) == want
    records = {t["trial_id"]: t for t in map(json.loads, (out / "trials.jsonl").read_text().splitlines())}
    for r in children:
        assert r.info.status == "FINISHED" and r.data.tags["mlflow.source.name"] and r.data.params["repeat"] == "0"
        assert len(client.get_metric_history(r.info.run_id, "train_loss")) == records[r.data.tags["trial_id"]][
            "epochs"]
    parent = client.get_run(summary["mlflow"]["parent_run_id"])
    assert parent.info.status == "FINISHED" and parent.data.params["final_mask"] == "".join(
        str(b) for b in summary["mask"].values())
    assert len(client.get_metric_history(parent.info.run_id, "step_val_loss")) == len(summary["mask_history"])
    assert {"export/obs_keys.yaml", "export/robomimic.json", "export/lerobot.json"} <= {
        a.path for a in client.list_artifacts(parent.info.run_id, "export")}
    synced = json.loads((out / "summary.json").read_text())
    assert "unlogged" not in synced["mlflow"] and "unlogged_counts" not in synced["mlflow"]
    assert str(client.get_logged_model(synced["mlflow"]["model_id"]).status) == "READY"

    histories = _histories(client, children)
    assert sync([str(out)]) == 0  # again: nothing new
    assert capsys.readouterr().out.startswith("mlflow: nothing to log")
    again = _children(client, summary)
    assert len(again) == len(children) and _histories(client, again) == histories
    assert len(client.search_logged_models([summary["mlflow"]["experiment_id"]])) == 1


def _sync_to_another_store(out: Path, summary: dict, db: Path, capsys) -> None:
    """A store that never saw the search: sync rebuilds its parent there, then everything under it, once."""
    uri, summary_mlflow = f"sqlite:///{db}", json.loads((out / "summary.json").read_text())["mlflow"]
    assert sync([str(out), "--tracking-uri", uri]) == 0
    logged = capsys.readouterr().out
    assert f"{summary['trials'] + 1} runs created" in logged and "the chosen policy's model" in logged, logged
    client = MlflowClient(uri)
    [parent] = client.search_runs([e.experiment_id for e in client.search_experiments()],
                                  "tags.`mil_tune.source_run_id` != ''")
    assert parent.data.tags["mil_tune.source_run_id"] == summary["mlflow"]["parent_run_id"]
    assert parent.info.status == "FINISHED" and parent.data.params["final_mask"] == "".join(
        str(b) for b in summary["mask"].values())
    children = client.search_runs([parent.info.experiment_id], f"tags.mlflow.parentRunId = '{parent.info.run_id}'")
    assert sorted(r.data.tags["trial_id"] for r in children) == sorted(t["trial_id"] for t in summary["trial_table"])
    assert (db.parent / "mlartifacts").is_dir()  # the files beside the store, not in the working directory
    assert json.loads((out / "summary.json").read_text())["mlflow"] == summary_mlflow  # still the search's own
    assert sync([str(out), "--tracking-uri", uri]) == 0  # again: the rebuilt parent is found, nothing is new
    assert capsys.readouterr().out.startswith("mlflow: nothing to log")
    assert len(client.search_runs([parent.info.experiment_id], "")) == len(children) + 1


SYNC_BAD = [("missing", "is not a directory"), ("empty", "holds no run.json"), ("corrupt", "is not valid JSON"),
            ("no_mlflow", "records no MLflow run"), ("running", "is running (or was killed"),
            ("uri_not_text", "its 'mlflow' entry's ids are not strings"),
            ("store_gone", "mlflow.db does not exist"),  # interrupted: no summary to rebuild a new store from
            ("store_damaged", "mlflow.db is not a SQLite database"),
            ("summary_damaged", "summary.json has no 'task': it is not a whole mil_tune search summary")]


@pytest.mark.parametrize("case, message", SYNC_BAD, ids=[b[0] for b in SYNC_BAD])
def test_sync_of_a_bad_run_dir_is_one_line_exit_2(case, message, tmp_path, capsys):
    run = tmp_path / "run"
    ids = {"tracking_uri": "http://127.0.0.1:1", "experiment_id": "1", "parent_run_id": "p"}
    own = {**ids, "tracking_uri": f"sqlite:///{run / 'mlflow.db'}"}
    states = {"corrupt": "{", "no_mlflow": json.dumps({"status": "finished"}),
              "running": json.dumps({"status": "running", "mlflow": ids}),
              "uri_not_text": json.dumps({"status": "interrupted", "mlflow": {**ids, "tracking_uri": 5}}),
              "store_gone": json.dumps({"status": "interrupted", "mlflow": own}),
              "store_damaged": json.dumps({"status": "interrupted", "mlflow": own}),
              "summary_damaged": json.dumps({"status": "finished", "mlflow": own})}
    if case != "missing":
        run.mkdir()
    if case in states:
        (run / "run.json").write_text(states[case])
    if case == "store_damaged":
        (run / "mlflow.db").write_bytes(bytes(range(256)) * 16)
    if case == "summary_damaged":  # read before any store is opened or made
        (run / "summary.json").write_text(json.dumps({"mask": {"a": 1}, "modalities": ["a"]}))
    before = sorted(p.name for p in run.iterdir()) if run.exists() else []
    assert sync([str(run)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("mil_tune: error: ") and message in err, err
    if run.exists():  # nothing written
        assert sorted(p.name for p in run.iterdir()) == before
