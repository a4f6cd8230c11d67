"""Shared fixtures: one local Ray for the whole session, and small toy datasets."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("TUNE_DISABLE_AUTO_CALLBACK_LOGGERS", "1")
os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # the suite's local Ray binds loopback only

import torch

torch.set_num_threads(1)  # two cores: tests and Ray workers share them

# The files that take longest, slowest first (`--durations`, 2026-12-18: docs/benchmarks.md#the-test-suite). With
# one file per core at a time (`make test`: `--dist loadfile --no-loadscope-reorder`), a long file handed out
# last keeps one core busy while the other idles; handed out first, the short files fill the gaps at the end.
SLOW_FILES = ["test_reliability.py", "test_run.py", "test_studies.py", "test_compare.py", "test_square.py",
              "test_bookshelf.py", "test_cluster.py", "test_can.py", "test_store.py", "test_sync.py",
              "test_lerobot.py"]


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    rank = {name: i for i, name in enumerate(SLOW_FILES)}
    items.sort(key=lambda item: rank.get(item.path.name, len(SLOW_FILES)))  # stable: the rest keep their order


@pytest.fixture(scope="session")
def ray_session():
    import ray

    if not ray.is_initialized():
        # address "local": a Ray already running on the machine (another job's) is not joined. One CPU: a
        # search runs one trial at a time, so Tune keeps its one actor from step to step instead of starting
        # new ones (each imports torch and Tune, ~5 s of CPU); the two xdist processes fill the two cores.
        ray.init(address="local", num_cpus=1, include_dashboard=False, log_to_driver=False, logging_level="ERROR")
    yield ray
    ray.shutdown()


@pytest.fixture(scope="session")
def cache_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("cache")


@pytest.fixture(scope="session")
def toy_config(cache_dir):
    """The default toy task's data (100/20 demos), synthesized once."""
    from mil_tune.tasks import get_task

    return get_task("toy").prepare(cache_dir, seed=0, progress=False)


@pytest.fixture(scope="session")
def toy_dataset(toy_config):
    from mil_tune.data import load_dataset

    return load_dataset(toy_config)
