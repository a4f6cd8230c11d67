"""Tasks synthesize their splits and evaluate policies in their test environment."""

from __future__ import annotations

from typing import Any

from mil_tune.errors import ConfigError
from mil_tune.tasks.base import Controller, EvalResult, Task
from mil_tune.tasks.bookshelf import BookshelfReach
from mil_tune.tasks.toy import ToyReach

TASKS: dict[str, type[Task]] = {BookshelfReach.name: BookshelfReach, ToyReach.name: ToyReach}
DEFAULT_TASK = "bookshelf"


def get_task(name: str, **options: Any) -> Task:
    """The task registered under `name`, built with `options`."""
    if name not in TASKS:
        raise ConfigError(f"unknown task {name!r}; choose one of {', '.join(sorted(TASKS))}")
    return TASKS[name](**options)


__all__ = ["DEFAULT_TASK", "TASKS", "BookshelfReach", "Controller", "EvalResult", "Task", "ToyReach", "get_task"]
