"""Reliability: every bad input is one line and exit 2 with nothing written; a killed driver leaves no
process and no RUNNING run behind; a local search listens on loopback only; nothing unpickles a file."""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
import yaml

from mil_tune.run import main
from tests.helpers import demos, truncated_database, write_config

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}


def _own_data(tmp_path: Path, case: str) -> Path:
    """An own-data experiment with one thing wrong."""
    train, val = demos(4, image=True), demos(2, image=True)
    mods, kinds = {"p": ["eef_pos"], "cam": ["side_image"]}, {}
    if case == "float_rgb":
        for d in train + val:
            d.obs["side_image"] = d.obs["side_image"].astype(np.float64)
        kinds = {"side_image": "rgb"}
    elif case == "no_encoder":  # 5 channels: no conv layout, so no trial could train it
        for d in train + val:
            d.obs["side_image"] = np.zeros((6, 16, 16, 5), np.uint8)
        kinds = {"side_image": "rgb"}
    elif case == "overflow":
        train[1].obs["eef_pos"][2, 0] = 3e38
    extra = {}
    if case == "wide":  # 17 modalities: an exhaustive search would train 131,072 masks
        for d in train + val:
            d.obs.update({f"k{i}": d.obs["eef_pos"].copy() for i in range(17)})
        mods, extra = {f"m{i}": [f"k{i}"] for i in range(17)}, {"search": {"searcher": "exhaustive"}}
    path = write_config(tmp_path / "data", train=train, val=val, modalities=mods, kinds=kinds, **extra)
    if case == "nan_test":  # found before the search trains, not after it
        from mil_tune.data import write_split

        test = demos(2, image=True, seed=3)
        test[1].obs["eef_pos"][1, 2] = np.nan
        write_split(path.parent / "demos" / "test.hdf5", test)
        cfg = yaml.safe_load(path.read_text())
        path.write_text(yaml.safe_dump({**cfg, "data": {**cfg["data"], "test": "demos/test.hdf5"}}, sort_keys=False))
    return path


ALIASES = {"yaml_cycle": "a: &a [*a]\n",
           "yaml_laughs": "l0: &a0 [x]\n" + "".join(f"l{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 10)}]\n"
                                                    for i in range(1, 10))}


