"""Test the policies a search trained: closed-loop in the task's test environment (as concurrent Ray tasks,
one CPU each), or, for your own data, the offline action loss on the test split."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from mil_tune.data import load_dataset
from mil_tune.pipeline.prepare import Prepared
from mil_tune.tasks import EvalResult, Task


def _evaluate_one(task: Task, checkpoint: str, seed: int, episodes: int, env: str) -> EvalResult:
    import torch

    from mil_tune.policy import PolicyController
    from trainables import load_policy

    torch.set_num_threads(1)
    return task.evaluate(PolicyController(load_policy(checkpoint)), seed=seed, episodes=episodes, env=env)


def evaluate_policies(task: Task, checkpoints: Sequence[str], seed: int, episodes: int,
                      env: str = "test") -> list[EvalResult]:
    """Closed-loop results of saved policies in environment `env`, in order; each distinct checkpoint is
    rolled out once."""
    import ray

    distinct = list(dict.fromkeys(checkpoints))
    if len(distinct) == 1 or not ray.is_initialized():
        results = [_evaluate_one(task, c, seed, episodes, env) for c in distinct]
    else:
        remote = ray.remote(num_cpus=1)(_evaluate_one)
        results = ray.get([remote.remote(task, c, seed, episodes, env) for c in distinct])
    by_ckpt = dict(zip(distinct, results))
    return [by_ckpt[c] for c in checkpoints]


def offline_test(prepared: Prepared, checkpoints: Sequence[str]) -> dict[str, Any] | None:
    """Your own data: the action loss (Eq. 3) of each policy on the test split, if there is one."""
    from mil_tune.validation import action_loss
    from trainables import load_policy

    cfg = prepared.dataset.config
    if "test" not in cfg.splits:
        return None
    test = load_dataset(cfg, ("train", "test")).splits["test"]  # train too: shapes are checked against it
    losses = [action_loss(load_policy(c), test) for c in checkpoints]
    return {"offline_action_loss": float(np.mean(losses)), "per_repeat": losses, "episodes": test.num_demos}


def policies_of(trials: Sequence[dict[str, Any]], mask: str) -> list[str]:
    """One checkpoint per distinct repeat of `mask` (the last one trained, where a mask was retrained)."""
    by_repeat = {t["repeat"]: t["checkpoint"] for t in trials if t["mask"] == mask and t["checkpoint"]
                 and t["variant"] == "none"}
    return [by_repeat[r] for r in sorted(by_repeat)]


def test_mask(prepared: Prepared, trials: Sequence[dict[str, Any]], mask: str) -> dict[str, Any] | None:
    """The chosen mask's test result: closed-loop (mean over its repeats' policies), or offline."""
    ckpts = policies_of(trials, mask)
    if not ckpts:
        return None
    if prepared.task is None:
        return offline_test(prepared, ckpts)
    exp = prepared.experiment
    per = evaluate_policies(prepared.task, ckpts, exp.seed, exp.evaluation.episodes)
    out = per[0].to_dict()
    key = prepared.task.metric.key
    for k in ("success_rate", "mean_return", key):
        values = [p.to_dict().get(k) for p in per]
        numbers = [v for v in values if isinstance(v, (int, float))]
        if len(numbers) == len(values):
            out[k] = float(np.mean(numbers))
    out["per_repeat"] = [p.to_dict().get(key) for p in per]
    return out


__all__ = ["evaluate_policies", "offline_test", "policies_of", "test_mask"]
