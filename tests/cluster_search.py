"""A toy search on a two-node Ray cluster (`ray.cluster_utils.Cluster`: a head and a worker, one CPU each),
run by tests/test_cluster.py in a process of its own. With `--lose-worker`, the worker node is removed
while a trial runs on it, and Tune must retry that trial on the head.

    python -m tests.cluster_search OUT CACHE [--lose-worker]     # prints the summary's key facts as JSON
"""

from __future__ import annotations

import json
import os
import sys
import threading
from pathlib import Path
from typing import Any

os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # the nodes bind loopback only
os.environ.setdefault("TUNE_DISABLE_AUTO_CALLBACK_LOGGERS", "1")

from ray import tune  # noqa: E402
from ray.cluster_utils import Cluster  # noqa: E402

CLUSTER: dict[str, Any] = {}  # Tune pickles callbacks: the cluster is reached through the module, not held


class LoseWorker(tune.Callback):
    """Removes the worker node the first time a trial reports from it (the trial is then mid-training)."""

    def __init__(self) -> None:
        self.done = False

    def on_trial_result(self, iteration: int, trials: list, trial: Any, result: dict, **info: Any) -> None:
        worker = CLUSTER["worker"]
        if not self.done and result.get("node") == worker.node_id and not result.get("done"):
            self.done = True
            threading.Thread(target=CLUSTER["cluster"].remove_node, args=(worker, False)).start()


def main(out: Path, cache: Path, lose_worker: bool) -> None:
    from mil_tune.config import builtin_config, load_experiment
    from mil_tune.pipeline import RunOptions, run_search

    cluster = Cluster(initialize_head=True, connect=False, head_node_args={"num_cpus": 1})
    CLUSTER["cluster"], CLUSTER["worker"] = cluster, cluster.add_node(num_cpus=1)
    cluster.wait_for_nodes()
    head = cluster.head_node.node_id
    try:
        exp = load_experiment(builtin_config("toy"), [("resources.address", cluster.address),
                                                      ("resources.max_concurrent", 2),
                                                      ("train.max_epochs", 40), ("train.patience", 40),
                                                      # one cyclic pass reaches toy's oracle in 5 trainings
                                                      ("search.rule", "cyclic"), ("search.max_passes", 1),
                                                      ("store.enabled", False),  # train, so a node can be lost
                                                      ("search.decision", "mean")])
        s = run_search(exp, RunOptions(output=str(out), cache=str(cache), quiet=True),
                       callbacks=[LoseWorker()] if lose_worker else [])
        nodes = {t["node"] for t in s["trial_table"]}
        print(json.dumps({"mask_history": s["mask_history"], "mask": s["mask"], "retries": s["retries"],
                          "nodes": sorted("head" if n == head else "worker" for n in nodes),
                          "retried": [t["mask"] for t in s["trial_table"] if t["retries"]],
                          "losses": {t["mask"]: t["val_loss"] for t in s["trial_table"]}}))
    finally:
        import ray

        ray.shutdown()  # the driver first: the cluster refuses to remove the head a driver is connected to
        cluster.shutdown()


if __name__ == "__main__":
    # Through the importable module, not __main__: Tune pickles the callback, by reference to its module.
    from tests import cluster_search

    cluster_search.main(Path(sys.argv[1]), Path(sys.argv[2]), "--lose-worker" in sys.argv[3:])
