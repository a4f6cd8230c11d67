"""The search pipeline that `run`, `compare` and every task share:
run dir -> prepare -> Ray -> tracking -> tuner -> collect -> evaluate -> report.

Names are imported on first use, so that `mil_tune.pipeline.rundir` (and the CLIs' argument handling)
does not import Ray: Ray reads its network settings when it is imported (`mil_tune.checks.ray_environment`).
"""

from __future__ import annotations

import importlib
from typing import Any

_WHERE = {"Prepared": "prepare", "prepare": "prepare", "RunDir": "rundir", "RunOptions": "rundir",
          "locate_run": "rundir", "resume_experiment": "rundir", "print_summary": "search", "run_search": "search",
          "SearchSession": "session", "open_session": "session"}

__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module 'mil_tune.pipeline' has no attribute {name!r}")
    return getattr(importlib.import_module(f"mil_tune.pipeline.{_WHERE[name]}"), name)
