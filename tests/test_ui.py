"""`mil-tune ui` on a damaged run directory, or one whose server does not answer: one line and exit 2, and
nothing created (no MLflow store)."""

from __future__ import annotations

import json

import pytest

from mil_tune import cli, ui

BROKEN = [
    ("run.json", '{"attempt": 1, "stat', "is not valid JSON"),
    ("run.json", "123", "is not a mil_tune run's state"),
    ("run.json", '{"mlflow": {}}', "its 'mlflow' entry names no tracking_uri"),
    ("run.json", json.dumps({"mlflow": {"tracking_uri": "sqlite:///{run}/gone/mlflow.db"}}), "does not exist"),
    ("campaign.json", '{"parent_run_id": "abc"}', "mlflow.db does not exist"),
    ("run.json", json.dumps({"mlflow": {"tracking_uri": "http://127.0.0.1:1", "experiment_id": "1",
                                        "parent_run_id": "abc"}}), "no MLflow server answers"),
]


@pytest.mark.parametrize("name, text, message", BROKEN, ids=[f"{b[0]}:{b[1][:20]}" for b in BROKEN])
def test_a_damaged_run_directory_is_one_line_and_creates_nothing(name, text, message, tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / name).write_text(text.replace("{run}", str(run)))
    before = sorted(p.name for p in run.rglob("*"))
    assert cli.guarded(lambda: ui.serve(str(run), 5000)) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("mil_tune: error: ") and message in err, err
    assert sorted(p.name for p in run.rglob("*")) == before  # no store, no folder made in its place


def test_a_copied_search_is_served_from_its_own_store(tmp_path):
    """run.json names the store where the search ran; a copy (or a moved folder) of a search that kept its
    store beside itself has its own, as `--resume` reads it."""
    import contextlib
    import sqlite3

    copy, original = tmp_path / "copy", tmp_path / "original"
    for folder in (copy, original):
        folder.mkdir()
        with contextlib.closing(sqlite3.connect(folder / "mlflow.db")) as con:
            con.execute("CREATE TABLE t (x)")
    ids = {"tracking_uri": f"sqlite:///{tmp_path / 'original' / 'mlflow.db'}", "experiment_id": "1",
           "parent_run_id": "abc"}
    (copy / "run.json").write_text(json.dumps({"mlflow": ids}))
    (copy / "experiment.yaml").write_text("task: {name: toy}\ntracking: {uri: null}\n")
    assert ui.tracking_of(copy) == {**ids, "tracking_uri": f"sqlite:///{copy / 'mlflow.db'}"}
    # a store the experiment names is where it says, whoever copied the folder
    (copy / "experiment.yaml").write_text(f"task: {{name: toy}}\ntracking: {{uri: '{ids['tracking_uri']}'}}\n")
    assert ui.tracking_of(copy) == ids


def test_a_copied_search_says_where_its_runs_files_are_read_from(tmp_path):
    """MLflow records each run's artifact location, so the UI of a copied folder showed the original's plots
    and model, or none once the original was gone, without a word."""
    import shutil

    from mlflow.tracking import MlflowClient

    original, copy = tmp_path / "original", tmp_path / "copy"
    original.mkdir()
    client = MlflowClient(f"sqlite:///{original / 'mlflow.db'}")
    exp = client.create_experiment("e", artifact_location=(original / "mlartifacts").as_uri())
    run = client.create_run(exp)
    (tmp_path / "plot.png").write_bytes(b"png")
    client.log_artifact(run.info.run_id, str(tmp_path / "plot.png"))
    ids = {"tracking_uri": f"sqlite:///{original / 'mlflow.db'}", "experiment_id": exp,
           "parent_run_id": run.info.run_id}
    (original / "run.json").write_text(json.dumps({"mlflow": ids}))
    (original / "experiment.yaml").write_text("task: {name: toy}\n")
    shutil.copytree(original, copy)
    assert ui.moved_files_note(original, ui.tracking_of(original)) is None
    note = ui.moved_files_note(copy, ui.tracking_of(copy))
    assert note == (f"note: {copy} was copied or moved from {original}; its runs' files (plots, the model) are "
                    "read from there")
    shutil.rmtree(original / "mlartifacts")
    assert ui.moved_files_note(copy, ui.tracking_of(copy)).endswith("read from there, which is gone: the runs show "
                                                                    "without them")
