"""End to end: the CLI and `run_search` on the toy task, MLflow's record, your own data, resume."""

from __future__ import annotations

import json
import os
import re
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
from tests.helpers import files_of, search, unwritable

ROOT = Path(__file__).resolve().parents[1]
ORACLE = {"proprio": 1, "goal": 1, "goal_copy": 0, "distractor": 0}


@pytest.fixture(scope="module")
def toy_search(ray_session, cache_dir, tmp_path_factory):
    # 40 epochs, not toy's 200: 25 already find its oracle, at 100 % test success. A store of its own: the search
    # trains all its policies, and the replay and the resume below, which must decide as it did, read them back.
    root = tmp_path_factory.mktemp("search")
    return search("toy", root / "run", cache_dir, train__max_epochs=40, store__enabled=True,
                  store__path=str(root / "store"))


def test_coord_descent_finds_the_toy_oracle_within_m_plus_1_per_pass(toy_search):
    s = toy_search
    assert s["mask"] == ORACLE and s["found_oracle"] is True
    m = len(s["modalities"])
    passes = max(h["pass"] for h in s["mask_history"]) + 1
    assert s["trainings"] <= passes * (m + 1)
    assert s["trainings"] == s["trials"] == len({t["mask"] for t in s["trial_table"]})  # reuse: none twice
    assert [t["index"] for t in s["trial_table"]] == list(range(1, s["trials"] + 1))
    ends = sorted(s["trial_table"], key=lambda t: t["ended"])
    assert all(0 < a["search_s"] <= b["search_s"] <= s["wall_s"] for a, b in zip(ends, ends[1:]))
    assert s["test"]["success_rate"] >= 0.9
    for key in ("task", "searcher", "seed", "modalities", "mask", "oracle_mask", "val_loss", "trials",
                "trainings", "wall_s", "mask_history", "test", "mlflow", "experiment"):
        assert key in s
    on_disk = json.loads((Path(s["output"]) / "summary.json").read_text())
    assert on_disk["mask"] == s["mask"]
    assert (Path(s["output"]) / "plots" / "mask_history.png").stat().st_size > 1000


def _check_epoch_order(client: MlflowClient, run_id: str, key: str) -> list:
    """MLflow does not promise the order of a history: sort by step, then the times must follow."""
    hist = sorted(client.get_metric_history(run_id, key), key=lambda m: m.step)
    assert [m.step for m in hist] == list(range(len(hist)))
    assert all(a.timestamp <= b.timestamp for a, b in zip(hist, hist[1:]))
    return hist


def test_mlflow_run_structure(toy_search, tmp_path):
    info = toy_search["mlflow"]
    client = MlflowClient(info["tracking_uri"])
    runs = client.search_runs([info["experiment_id"]], max_results=100)
    parent = [r for r in runs if r.info.run_id == info["parent_run_id"]][0]
    children = [r for r in runs if r.data.tags.get("mlflow.parentRunId") == info["parent_run_id"]]
    assert len(children) == toy_search["trials"]
    assert all(r.info.status == "FINISHED" for r in runs)
    assert parent.data.params["search.searcher"] == "coord_descent" and parent.data.params["train.max_epochs"]
    assert parent.data.params["final_mask"] == "1100"
    assert len(client.get_metric_history(parent.info.run_id, "step_val_loss")) == len(toy_search["mask_history"])
    last = max(client.get_metric_history(parent.info.run_id, "mask.goal_copy"), key=lambda m: m.step)
    assert last.value == 0
    arts = {a.path for a in client.list_artifacts(parent.info.run_id)}
    assert {"summary.json", "mask_history.png", "experiment.yaml", "export"} <= arts
    logged = Path(client.download_artifacts(parent.info.run_id, "summary.json", str(tmp_path)))
    assert logged.read_bytes() == (Path(toy_search["output"]) / "summary.json").read_bytes()  # one file, timings in
    assert set(json.loads(logged.read_text())["timings"]) >= {"tune_s", "test_s", "report_s"}
    exported = {a.path for a in client.list_artifacts(parent.info.run_id, "export")}
    assert exported == {f"export/{n}" for n in ("obs_keys.yaml", "obs_keys.json", "robomimic.json", "lerobot.json")}
    assert parent.data.tags["mlflow.source.name"] and parent.data.tags["mil_tune.run_dir"] == toy_search["output"]
    child = children[0]
    assert set(child.data.params) >= {"mask.proprio", "mask.goal", "mask.goal_copy", "mask.distractor", "repeat"}
    for key in ("train_loss", "val_loss"):
        assert len(_check_epoch_order(client, child.info.run_id, key)) > 3


