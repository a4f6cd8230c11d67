"""The run directory: what an interrupted search resumes with."""

from __future__ import annotations

import json

import pytest
import yaml

from mil_tune.config import dump_experiment
from mil_tune.errors import ConfigError
from mil_tune.pipeline.rundir import EXPERIMENT_FILE, RUN_STATE, resume_experiment
from tests.helpers import experiment, files_of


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
    """Its steps were decided on one seed per mask; today's pooled default would ask for more seeds."""
    run = tmp_path / "old"
    _interrupted(run, experiment("toy"))
    saved = yaml.safe_load((run / EXPERIMENT_FILE).read_text())
    for key in ("decision", "min_repeats", "max_repeats", "confidence", "tie"):
        saved["search"].pop(key, None)
    (run / EXPERIMENT_FILE).write_text(yaml.safe_dump(saved, sort_keys=False))
    assert experiment("toy").search.decision == "pooled"  # the default it must not pick up
    assert resume_experiment(run).search.decision == "mean"
    from mil_tune.run import experiment_from_args, parser  # a resume's flags (--tracking-uri) used to drop it

    resumed, opts = experiment_from_args(parser().parse_args(
        ["--resume", "--output", str(run), "--tracking-uri", f"sqlite:///{tmp_path / 'new.db'}"]))
    assert resumed.search.decision == "mean" and opts.retrack


def test_resume_goes_on_with_the_cache_the_search_started_with(tmp_path, monkeypatch):
    """Its data and, by default, its training store are there: resumed elsewhere, the search would synthesize
    the data again and retrain what the store holds."""
    from mil_tune.pipeline.rundir import RunDir
    from mil_tune.run import experiment_from_args, parser

    run = RunDir(tmp_path / "run", resume=False)
    run.create(experiment("toy"), tmp_path / "mine")
    run.mark("interrupted")

    def cache_of(*flags: str):
        return experiment_from_args(parser().parse_args(["--resume", "--output", str(run.path), *flags]))[1].cache_dir

    assert cache_of() == tmp_path / "mine"
    assert cache_of("--cache", str(tmp_path / "other")) == tmp_path / "other"  # a moved cache, named
    (run.path / RUN_STATE).write_text(json.dumps({"status": "interrupted", "attempt": 1}))  # recorded no cache
    monkeypatch.chdir(tmp_path)
    assert cache_of() == tmp_path.resolve() / "runs" / "cache"  # the default, as before


def test_a_corrupt_experiment_file_is_still_named(tmp_path):
    run = tmp_path / "bad"
    _interrupted(run, experiment("toy"))
    (run / EXPERIMENT_FILE).write_text("search: [unclosed\n")
    with pytest.raises(ConfigError, match="experiment.yaml"):
        resume_experiment(run)


