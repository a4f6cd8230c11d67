"""A campaign (a comparison, a study) logs where the experiment's `tracking` section says, as `run` does."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from mil_tune.campaign import OFFLINE, Campaign, CampaignPlan
from tests.helpers import experiment


def _campaign(tmp_path: Path, **sets: object) -> Campaign:
    exp = experiment("toy", **sets)
    return Campaign("compare", CampaignPlan(exp, None, ["proprio", "goal"], OFFLINE), tmp_path / "c")


def test_a_campaign_and_its_searches_use_the_experiments_tracking_section(tmp_path):
    c = _campaign(tmp_path, tracking__uri="http://127.0.0.1:5077", tracking__experiment="mine",
                  tracking__wait_for_server_s=3.0)
    assert (c.tracking.uri, c.tracking.experiment, c.tracking.wait_for_server_s) == ("http://127.0.0.1:5077",
                                                                                     "mine", 3.0)
    assert c.search_experiment(2).tracking == c.tracking
    default = _campaign(tmp_path).tracking
    assert default.uri == f"sqlite:///{tmp_path / 'c' / 'mlflow.db'}" and default.experiment == "mil_tune-compare-toy"


@pytest.mark.parametrize("module", ["compare", "studies"])
def test_an_unreachable_tracking_server_stops_a_campaign_before_it_writes(module, tmp_path, capsys):
    import importlib

    main = importlib.import_module(f"mil_tune.{module}").main
    argv = ["--task", "toy", "--set", "tracking.uri=http://127.0.0.1:1", "--output", str(tmp_path / "c"),
            "--cache", str(tmp_path / "cache")]
    start = time.time()
    assert main((["fidelity"] if module == "studies" else []) + argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "tracking.uri http://127.0.0.1:1: no MLflow server answers" in err, err
    assert time.time() - start < 30 and not (tmp_path / "c").exists()
