"""summary.json as export and sync read it: every field they use is checked once, so a damaged file is one
line naming the field, never a KeyError or TypeError from deep inside the command."""

from __future__ import annotations

import copy
import json
import shutil
from pathlib import Path
from typing import Any

import pytest

from mil_tune.errors import ConfigError
from mil_tune.summary_file import check_summary, read_summary_file

STEP = {"step": 0, "bits": ["proprio", "goal"], "kept": "10", "loss": 0.0017, "evidence": "decided", "seeds": 2,
        "closest": {"mask": "11", "seeds": 2, "diff": 0.0042, "ci": [0.0024, 0.0060], "p": 0.088}}
SUMMARY: dict[str, Any] = {  # the fields of a toy search's summary that export and sync read, and one they do not
    "task": "toy", "searcher": "coord_descent", "seed": 0, "modalities": ["proprio", "goal"],
    "mask": {"proprio": 1, "goal": 0}, "val_loss": 0.0017, "trials": 6, "trainings": 6, "wall_s": 40.5,
    "mask_history": [STEP], "test": {"success_rate": 1.0, "episodes": 100}, "evidence": {"steps": 1, "decided": 1},
    "mlflow": {"tracking_uri": "sqlite:///x/mlflow.db", "model_id": None}, "from_store": 0,
    "trial_table": [{"index": 1, "mask": "10", "repeat": 0, "variant": "none", "checkpoint": None}],
    "features": {"pos": {"modality": "proprio", "kind": "low_dim", "shape": [2]}},
    "timings": "not read by either command",
}


def _with(path: tuple[Any, ...], value: Any) -> dict[str, Any]:
    """SUMMARY with the field at `path` set to `value` (deleted where value is DELETE)."""
    out = copy.deepcopy(SUMMARY)
    node = out
    for p in path[:-1]:
        node = node[p]
    if value is DELETE:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return out


DELETE = object()


def test_a_whole_summary_reads_for_both_commands(tmp_path):
    assert check_summary(copy.deepcopy(SUMMARY), tmp_path / "summary.json", "sync") == SUMMARY
    assert check_summary(copy.deepcopy(SUMMARY), tmp_path / "summary.json", "export") == SUMMARY


def test_an_older_summary_without_features_evidence_or_trials_still_reads(tmp_path):
    old = {k: v for k, v in SUMMARY.items() if k not in ("features", "evidence", "trial_table", "from_store")}
    assert check_summary(old, tmp_path / "summary.json", "sync") == old
    assert check_summary({"mask": {"p": 1}}, tmp_path / "summary.json", "export") == {"mask": {"p": 1}}


DAMAGED = [  # (field, value it is given, reader, what the line says)
    (("task",), DELETE, "sync", "has no 'task': it is not a whole mil_tune search summary"),
    (("seed",), "0", "sync", "seed: Input should be a valid integer"),
    (("seed",), True, "sync", "seed: Input should be a valid integer"),
    (("modalities",), [], "sync", "modalities: List should have at least 1 item"),
    (("mask", "goal"), True, "export", "the mask's bit for 'goal' is True, not 0 or 1"),
    (("mask", "goal"), 2, "sync", "the mask's bit for 'goal' is 2, not 0 or 1"),
    (("mask",), {"proprio": 1, "gaol": 0}, "sync",
     "the mask names proprio, gaol, but the modalities are proprio, goal"),
    (("mask",), [1, 0], "export", "mask: Input should be a valid dictionary"),
    (("mask_history", 0, "kept"), "1", "sync", "mask_history.0.kept '1' has 1 bits for 2 modalities"),
    (("mask_history", 0, "kept"), "1x", "sync", "mask_history.0.kept: String should match pattern"),
    (("mask_history", 0, "seeds"), DELETE, "sync", "has no 'mask_history.0.seeds': a tested step records its seeds"),
    (("mask_history", 0, "evidence"), "maybe", "sync", "mask_history.0.evidence: Input should be 'decided'"),
    (("mask_history", 0, "closest", "ci"), [0.1], "sync", "mask_history.0.closest.ci: List should have at least 2"),
    (("val_loss",), "low", "sync", "val_loss: Input should be a valid"),
    (("test",), [1.0], "sync", "test: Input should be a valid dictionary"),
    (("mlflow",), None, "sync", "mlflow: Input should be a valid dictionary"),
    (("trial_table", 0, "repeat"), None, "export", "trial_table.0.repeat: Input should be a valid integer"),
    (("trial_table", 0, "checkpoint"), 5, "sync", "trial_table.0.checkpoint: Input should be a valid string"),
    (("features", "pos", "shape"), [2, "x"], "export", "features.pos.shape.1: Input should be a valid integer"),
    (("features", "pos", "kind"), "lidar", "export", "features.pos.kind is 'lidar', not one of low_dim, rgb, depth"),
    (("features", "pos", "shape"), [2, 2], "export", "features.pos.shape [2, 2] does not fit a low_dim key (1 dim"),
    (("features", "pos"), "low_dim", "export", "features.pos: Input should be a valid dictionary"),
]