BAD = [  # (argv or a data case, what the one line says)
    (["--task", "toy", "--max-concurrent", "-3"], "resources.max_concurrent: Input should be greater than 0"),
    (["--task", "toy", "--max-concurrent", "0"], "resources.max_concurrent: Input should be greater than 0"),
    (["--task", "toy", "--seed", "-1"], "seed: Input should be greater than or equal to 0"),
    (["--task", "toy", "--eps", "-1"], "search.eps: Input should be greater than or equal to 0"),
    (["--task", "toy", "--max-epochs", "0"], "train.max_epochs: Input should be greater than 0"),
    (["--task", "toy", "--max-epochs", "-1"], "train.max_epochs: Input should be greater than 0"),
    (["--task", "toy", "--gpus-per-trial", "-1"], "resources.gpus_per_trial: Input should be greater than or equal"),
    (["--task", "toy", "--set", "resources.cpus_per_trial=64"], "resources.cpus_per_trial 64: Ray sees"),
    (["--task", "toy", "--tracking-uri", "garbage"], "tracking.uri 'garbage': use sqlite:///"),
    (["--task", "toy", "--tracking-uri", "foo://bar/baz"], "tracking.uri 'foo://bar/baz': use sqlite:///"),
    (["--task", "toy", "--tracking-uri", "http://127.0.0.1:1"], "no MLflow server answers"),
    (["--task", "toy", "--tracking-uri", "sqlite:////nonexistent/dir/x.db"], "the folder /nonexistent/dir does not"),
    (["--task", "toy", "--tracking-uri", "sqlite:////proc/x.db"], "tracking.uri's folder /proc: /proc is not writable"),
    (["--task", "toy", "--tracking-uri", "sqlite:///"], "tracking.uri 'sqlite:///': name a database file"),
    (["--task", "toy", "--tracking-uri", "sqlite:///:memory:"], "name a database file, sqlite:///<path>.db"),
    ("db_folder", "mlflow.db is a folder, not a database file"),
    ("damaged_db", "mlflow.db is not a SQLite database (damaged?)"),
    ("truncated_db", "mlflow.db is damaged (database disk image is malformed)"),  # its header is intact
    ("long_output", "argument --output: the name aaaaaaaaaaaaaaaaaaaaaaaa...aaaaaaaa (300 bytes) is longer than"),
    ("long_data", "x.yaml: data.train: the name aaaaaaaaaaaaaaaaaaaaaaaa...aaa.hdf5 (305 bytes) is longer than"),
    (["--task", "toy", "--set", "store.path=/tmp/" + "b" * 256], "store.path: the name bbbbbbbbbbbbbbbbbbbbbbbb"),
    (["--task", "toy", "--tracking-uri", "http://127.0.0.1:abc"], "not a URL (Port could not be cast"),
    (["--task", "toy", "--tracking-uri", "http://[::1"], "not a URL (Invalid IPv6 URL)"),
    (["--task", "toy", "--address", "127.0.0.1:99999"], "port 99999 is not 1-65535"),
    (["--task", "toy", "--address", "a" * 300 + ":6379"], "is not a host name (too long)"),
    (["--task", "toy", "--address", "not-an-address"], "is not HOST:PORT"),
    (["--task", "toy", "--address", "127.0.0.1:1"], "Connection refused; is a Ray head running there?"),
    (["--task", "toy", "--address", "no-such-host.invalid:6379"], "cannot resolve no-such-host.invalid"),
    (["--task", "toy", "--seed", "4294967296"], "seed: Input should be less than 4294967296"),
    (["--task", "toy", "--experiment", "  "], "tracking.experiment is blank"),
    (["--task", "toy", "--experiment", ""], "tracking.experiment is blank"),  # fell back to mil_tune-toy
    ("float_rgb", "declared rgb but holds float64, not uint8"),
    ("nan_test", "test split: "),
    ("yaml_cycle", "a YAML alias refers to the value that contains it"),
    ("yaml_laughs", "expands to more than 100000 values through YAML aliases"),
    ("cache_file", "--cache "),
    ("no_encoder", "modality 'cam': obs key 'side_image' (rgb): the conv encoder takes HxW or HxWxC"),
    ("overflow", "has values up to 3e+38"),
    ("binary", "is not a text (UTF-8) YAML file"),
    ("output_file", "is a file, not a directory"),
    ("output_under_file", "cannot be created"),
    ("store_file", "store.path"),
    # the default store, `policies` in the cache: every policy trained was thrown away, or the test failed
    # a sqlite:/// URI reads '?' as its query and '%' as an escape: the store went to another file
    ("output_query", "--output: the path of its MLflow store {out}?x=1/mlflow.db has a '?' or '%'"),
    ("output_escape", "--output: the path of its MLflow store {out}%41/mlflow.db has a '?' or '%'"),
    ("output_sqlite_long", "--output: the path of its MLflow store is "),  # MLflow retried 100 s, then a traceback
    ("default_store_file", "the training store (store.path's default) {cache}/policies is a file"),
    ("default_store_tests_file", "the training store (store.path's default) {cache}/policies/tests is a file"),
    (["--task", "toy", "--set", "resources.storage=/proc/mil_tune"], "resources.storage /proc/mil_tune: /proc is not"),
    (["--task", "toy", "--set", "store.path=foo://x"], "store.path foo://x: Unrecognized filesystem type in URI"),
    ("wide", "the exhaustive searcher would train every one of the 131,072 masks of 17 modalities"),
    (["--task", "toy", "--searcher", "fixed", "--mask", "proprio=1,proprio=0,goal=1,goal_copy=1,distractor=1"],
     "mask names modality 'proprio' twice"),
    (["--task", "toy", "--set", "name=../../evil"], "name '../../evil': a name is ASCII letters, digits"),
    # MLflow refused them after the run folder was written: a traceback, then a folder only --resume opened
    (["--task", "toy", "--set", "name=" + "a" * 600], "name: 'aaaa" + "a" * 36 + "'... has 600 characters; at most"),
    (["--task", "toy", "--experiment", "e" * 600], "tracking.experiment has 600 characters; MLflow takes at most 500"),
    (["--task", "toy", "--searcher", "random", "--num-samples", "17"],
     "search.num_samples 17: 4 modalities have only 16 distinct masks"),
    (["--task", "toy", "--searcher", "exhaustive", "--num-samples", "1000"],  # ran, the flag unread
     "--num-samples is the budget of the random and optuna searchers; exhaustive does not read it"),
]


