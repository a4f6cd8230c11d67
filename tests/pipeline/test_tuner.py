"""mil_tune.pipeline.tuner: each trial's resources, the attempt's name, and what `fit` and `connect_ray` do
around Ray, with Ray's entry points replaced (no cluster is started here)."""

from __future__ import annotations

import os
from types import SimpleNamespace

import pytest
import ray
from ray import tune

from mil_tune.config import ResourcesSpec
from mil_tune.errors import ConfigError
from mil_tune.pipeline import tuner
from mil_tune.pipeline.rundir import RunDir
from mil_tune.pipeline.tuner import attempt_name, connect_ray, fit, trial_resources
from mil_tune.reaper import ray_dir
from searchers import CoordinateDescentSearcher, build_searcher


# --- trial_resources --------------------------------------------------------------------------------------
@pytest.mark.parametrize("spec, cluster, wanted", [
    # defaults: one CPU each, half a GPU where the cluster has GPUs, as many at once as the CPUs allow
    (ResourcesSpec(), {"CPU": 8.0}, ({"cpu": 1.0, "gpu": 0.0}, 8)),
    (ResourcesSpec(), {"CPU": 8.0, "GPU": 2.0}, ({"cpu": 1.0, "gpu": 0.5}, 4)),  # as many as the GPUs hold
    (ResourcesSpec(), {"CPU": 8.0, "GPU": 0.0}, ({"cpu": 1.0, "gpu": 0.0}, 8)),
    # a GPU count set in the spec wins over the default, 0 included
    (ResourcesSpec(gpus_per_trial=0), {"CPU": 4.0, "GPU": 1.0}, ({"cpu": 1.0, "gpu": 0.0}, 4)),
    (ResourcesSpec(gpus_per_trial=0.25), {"CPU": 4.0, "GPU": 1.0}, ({"cpu": 1.0, "gpu": 0.25}, 4)),
    (ResourcesSpec(gpus_per_trial=1), {"CPU": 4.0}, ({"cpu": 1.0, "gpu": 1.0}, 1)),  # refused by check_gpus
    # concurrency: whole trials that fit in the GPUs too
    (ResourcesSpec(), {"CPU": 16.0, "GPU": 1.0}, ({"cpu": 1.0, "gpu": 0.5}, 2)),
    (ResourcesSpec(gpus_per_trial=0.1), {"CPU": 16.0, "GPU": 1.0}, ({"cpu": 1.0, "gpu": 0.1}, 10)),
    (ResourcesSpec(gpus_per_trial=1, cpus_per_trial=4), {"CPU": 16.0, "GPU": 8.0}, ({"cpu": 4.0, "gpu": 1.0}, 4)),
    # concurrency: whole trials that fit in the CPUs, at least one
    (ResourcesSpec(cpus_per_trial=2), {"CPU": 7.0}, ({"cpu": 2.0, "gpu": 0.0}, 3)),
    (ResourcesSpec(cpus_per_trial=0.5), {"CPU": 3.0}, ({"cpu": 0.5, "gpu": 0.0}, 6)),
    (ResourcesSpec(cpus_per_trial=0.1), {"CPU": 1.0}, ({"cpu": 0.1, "gpu": 0.0}, 10)),
    (ResourcesSpec(cpus_per_trial=4), {"CPU": 2.0}, ({"cpu": 4.0, "gpu": 0.0}, 1)),
    (ResourcesSpec(), {}, ({"cpu": 1.0, "gpu": 0.0}, 1)),  # a cluster that reports no CPUs
    # max_concurrent is taken as given
    (ResourcesSpec(max_concurrent=3), {"CPU": 16.0}, ({"cpu": 1.0, "gpu": 0.0}, 3)),
    (ResourcesSpec(max_concurrent=5, cpus_per_trial=2), {"CPU": 2.0}, ({"cpu": 2.0, "gpu": 0.0}, 5)),
])
def test_trial_resources(spec, cluster, wanted):
    assert trial_resources(spec, cluster) == wanted


def test_trial_resources_does_not_change_the_cluster_dict():
    cluster = {"CPU": 4.0, "GPU": 1.0}
    trial_resources(ResourcesSpec(), cluster)
    assert cluster == {"CPU": 4.0, "GPU": 1.0}


# --- attempt_name -----------------------------------------------------------------------------------------
def test_attempt_name_with_the_runs_own_storage(tmp_path):
    assert attempt_name(RunDir(tmp_path / "toy-run", False), None) == "attempt-1"
    assert attempt_name(RunDir(tmp_path / "toy-run", True, {"attempt": 3}), None) == "attempt-3"


def test_attempt_name_with_shared_storage_is_prefixed_by_the_run(tmp_path):
    run = RunDir(tmp_path / "toy-coord_descent-seed0", True, {"attempt": 2})
    assert attempt_name(run, "s3://bucket/tune") == "toy-coord_descent-seed0-attempt-2"
    assert attempt_name(run, str(tmp_path / "shared")) == "toy-coord_descent-seed0-attempt-2"
    other = RunDir(tmp_path / "other", True, {"attempt": 2})
    assert attempt_name(other, "s3://bucket/tune") != attempt_name(run, "s3://bucket/tune")


