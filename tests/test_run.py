"""End to end: the CLI and `run_search` on the toy task, MLflow's record, your own data, resume."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from mlflow.tracking import MlflowClient

from mil_tune.run import main
from mil_tune.search import SearchOptions, run_search

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def toy_search(ray_session, cache_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("search") / "run"
    summary = run_search(SearchOptions(task="toy", output=str(out), cache=str(cache_dir), quiet=True))
    return summary


def test_coord_descent_finds_the_toy_oracle_within_m_plus_1_per_pass(toy_search):
    s = toy_search
    assert s["mask"] == {"proprio": 1, "goal": 1, "goal_copy": 0, "distractor": 0}
    assert s["found_oracle"] is True
    m = len(s["modalities"])
    passes = max(h["pass"] for h in s["mask_history"]) + 1
    assert s["trainings"] <= passes * (m + 1)
    assert s["trainings"] == s["trials"] == len({t["mask"] for t in s["trial_table"]})  # reuse: none twice
    assert s["test"]["success_rate"] >= 0.9
    for key in ("task", "searcher", "seed", "modalities", "mask", "oracle_mask", "val_loss", "trials",
                "trainings", "wall_s", "mask_history", "test", "mlflow"):
        assert key in s
    on_disk = json.loads((Path(s["output"]) / "summary.json").read_text())
    assert on_disk["mask"] == s["mask"]
    assert (Path(s["output"]) / "plots" / "mask_history.png").stat().st_size > 1000


def test_mlflow_run_structure(toy_search):
    info = toy_search["mlflow"]
    client = MlflowClient(info["tracking_uri"])
    runs = client.search_runs([info["experiment_id"]], max_results=100)
    parent = [r for r in runs if r.info.run_id == info["parent_run_id"]][0]
    children = [r for r in runs if r.data.tags.get("mlflow.parentRunId") == info["parent_run_id"]]
    assert len(children) == toy_search["trials"]
    assert all(r.info.status == "FINISHED" for r in runs)
    assert parent.data.params["searcher"] == "coord_descent"
    assert parent.data.params["final_mask"] == "1100"
    hist = client.get_metric_history(parent.info.run_id, "step_val_loss")
    assert len(hist) == len(toy_search["mask_history"])
    assert [m.value for m in client.get_metric_history(parent.info.run_id, "mask.goal_copy")][-1] == 0
    arts = {a.path for a in client.list_artifacts(parent.info.run_id)}
    assert {"summary.json", "mask_history.png"} <= arts
    child = children[0]
    assert set(child.data.params) >= {"mask.proprio", "mask.goal", "mask.goal_copy", "mask.distractor", "repeat"}
    epochs = client.get_metric_history(child.info.run_id, "train_loss")
    assert len(epochs) > 3 and epochs[0].step == 0


def test_same_seed_same_search(toy_search, cache_dir, tmp_path, ray_session):
    again = run_search(SearchOptions(task="toy", output=str(tmp_path / "again"), cache=str(cache_dir), quiet=True))
    assert again["mask_history"] == toy_search["mask_history"]


def test_comparison_searchers_share_the_accounting(ray_session, cache_dir, tmp_path):
    s = run_search(SearchOptions(searcher="random", task="toy", num_samples=3, max_epochs=15, output=str(
        tmp_path / "r"), cache=str(cache_dir), quiet=True))
    assert s["trials"] == 3 and s["trainings"] == 3 and len(s["mask_history"]) == 3
    assert s["mask"] == {n: int(b) for n, b in zip(s["modalities"], min(
        s["trial_table"], key=lambda t: t["val_loss"])["mask"])}
    f = run_search(SearchOptions(searcher="fixed", mask="proprio=1,goal=1,goal_copy=0,distractor=0", repeats=2,
                                 task="toy", max_epochs=15, output=str(tmp_path / "f"), cache=str(cache_dir),
                                 quiet=True))
    assert f["trials"] == 2 and len(f["test"]["per_repeat"]) == 2


def test_bring_your_own_data_yaml(ray_session, toy_config, tmp_path):
    # A user's files: other key names, paths relative to the YAML file, a test split, the dynamics loss.
    data = tmp_path / "mine" / "demos"
    data.mkdir(parents=True)
    for split in ("train", "val", "test"):
        shutil.copy(toy_config.splits[split], data / f"{split}.hdf5")
    cfg = {"data": {"train": "demos/train.hdf5", "val": "demos/val.hdf5", "test": "demos/test.hdf5"},
           "modalities": {"proprio": ["pos", "vel"], "target": ["goal"], "marker": ["goal_marker"]},
           "validation": {"loss": "dynamics", "state_keys": ["pos"]},
           "oracle_mask": {"proprio": 1, "target": 1, "marker": 0}}
    path = tmp_path / "mine" / "config.yaml"
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    s = run_search(SearchOptions(config=str(path), max_epochs=40, output=str(tmp_path / "out"), quiet=True))
    assert s["modalities"] == ["proprio", "target", "marker"]
    assert s["validation_loss"] == "dynamics"
    assert s["mask"] == {"proprio": 1, "target": 1, "marker": 0}
    assert s["test"]["offline_action_loss"] >= 0


@pytest.mark.parametrize("argv, message", [
    (["--searcher", "bayes"], "invalid choice: 'bayes'"),
    (["--task", "kitchen"], "invalid choice: 'kitchen'"),
    (["--searcher", "fixed", "--task", "toy"], "needs --mask"),
    (["--searcher", "fixed", "--task", "toy", "--mask", "proprio=1,goal=1"], "does not name modality 'goal_copy'"),
    (["--searcher", "fixed", "--task", "toy", "--mask", "proprio=1,goal=1,goal_copy=0,distractor=0,lidar=1"],
     "unknown modality 'lidar'"),
    (["--task", "toy", "--task-option", "n_trains=3"], "has no option 'n_trains'"),
    (["--task", "toy", "--repeats", "0"], "--repeats must be at least 1"),
    (["--searcher", "optuna", "--task", "toy", "--repeats", "2"], "--repeats applies to"),
    (["--config", "/nonexistent/config.yaml"], "cannot read config"),
])
def test_bad_cli_input_is_one_line_and_exit_2(argv, message, capsys, tmp_path):
    extra = ["--output", str(tmp_path / "out")]
    if "--config" not in argv:
        extra += ["--cache", str(tmp_path / "cache"), "--task-option", "n_train=5"]
    try:
        code = main([*argv, *extra])
    except SystemExit as e:  # argparse's own errors
        code = e.code
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert err.splitlines() == [f"mil_tune: error: {err.split('error: ', 1)[1]}"] and message in err
    assert not (tmp_path / "out").exists(), "nothing is written for bad input"


def _cli(*args: str, **kw) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen([sys.executable, "-m", "mil_tune.run", *args], cwd=kw.pop("cwd", ROOT), env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def test_corrupt_data_through_the_cli(tmp_path):
    from tests.helpers import write_config

    path = write_config(tmp_path)
    (tmp_path / "demos" / "val.hdf5").write_bytes(b"\x00garbage" * 100)
    proc = _cli("--config", str(path), "--output", str(tmp_path / "out"))
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 2
    assert err.strip().splitlines() == [f"mil_tune: error: val split: {tmp_path}/demos/val.hdf5 is not a readable "
                                        "HDF5 file"]


def test_interrupted_search_resumes(tmp_path, cache_dir):
    out = tmp_path / "run"
    opts = ["--task", "toy", "--cache", str(cache_dir), "--output", str(out), "--max-concurrent", "2"]
    proc = _cli(*opts, start_new_session=True)
    state = out / "search_state.json"
    deadline = time.time() + 240
    while time.time() < deadline:
        if state.exists() and len(json.loads(state.read_text())["mask_history"]) >= 2:
            break
        time.sleep(0.5)
    else:
        proc.kill()
        pytest.fail("the search made no progress")
    os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130 or "interrupted" in err, err[-2000:]
    assert json.loads((out / "run.json").read_text())["status"] == "interrupted"
    decided = json.loads(state.read_text())["mask_history"]
    info = json.loads((out / "run.json").read_text())["mlflow"]
    client = MlflowClient(info["tracking_uri"])
    assert all(r.info.status != "RUNNING" for r in client.search_runs([info["experiment_id"]]))

    proc = _cli("--resume", "--output", str(out))
    stdout, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mask_history"][:len(decided)] == decided  # finished work was kept, not redone
    assert summary["mask"] == {"proprio": 1, "goal": 1, "goal_copy": 0, "distractor": 0}
    runs = client.search_runs([info["experiment_id"]])
    assert all(r.info.status in ("FINISHED", "KILLED") for r in runs)
    assert len([r for r in runs if r.info.status == "FINISHED" and "mlflow.parentRunId" in r.data.tags]) == \
        summary["trials"]
