"""Ray and the Tuner: one place for starting (or joining) Ray, each trial's resources, storage, and the run.

Each attempt of a search is a fresh Tuner whose searcher starts from the trials already recorded
(`mil_tune.pipeline.records`): a resumed search never goes through `Tuner.restore`, which would unpickle
files from the run directory.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import sys
import threading
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mil_tune.config import DEFAULT_GPUS_PER_TRIAL, ResourcesSpec
from mil_tune.errors import ConfigError
from mil_tune.pipeline.prepare import Prepared
from mil_tune.pipeline.rundir import RunDir
from searchers import SearchPlan

MAX_FAILURES = 2  # a trial whose worker or node dies is retried; a trial that raises is recorded, not retried


def _project_code() -> dict[str, Any]:
    """The project's packages, shipped to worker nodes that do not have them installed."""
    import mil_tune
    import searchers
    import trainables

    return {"py_modules": [mil_tune, searchers, trainables], "excludes": ["__pycache__", "*.pyc", "*.egg-info"]}


@dataclass
class HeldStderr:
    drop: bool = False  # set: what was held is not written


@contextlib.contextmanager
def _native_stderr_held() -> Iterator[HeldStderr]:
    """What C++ code writes to fd 2 inside the block, held back and written at its end unless dropped."""
    import tempfile

    held = HeldStderr()
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile(mode="w+") as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield held
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            text = tmp.read()
            if text and not held.drop:
                sys.stderr.write(text)


def connect_ray(resources: ResourcesSpec, key: Path) -> dict[str, float]:
    """Join `resources.address`, or start a local Ray (its own temp dir, a watchdog that reaps it when this
    driver dies, loopback only: `mil_tune.checks.ray_environment`), unless Ray runs already; then check
    that the cluster has the CPUs and GPUs a trial asks for. The cluster's resources."""
    import ray

    from mil_tune.checks import check_cpus, check_gpus
    from mil_tune.cli import sigterm_kept
    from mil_tune.reaper import ray_dir, reap, start_watchdog

    if not ray.is_initialized():
        common: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False, "logging_level": logging.ERROR,
                  "configure_logging": True}
        if resources.address:
            with _native_stderr_held() as held, sigterm_kept():
                try:
                    ray.init(address=resources.address, runtime_env=_project_code(), **common)
                except (ConnectionError, TimeoutError, ValueError, RuntimeError) as e:  # Runtime: a version mismatch
                    held.drop = True  # Ray's C++ retry warnings: the one line below says what they say
                    raise ConfigError(f"resources.address {resources.address}: cannot join the Ray cluster "
                                      f"({' '.join(str(e).split())[:200]})") from None
        else:
            temp = ray_dir(key)
            reap(temp)  # what a driver killed before it left behind
            start_watchdog(temp)
            _LOCAL_RAY.append(temp)
            os.environ["RAY_TMPDIR"] = str(temp)  # Ray's temp root (read as it starts): the dir the watchdog reaps
            with sigterm_kept():
                ray.init(address="local", **common)  # a Ray of its own, never another job's on this machine
    cluster = dict(ray.cluster_resources())
    check_cpus(resources.cpus_per_trial, cluster)
    check_gpus(trial_resources(resources, cluster)[0]["gpu"], cluster)
    return cluster


_LOCAL_RAY: list[Path] = []  # the temp dirs of the local Rays this process started


def close_local_ray() -> None:
    """After a command that succeeded: shut down the local Ray this process started and remove its temp dir
    (3-7 MB of logs per output folder, kept in /tmp for good). A failed command keeps them to be read."""
    import shutil

    import ray

    from mil_tune.reaper import reap

    if not _LOCAL_RAY:
        return
    if ray.is_initialized():
        ray.shutdown()
    for temp in _LOCAL_RAY:
        reap(temp)  # a worker slow to go
        shutil.rmtree(temp, ignore_errors=True)
    _LOCAL_RAY.clear()


def trial_resources(resources: ResourcesSpec, cluster: dict[str, float]) -> tuple[dict[str, float], int]:
    """What each trial asks for, and how many run at once."""
    # Half a GPU each by default: the Psi^0 / Psi^1 pair of a comparison shares one GPU instead of waiting.
    gpus = resources.gpus_per_trial if resources.gpus_per_trial is not None else (
        DEFAULT_GPUS_PER_TRIAL if cluster.get("GPU", 0) else 0.0)
    cpus = resources.cpus_per_trial
    fits = int(cluster.get("CPU", 1) / cpus + 1e-9)  # whole trials in the CPUs (1e-9: 1.0 / 0.1 is 9.999...)
    if gpus:  # and in the GPUs: 16 CPUs and one GPU hold two half-GPU trials, not 16
        fits = min(fits, int(cluster.get("GPU", 0) / gpus + 1e-9))
    concurrent = resources.max_concurrent or max(1, fits)
    return {"cpu": cpus, "gpu": gpus}, concurrent


def attempt_name(run: RunDir, storage: str | None) -> str:
    """Tune's experiment name: attempt N of this run (prefixed by the run where the storage is shared)."""
    return f"attempt-{run.attempt}" if storage is None else f"{run.path.name}-attempt-{run.attempt}"


def fit(prepared: Prepared, run: RunDir, plan: SearchPlan, callbacks: Sequence[Any]) -> bool:
    """Run the plan's trials; False if the search was interrupted before it finished."""
    import ray
    from ray import tune

    from trainables import train_mask

    if plan.num_samples == 0:  # a resumed search with nothing left to train
        return True
    res, concurrent = trial_resources(prepared.experiment.resources, dict(ray.cluster_resources()))
    storage = prepared.experiment.resources.storage
    trainable = tune.with_resources(tune.with_parameters(train_mask, context=prepared.context), res)
    tuner = tune.Tuner(
        trainable, param_space=plan.param_space,
        tune_config=tune.TuneConfig(search_alg=plan.search_alg, num_samples=plan.num_samples,
                                    max_concurrent_trials=concurrent, reuse_actors=True),
        run_config=tune.RunConfig(name=attempt_name(run, storage), storage_path=storage or str(run.tune_dir), verbose=0,
                                  callbacks=list(callbacks),
                                  failure_config=tune.FailureConfig(max_failures=MAX_FAILURES, fail_fast=False),
                                  checkpoint_config=tune.CheckpointConfig(num_to_keep=1)))
    on_ctrl_c = signal.getsignal(signal.SIGINT)
    try:
        grid = tuner.fit()
    finally:  # Tune leaves its own Ctrl-C handler behind, which ignored Ctrl-C during the test that follows
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, on_ctrl_c)
    results = [grid[i] for i in range(len(grid))]  # a ResultGrid is indexed, not iterable to a type checker
    unfinished = any(r.error is None and not (r.metrics or {}).get("done") for r in results)
    return not unfinished and plan.complete(len(results))


__all__ = ["MAX_FAILURES", "close_local_ray", "connect_ray", "fit", "trial_resources"]