@pytest.mark.parametrize("case, message", BAD, ids=[str(b[0]) for b in BAD])
def test_bad_input_is_one_line_exit_2_and_writes_nothing(case, message, tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["--output", str(out), "--cache", str(tmp_path / "cache")]
    if isinstance(case, list):
        argv = case + argv
    elif case == "binary":
        (tmp_path / "x.yaml").write_bytes(bytes(range(256)) * 4)
        argv = ["--config", str(tmp_path / "x.yaml"), *argv]
    elif case in ALIASES:
        (tmp_path / "x.yaml").write_text(ALIASES[case])
        argv = ["--config", str(tmp_path / "x.yaml"), *argv]
    elif case == "cache_file":
        (tmp_path / "f").write_text("a file")
        argv = ["--task", "toy", "--output", str(out), "--cache", str(tmp_path / "f")]
    elif case in ("output_file", "output_under_file"):
        (tmp_path / "f").write_text("a file")
        out = tmp_path / "f" if case == "output_file" else tmp_path / "f" / "run"
        argv = ["--task", "toy", "--output", str(out), "--cache", str(tmp_path / "cache")]
    elif case in ("output_query", "output_escape", "output_sqlite_long"):
        out = {"output_query": Path(f"{out}?x=1"), "output_escape": Path(f"{out}%41"),
               "output_sqlite_long": out.joinpath(*["d" * 200] * 3)}[case]
        argv = ["--task", "toy", "--output", str(out), "--cache", str(tmp_path / "cache")]
    elif case == "long_output":
        out = tmp_path / ("a" * 300)
        argv = ["--task", "toy", "--output", str(out), "--cache", str(tmp_path / "cache")]
    elif case == "long_data":
        (tmp_path / "x.yaml").write_text(f"data: {{train: {'a' * 300}.hdf5, val: v.hdf5}}\nmodalities: {{a: [x]}}\n")
        argv = ["--config", str(tmp_path / "x.yaml"), *argv]
    elif case in ("damaged_db", "db_folder", "truncated_db"):
        if case == "db_folder":
            (tmp_path / "mlflow.db").mkdir()
        elif case == "truncated_db":
            truncated_database(tmp_path / "mlflow.db")
        else:
            (tmp_path / "mlflow.db").write_bytes(b"\x00not sqlite" * 300)
        argv = ["--task", "toy", "--tracking-uri", f"sqlite:///{tmp_path / 'mlflow.db'}", *argv]
    elif case.startswith("default_store"):
        blocked = tmp_path / "cache" / "policies" / ("tests" if case.endswith("tests_file") else "")
        blocked.parent.mkdir(parents=True)
        blocked.write_text("a file")
        argv = ["--task", "toy", *argv]
    elif case == "store_file":
        (tmp_path / "f").write_text("a file")
        argv = ["--task", "toy", "--set", f"store.path={tmp_path / 'f'}", *argv]
    else:
        argv = ["--config", str(_own_data(tmp_path, case)), *argv]
    start = time.time()
    try:
        code = main(argv)
    except SystemExit as e:  # a flag's own check, argparse's: one line and exit 2 too
        code = e.code
    err = capsys.readouterr().err.strip()
    message = message.replace("{cache}", str(tmp_path / "cache")).replace("{out}", str(tmp_path / "out"))
    assert code == 2 and len(err.splitlines()) == 1 and message in err, err
    assert time.time() - start < 30
    if case == "long_output":  # a name the file system refuses: no call on it answers, so look at its folder
        assert not any(tmp_path.iterdir()), "nothing is written for bad input"
    elif case != "output_file":
        assert not out.exists(), "nothing is written for bad input"


@contextlib.contextmanager
def _web_server(site: Path) -> Iterator[str]:
    """A plain HTTP server on loopback serving the files of `site`: HOST:PORT."""
    import functools
    import http.server
    import threading

    class Quiet(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *args):  # the server's own lines would mix with the CLI's stderr
            pass

    site.mkdir(exist_ok=True)
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(Quiet, directory=str(site)))
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        yield f"127.0.0.1:{server.server_port}"
    finally:
        server.shutdown()


