"""The `mil-tune` dispatcher (mil_tune.cli): each subcommand reaches its module's main with the arguments after
it, a missing or unknown command is one line, the usage and exit 2; and the GPU default that the spec, the
CLI help, the YAML comments and the README state is the one the trials get."""

from __future__ import annotations

import importlib
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from mil_tune import cli
from mil_tune.config import DEFAULT_GPUS_PER_TRIAL, ResourcesSpec
from mil_tune.pipeline.tuner import trial_resources

ROOT = Path(__file__).resolve().parents[1]
COMMANDS = ["run", "compare", "studies", "ui", "export", "sync"]


def _python(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    """`python ARGS` in a fresh interpreter (a clean sys.modules; signal handlers not the test's)."""
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    return subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=120)


def test_every_cli_is_a_subcommand_in_order():
    assert list(cli.COMMANDS) == COMMANDS
    assert {c: m for c, (m, _) in cli.COMMANDS.items()} == {c: f"mil_tune.{c}" for c in COMMANDS}


@pytest.mark.parametrize("argv, problem", [([], "no command given"),
                                           (["frobnicate", "--x"], "unknown command 'frobnicate'"),
                                           (["--task", "toy"], "unknown command '--task'")])
def test_no_or_unknown_command_is_one_line_and_the_usage(argv, problem, capsys):
    assert cli.main(argv) == 2
    out, err = capsys.readouterr()
    assert out == ""
    first, *rest = err.splitlines()
    assert first == f"mil_tune: error: {problem}; choose one of run, compare, studies, ui, export, sync"
    assert "\n".join(rest) == cli.usage()


def test_help_lists_every_command_on_stdout(capsys):
    assert cli.main(["--help"]) == 0
    out, err = capsys.readouterr()
    assert err == "" and out.splitlines()[0] == "usage: mil-tune {run,compare,studies,ui,export,sync} [ARGS ...]"
    listed = [line.split()[0] for line in out.splitlines() if line.startswith("  ")]
    assert listed == COMMANDS


def test_version_is_the_installed_distributions(capsys):
    from importlib.metadata import version

    import mil_tune

    assert cli.main(["--version"]) == 0
    assert capsys.readouterr().out == f"mil-tune {mil_tune.__version__}\n"
    assert mil_tune.__version__ == version("mil_tune")  # pyproject's version and the package's agree


@pytest.mark.parametrize("command", ["run", "compare", "studies"])
def test_a_subcommand_gets_the_arguments_after_it_and_returns_its_exit_code(command, tmp_path, capsys):
    missing = tmp_path / "absent.yaml"
    argv = [command, *(["fidelity"] if command == "studies" else []), "--config", str(missing)]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("mil_tune: error: ") and str(missing) in err[0]
    assert not any(tmp_path.iterdir())


EMPTY_PATHS = [(c, f, [*(["ordering"] if c == "studies" else []), "--task", "toy", f, ""])
               for c in ("run", "compare", "studies") for f in ("--output", "--cache")] + [
    ("export", "--output", ["RUN", "--output", ""]), ("export", "run_dir", [""]), ("sync", "run_dir", [""]),
    ("sync", "--tracking-uri", ["RUN", "--tracking-uri", ""]), ("ui", "run", [""])]


