"""The package Tune unpickles in every actor it starts stays light until a trial runs."""

from __future__ import annotations

import subprocess
import sys

import pytest


def test_importing_trainables_does_not_import_torch():
    # An actor Tune starts and stops unused then costs a process start, not torch's import (trainables/__init__).
    code = "import sys, trainables; assert 'torch' not in sys.modules, 'torch'; print(trainables.METRIC)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "val_loss"  # a re-exported name still resolves, on first use


def test_an_unknown_name_is_an_attribute_error():
    import trainables

    with pytest.raises(AttributeError, match="no_such_name"):
        trainables.no_such_name  # noqa: B018
