"""The comparison searchers' decision from recorded trials, Ray's error reports as one line, and trial records
written whole or not at all."""

from __future__ import annotations

import json
import subprocess
import sys

from mil_tune.pipeline.records import best_by_mean, error_line


def t(mask, loss):
    return {"mask": mask, "val_loss": loss}


def test_best_by_mean_history_ends_at_the_final_mask_when_a_mask_repeats():
    # 10 looks best, then its second repeat drags its mean above 01: the history must follow.
    trials = [t("10", 0.1), t("01", 0.3), t("10", 0.9), t("11", 0.4)]
    final, loss, history = best_by_mean(trials)
    assert [h["kept"] for h in history] == ["10", "10", "01", "01"]
    assert final == history[-1]["kept"] == "01" and loss == 0.3


def test_best_by_mean_counts_a_failed_repeat_as_infinite_and_keeps_the_first_of_ties():
    final, loss, history = best_by_mean([t("10", 0.2), t("01", 0.2), t("10", None)])
    assert final == "01" and loss == 0.2
    assert history[1]["kept"] == "10"  # a tie keeps the mask tried first
    assert best_by_mean([t("10", None)])[1] is None


def test_error_line_is_the_exception_not_rays_banner():
    text = ("Failure # 1 (occurred at 2026-12-15_00-00-00)\n\x1b[36mray::ImplicitFunc.train()\x1b[39m "
            "(pid=1, ip=10.0.0.1)\n  File \"x.py\", line 3, in f\n    raise ValueError('bad shape (3, 4)')\n"
            "ValueError: bad shape (3, 4)\n")
    assert error_line(text) == "ValueError: bad shape (3, 4)"
    assert error_line(None) is None


# A file size limit cuts a write short as a full disk does: part of it lands, then the write fails
APPEND_PAST_THE_LIMIT = """
import resource, signal, sys
from pathlib import Path
from mil_tune.pipeline.records import append_line
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
path = Path(sys.argv[1])
resource.setrlimit(resource.RLIMIT_FSIZE, (path.stat().st_size + 100, resource.RLIM_INFINITY))
try:
    append_line(path, "x" * 1000)
except OSError as e:
    print(e.strerror)
"""


def test_a_record_cut_short_is_cut_off_whole(tmp_path):
    """trials.jsonl ended in half a record after a full disk, which the resume refused line by line."""
    path = tmp_path / "trials.jsonl"
    path.write_text('{"index": 1}\n')
    done = subprocess.run([sys.executable, "-c", APPEND_PAST_THE_LIMIT, str(path)], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == "File too large"
    assert path.read_text() == '{"index": 1}\n'


def _failed_trial(error: str, trial_id: str = "t1"):
    from types import SimpleNamespace

    return SimpleNamespace(trial_id=trial_id, last_result={}, config={"mask": {"a": 1, "b": 0}}, checkpoint=None,
                           num_failures=1, get_error=lambda: error)


def test_trials_that_fail_unseen_get_a_number_each(tmp_path):
    """A Ray head lost mid-search failed two in-flight trials that the records had not seen start: both were
    written as trial 7, and every --resume then refused the folder ("recorded a second time")."""
    from mil_tune.pipeline.records import TrialRecords

    records = TrialRecords(tmp_path / "trials.jsonl", ["a", "b"], attempt=1, first_index=7)
    for trial_id in ("7041b332", "1dfac59c"):
        records.on_trial_error(0, [], _failed_trial("ray.exceptions.ActorUnavailableError: lost\n", trial_id))
    rows = [json.loads(line) for line in (tmp_path / "trials.jsonl").read_text().splitlines()]
    assert [(r["index"], r["trial_id"]) for r in rows] == [(7, "7041b332"), (8, "1dfac59c")]


def test_a_trial_failed_by_a_full_disk_is_recorded_and_stops_the_search(tmp_path):
    """Every later trial would fail the same way (and Tune retries each): the first such failure ends the
    search, recorded, where the rest of it used to fail trial by trial."""
    import errno

    import pytest

    from mil_tune.pipeline.records import TrialRecords

    records = TrialRecords(tmp_path / "trials.jsonl", ["a", "b"], attempt=1, first_index=1)
    records.on_trial_error(0, [], _failed_trial("Traceback ...\nValueError: bad shape (3, 4)\n"))
    with pytest.raises(OSError) as stopped:
        records.on_trial_error(0, [], _failed_trial("Traceback ...\nOSError: [Errno 28] Error writing bytes\n"))
    assert stopped.value.errno == errno.ENOSPC
    rows = (tmp_path / "trials.jsonl").read_text().splitlines()
    assert len(rows) == 2 and "Errno 28" in rows[1]
    with pytest.raises(OSError):  # a failure Tune would retry: the retry would fail too
        records.on_trial_recover(0, [], _failed_trial("OSError: [Errno 28] Error writing bytes\n"))
    records.on_trial_recover(0, [], _failed_trial("ray.exceptions.ActorDiedError: the worker died\n"))
    assert len((tmp_path / "trials.jsonl").read_text().splitlines()) == 2  # a retried trial is not finished


def _disk_with(free: int):
    from types import SimpleNamespace

    return lambda path: SimpleNamespace(total=1 << 30, used=(1 << 30) - free, free=free)  # shutil.disk_usage's


def test_a_run_folder_whose_disk_fills_stops_the_search_at_that_step(tmp_path, monkeypatch):
    """On a full disk each trial failed at its end, after its retries, and the error reports could not be
    written either, so the search went on failing trial after trial (56 s for toy on a 4 MB disk, 2,500 lines
    of tracebacks): a step that ends with under 1 MiB free on the run folder's disk stops it."""
    import errno
    import shutil

    import pytest

    from mil_tune.pipeline.records import TrialRecords

    records = TrialRecords(tmp_path / "trials.jsonl", ["a", "b"], attempt=1, first_index=1)
    monkeypatch.setattr(shutil, "disk_usage", _disk_with(2 << 20))
    records.on_step_end(0, [])
    monkeypatch.setattr(shutil, "disk_usage", _disk_with(300 << 10))
    with pytest.raises(OSError) as stopped:
        records.on_step_end(0, [])
    assert stopped.value.errno == errno.ENOSPC and f"the disk holding {tmp_path} has 300 KiB free" in str(stopped.value)


def test_a_step_line_counts_its_seeds_in_words():
    """Pooled decisions decide later steps on one seed: 'decided over 1 seed', and a contender trained on
    one seed where its rivals have four says '(1 seed)'."""
    from mil_tune.pipeline.records import step_line

    closest = {"mask": "001", "diff": 2.09, "ci": [1.91, 2.27], "p": 0.0003, "scale": "log"}
    step = {"step": 1, "pass": 1, "bits": ["a", "b", "c"], "kept": "011", "seeds": 1, "evidence": "decided",
            "closest": closest, "tried": [{"mask": "011", "loss": 7.3e-6, "seeds": 1},
                                          {"mask": "001", "loss": 5.9e-5, "seeds": 1}]}
    assert ": decided over 1 seed (vs 001: log-ratio +2.09" in step_line(step)
    step.update(seeds=4, evidence="tie", tried=[{"mask": "011", "loss": 7.3e-6, "seeds": 4},
                                              {"mask": "001", "loss": 5.9e-5, "seeds": 1}])
    line = step_line(step)
    assert "011=7.3e-06 (4 seeds), 001=5.9e-05 (1 seed)" in line and ": tie over 4 seeds (vs 001" in line
