"""Open a search in MLflow's UI: a lean MLflow server on 127.0.0.1 over the run's store, and the link.

    python -m mil_tune.ui runs/bookshelf-coord_descent-seed0      # or: make ui RUN=runs/...
    python -m mil_tune.ui                                          # the newest run under runs/

MLflow 3's UI opens an experiment in its GenAI view unless the URL asks for the Model training view
(`workflowType=machine_learning`); the links printed ask for it. The server is started lean (one worker,
no job execution): about 5 s and 0.5 GB, against 20+ s and ~3 GB for a plain `mlflow ui`. Ctrl-C stops it.
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

from mil_tune.checks import check_sqlite_store, default_tracking_uri
from mil_tune.errors import ConfigError, MilTuneError
from mil_tune.reaper import start_group_watchdog
from mil_tune.report import read_json

# A search's files; a campaign's (compare.json: a comparison's before campaign.json).
STATE_FILES = ("run.json", "summary.json", "campaign.json", "compare.json")


def find_run(path: str | None) -> Path:
    """The run directory to show: `path`, or the newest one under runs/."""
    if path:
        run = Path(path).resolve()
        if not any((run / f).exists() for f in STATE_FILES):
            raise ConfigError(f"{run} is not a mil_tune run directory (no run.json, summary.json or campaign.json)")
        return run
    runs = [p.parent for f in ("run.json", "campaign.json", "compare.json") for p in Path("runs").glob(f"*/{f}")]
    if not runs:
        from mil_tune.cli import invoked_as

        command = invoked_as() or "python -m mil_tune.ui"
        raise ConfigError(f"no run directory under runs/; pass one: {command} RUN_DIR")
    return max(runs, key=lambda p: p.stat().st_mtime).resolve()


def tracking_of(run: Path) -> dict[str, str]:
    """The run's MLflow store, experiment and parent run; a damaged state file is one line, as is a
    comparison whose store is gone (nothing is created in its place)."""
    for name in STATE_FILES:
        f = run / name
        if f.exists():
            state = read_json(f, "a mil_tune run's state")
            if "mlflow" in state:
                info = state["mlflow"]
                if not isinstance(info, dict) or not isinstance(info.get("tracking_uri"), str):
                    raise ConfigError(f"{f}: its 'mlflow' entry names no tracking_uri")
                info = {**info, "tracking_uri": _store_of(run, info["tracking_uri"])}
                check_sqlite_store(info["tracking_uri"], str(run))
                return info
            if "parent_run_id" in state:  # a comparison
                return _campaign_tracking(run, str(state["parent_run_id"]))
    raise ConfigError(f"{run} records no MLflow run")


def _store_of(run: Path, recorded: str) -> str:
    """The store `--resume` would use: a search whose experiment names no tracking.uri keeps its SQLite store
    beside itself, so a copied or moved folder is served from its own mlflow.db, not from the original's."""
    from mil_tune.config import read_yaml

    experiment = run / "experiment.yaml"
    if not recorded.startswith("sqlite:///") or not experiment.is_file():
        return recorded
    tracking = read_yaml(experiment).get("tracking")
    if isinstance(tracking, dict) and tracking.get("uri"):
        return recorded
    return default_tracking_uri(run)


def _campaign_tracking(run: Path, parent: str) -> dict[str, str]:
    from mlflow.exceptions import MlflowException
    from mlflow.tracking import MlflowClient

    uri = default_tracking_uri(run)
    check_sqlite_store(uri, str(run))
    try:
        info = MlflowClient(uri).get_run(parent).info
    except MlflowException as e:
        raise ConfigError(f"{run}: its MLflow store has no run {parent!r} ({e.error_code})") from None
    return {"tracking_uri": uri, "experiment_id": info.experiment_id, "parent_run_id": parent}


def moved_files_note(run: Path, info: dict[str, str]) -> str | None:
    """A copied or moved folder's runs keep the artifact location MLflow recorded for them, so its UI reads
    their files (plots, the model) from the original folder: said in a line (the store is left as it is)."""
    from urllib.parse import unquote, urlparse

    from mlflow.exceptions import MlflowException
    from mlflow.tracking import MlflowClient

    try:
        uri = MlflowClient(info["tracking_uri"]).get_run(info["parent_run_id"]).info.artifact_uri or ""
    except MlflowException:
        return None  # a store without the run is said by the server's own page
    parsed = urlparse(uri)
    if parsed.scheme not in ("", "file"):
        return None  # an artifact server or bucket: the same wherever the folder is
    where = Path(unquote(parsed.path))
    if where.resolve().is_relative_to(run):
        return None
    original = next((p for p in where.parents if p.name == "mlartifacts"), where).parent
    gone = "" if where.exists() else ", which is gone: the runs show without them"
    return (f"note: {run} was copied or moved from {original}; its runs' files (plots, the model) are read "
            f"from there{gone}")