@pytest.mark.parametrize("flag, scheme, message", [
    # it answers /health (a file of that name), so only MLflow's REST API tells it apart
    ("--tracking-uri", "http://", "is it an MLflow tracking server?"),
    # it answers the connection, so only the protocol tells it from Ray's GCS (gRPC)
    ("--address", "", "something answers there, but not gRPC, so not a Ray head")])
def test_a_web_server_is_refused_as_a_tracking_server_or_a_ray_head(flag, scheme, message, tmp_path, capsys):
    (tmp_path / "site").mkdir()
    (tmp_path / "site" / "health").write_text("OK")
    with _web_server(tmp_path / "site") as address:
        code = main(["--task", "toy", flag, scheme + address, "--output", str(tmp_path / "out"), "--cache",
                     str(tmp_path / "cache")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and message in err[0], err
    assert not (tmp_path / "out").exists()


def test_missing_gpu_is_refused_before_any_trial(ray_session, tmp_path, capsys):
    start = time.time()
    assert main(["--task", "toy", "--gpus-per-trial", "1", "--output", str(tmp_path / "out"), "--cache",
                 str(tmp_path / "cache")]) == 2
    err = capsys.readouterr().err.strip()
    assert "resources.gpus_per_trial 1: Ray sees 0 GPUs" in err and len(err.splitlines()) == 1
    assert time.time() - start < 30 and not (tmp_path / "out").exists()


def test_a_port_that_is_not_a_ray_head_fails_within_30s(tmp_path):
    """A listening socket that does not speak Ray's protocol: Ray's own retries, shortened, end in seconds."""
    import socket

    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen()
    port = server.getsockname()[1]
    try:
        start = time.time()
        out = subprocess.run([sys.executable, "-m", "mil_tune.run", "--task", "toy", "--address", f"127.0.0.1:{port}",
                              "--output", str(tmp_path / "out"), "--cache", str(tmp_path / "cache")],
                             capture_output=True, text=True, timeout=120, env=ENV, cwd=ROOT)
    finally:
        server.close()
    assert out.returncode == 2, out.stderr[-2000:]
    assert out.stderr.strip().splitlines()[-1].startswith(f"mil_tune: error: resources.address 127.0.0.1:{port}")
    assert len(out.stderr.strip().splitlines()) == 1 and time.time() - start < 60


def test_a_checkpoint_that_would_run_code_is_refused(tmp_path):
    import pickle

    import torch

    from mil_tune.policy.checkpoint import load_policy

    marker = tmp_path / "pwned"

    class Payload:
        def __reduce__(self):
            return (Path.write_text, (marker, "ran"))

    torch.save({"spec": Payload(), "state_dict": {}}, tmp_path / "policy.pt")
    with pytest.raises(pickle.UnpicklingError):
        load_policy(tmp_path)
    assert not marker.exists()


def _cli(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "mil_tune.run", *args], cwd=ROOT, env=ENV, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)


def test_ctrl_c_while_a_finished_search_exits_is_quiet(tmp_path, cache_dir):
    """Once the summary is printed the search is recorded; a Ctrl-C in the seconds Ray then takes to shut
    down printed a traceback from Ray's exit hook (and could end the driver by SIGSEGV)."""
    proc = _cli("--task", "toy", "--output", str(tmp_path / "r"), "--cache", str(cache_dir), "--no-store",
                "--max-epochs", "5", "--test-episodes", "5", "--decision", "mean", "--set", "search.max_passes=1")
    assert proc.stdout is not None
    for line in proc.stdout:
        if line.startswith("summary:"):
            with contextlib.suppress(ProcessLookupError):  # done already: as good, if rarer
                os.killpg(proc.pid, signal.SIGINT)
            break
    _, err = proc.communicate(timeout=120)
    # 130 where the signal came in the moment between the summary and the exit (an "interrupted" line); a
    # shell's 130 too where it landed in an exec() of a string, which Python 3.11 ends as killed by SIGINT
    assert proc.returncode in (0, 130, -signal.SIGINT) and "Traceback" not in err, err[-2000:]
    assert json.loads((tmp_path / "r" / "run.json").read_text())["status"] == "finished"


def _listeners(pids: set[int]) -> list[str]:
    """host:port of every listening TCP socket of `pids` (from /proc: no psutil here)."""
    inodes: dict[str, int] = {}
    for pid in pids:
        try:
            for fd in Path(f"/proc/{pid}/fd").iterdir():
                m = re.match(r"socket:\[(\d+)\]", os.readlink(fd))
                if m:
                    inodes[m.group(1)] = pid
        except OSError:
            continue
    out = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            f = line.split()
            if f[3] == "0A" and f[9] in inodes:  # state LISTEN
                out.append(f"{_addr(f[1])} (pid {inodes[f[9]]})")
    return out


def _addr(hexaddr: str) -> str:
    host, port = hexaddr.split(":")
    raw = bytes.fromhex(host)
    if len(raw) == 4:
        ip = ".".join(str(b) for b in raw[::-1])
    else:  # IPv6: four little-endian 32-bit words
        words = [raw[i:i + 4][::-1] for i in range(0, 16, 4)]
        ip = ":".join(b"".join(words)[i:i + 2].hex() for i in range(0, 16, 2))
    return f"{ip}:{int(port, 16)}"


LOOPBACK = ("127.", "0000:0000:0000:0000:0000:ffff:7f00:", "0000:0000:0000:0000:0000:0000:0000:0001")


def _wait_until(done: Callable[[], bool], proc: subprocess.Popen, timeout: float = 240) -> None:
    """Poll `done` while the search runs; fail if it ends first or makes no progress within `timeout`."""
    deadline = time.time() + timeout
    while time.time() < deadline:
        if done():
            return
        if proc.poll() is not None:
            pytest.fail(f"the search ended early: {proc.stderr.read()[-2000:]}")
        time.sleep(0.3)
    proc.kill()
    pytest.fail("the search made no progress")


def _wait_for_steps(state: Path, proc: subprocess.Popen, n: int) -> None:
    _wait_until(lambda: state.exists() and len(json.loads(state.read_text())["mask_history"]) >= n, proc)


def _wait_for_trials(out: Path, proc: subprocess.Popen, n: int, timeout: float = 240) -> None:
    f = out / "trials.jsonl"
    _wait_until(lambda: f.exists() and len(f.read_text().splitlines()) >= n, proc, timeout)


def _trials(out: Path) -> list[dict]:
    from mil_tune.pipeline.rundir import RunDir

    return RunDir(out, resume=True).trials()  # what a resumed search reads


def _interrupt(out: Path, cache_dir: Path) -> list[dict]:
    """A toy search stopped by Ctrl-C after its first decision; the trials it recorded."""
    from mlflow.tracking import MlflowClient

    proc = _cli("--task", "toy", "--output", str(out), "--cache", str(cache_dir), "--max-concurrent", "2",
                "--no-store", "--set", "train.max_epochs=60", "--set", "train.patience=60",
                "--decision", "mean", "--set", "search.rule=cyclic", "--set", "search.max_passes=1",
                "--test-episodes", "20")
    # One seed per mask and one cyclic pass (the oracle in 5 trainings of 60 epochs): after the first
    # decision, three steps of one training each remain, one for each later attempt. test_run resumes
    # decisions in process.
    _wait_for_steps(out / "search_state.json", proc, 1)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130 or "interrupted" in err, err[-2000:]
    assert json.loads((out / "run.json").read_text())["status"] == "interrupted"
    info = json.loads((out / "run.json").read_text())["mlflow"]
    runs = MlflowClient(info["tracking_uri"]).search_runs([info["experiment_id"]])
    assert runs and all(r.info.status != "RUNNING" for r in runs)
    return _trials(out)


def _terminate(out: Path, after_trials: int) -> None:
    """Resume the search, and SIGTERM its process group (as `timeout` and Slurm do: Ray's processes get it
    too) once it has recorded another trial: it ends at once, as after Ctrl-C, with exit 143."""
    from mlflow.tracking import MlflowClient

    from mil_tune.reaper import processes_using, ray_dir

    proc = _cli("--resume", "--output", str(out))
    _wait_for_trials(out, proc, after_trials + 1)
    os.killpg(proc.pid, signal.SIGTERM)
    _, err = proc.communicate(timeout=30)  # not Ray's minute of waiting for its GCS
    state = json.loads((out / "run.json").read_text())
    # The signal reaches Ray's processes too, and nothing orders the driver's handler before Ray's own exit of
    # a driver whose raylet died (code 1, silently). Lost, the race leaves the run as a kill does, resumable;
    # the kill -9 and the last resume below check that such a run is closed and goes on.
    assert proc.returncode in (143, 1) and "Traceback" not in err, err[-2000:]
    deadline = time.time() + 20
    while processes_using(ray_dir(out)) and time.time() < deadline:
        time.sleep(0.5)
    assert processes_using(ray_dir(out)) == [], "Ray processes outlived their driver"
    if proc.returncode == 1:
        assert state["status"] in ("running", "interrupted"), state
        return
    assert "interrupted" in err and state["status"] == "interrupted", err[-2000:]
    info = state["mlflow"]
    assert all(r.info.status != "RUNNING" for r in MlflowClient(info["tracking_uri"]).search_runs(
        [info["experiment_id"]]))


def _kill_9(out: Path, after_trials: int) -> None:
    """Resume the search, and kill -9 its driver once it has recorded another trial: its local Ray goes
    with it (the watchdog), and every listener it had was on loopback."""
    from mil_tune.reaper import processes_using, ray_dir

    proc = _cli("--resume", "--output", str(out))
    _wait_for_trials(out, proc, after_trials + 1)
    ray_pids = set(processes_using(ray_dir(out))) | {proc.pid}
    listening = _listeners(ray_pids)
    assert listening and all(a.startswith(LOOPBACK) for a in listening), listening
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    deadline = time.time() + 20
    while processes_using(ray_dir(out)) and time.time() < deadline:
        time.sleep(0.5)
    assert processes_using(ray_dir(out)) == [], "Ray processes outlived their driver"


def test_ctrl_c_sigterm_kill_9_then_resume_keeps_every_finished_trial_and_closes_every_run(tmp_path, cache_dir):
    """Stopped by Ctrl-C, resumed, SIGTERM, resumed, killed -9, resumed again: the search ends at the oracle
    with each (mask, seed) trained once, one trial numbering, one clock over the attempts, no RUNNING run
    left (the parent and any trial the kill left open are ended, KILLED) and no process of its Ray left."""
    from mlflow.tracking import MlflowClient

    from mil_tune.reaper import processes_using, ray_dir

    out = tmp_path / "run"
    interrupted = _interrupt(out, cache_dir)
    decided = json.loads((out / "search_state.json").read_text())["mask_history"]
    _terminate(out, len(interrupted))
    _kill_9(out, len(_trials(out)))
    info = json.loads((out / "run.json").read_text())["mlflow"]
    client = MlflowClient(info["tracking_uri"])
    assert any(r.info.status == "RUNNING" for r in client.search_runs([info["experiment_id"]]))  # the kill's mark
    killed = _trials(out)

    resumed = _cli("--resume", "--output", str(out))
    _, err = resumed.communicate(timeout=400)
    assert resumed.returncode == 0, err[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mask"] == {"proprio": 1, "goal": 1, "goal_copy": 0, "distractor": 0}
    assert summary["mask_history"][:len(decided)] == decided  # finished work was kept, not redone
    trained = [(t["mask"], t["repeat"]) for t in summary["trial_table"]]
    assert trained[:len(killed)] == [(t["mask"], t["repeat"]) for t in killed] and len(set(trained)) == len(trained)
    assert [t["index"] for t in summary["trial_table"]] == list(range(1, len(trained) + 1))  # one numbering
    # the search's clock runs on over the attempts, without the pauses between them; after the kill, from
    # the last trial it recorded
    clock = [t["search_s"] for t in summary["trial_table"]]
    first, later = clock[:len(interrupted)], clock[len(interrupted):]
    assert later and max(first) < min(later) and max(clock[len(killed):]) > max(clock[:len(killed)])
    assert max(clock) <= summary["wall_s"]
    runs = client.search_runs([info["experiment_id"]])
    assert runs and all(r.info.status in ("FINISHED", "KILLED") for r in runs)
    assert len([r for r in runs if r.info.status == "FINISHED" and "mlflow.parentRunId" in r.data.tags]) == \
        summary["trials"]
    assert processes_using(ray_dir(out)) == []
    assert not ray_dir(out).exists()  # its logs go with a success (the failed attempts' were there to read)


@pytest.mark.parametrize("full", ["--output", "--cache"])
def test_a_disk_nearly_full_is_refused_before_anything_starts(full, tmp_path, capsys, monkeypatch):
    """A search started with under 1 MiB free would fail its first trial's checkpoint, and its MLflow store."""
    import shutil
    from types import SimpleNamespace

    from mil_tune.run import main

    out, cache = tmp_path / "out", tmp_path / "cache"
    usage = shutil.disk_usage
    low = {"--output": tmp_path, "--cache": cache}[full]
    cache.mkdir()

    def disk_usage(path):
        return SimpleNamespace(free=100 << 10) if Path(path) == low else usage(path)

    monkeypatch.setattr(shutil, "disk_usage", disk_usage)
    assert main(["--task", "toy", "--output", str(out), "--cache", str(cache)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"mil_tune: error: {full} {out if full == '--output' else cache}: the disk holding {low} has "
                   "100 KiB free; free space there, or choose another folder"]
    assert not out.exists() and list(cache.iterdir()) == []


def test_buffered_tracking_names_what_a_dead_server_did_not_take():
    from mil_tune.tracking import BufferedClient

    c = BufferedClient("http://127.0.0.1:1", retry_every_s=60)
    run = c.create_run("0", run_name="mask-1100-r0").info.run_id
    c.log_batch(run, metrics=[])
    c.set_terminated(run, "FINISHED")
    start = time.time()
    assert c.unlogged() == ["mask-1100-r0"] and not c.healthy()
    assert c.pending() == {"runs": 1, "new_runs": 1, "metrics": 0, "params": 0, "artifacts": 0}
    assert c.flush(timeout_s=1.0) == ["mask-1100-r0"] and time.time() - start < 10


# A real MLflow server stopped mid-search, and the sync that logs what it missed: tests/test_sync.py.


def test_a_tracking_store_another_process_holds_locked_is_one_line(tmp_path, capsys):
    """MLflow waited 30 s on the lock and ended in a 99-line traceback, run.json left "running"."""
    import sqlite3

    from mil_tune.run import main

    db = tmp_path / "shared.db"
    holder = sqlite3.connect(db, isolation_level=None)
    holder.execute("CREATE TABLE t (x INTEGER)")
    holder.execute("BEGIN EXCLUSIVE")  # another process's long write
    try:
        out = tmp_path / "out"
        code = main(["--task", "toy", "--tracking-uri", f"sqlite:///{db}", "--output", str(out),
                     "--cache", str(tmp_path / "cache")])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1 and f"the MLflow store {db} is locked by another process" in err[0], err
        assert not out.exists()
    finally:
        holder.execute("ROLLBACK")
        holder.close()
