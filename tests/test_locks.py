"""One mil_tune process per output directory: a second one is refused in one line, never left to reap the
first one's Ray."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from mil_tune.errors import ConfigError
from mil_tune.locks import exclusive

ROOT = Path(__file__).resolve().parents[1]
HOLD = "import sys; from pathlib import Path; from mil_tune.locks import exclusive\n" \
       "with exclusive(Path(sys.argv[1])):\n    print('held', flush=True); sys.stdin.read()"


@pytest.fixture
def holder(tmp_path):
    """Another process holding tmp_path/out until its stdin closes."""
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(tmp_path / "out")], cwd=ROOT, text=True,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "held"
    yield proc
    if proc.poll() is None:
        proc.communicate("", timeout=30)


def test_a_directory_another_process_holds_is_refused_with_its_pid(holder, tmp_path):
    with pytest.raises(ConfigError, match=rf"--output {tmp_path / 'out'} is in use by another mil_tune process "
                                          rf"\(pid {holder.pid}\)"), exclusive(tmp_path / "out"):
        pass


def test_the_lock_goes_with_the_process_that_held_it_and_leaves_no_file(holder, tmp_path):
    """Each output folder's hold used to leave its lock file in /tmp for good (thousands of them)."""
    from mil_tune.locks import lock_file

    lock = lock_file((tmp_path / "out").resolve())
    assert lock.exists()
    holder.communicate("", timeout=30)
    assert not lock.exists()
    with exclusive(tmp_path / "out"):
        assert lock.read_text() == str(os.getpid())
    assert not lock.exists()


def test_a_killed_holder_leaves_no_lock(holder, tmp_path):
    """Its file stays (nothing ran to remove it) but holds nothing; the next hold takes it and removes it."""
    from mil_tune.locks import holder as holder_of
    from mil_tune.locks import lock_file

    holder.kill()
    holder.wait(timeout=30)
    assert lock_file((tmp_path / "out").resolve()).exists() and holder_of(tmp_path / "out") is None
    with exclusive(tmp_path / "out"):
        pass
    assert not lock_file((tmp_path / "out").resolve()).exists()


@pytest.mark.parametrize("kind", ["exclusive", "turn"])
def test_a_taker_that_locked_a_removed_file_takes_the_one_there_now(kind, tmp_path, monkeypatch):
    """A second taker may open the lock file just before its holder removes it and lock that removed file
    once the holder is gone; it must not hold it while a third taker holds the new file of the same name.
    The race is made here by removing the file between the taker's open and its lock."""
    import fcntl

    from mil_tune import locks

    out = tmp_path / "out"
    lock = locks.lock_file(out.resolve()) if kind == "exclusive" else tmp_path / "x.lock"
    real_flock, opened = fcntl.flock, []
    lock.write_text("")

    def flock_after_removal(fd: int, op: int) -> None:
        if not opened:
            opened.append(os.fstat(fd).st_ino)
            lock.unlink()  # its holder removed it; a third taker makes the new one
            lock.write_text("")
        real_flock(fd, op)

    monkeypatch.setattr(locks.fcntl, "flock", flock_after_removal)
    with locks.exclusive(out) if kind == "exclusive" else locks.turn(lock):
        assert opened and os.stat(lock).st_ino != opened[0]  # it holds the file that is there, not the removed one
    assert not lock.exists()


def test_another_directory_and_a_nested_hold_are_no_conflict(holder, tmp_path):
    with exclusive(tmp_path / "other"), exclusive(tmp_path / "other"):
        pass


def test_a_search_in_a_held_directory_is_one_line_exit_2_and_writes_nothing(holder, tmp_path, capsys):
    from mil_tune.run import main

    assert main(["--task", "toy", "--output", str(tmp_path / "out"), "--cache", str(tmp_path / "cache")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"pid {holder.pid}" in err[0], err
    assert not (tmp_path / "out").exists() and not (tmp_path / "cache").exists()


def test_a_new_search_where_one_is_running_says_it_is_in_use_not_pass_resume(holder, tmp_path, capsys):
    """With run.json there, a second start said "already holds a search: pass --resume", and --resume then
    said the folder was in use: it says so at once. A folder no process holds still gets the resume hint."""
    from mil_tune.locks import holder as holder_of
    from mil_tune.run import main

    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "run.json").write_text("{}")
    assert holder_of(tmp_path / "out") == str(holder.pid) and holder_of(tmp_path / "other") is None
    assert main(["--task", "toy", "--output", str(tmp_path / "out"), "--cache", str(tmp_path / "cache")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"is in use by another mil_tune process (pid {holder.pid})" in err[0], err
    holder.communicate("", timeout=30)
    assert holder_of(tmp_path / "out") is None
    assert main(["--task", "toy", "--output", str(tmp_path / "out"), "--cache", str(tmp_path / "cache")]) == 2
    assert "already holds a search: pass --resume" in capsys.readouterr().err


def test_a_comparison_in_a_held_directory_is_refused(holder, tmp_path, capsys):
    from mil_tune.compare import main

    code = main(["--task", "toy", "--seeds", "1", "--output", str(tmp_path / "out"), "--cache",
                 str(tmp_path / "cache")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "is in use by another mil_tune process" in err[0], err
    assert not (tmp_path / "out").exists() and not (tmp_path / "cache").exists()


@pytest.mark.parametrize("blocked", ["lock-folder", "ray-dir-file"])
def test_a_lock_or_ray_folder_name_taken_in_tmp_is_one_line(blocked, tmp_path, capsys):
    """Their names in /tmp are predictable: another user's folder where the lock file goes, or a file where
    Ray's folder goes, used to be an IsADirectoryError or NotADirectoryError traceback."""
    import shutil

    from mil_tune.locks import lock_file
    from mil_tune.reaper import ray_dir
    from mil_tune.run import main

    out = tmp_path / "out"
    taken = lock_file(out.resolve()) if blocked == "lock-folder" else ray_dir(out.resolve())
    taken.mkdir() if blocked == "lock-folder" else taken.write_text("someone else's")
    try:
        assert main(["--task", "toy", "--output", str(out), "--cache", str(tmp_path / "cache")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and str(taken) in err[0], err
        assert not out.exists()
    finally:
        shutil.rmtree(taken) if taken.is_dir() else taken.unlink()


def test_a_turn_waits_for_its_holder_and_leaves_no_file(tmp_path):
    """`turn` (a task's synthesis, a training the store keeps): a second taker waits while the first holds
    it, gets it once the first is done (the file the first removed is made anew), and no file stays."""
    import threading

    from mil_tune.locks import turn

    lock, order = tmp_path / "cache" / ".data.lock", []
    first_in, first_may_leave = threading.Event(), threading.Event()

    def first() -> None:
        with turn(lock):
            order.append("first in")
            first_in.set()
            first_may_leave.wait(60)
            order.append("first out")

    def second() -> None:
        first_in.wait(60)
        with turn(lock):
            order.append("second in")

    threads = [threading.Thread(target=first), threading.Thread(target=second)]
    for t in threads:
        t.start()
    first_in.wait(60)
    threads[1].join(timeout=0.5)
    assert threads[1].is_alive() and order == ["first in"]  # waiting: the first holds it
    first_may_leave.set()
    for t in threads:
        t.join(timeout=60)
    assert order == ["first in", "first out", "second in"]
    assert not lock.exists()