# --- fit ----------------------------------------------------------------------------------------------------
class _Untouchable:
    def __getattr__(self, name):
        raise AssertionError(f"fit read .{name} of a plan with nothing to train")


def _forbid_ray(monkeypatch) -> None:
    def refuse(*args, **kwargs):
        raise AssertionError("fit started something")

    for name in ("init", "cluster_resources", "put"):
        monkeypatch.setattr(ray, name, refuse)
    for name in ("Tuner", "with_parameters", "with_resources"):
        monkeypatch.setattr(tune, name, refuse)


def test_fit_with_nothing_left_to_train_starts_nothing(monkeypatch, tmp_path):
    _forbid_ray(monkeypatch)
    plan = build_searcher("fixed", ["a", "b"], fixed_mask=(1, 0), done=[((1, 0), 0, "none", 0.3)])
    assert plan.num_samples == 0
    assert fit(_Untouchable(), RunDir(tmp_path / "run", True, {"attempt": 2}), plan, []) is True
    assert not (tmp_path / "run").exists()


class _FakeTuner:
    """Records what fit asks the Tuner for, and returns scripted results."""

    made: list[_FakeTuner] = []
    results: list = []

    def __init__(self, trainable, param_space=None, tune_config=None, run_config=None):
        self.trainable, self.param_space, self.tune_config, self.run_config = (trainable, param_space, tune_config,
                                                                               run_config)
        _FakeTuner.made.append(self)

    def fit(self):
        return list(_FakeTuner.results)


def _result(**metrics):
    return SimpleNamespace(error=metrics.pop("error", None), metrics=metrics)


@pytest.fixture
def fake_tune(monkeypatch):
    _FakeTuner.made, _FakeTuner.results = [], []
    monkeypatch.setattr(ray, "cluster_resources", lambda: {"CPU": 6.0})
    monkeypatch.setattr(tune, "Tuner", _FakeTuner)
    monkeypatch.setattr(tune, "with_parameters", lambda fn, **kw: ("with_parameters", fn, kw))
    monkeypatch.setattr(tune, "with_resources", lambda fn, res: ("with_resources", fn, res))
    return _FakeTuner


def _prepared(**resources):
    return SimpleNamespace(experiment=SimpleNamespace(resources=ResourcesSpec(**resources)), context="CTX")


def test_fit_hands_the_tuner_the_plan_and_the_resources(fake_tune, tmp_path):
    plan = build_searcher("random", ["a", "b"], seed=0, num_samples=3)
    fake_tune.results = [_result(done=True, val_loss=1.0)] * 3
    run = RunDir(tmp_path / "run", False, {"attempt": 2})
    assert fit(_prepared(cpus_per_trial=2), run, plan, ["CB"]) is True
    (t,) = fake_tune.made
    kind, inner, res = t.trainable
    assert kind == "with_resources" and res == {"cpu": 2.0, "gpu": 0.0}
    assert inner[0] == "with_parameters" and inner[2] == {"context": "CTX"}
    assert t.tune_config.search_alg is plan.search_alg and t.tune_config.num_samples == 3
    assert t.tune_config.max_concurrent_trials == 3  # 6 CPUs / 2 per trial
    assert t.run_config.name == "attempt-2" and t.run_config.storage_path == str(run.tune_dir)
    assert t.run_config.callbacks == ["CB"] and t.run_config.failure_config.max_failures == tuner.MAX_FAILURES


def test_fit_with_shared_storage_names_the_attempt_after_the_run(fake_tune, tmp_path):
    plan = build_searcher("random", ["a", "b"], seed=0, num_samples=1)
    fake_tune.results = [_result(done=True)]
    run = RunDir(tmp_path / "myrun", False)
    assert fit(_prepared(storage="s3://bucket/tune", max_concurrent=2), run, plan, []) is True
    (t,) = fake_tune.made
    assert t.run_config.name == "myrun-attempt-1" and t.run_config.storage_path == "s3://bucket/tune"
    assert t.tune_config.max_concurrent_trials == 2


@pytest.mark.parametrize("results, finished", [
    ([_result(done=True), _result(done=True)], True),
    ([_result(done=True), _result(error=RuntimeError("worker lost"))], True),  # a failed trial is an ending
    ([_result(done=True), _result(done=False)], False),  # a trial stopped mid-training: interrupted
    ([_result(done=True), SimpleNamespace(error=None, metrics=None)], False),  # one that never reported
    ([_result(done=True)], False),  # fewer trials than the plan
])
def test_fit_says_whether_a_list_plan_finished(fake_tune, tmp_path, results, finished):
    fake_tune.results = results
    plan = build_searcher("random", ["a", "b"], seed=0, num_samples=2)
    assert fit(_prepared(), RunDir(tmp_path / "run", False), plan, []) is finished


