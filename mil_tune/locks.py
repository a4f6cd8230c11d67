"""One mil_tune process per output directory, and one at a time at work that two would do twice.

A second search (or comparison, or study) started on a directory that another process is using would reap
that process's Ray (both key their Ray's temp dir by the directory) and interleave their records. Each holds
an advisory lock for as long as it uses the directory; the kernel drops it however the process ends (exit,
Ctrl-C, kill -9), so a lock is never stale. The lock file lives beside the Ray temp dir, not in the output,
so a refused start writes nothing there; the hold removes it as it ends (a killed holder's file is removed by
the next hold).

    with exclusive(Path("runs/bookshelf-coord_descent-seed0"), "--output"):
        ...  # no other mil_tune process can hold this directory now

Two searches that share a cache would each synthesize its data and train the same policies; `turn` makes
the second wait for the first's, which it then reads:

    with turn(cache / ".toy-1a2b3c.lock"):
        ...  # synthesize unless it is there now
"""

from __future__ import annotations

import contextlib
import fcntl
import os
from collections.abc import Iterator
from pathlib import Path

from mil_tune.errors import ConfigError
from mil_tune.reaper import ray_dir

_HELD: set[Path] = set()  # directories this process holds: a nested hold of the same one is no conflict


def lock_file(path: Path) -> Path:
    temp = ray_dir(path)
    return temp.with_name(f"{temp.name}.lock")


def holder(path: Path) -> str | None:
    """The pid of the other mil_tune process holding `path` now, or None where none does (this process's own
    hold included). It asks the lock and gives it back at once."""
    path = Path(path).resolve()
    if path in _HELD:
        return None
    try:
        fd = os.open(lock_file(path), os.O_RDWR)
    except OSError:  # no lock file: nobody holds it
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return _recorded_pid(fd)
    finally:
        os.close(fd)  # closing the descriptor releases a lock it took
    return None


def _recorded_pid(fd: int) -> str:
    """The pid the holder wrote into the lock file (see `exclusive`)."""
    return os.pread(fd, 16, 0).decode(errors="replace").strip() or "unknown"


def in_use(path: Path, what: str, pid: str) -> ConfigError:
    """The one line for a directory that process `pid` holds."""
    return ConfigError(f"{what} {path} is in use by another mil_tune process (pid {pid}); let it finish or stop "
                       "it, then run again")


class _Held(Exception):
    """The lock is another process's; `pid` is what it recorded."""

    def __init__(self, pid: str) -> None:
        super().__init__(pid)
        self.pid = pid


def _take(lock: Path, mode: int, wait: bool) -> int:
    """A descriptor holding the lock file now at `lock` (made if missing), waiting for its holder or raising
    `_Held`. A holder removes its file while it still holds it, so a taker that locked a removed file tries
    the one there now: two takers never hold two files of one name."""
    while True:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, mode)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        except BlockingIOError:
            pid = _recorded_pid(fd)
            os.close(fd)
            raise _Held(pid) from None
        except BaseException:
            os.close(fd)
            raise
        with contextlib.suppress(FileNotFoundError):
            if os.stat(lock).st_ino == os.fstat(fd).st_ino:
                return fd
        os.close(fd)


def _give_back(lock: Path, fd: int) -> None:
    """Remove the lock file while still holding it (nothing is left behind in /tmp), then let go."""
    with contextlib.suppress(OSError):
        os.unlink(lock)
    os.close(fd)  # closing the descriptor releases the lock


@contextlib.contextmanager
def exclusive(path: Path, what: str = "--output") -> Iterator[None]:
    """Hold `path` for this process, or say in one line which process holds it."""
    path = Path(path).resolve()
    if path in _HELD:
        yield
        return
    lock, temp = lock_file(path), ray_dir(path)
    if temp.exists() and not temp.is_dir():  # a shared /tmp: the names are predictable
        raise ConfigError(f"{what} {path}: {temp}, where its Ray keeps its files, is not a folder; remove it")
    try:
        fd = _take(lock, 0o600, wait=False)
    except _Held as held:
        raise in_use(path, what, held.pid) from None
    except OSError as e:
        raise ConfigError(f"{what} {path}: its lock file {lock} cannot be opened ({e.strerror}); remove it if "
                          "it is not a file") from None
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode(), 0)
        _HELD.add(path)
        try:
            yield
        finally:
            _HELD.discard(path)
    finally:
        _give_back(lock, fd)


@contextlib.contextmanager
def turn(lock: Path) -> Iterator[None]:
    """Hold the lock file `lock`, waiting while another process holds it; the file is made for the hold and
    removed after it. Around work whose result the waiter then finds done (a task's synthesis, a training
    that the store keeps); the kernel drops the lock however its holder ends, so no one waits for the dead."""
    lock.parent.mkdir(parents=True, exist_ok=True)
    fd = _take(lock, 0o644, wait=True)
    try:
        yield
    finally:
        _give_back(lock, fd)


__all__ = ["exclusive", "holder", "in_use", "lock_file", "turn"]
