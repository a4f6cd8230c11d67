"""The `mil-tune` command, and what every command line shares: bad input is one line and exit 2; Ctrl-C says
how to continue.

    mil-tune run --task toy                      # = python -m mil_tune.run --task toy
    mil-tune compare --config configs/bookshelf.yaml --seeds 5
    mil-tune studies fidelity --task reacher_setting1
    mil-tune ui runs/toy-coord_descent-seed0
    mil-tune export runs/toy-coord_descent-seed0
    mil-tune sync runs/toy-coord_descent-seed0

`mil-tune COMMAND ARGS` runs `mil_tune.COMMAND`'s `main(ARGS)`; each module is imported only when its
command runs, so `mil-tune ui` does not load torch and Ray, and `python -m mil_tune.COMMAND` stays the same
command. `python -m mil_tune` is `mil-tune`.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any, NoReturn

from mil_tune.errors import MilTuneError, disk_full

# command -> (the module whose main(argv) runs it, what it does)
COMMANDS: dict[str, tuple[str, str]] = {
    "run": ("mil_tune.run", "search the modality mask of one experiment (default configs/bookshelf.yaml)"),
    "compare": ("mil_tune.compare", "MIL against the paper's baselines and random/Optuna searches, over seeds"),
    "studies": ("mil_tune.studies", "when MIL can be trusted: fidelity, ordering, redundant"),
    "ui": ("mil_tune.ui", "open a run in MLflow's UI (a lean server on 127.0.0.1)"),
    "export": ("mil_tune.export", "write a run's mask as obs keys, robomimic and LeRobot config fragments"),
    "sync": ("mil_tune.sync", "log to MLflow what a search could not log (its server was away)"),
}

RERUN = "rerun the same command to continue"


_terminated: list[int] = []  # the SIGTERM (or SIGHUP) that interrupted the command, if one did
# Stops that are Ctrl-C to a command: a scheduler's SIGTERM, and the SIGHUP of a closed terminal (which
# killed a search at once, its run left "running" and its MLflow runs RUNNING until a --resume).
STOP_SIGNALS = (signal.SIGTERM, signal.SIGHUP)


def _sigterm_as_ctrl_c(signum: int, frame: Any) -> None:
    # At once, not through Tune's graceful SIGINT: `timeout` and Slurm signal the whole process group, so
    # Ray's own processes may be gone already and a graceful stop would wait for them.
    _terminated.append(signum)
    raise KeyboardInterrupt


class ClosedPipeSafe:
    """A console stream that outlives its reader: once a pipe's reader is gone (`| head`, a `tee` that died),
    the rest of the output goes to /dev/null and the command carries on. A BrokenPipeError raised in a Tune
    callback's print failed every trial and left the run marked running."""

    def __init__(self, stream: Any) -> None:
        self.stream = stream

    def write(self, text: str) -> int:
        try:
            return int(self.stream.write(text))
        except BrokenPipeError:
            self._to_devnull()
            return len(text)

    def flush(self) -> None:
        try:
            self.stream.flush()
        except BrokenPipeError:
            self._to_devnull()

    def _to_devnull(self) -> None:
        devnull = os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(devnull, self.stream.fileno())  # the text still buffered is flushed there
        finally:
            os.close(devnull)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.stream, name)


@contextlib.contextmanager
def closed_pipes_survived() -> Iterator[None]:
    """stdout and stderr as `ClosedPipeSafe` streams for the block (as they are, where they already are)."""
    saved = sys.stdout, sys.stderr
    safe = [s if isinstance(s, ClosedPipeSafe) else ClosedPipeSafe(s) for s in saved]
    sys.stdout, sys.stderr = safe
    try:
        yield
    finally:
        sys.stdout, sys.stderr = saved


