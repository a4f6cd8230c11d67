"""A campaign (a comparison, a study) logs where the experiment's `tracking` section says, as `run` does."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from mil_tune.campaign import OFFLINE, Campaign, CampaignPlan
from tests.helpers import experiment, files_of, truncated_database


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


DAMAGED = [  # (file in the campaign's folder, its text, what the one line says)
    ("campaign.json", "{", "campaign.json is not valid JSON"),
    ("campaign.json", '{"parent_run_id": 7}', "campaign.json names no MLflow run (parent_run_id: 7)"),
    ("campaign.json", '{"parent_run_id": "p", "wall_before_s": NaN}',
     "campaign.json: wall_before_s nan is not a number of seconds"),
    # another kind of campaign's folder: its parent run would be reopened, and closed as this one ends
    ("campaign.json", '{"parent_run_id": "p", "task": "toy", "kind": "fidelity"}',
     "holds a fidelity campaign, not a compare; choose another --output"),
    ("comparison.json/x", "", "comparison.json is not a file (a compare writes its comparison.json there)"),
    ("seed100", "a file", "seed100 is not a folder (a compare keeps the searches of seed100 there)"),
    ("mlflow.db", "TRUNCATED", "mlflow.db is damaged (database disk image is malformed)"),
    ("seed100/MIL/summary.json", '{"mask": ', "seed100/MIL/summary.json is not valid JSON"),
    ("seed100/MIL/summary.json", "[]", "summary.json is not a search summary"),
]


@pytest.mark.parametrize("name, text, message", DAMAGED, ids=[f"{d[0]}-{i}" for i, d in enumerate(DAMAGED)])
def test_a_damaged_campaign_folder_is_refused_before_anything_changes(name, text, message, tmp_path, capsys):
    """A comparison rerun (to extend or resume it) over a folder whose state is damaged: one line, exit 2,
    before Ray or MLflow start, every file as it was."""
    import json

    from mil_tune.compare import main

    out = tmp_path / "c"
    (out / name).parent.mkdir(parents=True)
    if text == "TRUNCATED":
        truncated_database(out / name)
    else:
        (out / name).write_text(text)
    if name != "campaign.json":
        (out / "campaign.json").write_text(json.dumps({"parent_run_id": "p", "task": "toy", "kind": "compare"}))
    before = files_of(out)
    start = time.time()
    assert main(["--task", "toy", "--output", str(out), "--cache", str(tmp_path / "cache")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err, err
    assert files_of(out) == before and time.time() - start < 30


@pytest.mark.parametrize("command, held", [("compare", ["notes.txt", "photos/a.jpg"]),
                                           ("studies", ["MIL/summary.json", "baselines/run.json"])])
def test_a_campaign_refuses_a_folder_of_other_files(command, held, tmp_path, capsys):
    """A comparison wrote its seeds among a user's own files, and a study into a comparison's seed folder
    (beside its MIL/ and baselines/): a folder without a campaign's state must be new or empty."""
    from mil_tune.cli import main

    out = tmp_path / "c"
    for name in held:
        (out / name).parent.mkdir(parents=True, exist_ok=True)
        (out / name).write_text("{}")
    before = files_of(out)
    argv = {"compare": ["compare"], "studies": ["studies", "ordering"]}[command]
    assert main([*argv, "--task", "toy", "--output", str(out), "--cache", str(tmp_path / "cache")]) == 2
    err = capsys.readouterr().err.strip()
    first = sorted(p.split("/")[0] for p in held)
    assert err == (f"mil_tune: error: --output {out} is not empty and holds no comparison or study (it holds "
                   f"{', '.join(first)}); give a new or empty folder"), err
    assert files_of(out) == before and not (tmp_path / "cache").exists()


def test_a_campaign_in_the_data_cache_is_refused(tmp_path, capsys):
    from mil_tune.compare import main

    cache = tmp_path / "cache"
    cache.mkdir()
    assert main(["--task", "toy", "--output", str(cache / "c"), "--cache", str(cache)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"--output {cache / 'c'} lies in the data cache {cache}" in err, err
    assert not (cache / "c").exists()


def test_a_parent_run_the_store_lacks_is_said_and_replaced(tmp_path, capsys):
    """campaign.json names a run that this MLflow store does not have (the mlflow.db deleted, or another
    server): the campaign says so and logs to a new parent instead of to nothing."""
    import json

    from mil_tune.campaign import _open_parent

    c = _campaign(tmp_path)
    c.out.mkdir()
    (c.out / "campaign.json").write_text(json.dumps({"parent_run_id": "f" * 32, "task": "toy", "kind": "compare"}))
    _open_parent(c, {})
    assert "has no run ffff" in capsys.readouterr().err and c.parent != "f" * 32
    assert c.client.get_run(c.parent).info.run_name == "compare-toy"
    assert json.loads((c.out / "campaign.json").read_text())["parent_run_id"] == c.parent
    _open_parent(c, {})  # a rerun reopens it, quietly
    assert capsys.readouterr().err == ""
    assert json.loads((c.out / "campaign.json").read_text())["parent_run_id"] == c.parent


@pytest.mark.parametrize("sets", [
    {"search__decision": "mean", "search__repeats": 3},  # repeats: not for random and optuna
    {"search__rule": "cyclic", "search__order": ["distractor", "goal_copy", "goal", "proprio"]},  # cyclic only
    {"search__searcher": "fixed", "search__mask": "proprio=1,goal=1,goal_copy=0,distractor=0"},  # fixed only
    {"search__tie": "fewer"},  # sequential only: not for MIL-paper's mean decisions
])
def test_every_search_of_a_campaign_fits_a_file_whose_search_section_fits_only_its_own(sets, tmp_path):
    from mil_tune.compare import search_changes
    from mil_tune.methods import METHODS

    c = _campaign(tmp_path, **sets)
    runs = search_changes([METHODS["MIL-paper"], METHODS["MIL"]], ["coord_descent", "random", "optuna", "exhaustive"],
                          c.experiment)
    searches = {name: c.search_experiment(100, **changes).search for name, changes in runs}
    assert searches["random"].repeats == 1 and searches["random"].mask is None and searches["optuna"].order is None
    assert searches["MIL"].searcher == "coord_descent" and searches["MIL"].mask is None
    assert searches["MIL-paper"].rule == "cyclic" and searches["MIL-paper"].order == c.experiment.search.order
    assert searches["exhaustive"].repeats == c.experiment.search.repeats  # it trains seeds per mask, as the file's
    assert searches["MIL"].tie == c.experiment.search.tie
