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
