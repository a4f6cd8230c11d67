"""Tasks synthesize their splits and evaluate policies in their test environment.

The registry names each task's class by import path: a task's simulator (pybullet, mujoco, robosuite) is
imported only when that task is used, so `--task toy` needs none of them.
"""

from __future__ import annotations

import importlib
from typing import Any

from mil_tune.errors import ConfigError
from mil_tune.tasks.base import SUCCESS, Controller, Episode, EvalResult, Metric, Task, episode_chunks

TASKS: dict[str, str] = {
    "bookshelf": "mil_tune.tasks.bookshelf:BookshelfReach",
    "can": "mil_tune.tasks.can:Can",
    "reacher": "mil_tune.tasks.reacher:ReacherTask",
    "square": "mil_tune.tasks.square:Square",
    "toy": "mil_tune.tasks.toy:ToyReach",
    "trap": "mil_tune.tasks.trap:TrapReach",
}
DEFAULT_TASK = "bookshelf"


def task_class(name: str) -> type[Task]:
    """The class registered under `name` (its module is imported now, not before)."""
    if name not in TASKS:
        raise ConfigError(f"unknown task {name!r}; choose one of {', '.join(sorted(TASKS))}")
    module, _, cls = TASKS[name].partition(":")
    return getattr(importlib.import_module(module), cls)


def get_task(name: str, **options: Any) -> Task:
    """The task registered under `name`, built with `options`."""
    return task_class(name)(**options)


__all__ = ["DEFAULT_TASK", "SUCCESS", "TASKS", "Controller", "Episode", "EvalResult", "Metric", "Task",
           "episode_chunks", "get_task", "task_class"]
