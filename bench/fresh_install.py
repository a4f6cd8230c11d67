"""A new user's install, end to end: a fresh clone, `pip install .` (not editable) into a fresh virtualenv,
then `mil-tune` from a folder outside the clone (docs/install.md).

    .venv/bin/python bench/fresh_install.py                 # in a temporary folder, removed afterwards
    .venv/bin/python bench/fresh_install.py --keep /tmp/x   # keep the clone, the virtualenv and the runs

Steps, each timed: clone the repository's committed HEAD; make a virtualenv (no other environment's
packages); `pip install -c constraints.txt CLONE`; `mil-tune run --task square` is refused with the one line
that names robosuite's install; `mil-tune run --task toy` with a few epochs finds its mask, reading its
experiment file from the installed package; `pip install --no-deps robosuite==1.5.2` (the command that line
names); a Square environment is built and reset. Minutes, not seconds: the dependencies are installed anew
(from pip's cache where it has them). Exit 0 when every step passes.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from mil_tune.tasks.simulators import ROBOSUITE  # noqa: E402

WHERE = ("import json, mil_tune, mil_tune.config as c; "
         "print(json.dumps({'mil_tune': mil_tune.__file__, 'configs': str(c.CONFIGS)}))")
SQUARE = ("from mil_tune.tasks import get_task, robosuite_common as rc; get_task('square'); "
          "env = rc.make_env('NutAssemblySquare', 1.0); env.reset(); env.close(); print('square env ok')")


def sh(cmd: list[str], cwd: Path, nice: bool = False) -> subprocess.CompletedProcess:
    """Run `cmd` with no virtualenv or PYTHONPATH of the caller's leaking in (niced where it builds)."""
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH", "PYTHONHOME")}
    env["PYTHONWARNINGS"] = "ignore"
    return subprocess.run((["nice", "-n", "10"] if nice else []) + cmd, cwd=cwd, env=env, capture_output=True,
                          text=True)


def ok(proc: subprocess.CompletedProcess) -> str:
    """'' when `proc` exited 0, else why not (the end of its stderr)."""
    return "" if proc.returncode == 0 else f"exit {proc.returncode}: {proc.stderr.strip()[-1500:]}"


def refused(proc: subprocess.CompletedProcess) -> str:
    """'' when a robosuite task was refused as documented: exit 2, one line that names the install command."""
    lines = proc.stderr.strip().splitlines()
    if proc.returncode == 2 and len(lines) == 1 and ROBOSUITE.install in lines[0]:
        return ""
    return f"exit {proc.returncode}, stderr {proc.stderr.strip()[-1500:]!r}"


def installed_here(venv: Path, work: Path) -> str:
    """'' when mil_tune and its configs come from the virtualenv, not from the clone."""
    proc = sh([str(venv / "bin" / "python"), "-c", WHERE], work)
    if proc.returncode:
        return ok(proc)
    found = json.loads(proc.stdout)
    inside = all(Path(p).resolve().is_relative_to(venv.resolve()) for p in found.values())
    return "" if inside else f"not from the virtualenv: {found}"


def toy_found(work: Path) -> str:
    """'' when the toy search wrote a summary with a mask over its four modalities."""
    summary = json.loads((work / "runs" / "toy" / "summary.json").read_text())
    return "" if len(summary.get("mask", {})) == 4 else f"summary without a mask: {summary}"


def steps(tmp: Path, python: str, epochs: int) -> list[tuple[str, Callable[[], str]]]:
    """The user's steps in order, each returning '' on success or what went wrong."""
    src, venv, work = tmp / "src", tmp / "venv", tmp / "work"
    bin_ = venv / "bin"
    constraints = str(src / "constraints.txt")
    run = [str(bin_ / "mil-tune"), "run", "--cache", str(work / "cache"), "--quiet"]
    return [
        ("git clone", lambda: ok(sh(["git", "clone", "--quiet", str(ROOT), str(src)], tmp))),
        ("python -m venv", lambda: ok(sh([python, "-m", "venv", str(venv)], tmp))),
        ("pip install CLONE", lambda: ok(sh([str(bin_ / "pip"), "install", "-q", "-c", constraints, str(src)], tmp,
                                            nice=True))),
        ("mil-tune --help", lambda: ok(sh([str(bin_ / "mil-tune"), "--help"], work))),
        ("mil_tune from the venv", lambda: installed_here(venv, work)),
        ("square refused", lambda: refused(sh(run + ["--task", "square", "--output", "runs/square"], work))),
        ("mil-tune run --task toy", lambda: ok(sh(run + ["--task", "toy", "--max-epochs", str(epochs),
                                                         "--test-episodes", "10", "--output", "runs/toy"], work))),
        ("toy summary", lambda: toy_found(work)),
        ("pip install robosuite", lambda: ok(sh([str(bin_ / "pip"), "install", "-q", "-c", constraints, "--no-deps",
                                                 ROBOSUITE.requirement], tmp, nice=True))),
        ("square environment", lambda: ok(sh([str(bin_ / "python"), "-c", SQUARE], work))),
    ]


def main() -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--keep", help="work in this folder and keep it (default: a temporary folder, removed)")
    ap.add_argument("--python", default=shutil.which("python3.11") or sys.executable,
                    help="the interpreter the virtualenv is made from (default python3.11)")
    ap.add_argument("--epochs", type=int, default=3, help="the toy search's epoch cap (default 3)")
    args = ap.parse_args()
    tmp = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="mil_tune-install-"))
    (tmp / "work").mkdir(parents=True, exist_ok=True)
    failed = 0
    try:
        for name, step in steps(tmp, args.python, args.epochs):
            start = time.perf_counter()
            problem = step()
            print(f"{name:<26} {time.perf_counter() - start:7.1f} s  {'ok' if not problem else 'FAILED'}", flush=True)
            if problem:
                print(f"  {problem}", flush=True)
                failed += 1
                break
    finally:
        if not args.keep:
            shutil.rmtree(tmp, ignore_errors=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