@contextlib.contextmanager
def signals_held() -> Iterator[None]:
    """Ctrl-C and SIGTERM wait for the block to end, then act as they would have. Around a write to a local
    SQLite store (milliseconds): a KeyboardInterrupt inside its transaction would leave the file locked to
    every later write of this process, the closing of the search's runs included."""
    if threading.current_thread() is not threading.main_thread():  # signals reach the main thread only
        yield
        return
    caught: list[int] = []
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, *STOP_SIGNALS)}
    for s in before:
        signal.signal(s, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        for s, handler in before.items():
            signal.signal(s, handler)
        if caught:
            signal.raise_signal(caught[0])  # to the handler it was meant for, now


@contextlib.contextmanager
def sigterm_kept() -> Iterator[None]:
    """Around `ray.init`, which sets its own SIGTERM handler (exit at once): SIGTERM and SIGHUP stay what they
    were."""
    main = threading.current_thread() is threading.main_thread()
    before = {s: signal.getsignal(s) for s in STOP_SIGNALS} if main else {}
    try:
        yield
    finally:
        for stop, handler in before.items():
            if handler is not None:
                signal.signal(stop, handler)


def guarded(body: Callable[[], int], on_interrupt: str | Callable[[], str] = RERUN, interrupt_code: int = 130) -> int:
    """Run `body`; a MilTuneError is one line on stderr and exit 2, Ctrl-C a hint and `interrupt_code`.
    SIGTERM (a scheduler's stop, `timeout`, `kill`) and SIGHUP (a closed terminal) are Ctrl-C: the search
    stops recorded as interrupted and resumable, with no MLflow run left RUNNING (left to Ray, the driver
    would die at once). A failure of Ray itself (a worker that cannot start on an overloaded node, a lost
    object) is one line and exit 1: the finished work is recorded, so the same command continues. A full disk
    (or quota), wherever it is met, is one line and exit 2, with the same hint."""
    if threading.current_thread() is threading.main_thread():
        for stop in STOP_SIGNALS:
            if signal.getsignal(stop) == signal.SIG_DFL:  # not over a command's own (ui's)
                signal.signal(stop, _sigterm_as_ctrl_c)
        if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
            # Inherited from a script's `cmd &`. Tune takes SIGINT during the training anyway, so honouring
            # the ignore elsewhere only made Ctrl-C work by phase (ignored during the final test)
            signal.signal(signal.SIGINT, signal.default_int_handler)
    with closed_pipes_survived():  # its own lines too: the error line on a stderr whose reader is gone
        return _answered(body, on_interrupt, interrupt_code)


def _answered(body: Callable[[], int], on_interrupt: str | Callable[[], str], interrupt_code: int) -> int:
    """`guarded`'s answers: `body`'s exit code, or the one line and the code of what stopped it."""
    try:
        return body()
    except MilTuneError as e:
        print(f"mil_tune: error: {e}", file=sys.stderr)
        return 2
    except Exception as e:
        full = disk_full(e)
        if full is not None:  # what a search had finished is recorded, as after Ctrl-C
            hint = _hint(on_interrupt)
            print(f"mil_tune: error: the disk is full ({full}); free space, then: {hint or RERUN}", file=sys.stderr)
            return 2
        if not type(e).__module__.startswith("ray."):  # told by module: importing Ray here costs seconds
            raise
        hint = _hint(on_interrupt)
        if _terminated:  # a group SIGTERM took Ray's processes first: the stop, not a failure of Ray
            print(f"mil_tune: interrupted; {hint or RERUN}", file=sys.stderr)
            _exit_if_terminated()
        print(f"mil_tune: error: Ray failed ({type(e).__name__}: {_first_line(e)}); {hint or RERUN}",
              file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        hint = _hint(on_interrupt)
        if hint:
            print(f"mil_tune: interrupted; {hint}", file=sys.stderr)
        _exit_if_terminated()
        return interrupt_code


def _hint(on_interrupt: str | Callable[[], str]) -> str:
    """What to do next, said where the command stopped: a callable hint is asked only then."""
    return on_interrupt if isinstance(on_interrupt, str) else on_interrupt()


def _exit_if_terminated() -> None:
    """After a SIGTERM, what had to be recorded is: skip Ray's exit hook, which waits a minute for a GCS that a
    group SIGTERM took with it (the watchdog reaps what is left of a local Ray)."""
    if _terminated:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(128 + _terminated[0])


def _first_line(e: BaseException, limit: int = 200) -> str:
    line = next((ln.strip() for ln in str(e).splitlines() if ln.strip()), "no message")
    return line if len(line) <= limit else line[:limit] + "..."


_running: list[str] = []  # the subcommand running now (`mil-tune run`), for its parser's usage line


def invoked_as() -> str | None:
    """`mil-tune COMMAND` while the dispatcher runs COMMAND, else None (`python -m mil_tune.COMMAND`)."""
    return f"mil-tune {_running[-1]}" if _running else None


class Parser(argparse.ArgumentParser):
    """The CLIs' parser: errors are one line and exit 2; its usage names the command as it was typed
    (`mil-tune run` through the dispatcher, else the `prog` given, `python -m mil_tune.run`)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.prog = invoked_as() or self.prog

    def error(self, message: str) -> NoReturn:  # one line, exit 2 (argparse prints usage too)
        print(f"mil_tune: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def a_path(text: str) -> str:
    """A path flag's value: an empty one (`--output ""`, an unset shell variable) would silently mean the
    default directory, so it is refused."""
    if not text.strip():
        raise argparse.ArgumentTypeError("is empty: give a directory")
    from mil_tune.checks import overlong_problem  # here: the dispatcher imports no module it need not

    if (problem := overlong_problem(text)) is not None:
        raise argparse.ArgumentTypeError(problem)
    return text


def a_value(text: str) -> str:
    """A flag's value that may not be empty (an unset shell variable would silently mean the default)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("is empty")
    return text


def a_path_of(text: str) -> Path:
    """`a_path`, as a Path."""
    return Path(a_path(text))


def key_values(items: Sequence[str], flag: str, prefix: str = "") -> list[tuple[str, Any]]:
    """A repeatable `KEY=VALUE` flag's items as experiment overrides: (`prefix` + KEY, the value read as YAML,
    a mask key's value kept as text: `mil_tune.config.parse_value`)."""
    from mil_tune.config import parse_value
    from mil_tune.errors import ConfigError

    out = []
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"{flag} {item!r} is not KEY=VALUE")
        out.append((prefix + key.strip(), parse_value(value.strip(), prefix + key.strip())))
    return out


def usage() -> str:
    """The dispatcher's help: its synopsis and one line per command."""
    width = max(len(name) for name in COMMANDS)
    lines = [f"usage: mil-tune {{{','.join(COMMANDS)}}} [ARGS ...]", "", "commands:"]
    lines += [f"  {name:<{width}}  {what}" for name, (_, what) in COMMANDS.items()]
    lines += ["", "mil-tune COMMAND --help shows a command's options."]
    return "\n".join(lines)


def exit_with(code: int) -> NoReturn:
    """The process's exit once its command has answered. What the command did is recorded by then, so a
    Ctrl-C in the seconds that Ray's and MLflow's threads and exit hooks take to stop is ignored: it
    printed their tracebacks, and could end the process by SIGSEGV. After a success, the local Ray's logs
    go too (`close_local_ray`)."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    if code == 0 and "ray" in sys.modules:  # a command that ran no search imported no Ray
        from mil_tune.pipeline.tuner import close_local_ray

        close_local_ray()
    sys.exit(code)


def console() -> NoReturn:
    """The `mil-tune` command."""
    exit_with(main())


def main(argv: Sequence[str] | None = None) -> int:
    """`mil-tune COMMAND ARGS`: import the command's module (only now) and return its `main(ARGS)`. No command
    or an unknown one is one line and the usage on stderr, exit 2, as argparse answers a bad argument."""
    args = list(sys.argv[1:] if argv is None else argv)
    if args and args[0] in ("-h", "--help"):
        print(usage())
        return 0
    if args and args[0] == "--version":
        from mil_tune import __version__

        print(f"mil-tune {__version__}")
        return 0
    if not args or args[0] not in COMMANDS:
        problem = "no command given" if not args else f"unknown command {args[0]!r}"
        print(f"mil_tune: error: {problem}; choose one of {', '.join(COMMANDS)}", file=sys.stderr)
        print(usage(), file=sys.stderr)
        return 2
    command: Callable[[list[str]], int] = importlib.import_module(COMMANDS[args[0]][0]).main
    _running.append(args[0])
    try:
        return command(args[1:])
    finally:
        _running.pop()
