"""A full disk told apart from every other failure, as an exception, a chain or a report's text."""

from __future__ import annotations

import errno

import pytest

from mil_tune.errors import disk_full


def _chained(inner: BaseException) -> RuntimeError:
    try:
        try:
            raise inner
        except OSError as e:
            raise RuntimeError("the write failed") from e
    except RuntimeError as outer:
        return outer


@pytest.mark.parametrize("failure, said", [
    (OSError(errno.ENOSPC, "No space left on device", "/x/trials.jsonl"), "No space left on device (/x/trials.jsonl)"),
    (OSError(errno.EDQUOT, "Disk quota exceeded"), "Disk quota exceeded"),
    (_chained(OSError(errno.ENOSPC, "No space left on device")), "No space left on device"),
    ("OSError: [Errno 28] Error writing bytes to file.", "No space left on device"),
    ("sqlite3.OperationalError: database or disk is full", "No space left on device"),
    ("OSError: [Errno 122] Disk quota exceeded", "Disk quota exceeded"),
])
def test_a_full_disk_is_named(failure, said):
    assert disk_full(failure) == said


@pytest.mark.parametrize("failure", [
    OSError(errno.EACCES, "Permission denied"), _chained(OSError(errno.EIO, "Input/output error")),
    ValueError("28 trials left"), "ValueError: bad shape (3, 4)", None,
])
def test_every_other_failure_is_not(failure):
    assert disk_full(failure) is None
