"""No Ray process outlives a search's driver.

A local Ray gets a temp dir of its own (`ray_dir`), and a watchdog process is started before it: the
watchdog waits for its stdin to close, which happens however the driver ends (exit, Ctrl-C, kill -9), then
kills every process that still uses that dir. Ray's GCS and raylet die with the driver by themselves, but
its DashboardAgent and RuntimeEnvAgent live on for about a minute after a kill -9, ignoring SIGTERM while
they report the raylet's death to a GCS that is gone. The next start in the same run directory reaps
leftovers too (`reap`), which covers the case where the watchdog itself was killed.

    python -m mil_tune.reaper DIR PID  # the watchdog: once stdin closes, reap DIR (sparing PID, the driver,
                                       # which may still be exiting normally)
    python -m mil_tune.reaper --group PGID  # once stdin closes, end process group PGID (`mil-tune ui`'s
                                            # MLflow server and its workers)
"""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path


def ray_dir(key: Path) -> Path:
    """A short temp dir per run directory (Ray's socket paths must fit in 107 bytes)."""
    base = Path("/tmp") if Path("/tmp").is_dir() else Path(os.environ.get("TMPDIR", "."))
    return base / f"mil_tune-{hashlib.sha1(str(Path(key).resolve()).encode()).hexdigest()[:10]}"


def _uses(pid: int, root: str) -> bool:
    proc = Path("/proc") / str(pid)
    try:
        if os.path.realpath(proc / "cwd").startswith(root) or root in (proc / "cmdline").read_text():
            return True
        return any(os.path.realpath(fd).startswith(root) for fd in (proc / "fd").iterdir())
    except OSError:  # gone, or not ours to look at
        return False


def processes_using(root: Path, spare: int | None = None) -> list[int]:
    """Pids (other than this process and `spare`) whose cwd, command line or open files are under `root`."""
    if not Path("/proc").is_dir():
        return []
    prefix = os.path.realpath(root).rstrip("/") + "/"
    skip = {os.getpid(), spare}
    return [int(p.name) for p in Path("/proc").iterdir() if p.name.isdigit() and int(p.name) not in skip
            and _uses(int(p.name), prefix)]


def reap(root: Path, spare: int | None = None, rounds: int = 5) -> int:
    """SIGKILL every process using `root` but `spare` (they ignore SIGTERM); how many were killed."""
    killed = 0
    for _ in range(rounds):
        pids = processes_using(root, spare)
        if not pids:
            break
        for pid in pids:
            try:
                os.kill(pid, signal.SIGKILL)
                killed += 1
            except OSError:
                pass
        time.sleep(0.3)
    return killed


_WATCHDOGS: list[subprocess.Popen] = []  # held for the driver's life: their stdin closes only when it ends


def _start(*args: str) -> subprocess.Popen:
    """`python -m mil_tune.reaper ARGS`, in its own session (out of reach of Ctrl-C and of the driver's
    group), held until this process ends: its stdin closes then."""
    proc = subprocess.Popen([sys.executable, "-m", "mil_tune.reaper", *args], stdin=subprocess.PIPE,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
                            close_fds=True, cwd="/")
    _WATCHDOGS.append(proc)
    return proc


def start_watchdog(root: Path) -> subprocess.Popen:
    """The watchdog of `root`: it reaps every process using it once this process ends."""
    return _start(str(root), str(os.getpid()))


def start_group_watchdog(group: int) -> subprocess.Popen:
    """A watchdog that ends process group `group` once this process ends, however it ends (kill -9 too)."""
    return _start("--group", str(group))


def end_group(group: int, grace_s: float = 10.0) -> None:
    """SIGTERM to the group, then SIGKILL to what is left after `grace_s`."""
    for sig, wait_s in ((signal.SIGTERM, grace_s), (signal.SIGKILL, 0.0)):
        try:
            os.killpg(group, sig)
        except OSError:  # the group is gone
            return
        deadline = time.time() + wait_s
        while time.time() < deadline:
            try:
                os.killpg(group, 0)
            except OSError:
                return
            time.sleep(0.2)


def _wait_for_driver() -> None:
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_IGN)
    sys.stdin.buffer.read()  # EOF: the driver is gone or going, however it ended


def _watch(root: Path, driver: int) -> None:
    _wait_for_driver()
    reap(root, spare=driver)


if __name__ == "__main__":
    if sys.argv[1] == "--group":
        _wait_for_driver()
        end_group(int(sys.argv[2]))
    else:
        _watch(Path(sys.argv[1]), int(sys.argv[2]))