GOOD_TRIAL = {"index": 1, "attempt": 1, "mask": "1100", "repeat": 0, "variant": "none", "val_loss": 0.5}
DAMAGED = [  # (file, its text, what the one line says)
    ("trials.jsonl", json.dumps(GOOD_TRIAL) + '\n{"index": 2, "mask": "11', "line 2: not JSON (truncated?)"),
    ("trials.jsonl", "\udcff garbage \x00\n", "trials.jsonl cannot be read as text"),
    ("trials.jsonl", "garbage\n", "line 1: not JSON"),
    ("trials.jsonl", json.dumps({**GOOD_TRIAL, "index": "1"}) + "\n", "line 1: no int 'index'"),
    ("trials.jsonl", json.dumps({**GOOD_TRIAL, "mask": "12"}) + "\n", "line 1: not a trial record (mask '12')"),
    ("trials.jsonl", "[1, 2]\n", "line 1: not a trial record"),
    ("trials.jsonl", (json.dumps(GOOD_TRIAL) + "\n") * 2, "line 2: trial 1 is recorded a second time (line 1)"),
    ("trials.jsonl", json.dumps({**GOOD_TRIAL, "val_loss": "abc"}) + "\n", "line 1: val_loss 'abc' is not a number"),
    ("trials.jsonl", json.dumps({**GOOD_TRIAL, "val_loss": True}) + "\n", "line 1: val_loss 'True' is not a number"),
    ("run.json", "[]", "run.json is not a mil_tune search"),
    ("run.json", "null", "run.json is not a mil_tune search"),
    ("run.json", '{"attempt": "two"}', "records no attempt number (attempt: 'two')"),
    ("run.json", '{"attempt": 0}', "records no attempt number (attempt: 0)"),
    ("run.json", '{"attempt": 1, "mlflow": "zzz"}', "records no MLflow ids (mlflow: zzz)"),
    ("run.json", '{"attempt": 1, "cache": 3}', "records no cache folder (cache: 3)"),
    ("run.json", '{"attempt": 1', "run.json is not valid JSON"),
    # a file a search keeps replaced by a folder, or a folder by a file: refused before Ray, not 16 s into it
    ("search_state.json/", "", "search_state.json is not a file (a search keeps its search_state.json there)"),
    ("tune", "a file", "tune is not a folder (a search keeps its tune/ there)"),
    ("tune/attempt-3/", "", "records attempt 1, but"),  # an older run.json: its next attempt exists already
]


