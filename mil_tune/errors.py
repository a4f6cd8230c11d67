"""The one exception type a user sees as a single line (the CLI prints it and exits with code 2)."""

from __future__ import annotations


class MilTuneError(Exception):
    """Bad input or configuration: the message names the problem; no traceback is shown."""


class DataError(MilTuneError):
    """A dataset is missing, unreadable, or disagrees with its modality spec."""


class ConfigError(MilTuneError):
    """A config file, mask or command-line option is wrong."""