def test_datasets_are_mlflow_inputs(toy_search):
    info = toy_search["mlflow"]
    client = MlflowClient(info["tracking_uri"])
    parent = client.get_run(info["parent_run_id"])
    names = {d.dataset.name: d for d in parent.inputs.dataset_inputs}
    assert set(names) == {"toy-train", "toy-val"}
    assert {t.value for d in names.values() for t in d.tags} == {"training", "validation"}
    assert all(len(d.dataset.digest) == 16 and "train" in d.dataset.source or "val" in d.dataset.source
               for d in names.values())
    child = client.search_runs([info["experiment_id"]], f"tags.mlflow.parentRunId = '{info['parent_run_id']}'")[0]
    assert {d.dataset.digest for d in child.inputs.dataset_inputs} == {d.dataset.digest for d in names.values()}


def test_chosen_policy_is_an_mlflow_model_loaded_in_a_fresh_process(toy_search, cache_dir):
    from mil_tune.data import load_dataset
    from mil_tune.validation import predict_actions
    from trainables import load_policy

    s = toy_search
    model_id = s["mlflow"]["model_id"]
    test_file = Path(s["output"]) / "test_obs.npz"
    from mil_tune.config import builtin_config, load_experiment
    from mil_tune.pipeline.prepare import data_config, make_task

    exp = load_experiment(builtin_config("toy"))
    cfg = data_config(exp, make_task(exp), cache_dir)
    test = load_dataset(cfg, ("train", "test")).splits["test"]
    demo = test.select_demos([0])
    import numpy as np

    np.savez(test_file, **demo.obs)
    code = (f"import mlflow, numpy as np; mlflow.set_tracking_uri({s['mlflow']['tracking_uri']!r}); "
            f"m = mlflow.pyfunc.load_model('models:/{model_id}'); "
            f"obs = dict(np.load({str(test_file)!r})); print(repr(m.predict(obs).tolist()))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert out.returncode == 0, out.stderr[-2000:]
    got = np.array(eval(out.stdout.strip().splitlines()[-1]))  # a list of floats printed by the child
    ckpt = [t for t in s["trial_table"] if t["mask"] == "1100"][0]["checkpoint"]
    want = predict_actions(load_policy(ckpt), demo).numpy()
    assert got.shape == want.shape and np.allclose(got, want, atol=1e-6)


def test_the_resolved_experiment_reproduces_the_search(toy_search, cache_dir, tmp_path, ray_session):
    """Same seed, same search: the experiment.yaml a run wrote, run again, makes the same decisions. It names the
    search's store, and every policy's store key holds everything its training read, so a replay whose
    experiment lost a setting would train anew (and decide otherwise); training's own determinism: test_bc."""
    replay = search(Path(toy_search["experiment"]), tmp_path / "replay", cache_dir, store__enabled=True)
    assert replay["mask_history"] == toy_search["mask_history"] and replay["val_loss"] == toy_search["val_loss"]
    assert replay["from_store"] == toy_search["trainings"] and replay["trainings"] == 0


def test_comparison_searchers_share_the_accounting(ray_session, cache_dir, tmp_path):
    s = search("toy", tmp_path / "r", cache_dir, search__searcher="random", search__num_samples=3,
               train__max_epochs=15)
    assert s["trials"] == 3 and s["trainings"] == 3 and len(s["mask_history"]) == 3
    best = min(s["trial_table"], key=lambda t: t["val_loss"])["mask"]
    assert s["mask"] == {n: int(b) for n, b in zip(s["modalities"], best)}
    assert s["mask_history"][-1]["kept"] == best
    f = search("toy", tmp_path / "f", cache_dir, search__searcher="fixed", search__repeats=2,
               search__mask="proprio=1,goal=1,goal_copy=0,distractor=0", train__max_epochs=15)
    assert f["trials"] == 2 and len(f["test"]["per_repeat"]) == 2


def test_bring_your_own_data_yaml(ray_session, toy_config, tmp_path):
    # A user's files: other key names, paths relative to the YAML file, a test split, the dynamics loss;
    # a data-only file (no other section) is a whole experiment.
    from tests.helpers import toy_as_own_data

    cfg = {**toy_as_own_data(toy_config, tmp_path / "mine"),
           "validation": {"loss": "dynamics", "state_keys": ["pos"]},
           "oracle_mask": {"proprio": 1, "target": 1, "marker": 0}}
    path = tmp_path / "mine" / "config.yaml"
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    s = search(path, tmp_path / "out", None, train__max_epochs=40, search__rule="cyclic", search__max_passes=1)
    assert s["modalities"] == ["proprio", "target", "marker"]
    assert s["validation_loss"] == "dynamics"
    assert s["mask"] == {"proprio": 1, "target": 1, "marker": 0}
    assert s["test"]["offline_action_loss"] >= 0


def test_task_registry_imports_no_simulator_for_toy(tmp_path, cache_dir):
    code = ("import sys; from mil_tune.config import builtin_config, load_experiment; "
            "from mil_tune.pipeline.prepare import load, make_task; import mil_tune.run, mil_tune.compare; "
            "e = load_experiment(builtin_config('toy')); from pathlib import Path; "
            f"load(e, make_task(e), Path({str(cache_dir)!r}), progress=False); "
            "assert 'pybullet' not in sys.modules, 'toy imported pybullet'; print('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-2000:]


@pytest.mark.parametrize("argv, message", [
    (["--searcher", "bayes"], "invalid choice: 'bayes'"),
    (["--task", "kitchen"], "invalid choice: 'kitchen'"),
    (["--searcher", "fixed", "--task", "toy"], "needs search.mask"),
    (["--searcher", "fixed", "--task", "toy", "--mask", "proprio=1,goal=1"],
     "command line: search.mask: mask does not name modality 'goal_copy'"),  # checked against the task's names
    (["--searcher", "fixed", "--task", "toy", "--mask", "proprio=1,goal=1,goal_copy=0,distractor=0,lidar=1"],
     "unknown modality 'lidar'"),
    (["--task", "toy", "--task-option", "n_trains=3"], "has no option 'n_trains'"),
    (["--task", "toy", "--task-option", "n_train=-3"], "option n_train: Input should be greater than 0"),
    (["--task", "toy", "--repeats", "0"], "search.repeats: Input should be greater than 0"),
    (["--searcher", "optuna", "--task", "toy", "--repeats", "2"], "search.repeats applies to"),
    (["--config", "/nonexistent/config.yaml"], "cannot read config"),
    (["--task", "toy", "--set", "train.max_epoch=3"], "unknown key 'train.max_epoch'; did you mean "
                                                      "'train.max_epochs'?"),
    (["--task", "toy", "--set", "policy.head=transformer"], "policy.head: Input should be 'mlp' or 'lstm'"),
    (["--task", "toy", "--set", "train.lr=fast"], "train.lr: Input should be a valid number"),
    (["--task", "toy", "--set", "validation.state_keys=[wrist]"], "command line: validation.state_keys: 'wrist' is "
                                                                  "in no modality"),
    (["--task", "toy", "--set", "validation.score_keys=[wrist]"], "validation.score_keys: 'wrist' is not a state "
                                                                  "key"),
    (["--task", "toy", "--set", "compare.mask_average=[lidar=1]"], "command line: compare.mask_average: mask names "
                                                                   "unknown"),
    (["--task", "toy", "--set", "search.rule=cyclic", "--set", "search.order=[goal,proprio]"],
     "command line: search.order ['goal', 'proprio'] must name each modality once"),
    (["--task", "toy", "--set", "compare.mask_average=[101]"], "command line: compare.mask_average[0]: Input "
                                                               "should be a valid string"),
])
def test_bad_cli_input_is_one_line_and_exit_2(argv, message, capsys, tmp_path):
    extra = ["--output", str(tmp_path / "out")]
    if "--config" not in argv:
        extra += ["--cache", str(tmp_path / "cache")]
    code = main([*argv, *extra]) if "invalid choice" not in message else None
    if code is None:
        with pytest.raises(SystemExit) as e:  # argparse's own errors
            main([*argv, *extra])
        code = e.value.code
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert err.splitlines() == [f"mil_tune: error: {err.split('error: ', 1)[1]}"] and message in err, err
    assert not (tmp_path / "out").exists(), "nothing is written for bad input"


@pytest.mark.parametrize("body, message", [
    ("task: {name: toy}\ntrain: {max_epochs: 0}\n", "x.yaml: train.max_epochs: Input should be greater than 0"),
    ("task: {name: toy}\nvalidaton: {loss: action}\n", "x.yaml: unknown key 'validaton'; did you mean 'validation'?"),
    ("task: {name: toy}\npolicy: {encoders: {rgb: {type: conv, chanels: [8]}}}\n",
     "unknown key 'policy.encoders.rgb.chanels'; did you mean 'policy.encoders.rgb.channels'?"),
    ("task: {name: toy}\nsearch: {eps: -1}\n", "search.eps: Input should be greater than or equal to 0"),
    ("task: {name: toy}\nseed: -1\n", "seed: Input should be greater than or equal to 0"),
    ("data: {train: nope.hdf5, val: nope.hdf5}\nmodalities: {a: [x]}\n", "nope.hdf5 is missing"),
    ("task: [toy]\n", "task: Input should be"),
    ("- just a list\n", "must be a mapping"),
])
def test_bad_experiment_file_names_the_file_and_key(body, message, tmp_path, capsys):
    path = tmp_path / "x.yaml"
    path.write_text(body)
    assert main(["--config", str(path), "--output", str(tmp_path / "out"), "--cache", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err, err
    assert not (tmp_path / "out").exists()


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


def test_resume_in_process_keeps_decisions(ray_session, cache_dir, tmp_path, toy_search, capsys):
    """A search stopped after some trials (here: its trial records cut short) resumes in this process, and
    says that it trains again what search_state.json's decisions were made from."""
    from mil_tune.pipeline import RunOptions, resume_experiment, run_search

    out = tmp_path / "copy"
    shutil.copytree(toy_search["output"], out, ignore=shutil.ignore_patterns("summary.json", "mlflow.db",
                                                                              "mlartifacts"))
    lines = (out / "trials.jsonl").read_text().splitlines()
    (out / "trials.jsonl").write_text("\n".join(lines[:3]) + "\n")
    state = json.loads((out / "run.json").read_text())
    (out / "run.json").write_text(json.dumps({"status": "interrupted", "attempt": state["attempt"]}))
    on_ctrl_c = signal.getsignal(signal.SIGINT)
    s = run_search(resume_experiment(out), RunOptions(output=str(out), cache=str(cache_dir), resume=True,
                                                      quiet=True))
    assert signal.getsignal(signal.SIGINT) is on_ctrl_c  # not Tune's, which ignores Ctrl-C during the test
    assert s["mask_history"] == toy_search["mask_history"]
    # The same trainings; within a step they run concurrently, so their order is the workers' (not compared).
    assert sorted(t["mask"] for t in s["trial_table"]) == sorted(t["mask"] for t in toy_search["trial_table"])
    assert {t["attempt"] for t in s["trial_table"][3:]} == {state["attempt"] + 1}
    counted = json.loads((Path(toy_search["output"]) / "search_state.json").read_text())["trainings"]
    assert (f"mil_tune: warning: {out / 'trials.jsonl'} holds 3 trials, but search_state.json counts {counted} "
            "trainings") in capsys.readouterr().err


def test_a_resume_on_other_data_is_refused_before_ray_starts(toy_search, cache_dir, tmp_path, capsys):
    """A resume on another cache, or one whose split files were replaced, would have trained the rest of the
    search on other data (the helper's case: train.hdf5 replaced by val.hdf5, 0 % at test, exit 0)."""
    out = tmp_path / "copy"
    shutil.copytree(toy_search["output"], out, ignore=shutil.ignore_patterns("summary.json", "mlartifacts"))
    state = json.loads((out / "run.json").read_text())
    assert set(state["data_digests"]) == {"train", "val"}  # what the search began on, by content
    (out / "run.json").write_text(json.dumps({**state, "status": "interrupted",
                                              "data_digests": {**state["data_digests"], "train": "0" * 16}}))
    before = files_of(out)
    assert main(["--resume", "--output", str(out), "--cache", str(cache_dir)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--resume: the train split is not the data the search in" in err, err
    assert files_of(out) == before


def test_a_trial_that_failed_trains_again_on_resume(ray_session, cache_dir, tmp_path, toy_search, capsys):
    """A trial that failed for a reason of the machine (a full disk, a store it could not write) used to be
    replayed as an infinite loss by every resume, so the search could never decide on its mask again."""
    from mil_tune.pipeline import RunOptions, resume_experiment, run_search

    out = tmp_path / "copy"
    shutil.copytree(toy_search["output"], out, ignore=shutil.ignore_patterns("summary.json", "mlflow.db",
                                                                              "mlartifacts"))
    rows = [json.loads(line) for line in (out / "trials.jsonl").read_text().splitlines()]
    rows[1] = {**rows[1], "error": "OSError: [Errno 28] No space left on device", "val_loss": None, "trained": False}
    (out / "trials.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    state = json.loads((out / "run.json").read_text())
    (out / "run.json").write_text(json.dumps({"status": "interrupted", "attempt": state["attempt"]}))
    s = run_search(resume_experiment(out), RunOptions(output=str(out), cache=str(cache_dir), resume=True,
                                                      quiet=True))
    assert f"1 trials that failed before train again (trial {rows[1]['index']}: OSError" in capsys.readouterr().err
    assert s["mask_history"] == toy_search["mask_history"]  # decided on the loss, not on an inf
    # only the failed trial trains again: the trials after it answer the search's asks as they were told
    again = [(t["mask"], t["repeat"], t["val_loss"] is not None) for t in s["trial_table"][len(rows):]]
    assert again == [(rows[1]["mask"], rows[1]["repeat"], True)]


def test_a_resume_whose_mlflow_store_is_gone_goes_on_in_another(ray_session, cache_dir, tmp_path, toy_search,
                                                                  capsys, monkeypatch):
    """With its store or server gone for good, a search could never be resumed ("pass only --output"): it
    now resumes into another (`--tracking-uri`), under a new parent run there, and the trials of its earlier
    attempt are logged there too, from the run directory."""
    out, new = tmp_path / "copy", tmp_path / "elsewhere.db"
    shutil.copytree(toy_search["output"], out, ignore=shutil.ignore_patterns("summary.json", "mlflow.db",
                                                                              "mlartifacts"))
    lines = (out / "trials.jsonl").read_text().splitlines()
    (out / "trials.jsonl").write_text("\n".join(lines[:3]) + "\n")
    state = json.loads((out / "run.json").read_text())
    (out / "run.json").write_text(json.dumps({**state, "status": "interrupted"}))
    assert main(["--resume", "--output", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "mlflow.db does not exist; resume into another store or server with --tracking-uri URI" in err, err
    monkeypatch.chdir((tmp_path / "cwd").mkdir() or tmp_path / "cwd")
    assert main(["--resume", "--output", str(out), "--quiet", "--tracking-uri", f"sqlite:///{new}"]) == 0
    assert (tmp_path / "mlartifacts").is_dir() and not list((tmp_path / "cwd").iterdir())  # was ./mlruns
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mask_history"] == toy_search["mask_history"]
    runs = MlflowClient(f"sqlite:///{new}").search_runs(
        [summary["mlflow"]["experiment_id"]], f"tags.mlflow.parentRunId = '{summary['mlflow']['parent_run_id']}'")
    assert sorted(r.data.params["trial_id"] for r in runs) == sorted(t["trial_id"] for t in summary["trial_table"])
    assert {r.info.status for r in runs} == {"FINISHED"}
    assert json.loads((out / "run.json").read_text())["mlflow"]["tracking_uri"] == f"sqlite:///{new}"
    assert yaml.safe_load((out / "experiment.yaml").read_text())["tracking"]["uri"] == f"sqlite:///{new}"


@pytest.mark.parametrize("store", ["garbage", "empty", "another"])
def test_resume_with_its_mlflow_store_damaged_or_replaced_is_one_line_before_ray(store, toy_search, tmp_path,
                                                                                  capsys):
    out = tmp_path / "copy"
    shutil.copytree(toy_search["output"], out, ignore=shutil.ignore_patterns("summary.json", "mlartifacts"))
    state = json.loads((out / "run.json").read_text())
    (out / "run.json").write_text(json.dumps({**state, "status": "interrupted"}))
    if store == "another":  # a store MLflow made, without this search's runs
        (out / "mlflow.db").unlink()
        MlflowClient(f"sqlite:///{out / 'mlflow.db'}").search_experiments()
    else:
        (out / "mlflow.db").write_bytes(b"" if store == "empty" else b"\x00garbage" * 200)
    before = sorted(p.relative_to(out) for p in out.rglob("*"))
    assert main(["--resume", "--output", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"mil_tune: error: --resume {out}: its MLflow store "), err
    assert ("no longer holds the search's run" if store == "another" else "is not a SQLite database") in err[0]
    assert sorted(p.relative_to(out) for p in out.rglob("*")) == before  # no attempt begun, nothing written


@pytest.mark.parametrize("name", ["trials.jsonl", "mlflow.db"])
def test_resume_whose_files_cannot_be_written_is_one_line_before_ray(name, toy_search, tmp_path, capsys):
    """A read-only trials.jsonl passed every check and failed each trial's record in Tune's callback: 99 lines
    of tracebacks, exit 1, the run left marked running."""
    out = tmp_path / "copy"
    shutil.copytree(toy_search["output"], out, ignore=shutil.ignore_patterns("summary.json", "mlartifacts"))
    state = json.loads((out / "run.json").read_text())
    (out / "run.json").write_text(json.dumps({**state, "status": "interrupted"}))
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    with unwritable(out / name):
        assert main(["--resume", "--output", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    why = "Operation not permitted" if os.geteuid() == 0 else "Permission denied"  # immutable, or mode 0444
    assert err == [f"mil_tune: error: --output {out}: {out / name} cannot be written ({why}); make it writable "
                   "(chmod u+w)"], err
    assert {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


def start_ui(run_dir: str) -> tuple[subprocess.Popen, re.Match]:
    """`python -m mil_tune.ui RUN_DIR`, and the run link it printed. Started with SIGINT ignored, as a script's
    `cmd &` starts it (and a suite run so): Python keeps an inherited SIG_IGN, and the ui once ignored Ctrl-C
    for good there (a fresh-clone run, 2026-12-25)."""
    proc = subprocess.Popen([sys.executable, "-m", "mil_tune.ui", run_dir, "--port", "0"], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    line = ""
    deadline = time.time() + 120
    while "search:" not in line and time.time() < deadline and proc.poll() is None:
        line = proc.stdout.readline()
    m = re.search(r"(http://127\.0\.0\.1:(\d+))/#/experiments/(\d+)/runs/(\w+)\?workflowType=machine_learning", line)
    if not m:
        stop_ui(proc, signal.SIGKILL)
        raise AssertionError(f"no link printed: {line!r} {proc.stderr.read() if proc.stderr else ''}")
    return proc, m


def stop_ui(proc: subprocess.Popen, stop: int) -> int:
    """Send `stop`; the ui's exit code. A ui that does not stop is killed: not left serving after the test."""
    proc.send_signal(stop)
    try:
        return proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise


@pytest.mark.parametrize("stop", [signal.SIGINT, signal.SIGHUP], ids=["ctrl-c", "hangup"])
def test_ui_serves_the_search_on_loopback(toy_search, stop):
    """`python -m mil_tune.ui RUN_DIR`: a real MLflow server on 127.0.0.1; the link's run is served. Ended by
    Ctrl-C or a closed terminal, the ui stops its server (after a kill -9, its watchdog: tests/test_reaper.py)."""
    import urllib.request

    proc, m = start_ui(toy_search["output"])
    base, _, exp_id, run_id = m.groups()
    try:
        assert exp_id == toy_search["mlflow"]["experiment_id"] and run_id == toy_search["mlflow"]["parent_run_id"]
        with urllib.request.urlopen(f"{base}/api/2.0/mlflow/runs/get?run_id={run_id}", timeout=10) as r:
            run = json.loads(r.read())["run"]
        assert run["info"]["status"] == "FINISHED" and run["data"]["tags"]
        with urllib.request.urlopen(f"{base}/", timeout=10) as r:
            assert r.status == 200 and b"<html" in r.read().lower()
    finally:
        code = stop_ui(proc, stop)
    assert code == 0, proc.stderr.read() if proc.stderr else ""
    with pytest.raises(OSError):  # the server went with it
        urllib.request.urlopen(f"{base}/health", timeout=3)


UI_AFTER_LINK = """
import builtins, sys, time
from mil_tune import ui

at_link = []
def recording_print(*args, **kwargs):
    if "search:" in " ".join(map(str, args)):
        at_link.append(set(sys.modules))
    builtins.print(*args, **kwargs)

def first_wait(seconds):  # the serving loop's first sleep: report, then stop as Ctrl-C does
    if not at_link:
        return time.sleep(seconds)
    builtins.print("imported after the link:", sorted(set(sys.modules) - at_link[0]), flush=True)
    raise KeyboardInterrupt

ui.print = recording_print
ui.time = type("Clock", (), {"time": staticmethod(time.time), "sleep": staticmethod(first_wait)})
sys.exit(ui.main([sys.argv[1], "--port", "0"]))
"""


def test_the_ui_imports_nothing_once_its_link_is_out(toy_search):
    """The link is the ui's last step before it waits. It used to read the store after printing it, importing
    MLflow's modules (seconds), and a Ctrl-C landing in an import's exec() of a string (dataclasses) ended the
    ui as killed by SIGINT, though it was caught and the server stopped: Python 3.11 marks such an interrupt
    unhandled for good (the fresh-clone CI run of 2026-12-25 failed on it)."""
    done = subprocess.run([sys.executable, "-c", UI_AFTER_LINK, toy_search["output"]], cwd=ROOT, capture_output=True,
                          text=True, timeout=180)
    assert done.returncode == 0, done.stderr
    assert "imported after the link: []" in done.stdout.splitlines(), done.stdout


def test_the_default_decisions_reach_the_console_the_summary_and_mlflow(ray_session, cache_dir, tmp_path, capsys):
    """The default decision rule (pooled) end to end: the first step trains paired seeds until it is separated,
    a later one may be decided on one seed against the noise pooled so far, and each says so."""
    out = tmp_path / "run"
    # one flip per step, one pass: the cheapest search that decides
    assert main(["--task", "toy", "--output", str(out), "--cache", str(cache_dir), "--no-store", "--max-epochs",
                 "40", "--set", "search.rule=cyclic", "--set", "search.max_passes=1", "--test-episodes", "20"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["decision"] == {"decision": "pooled", "min_repeats": 1, "max_repeats": 3, "confidence": 0.8,
                             "tie": "lowest"}
    assert s["mask"] == ORACLE and s["evidence"]["steps"] == len(s["mask_history"]) >= 2
    assert s["evidence"]["decided"] + s["evidence"]["tie"] == s["evidence"]["steps"]
    first = s["mask_history"][0]
    assert first["seeds"] >= 2 and {t["seeds"] for t in first["tried"]} <= set(range(2, 4))
    assert all({"diff", "ci", "p", "seeds"} <= set(t["vs_kept"]) for t in first["tried"] if t["mask"] != first["kept"])
    repeats = {(t["mask"], t["repeat"]) for t in s["trial_table"]}
    assert len(repeats) == s["trials"] and {r for _, r in repeats} >= {0, 1}  # every mask on paired seeds
    console = capsys.readouterr().out
    assert f"{first['evidence']} over {first['seeds']} seeds (vs " in console
    assert f"decisions: {s['evidence']['decided']} of {s['evidence']['steps']} significant at 80% confidence" in console
    parent = MlflowClient(s["mlflow"]["tracking_uri"]).get_run(s["mlflow"]["parent_run_id"])
    assert parent.data.metrics["decisions_decided"] == s["evidence"]["decided"]
    assert "step_p" in parent.data.metrics and "step_seeds" in parent.data.metrics


@pytest.mark.parametrize("flag", ["--output", "--cache"])
def test_a_symlink_loop_is_one_line_and_exit_2(flag, capsys, tmp_path):
    (tmp_path / "loop").symlink_to(tmp_path / "loop")
    paths = {"--output": str(tmp_path / "out"), "--cache": str(tmp_path / "cache"), flag: str(tmp_path / "loop")}
    assert main(["--task", "toy", *[x for kv in paths.items() for x in kv]]) == 2
    assert capsys.readouterr().err.strip() == f"mil_tune: error: {flag}: {tmp_path / 'loop'} is a symlink loop"
    assert not (tmp_path / "out").exists() and not (tmp_path / "cache").exists()


def test_ctrl_c_before_the_search_began_says_there_is_nothing_to_resume(tmp_path, capsys, monkeypatch):
    """Stopped during synthesis or Ray's start, the hint used to be `--resume --output DIR`, which then said
    the folder held no search to resume."""
    import mil_tune.pipeline

    def stopped(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(mil_tune.pipeline, "run_search", stopped)
    out = tmp_path / "out"
    assert main(["--task", "toy", "--output", str(out), "--cache", str(tmp_path / "cache")]) == 130
    assert capsys.readouterr().err.strip() == "mil_tune: interrupted; nothing was trained yet; rerun the same " \
                                              "command to continue"