def test_fit_asks_coord_descent_whether_it_finished(fake_tune, tmp_path):
    fake_tune.results = [_result(done=True)]
    plan = build_searcher("coord_descent", ["a", "b"], seed=0)
    assert isinstance(plan.search_alg, CoordinateDescentSearcher) and not plan.search_alg.algo.finished
    assert fit(_prepared(), RunDir(tmp_path / "run", False), plan, []) is False  # it has more to try
    # a resumed search whose trainings done already decide every step: finished, whatever Tune ran
    plan = build_searcher("coord_descent", ["a", "b"], seed=0, rule="cyclic", max_passes=1,
                          done=[((1, 1), 0, "none", 1.0), ((0, 1), 0, "none", 2.0), ((1, 0), 0, "none", 2.0)])
    assert plan.search_alg.algo.finished
    assert fit(_prepared(), RunDir(tmp_path / "run", False), plan, []) is True
    fake_tune.results = [_result(done=False)]
    assert fit(_prepared(), RunDir(tmp_path / "run", False), plan, []) is False  # a trial cut off mid-training


# --- connect_ray (Ray's own entry points replaced) --------------------------------------------------------------
@pytest.fixture
def ray_running(monkeypatch):
    """Ray already initialized, on a cluster of 4 CPUs; ray.init must not be called."""
    def refuse(*args, **kwargs):
        raise AssertionError("connect_ray started Ray although it runs already")

    cluster = {"CPU": 4.0}
    monkeypatch.setattr(ray, "is_initialized", lambda: True)
    monkeypatch.setattr(ray, "init", refuse)
    monkeypatch.setattr(ray, "cluster_resources", lambda: dict(cluster))
    return cluster


def test_connect_ray_joins_a_running_ray_and_returns_its_resources(ray_running, tmp_path):
    assert connect_ray(ResourcesSpec(), tmp_path) == {"CPU": 4.0}


def test_connect_ray_refuses_gpus_the_cluster_lacks(ray_running, tmp_path):
    with pytest.raises(ConfigError, match=r"resources\.gpus_per_trial 1: Ray sees 0 GPUs"):
        connect_ray(ResourcesSpec(gpus_per_trial=1), tmp_path)
    ray_running["GPU"] = 1.0
    assert connect_ray(ResourcesSpec(gpus_per_trial=1), tmp_path)["GPU"] == 1.0


def _not_running(monkeypatch, init) -> None:
    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", init)
    monkeypatch.setattr(ray, "cluster_resources", lambda: {"CPU": 2.0})


def test_connect_ray_joins_the_address_with_the_projects_code(monkeypatch, tmp_path):
    calls = []

    def init(**kwargs):
        calls.append(kwargs)

    _not_running(monkeypatch, init)
    assert connect_ray(ResourcesSpec(address="ray://10.0.0.5:10001"), tmp_path) == {"CPU": 2.0}
    (kw,) = calls
    assert kw["address"] == "ray://10.0.0.5:10001" and kw["include_dashboard"] is False
    import mil_tune
    import searchers
    import trainables

    assert kw["runtime_env"]["py_modules"] == [mil_tune, searchers, trainables]
    assert not ray_dir(tmp_path).exists()  # no local Ray (nor its watchdog) was set up


def test_connect_ray_cannot_join_is_one_line_and_drops_rays_noise(monkeypatch, tmp_path, capfd):
    def init(**kwargs):
        os.write(2, b"[C++] retrying GCS connection ...\n")
        raise ConnectionError("Could not find any running Ray instance.\n  Please specify the address")

    _not_running(monkeypatch, init)
    with pytest.raises(ConfigError) as e:
        connect_ray(ResourcesSpec(address="10.0.0.5:6379"), tmp_path)
    assert str(e.value) == ("resources.address 10.0.0.5:6379: cannot join the Ray cluster (Could not find any "
                            "running Ray instance. Please specify the address)")
    assert "retrying GCS" not in capfd.readouterr().err


def test_a_cluster_of_another_ray_or_python_version_is_one_line(monkeypatch, tmp_path):
    def init(**kwargs):  # what Ray raises for a head of another version
        raise RuntimeError("Version mismatch: The cluster was started with:\n    Ray: 2.40.0\n    Python: 3.10.12\n"
                           "This process on node 10.0.0.7 was started with:\n    Ray: 2.52.1\n    Python: 3.11.9\n")

    _not_running(monkeypatch, init)
    with pytest.raises(ConfigError) as e:
        connect_ray(ResourcesSpec(address="10.0.0.5:6379"), tmp_path)
    assert str(e.value).startswith("resources.address 10.0.0.5:6379: cannot join the Ray cluster (Version mismatch: "
                                   "The cluster was started with: Ray: 2.40.0 Python: 3.10.12 This process")
    assert "\n" not in str(e.value)


def test_native_stderr_held_writes_what_it_held_unless_dropped(capfd):
    with tuner._native_stderr_held():
        os.write(2, b"kept line\n")
        assert "kept line" not in capfd.readouterr().err  # held back while inside
    assert "kept line" in capfd.readouterr().err
    with tuner._native_stderr_held() as held:
        os.write(2, b"dropped line\n")
        held.drop = True
    assert "dropped line" not in capfd.readouterr().err
