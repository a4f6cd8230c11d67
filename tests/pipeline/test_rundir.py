"""The run directory: what an interrupted search resumes with."""

from __future__ import annotations

import json

import pytest
import yaml

from mil_tune.config import dump_experiment
from mil_tune.errors import ConfigError
from mil_tune.pipeline.rundir import EXPERIMENT_FILE, RUN_STATE, resume_experiment
from tests.helpers import experiment


def _interrupted(path, exp) -> None:
    path.mkdir()
    dump_experiment(exp, path / EXPERIMENT_FILE)
    (path / RUN_STATE).write_text(json.dumps({"status": "interrupted", "attempt": 1}))


def test_a_run_resumes_with_the_decision_rule_it_started_with(tmp_path):
    _interrupted(tmp_path / "seq", experiment("toy", search__decision="sequential", search__max_repeats=3))
    resumed = resume_experiment(tmp_path / "seq")
    assert resumed.search.decision == "sequential" and resumed.search.max_repeats == 3
    _interrupted(tmp_path / "mean", experiment("toy", search__decision="mean"))
    assert resume_experiment(tmp_path / "mean").search.decision == "mean"


def test_a_run_written_before_decisions_resumes_on_one_seed_per_mask(tmp_path):
    """Its steps were decided on one seed per mask; today's sequential default would ask for more seeds."""
    run = tmp_path / "old"
    _interrupted(run, experiment("toy"))
    saved = yaml.safe_load((run / EXPERIMENT_FILE).read_text())
    for key in ("decision", "min_repeats", "max_repeats", "confidence", "tie"):
        saved["search"].pop(key, None)
    (run / EXPERIMENT_FILE).write_text(yaml.safe_dump(saved, sort_keys=False))
    assert experiment("toy").search.decision == "sequential"  # the default it must not pick up
    assert resume_experiment(run).search.decision == "mean"


def test_a_corrupt_experiment_file_is_still_named(tmp_path):
    run = tmp_path / "bad"
    _interrupted(run, experiment("toy"))
    (run / EXPERIMENT_FILE).write_text("search: [unclosed\n")
    with pytest.raises(ConfigError, match="experiment.yaml"):
        resume_experiment(run)
