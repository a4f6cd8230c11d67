"""A search on a two-node Ray cluster uses both nodes; losing the worker mid-trial costs a retry, not a mask."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _search(out: Path, cache: Path, *flags: str) -> dict:
    proc = subprocess.run([sys.executable, "-m", "tests.cluster_search", str(out), str(cache), *flags],
                          capture_output=True, text=True, timeout=600, cwd=ROOT,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_search_spans_both_nodes_and_survives_losing_one(ray_session, tmp_path, cache_dir):
    from tests.helpers import search

    lost = _search(tmp_path / "lost", cache_dir, "--lose-worker")
    # The worker is removed when a trial reports from it: one retry means a trial ran there, and Tune moved it
    assert lost["retries"] == 1 and len(lost["retried"]) == 1 and "worker" not in lost["nodes"]
    assert lost["mask"] == {"proprio": 1, "goal": 1, "goal_copy": 0, "distractor": 0}
    # The retry trained the same policy a calm run trains: the mask's loss is the one a lone trial gets.
    retried = lost["retried"][0]
    alone = search("toy", tmp_path / "alone", cache_dir, search__searcher="fixed", search__mask=retried,
                   train__max_epochs=40, train__patience=40)
    assert lost["losses"][retried] == alone["trial_table"][0]["val_loss"]


def test_checkpoints_go_to_the_storage_uri_and_are_read_back_through_it(ray_session, cache_dir, tmp_path):
    from tests.helpers import search

    store = tmp_path / "shared-store"
    s = search("toy", tmp_path / "run", cache_dir, resources__storage=store.as_uri(), train__max_epochs=30,
               search__rule="cyclic", search__max_passes=1)  # toy's oracle in 5 trainings
    ckpts = [t["checkpoint"] for t in s["trial_table"] if t["checkpoint"]]
    assert ckpts and all(Path(c).is_relative_to(store) for c in ckpts)
    assert not (tmp_path / "run" / "tune").exists()
    assert s["test"]["success_rate"] >= 0.9 and s["mlflow"]["model_id"]  # the policies were read back from there
