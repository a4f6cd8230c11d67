"""The searcher inside a real Tuner: pairs run concurrently, a failing trial does not stop the search."""

from __future__ import annotations

import os
import time
import uuid
from pathlib import Path

from ray import tune

from searchers import CoordinateDescentSearcher, build_searcher

LOSSES = {"111": 0.5, "011": 0.8, "101": 2.0, "110": 0.1, "010": 0.9, "100": 0.6}


def scripted(config, barrier: str | None = None):
    """With `barrier`, a trial waits (up to a minute) until two trials have started: two trials run
    concurrently overlap whatever the machine's load, and two run one after the other do not."""
    bits = "".join(str(config["mask"][n]) for n in "abc")
    start = time.time()
    if barrier is not None:
        (Path(barrier) / f"{bits}-{uuid.uuid4().hex}").touch()
        while len(os.listdir(barrier)) < 2 and time.time() - start < 60:
            time.sleep(0.05)
    if bits == "110":
        raise RuntimeError("this mask's training diverged")
    tune.report({"val_loss": LOSSES.get(bits, 1.0), "mask": bits, "start": start, "end": time.time()})


def test_coord_descent_in_tuner_with_a_failing_trial(ray_session, tmp_path):
    searcher = CoordinateDescentSearcher(list("abc"), metric="val_loss", mode="min")
    barrier = tmp_path / "started"
    barrier.mkdir()
    tuner = tune.Tuner(  # half a CPU each: the suite's Ray has one (conftest), and these trials only wait
        tune.with_resources(tune.with_parameters(scripted, barrier=str(barrier)), {"cpu": 0.5}),
        tune_config=tune.TuneConfig(search_alg=searcher, num_samples=-1, max_concurrent_trials=2, reuse_actors=True),
        run_config=tune.RunConfig(storage_path=str(tmp_path), name="t", verbose=0),
    )
    results = tuner.fit()
    # 110 failed: it counts as an infinite loss, so bit c stays on and 111 is kept.
    assert searcher.algo.finished
    assert searcher.algo.mask == (1, 1, 1)
    errors = [r for r in results if r.error is not None]
    assert len(errors) == 1
    first_two = sorted((r for r in results if r.error is None), key=lambda r: r.metrics["start"])[:2]
    assert {r.metrics["mask"] for r in first_two} == {"011", "111"}
    # The pair Psi^0 / Psi^1 of the first comparison overlapped in time.
    a, b = first_two
    assert a.metrics["start"] < b.metrics["end"] and b.metrics["start"] < a.metrics["end"]


def test_optuna_resumes_with_the_trials_done(ray_session, tmp_path):
    done = [((1, 1, 1), 0, "none", 0.5), ((0, 1, 1), 0, "none", float("inf"))]
    plan = build_searcher("optuna", list("abc"), seed=0, num_samples=4, done=done)
    assert plan.num_samples == 2
    tuner = tune.Tuner(tune.with_resources(scripted, {"cpu": 1}), param_space=plan.param_space,
                       tune_config=tune.TuneConfig(search_alg=plan.search_alg, num_samples=plan.num_samples,
                                                   max_concurrent_trials=2),
                       run_config=tune.RunConfig(storage_path=str(tmp_path), name="o", verbose=0))
    results = tuner.fit()
    assert len(results) == 2  # the budget counts the two trials done before