def free_port(preferred: int) -> int:
    for port in (preferred, 0):
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return s.getsockname()[1]
    raise MilTuneError("no free port on 127.0.0.1")


def links(base: str, info: dict[str, str]) -> tuple[str, str]:
    """The runs table of the experiment and the search's parent run, in the Model training view."""
    exp, run = info["experiment_id"], info["parent_run_id"]
    return (f"{base}/#/experiments/{exp}?workflowType=machine_learning",
            f"{base}/#/experiments/{exp}/runs/{run}?workflowType=machine_learning")


def start_server(store: str, port: int) -> subprocess.Popen:
    env = {**os.environ, "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"}
    cmd = [sys.executable, "-m", "mlflow", "server", "--backend-store-uri", store, "--host", "127.0.0.1",
           "--port", str(port), "--workers", "1"]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)


def wait_healthy(base: str, proc: subprocess.Popen, timeout_s: float = 90) -> None:
    deadline = time.time() + timeout_s
    while time.time() < deadline:
        if proc.poll() is not None:
            err = (proc.stderr.read() if proc.stderr else "").strip().splitlines()
            raise MilTuneError(f"the MLflow server exited: {err[-1] if err else 'no message'}")
        try:
            with urllib.request.urlopen(f"{base}/health", timeout=2) as r:
                if r.status == 200:
                    return
        except OSError:
            time.sleep(0.3)
    raise MilTuneError(f"the MLflow server did not answer on {base} within {timeout_s:.0f} s")


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def port_number(text: str) -> int:
    """--port: a TCP port, 0-65535 (0: any free one)."""
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a port number") from None
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"{port} is not a port (0-65535; 0: any free one)")
    return port


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt  # SIGTERM too stops the server on the way out


def main(argv: list[str] | None = None) -> int:
    from mil_tune.cli import Parser, a_value, guarded

    # a closed terminal (SIGHUP) and SIGTERM stop the server as Ctrl-C does; SIGINT is set too, since Python
    # leaves it ignored where the ui was started with it ignored (a script's `&`: Ctrl-C then hung for good)
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, _interrupt)
    p = Parser(prog="python -m mil_tune.ui", description=(__doc__ or "").splitlines()[0])
    p.add_argument("run", nargs="?", type=a_value,
                   help="a run (or comparison) directory; default: the newest under runs/")
    p.add_argument("--port", type=port_number, default=5000, help="preferred port on 127.0.0.1 (default 5000)")
    args = p.parse_args(argv)
    return guarded(lambda: serve(args.run, args.port), on_interrupt="", interrupt_code=0)


def serve(run_dir: str | None, preferred_port: int) -> int:
    """Serve the run's MLflow store until Ctrl-C (or print where it is, for a remote server)."""
    run = find_run(run_dir)
    info = tracking_of(run)
    if not info["tracking_uri"].startswith("sqlite:"):
        from mil_tune.checks import check_tracking

        check_tracking(info["tracking_uri"])  # a server that does not answer is said, not linked to
        table, parent = links(info["tracking_uri"].rstrip("/"), info)
        print(f"this search logged to {info['tracking_uri']}; open:\n  {parent}\n  {table}", flush=True)
        return 0
    port = free_port(preferred_port)
    base = f"http://127.0.0.1:{port}"
    proc = start_server(info["tracking_uri"], port)
    start_group_watchdog(proc.pid)  # the server is a session of its own: a kill -9 of this process ends it too
    try:
        # Read while the server starts, and before the link: once the link is out, the ui only waits. A Ctrl-C
        # that lands in an import (MLflow's take seconds) exits 130 whatever is caught: Python 3.11 marks a
        # KeyboardInterrupt raised inside exec() of a string (dataclasses, namedtuples) unhandled for good.
        note = moved_files_note(run, info)
        wait_healthy(base, proc)
        table, parent = links(base, info)
        print(f"MLflow UI for {run} (Ctrl-C stops it)\n  search: {parent}\n  trials: {table}", flush=True)
        if note is not None:
            print(note, flush=True)
        while proc.poll() is None:
            time.sleep(0.5)
        raise MilTuneError("the MLflow server stopped")
    finally:
        stop(proc)


if __name__ == "__main__":
    from mil_tune.cli import exit_with

    exit_with(main())
