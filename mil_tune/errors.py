"""The one exception type a user sees as a single line (the CLI prints it and exits with code 2), and the
one failure of the machine that is reported the same way: a full disk."""

from __future__ import annotations

import errno
import os
import re


class MilTuneError(Exception):
    """Bad input or configuration: the message names the problem; no traceback is shown."""


class DataError(MilTuneError):
    """A dataset is missing, unreadable, or disagrees with its modality spec."""


class ConfigError(MilTuneError):
    """A config file, mask or command-line option is wrong. `key`: the dotted key at fault, for an error
    raised where the experiment's source is not known (`config.Provenance.blamed` then names it)."""

    def __init__(self, message: str, key: str | None = None) -> None:
        super().__init__(message)
        self.key = key


DISK_FULL = (errno.ENOSPC, errno.EDQUOT)
# Ray's and MLflow's wrappers carry the OSError as text: a trial's error report, SQLite's own message
_DISK_FULL_TEXT = re.compile(r"\[Errno (?:28|122)\]|No space left on device|Disk quota exceeded|"
                             r"database or disk is full")


def disk_full(e: BaseException | str | None) -> str | None:
    """What a full disk (or an exceeded quota) said, where that is what `e` (an exception, or a trial's error
    report) or one of its causes reports; None for every other failure.

        >>> disk_full(OSError(errno.ENOSPC, "No space left on device", "/runs/x/trials.jsonl"))
        'No space left on device (/runs/x/trials.jsonl)'
    """
    if isinstance(e, str):
        return _disk_full_text(e)
    seen: set[int] = set()
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, OSError) and e.errno in DISK_FULL:
            return f"{e.strerror}" + (f" ({e.filename})" if e.filename else "")
        said = _disk_full_text(str(e))
        if said is not None:
            return said
        e = e.__cause__ or e.__context__
    return None


def _disk_full_text(text: str) -> str | None:
    found = _DISK_FULL_TEXT.search(text)
    if found is None:
        return None
    quota = "122" in found.group() or "quota" in found.group()
    return os.strerror(errno.EDQUOT if quota else errno.ENOSPC)


def quoted(value: object, limit: int = 80) -> str:
    """A value as an error line quotes it: its repr, cut to `limit` characters (a line, not a megabyte)."""
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit - 20]}...{text[-12:]} ({len(text)} characters)"


__all__ = ["DISK_FULL", "ConfigError", "DataError", "MilTuneError", "disk_full", "quoted"]