@pytest.mark.parametrize("command, flag, args", EMPTY_PATHS, ids=[f"{c}-{f}" for c, f, _ in EMPTY_PATHS])
def test_an_empty_path_is_refused_not_read_as_the_default(command, flag, args, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # where the default runs/ (or export's files) would go
    argv = [command, *args]
    with pytest.raises(SystemExit) as e:
        cli.main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and err[0].startswith(f"mil_tune: error: argument {flag}: is empty") and len(err) == 1
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("command", ["export", "sync"])
def test_export_and_sync_are_reached_with_their_run_directory(command, tmp_path, capsys):
    assert cli.main([command, str(tmp_path / "no-such-run")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("mil_tune: error: ") and "no-such-run" in err[0]
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("command", ["run", "compare", "studies", "ui", "export", "sync"])
def test_a_subcommands_help_is_its_own_modules_named_as_typed(command, capsys):
    module = importlib.import_module(f"mil_tune.{command}")
    with pytest.raises(SystemExit) as stop:
        cli.main([command, "--help"])
    assert stop.value.code == 0
    through_cli = capsys.readouterr().out
    with pytest.raises(SystemExit):
        module.main(["--help"])
    direct = capsys.readouterr().out
    assert through_cli.startswith(f"usage: mil-tune {command} ")
    assert direct.startswith(f"usage: python -m {module.__name__} ")
    assert through_cli.replace(f"mil-tune {command}", "PROG", 1).split() == direct.replace(
        f"python -m {module.__name__}", "PROG", 1).split()  # the same options: the module's own parser
    assert cli.invoked_as() is None  # the dispatcher leaves no trace behind


def test_ui_through_python_dash_m_mil_tune(tmp_path):
    """`ui` in its own process (it installs a SIGTERM handler); `python -m mil_tune` is the dispatcher too."""
    proc = _python("-m", "mil_tune", "ui", str(tmp_path / "no-such-run"), cwd=tmp_path)
    assert proc.returncode == 2 and proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mil_tune: error: ") and "no-such-run" in lines[0]
    bare = _python("-m", "mil_tune", cwd=tmp_path)
    assert bare.returncode == 2 and bare.stderr.startswith("mil_tune: error: no command given")
    port = _python("-m", "mil_tune", "ui", str(tmp_path), "--port", "99999", cwd=tmp_path)
    assert port.returncode == 2
    assert port.stderr == "mil_tune: error: argument --port: 99999 is not a port (0-65535; 0: any free one)\n"


def test_the_dispatcher_imports_no_command_until_one_runs(tmp_path):
    proc = _python("-c", "import sys, mil_tune.cli; print(sorted(m for m in sys.modules if m.startswith("
                   "('mil_tune', 'torch', 'ray', 'mlflow'))))", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "['mil_tune', 'mil_tune.cli', 'mil_tune.errors']"


def test_python_dash_m_mil_tune_run_still_runs_the_search_cli(tmp_path):
    proc = _python("-m", "mil_tune.run", "--config", str(tmp_path / "absent.yaml"), cwd=tmp_path)
    assert proc.returncode == 2 and proc.stderr.startswith("mil_tune: error: ") and "absent.yaml" in proc.stderr


# --- the GPU default, said the same everywhere ----------------------------------------------------------------
def test_trials_get_the_default_gpu_share_only_where_the_cluster_has_gpus():
    assert trial_resources(ResourcesSpec(), {"CPU": 4.0, "GPU": 1.0})[0]["gpu"] == DEFAULT_GPUS_PER_TRIAL == 0.5
    assert trial_resources(ResourcesSpec(), {"CPU": 4.0})[0]["gpu"] == 0.0


def test_the_run_help_states_the_gpu_default(capsys):
    with pytest.raises(SystemExit):
        cli.main(["run", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert f"GPUs per trial (default {DEFAULT_GPUS_PER_TRIAL:g} where the cluster has GPUs, else 0)" in text


def test_every_yaml_comment_on_gpus_per_trial_states_the_default():
    said = []
    for path in sorted((ROOT / "configs").glob("*.yaml")):
        yaml.safe_load(path.read_text())  # still valid YAML
        for line in path.read_text().splitlines():
            if "gpus_per_trial" in line and "#" in line:
                said.append((path.name, re.findall(r"default:? ([0-9.]+)", line.split("#", 1)[1])))
    assert said and all(found == [f"{DEFAULT_GPUS_PER_TRIAL:g}"] for _, found in said), said


def test_the_spec_and_the_readme_state_the_gpu_default():
    spec_line = next(line for line in (ROOT / "mil_tune" / "config.py").read_text().splitlines()
                     if line.strip().startswith("gpus_per_trial:"))
    assert "DEFAULT_GPUS_PER_TRIAL where the cluster has GPUs, else 0" in spec_line
    readme = " ".join((ROOT / "README.md").read_text().split())
    words = {0.5: "half a GPU", 1.0: "one GPU"}[DEFAULT_GPUS_PER_TRIAL]
    assert f"Each trial asks for {words} where the cluster has GPUs" in readme


# Reading an experiment, and refusing a bad one, must not wait for torch's or matplotlib's import (seconds
# on a laptop): the specs import without them, and the plots import pyplot where they draw.
LIGHT = """
import sys
from mil_tune import cli
try:
    rc = cli.main({argv!r})
except SystemExit as e:  # argparse's --help
    rc = e.code
heavy = sorted({{"torch", "matplotlib", "ray", "mlflow"}} & {{m.split(".")[0] for m in sys.modules}})
print("RESULT", rc, ",".join(heavy) or "-")
"""


@pytest.mark.parametrize("argv", [["run", "--help"], ["run", "--task", "toy", "--set", "train.lr=-1"],
                                  ["run", "--task", "toy", "--set", "policy.encoders.rgb.strides=[2]"],
                                  ["compare", "--task", "square", "--methods", "NoSuchMethod"]])
def test_help_and_a_bad_experiment_import_neither_torch_nor_plots(argv):
    out = subprocess.run([sys.executable, "-c", LIGHT.format(argv=argv)], capture_output=True, text=True,
                         timeout=120)
    result = out.stdout[out.stdout.rindex("RESULT"):].split()
    assert result == ["RESULT", "0" if "--help" in argv else "2", "-"], out.stdout + out.stderr


def test_a_failure_of_ray_itself_is_one_line_exit_1_and_says_how_to_continue(capsys):
    from ray.exceptions import RaySystemError

    def body() -> int:
        raise RaySystemError("System error: Failed to startup worker after retrying 5 times. " + "x" * 400
                             + "\nmore context on the next line")

    assert cli.guarded(body) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("mil_tune: error: Ray failed (RaySystemError: System error")
    assert err.endswith(f"...); {cli.RERUN}") and len(err) < 300


@pytest.mark.parametrize("raised", ["os", "wrapped", "ray-text"])
def test_a_full_disk_anywhere_is_one_line_exit_2_and_says_how_to_continue(raised, capsys):
    """A disk that fills mid-search ended in a traceback (exit 1) or in "Ray failed": it is one line, exit 2,
    and the interrupt's hint, since what was finished is recorded."""
    import errno

    from ray.tune.error import TuneError

    def body() -> int:
        full = OSError(errno.ENOSPC, "No space left on device", "/runs/x/trials.jsonl")
        if raised == "os":
            raise full
        if raised == "wrapped":
            raise TuneError("the trial runner failed") from full
        raise TuneError("OSError: [Errno 28] Error writing bytes to file. Detail: [errno 28]")

    assert cli.guarded(body, on_interrupt="Continue with --resume --output /runs/x") == 2
    err = capsys.readouterr().err.strip()
    where = " (/runs/x/trials.jsonl)" if raised != "ray-text" else ""
    assert err == (f"mil_tune: error: the disk is full (No space left on device{where}); free space, then: "
                   "Continue with --resume --output /runs/x")


def test_an_error_of_mil_tune_itself_is_not_taken_for_ray_s():
    def body() -> int:
        raise ZeroDivisionError("a bug is a traceback, not a line that hides it")

    with pytest.raises(ZeroDivisionError):
        cli.guarded(body)


def test_a_signal_inside_a_held_block_acts_once_the_block_ends():
    """`signals_held` (around a local MLflow store's writes): Ctrl-C or SIGTERM never lands inside the block,
    and is not lost either."""
    import signal

    got: list[str] = []
    before = signal.signal(signal.SIGTERM, lambda signum, frame: got.append("term"))
    before_int = signal.signal(signal.SIGINT, signal.default_int_handler)  # Ctrl-C as a command has it
    try:
        with cli.signals_held():
            os.kill(os.getpid(), signal.SIGTERM)
            for _ in range(1000):  # bytecodes: where Python would run a pending handler
                pass
            got.append("block done")
        assert got == ["block done", "term"]
        with pytest.raises(KeyboardInterrupt), cli.signals_held():
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(1000):
                pass
            got.append("second block done")
        assert got[-1] == "second block done"
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # the handlers are back
    finally:
        signal.signal(signal.SIGTERM, before)
        signal.signal(signal.SIGINT, before_int)


@pytest.mark.parametrize("stop", ["SIGTERM", "SIGHUP"])
def test_a_scheduler_s_stop_or_a_closed_terminal_is_ctrl_c(stop):
    """SIGHUP (the terminal closed) used to kill a search at once, its run.json left "running" and its MLflow
    runs RUNNING; like SIGTERM it now stops the command as Ctrl-C does: the hint, exit 128 + the signal."""
    import signal
    import subprocess
    import sys

    code = ("import sys, time\nfrom mil_tune import cli\n"
            "def body():\n    print('ready', flush=True)\n    time.sleep(60)\n    return 0\n"
            "sys.exit(cli.guarded(body))\n")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
    proc.send_signal(getattr(signal, stop))
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 128 + getattr(signal, stop)
    assert err.strip() == f"mil_tune: interrupted; {cli.RERUN}"


CLOSED_READER = """
import sys
from pathlib import Path
from mil_tune.cli import guarded
from mil_tune.errors import ConfigError

def body():
    for i in range(20000):  # 200 kB: more than a pipe holds, so a write meets the closed reader
        print(f"line {i}", file=getattr(sys, sys.argv[2]), flush=True)
    Path(sys.argv[1]).write_text("carried on")
    raise ConfigError("the last line")

sys.exit(guarded(body))
"""


@pytest.mark.parametrize("stream", ["stdout", "stderr"])
def test_a_console_reader_that_goes_away_does_not_stop_the_command(stream, tmp_path):
    """`mil-tune run ... | head -2`: the next progress line raised BrokenPipeError inside a Tune callback,
    every trial failed with it, and the run stayed marked running. The command now carries on unread."""
    done = tmp_path / "done"
    proc = subprocess.Popen([sys.executable, "-c", CLOSED_READER, str(done), stream], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    pipe, other = (proc.stdout, proc.stderr) if stream == "stdout" else (proc.stderr, proc.stdout)
    assert pipe.readline() == b"line 0\n"
    pipe.close()
    unread = other.read()
    assert proc.wait(timeout=60) == 2
    assert done.read_text() == "carried on"
    if stream == "stdout":  # the error line still reaches a stderr that is read
        assert unread == b"mil_tune: error: the last line\n"
    else:
        assert unread == b""


def test_a_command_started_with_ctrl_c_ignored_still_stops_on_it():
    """A script's `cmd &` starts a command with SIGINT ignored. Tune takes SIGINT during the training anyway,
    so Ctrl-C stopped a search there and was ignored during the final test (the search ran on to exit 0)."""
    import signal

    body = ("import time\nfrom mil_tune.cli import guarded\n"
            "raise SystemExit(guarded(lambda: print('ready', flush=True) or time.sleep(120) or 0))")
    proc = subprocess.Popen([sys.executable, "-c", body], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        assert proc.stdout.readline() == "ready\n"
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()  # a failed stop is not left running
    assert proc.returncode == 130 and "Traceback" not in err, err