@pytest.mark.parametrize("name, text, message", DAMAGED, ids=[f"{d[0]}-{i}" for i, d in enumerate(DAMAGED)])
def test_a_damaged_run_directory_is_refused_before_anything_changes(name, text, message, tmp_path, capsys):
    """--resume on a run directory whose state a crash, a full disk or a hand truncated: one line, exit 2,
    every file as it was (nothing started, the attempt not counted)."""
    from mil_tune.run import main

    run = tmp_path / "run"
    _interrupted(run, experiment("toy"))
    if name.endswith("/"):
        (run / name).mkdir(parents=True)
    else:
        (run / name).write_text(text, errors="surrogateescape")
    before = files_of(run)
    assert main(["--resume", "--output", str(run), "--cache", str(tmp_path / "cache")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err, err
    assert files_of(run) == before
    assert not (tmp_path / "cache").exists()


def test_an_experiment_file_edited_after_the_search_began_is_refused_on_resume(tmp_path, capsys):
    """Its trials were trained under the first file: resuming under another (here another seed, so other
    data) would append new trials to them, and one summary would mix both."""
    from mil_tune.pipeline.rundir import RunDir
    from mil_tune.run import main

    run = RunDir(tmp_path / "run", False)
    run.create(experiment("toy"), tmp_path / "cache")
    run.mark("interrupted")
    assert resume_experiment(run.path).seed == 0  # unedited, it resumes
    text = (run.path / EXPERIMENT_FILE).read_text()
    (run.path / EXPERIMENT_FILE).write_text(text.replace("\nseed: 0\n", "\nseed: 7\n"))
    before = files_of(run.path)
    assert main(["--resume", "--output", str(run.path), "--cache", str(tmp_path / "cache")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "experiment.yaml was changed after the search began" in err, err
    assert files_of(run.path) == before


def test_a_new_search_is_refused_a_folder_of_other_files(tmp_path, capsys):
    """A user's own files beside a search's would be overwritten (experiment.yaml) or mixed with it."""
    from mil_tune.run import main

    mine = tmp_path / "mine"
    (mine / "sub").mkdir(parents=True)
    (mine / "notes.txt").write_text("my notes")
    before = files_of(tmp_path)
    assert main(["--task", "toy", "--output", str(mine), "--cache", str(tmp_path / "cache")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"--output {mine} is not empty (it holds notes.txt, sub)" in err, err
    assert files_of(tmp_path) == before


def test_a_search_and_a_campaign_do_not_share_a_directory(tmp_path, capsys):
    from mil_tune.compare import main as compare
    from mil_tune.run import main as run

    search, campaign = tmp_path / "search", tmp_path / "campaign"
    _interrupted(search, experiment("toy"))
    campaign.mkdir()
    (campaign / "campaign.json").write_text(json.dumps({"parent_run_id": "abc", "task": "toy", "kind": "compare"}))
    before = files_of(tmp_path)
    assert run(["--task", "toy", "--output", str(campaign)]) == 2
    assert "holds a comparison or a study (campaign.json)" in capsys.readouterr().err
    assert compare(["--task", "toy", "--output", str(search), "--cache", str(tmp_path / "cache")]) == 2
    assert "holds a single search (run.json), not a compare" in capsys.readouterr().err
    assert files_of(tmp_path) == before


def test_resuming_another_experiments_trials_is_refused(cache_dir, tmp_path, capsys):
    """trap's experiment.yaml (3 modalities) put into a toy search's directory (4-bit masks)."""
    from mil_tune.run import main

    run = tmp_path / "run"
    _interrupted(run, experiment("trap"))
    (run / "trials.jsonl").write_text(json.dumps(GOOD_TRIAL) + "\n")
    before = files_of(run)
    assert main(["--resume", "--output", str(run), "--cache", str(cache_dir)]) == 2
    err = capsys.readouterr().err.strip()
    assert "trial 1 has the 4-bit mask 1100, but the experiment has 3 modalities" in err and len(err.splitlines()) == 1
    assert files_of(run) == before


@pytest.mark.parametrize("state, said", [({"trainings": 3}, True), ({"trainings": 2}, False), ({}, False),
                                         ({"trainings": "3"}, False), (None, False)],
                         ids=["lost", "all-held", "no-count", "not-a-count", "no-state"])
def test_a_trials_file_shorter_than_the_decisions_is_said(state, said, tmp_path):
    """search_state.json's decisions were made from more trials than trials.jsonl holds (an emptied or older
    copy): the resume replays what it holds and trains the rest again, so it says so; else nothing."""
    from mil_tune.pipeline.rundir import lost_trials

    (tmp_path / "trials.jsonl").write_text((json.dumps(GOOD_TRIAL) + "\n")
                                           + json.dumps({**GOOD_TRIAL, "index": 2}) + "\n")
    if state is not None:
        (tmp_path / "search_state.json").write_text(json.dumps(state))
    line = lost_trials(tmp_path)
    assert (line is not None) == said
    assert not said or line == (f"{tmp_path / 'trials.jsonl'} holds 2 trials, but search_state.json counts 3 "
                                "trainings: the search replays the 2 and trains the rest again (from the training "
                                "store where it has them)")


def test_a_moved_run_folder_reads_its_own_checkpoints(tmp_path):
    """trials.jsonl records absolute checkpoint paths: a folder moved or copied read the old folder's (or
    failed once it was gone). A checkpoint in this folder's tune/ is read from there; others stay."""
    from mil_tune.pipeline.rundir import read_trials

    run = tmp_path / "moved"
    here = run / "tune" / "attempt-1" / "train_mask_1" / "checkpoint_000000"
    here.mkdir(parents=True)
    old = str(tmp_path / "old" / "tune" / "attempt-1" / "train_mask_1" / "checkpoint_000000")
    rows = [{"index": 1, "mask": "11", "repeat": 0, "variant": "none", "val_loss": 0.1, "checkpoint": old},
            {"index": 2, "mask": "10", "repeat": 0, "variant": "none", "val_loss": 0.2,
             "checkpoint": str(tmp_path / "old" / "tune" / "attempt-1" / "train_mask_2" / "checkpoint_000000")},
            {"index": 3, "mask": "01", "repeat": 0, "variant": "none", "val_loss": 0.3,
             "checkpoint": "s3://bucket/runs/x-attempt-1/train_mask_3/checkpoint_000000"}]
    (run / "trials.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert [t["checkpoint"] for t in read_trials(run / "trials.jsonl")] == [
        str(here), rows[1]["checkpoint"], rows[2]["checkpoint"]]