@pytest.mark.parametrize("field, value, reader, message", DAMAGED,  # ids the same in every xdist worker
                         ids=[f"{'.'.join(map(str, d[0]))}-{i}" for i, d in enumerate(DAMAGED)])
def test_a_damaged_field_is_one_line_naming_it(field, value, reader, message, tmp_path):
    with pytest.raises(ConfigError) as caught:
        check_summary(_with(field, value), tmp_path / "summary.json", reader)
    line = str(caught.value)
    assert line.startswith(str(tmp_path / "summary.json")) and message in line and "\n" not in line, line


def test_fields_a_command_does_not_read_are_not_checked(tmp_path):
    assert check_summary(_with(("timings",), [1, 2]), tmp_path / "s.json", "sync")["timings"] == [1, 2]
    assert check_summary(_with(("task",), 5), tmp_path / "s.json", "export")["task"] == 5  # export reads no task
    assert check_summary(_with(("mask_history",), None), tmp_path / "s.json", "export")["mask_history"] is None


def test_the_file_is_read_from_a_run_directory(tmp_path):
    with pytest.raises(ConfigError, match="holds no summary.json: it is not a finished search"):
        read_summary_file(tmp_path, "export")
    (tmp_path / "summary.json").write_text(json.dumps(SUMMARY))
    assert read_summary_file(tmp_path, "sync") == SUMMARY
    with pytest.raises(ConfigError, match="is not a directory"):
        read_summary_file(Path(tmp_path / "summary.json"), "sync")


@pytest.mark.parametrize("reader", ["export", "sync"])
def test_a_comparisons_baselines_folder_is_named_for_what_it_is_not_called_damaged(reader):
    """`export cmp/seed100/baselines` said its intact summary.json had no 'mask' (is it damaged?)."""
    folder = Path(__file__).resolve().parents[1] / "docs" / "runs" / "compare-toy" / "seed100" / "baselines"
    with pytest.raises(ConfigError) as e:
        read_summary_file(folder, reader)
    assert str(e.value) == (f"{folder} is a comparison's baselines (trainings of fixed masks, no search); {reader} "
                            f"reads a search's folder, such as {folder.parent / 'MIL'}")


def _paths(tree: Any, path: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Every field of `tree` (a list by its first item), as a path."""
    out = [path] if path else []
    if isinstance(tree, dict):
        return out + [p for k, v in tree.items() for p in _paths(v, (*path, k))]
    if isinstance(tree, list) and tree:
        return out + _paths(tree[0], (*path, 0))
    return out


ODD = [DELETE, None, "x", 5, -1, 1.5, [], {}, [1], {"a": 1}, True, float("nan"), "0000x"]


def test_every_field_damaged_any_way_is_refused_or_read_never_a_traceback(tmp_path):
    """A fuzz over SUMMARY: each field deleted or given each odd value. export either writes its files or
    refuses with one line (exit 2) and writes nothing; a summary that sync's check passes is one that its
    outcome metrics and chosen checkpoint read."""
    from mil_tune.export import main as export
    from mil_tune.sync import _chosen_checkpoint
    from mil_tune.tracking import outcome_metrics

    run = tmp_path / "run"
    run.mkdir()
    for field in _paths(SUMMARY):
        for value in ODD:
            damaged = _with(field, value)
            (run / "summary.json").write_text(json.dumps(damaged))
            out = tmp_path / "export"
            code = export([str(run), "--output", str(out)])
            assert code == 0 or (code == 2 and not out.exists()), (field, value)
            if out.exists():
                shutil.rmtree(out)
            try:
                checked = check_summary(damaged, run / "summary.json", "sync")
            except ConfigError:
                continue
            outcome_metrics(checked)
            _chosen_checkpoint(checked, run)
