"""Test the policies a search trained: closed-loop in the task's test environment (as concurrent Ray tasks,
one CPU each: a policy each, or a chunk of its episodes), or, for your own data, the offline action loss on
the test split."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from mil_tune.data import load_extra_split
from mil_tune.pipeline.prepare import Prepared
from mil_tune.tasks import Controller, Episode, EvalResult, Task, episode_chunks

# Each chunk of a test pays a worker's start (torch's import, the simulator's build: a second or two), so a
# chunk holds at least this many episodes.
MIN_CHUNK_EPISODES = 5


def _policy_controller(checkpoint: str) -> Controller:
    import torch

    from mil_tune.policy import PolicyController
    from trainables import load_policy

    torch.set_num_threads(1)
    return PolicyController(load_policy(checkpoint))


def _evaluate_one(task: Task, checkpoint: str, seed: int, episodes: int, env: str) -> EvalResult:
    return task.evaluate(_policy_controller(checkpoint), seed=seed, episodes=episodes, env=env)


def _run_chunk(task: Task, checkpoint: str, seed: int, env: str, indices: range) -> list[Episode]:
    return task.run_episodes(_policy_controller(checkpoint), seed, env, indices)


def chunks_per_policy(task: Task, policies: int, episodes: int, cpus: int) -> int:
    """How many chunks each policy's test is cut into: the CPUs shared out over the policies, where the task's
    episodes run apart, with at least `MIN_CHUNK_EPISODES` episodes a chunk."""
    if not task.episodes_apart:
        return 1
    return max(1, min(cpus // max(policies, 1), episodes // MIN_CHUNK_EPISODES))


def evaluate_policies(task: Task, checkpoints: Sequence[str], seed: int, episodes: int, env: str = "test",
                      cpus: int | None = None) -> list[EvalResult]:
    """Closed-loop results of saved policies in environment `env`, in order; each distinct checkpoint is
    rolled out once. Under Ray the policies, and chunks of each one's episodes where the task's episodes run
    apart, are concurrent tasks of one CPU each, shared out over `cpus` (default: the cluster's); the result
    is the same as one process's."""
    import ray

    distinct = list(dict.fromkeys(checkpoints))
    if cpus is None:
        cpus = int(ray.cluster_resources().get("CPU", 1)) if ray.is_initialized() else 1
    parts = chunks_per_policy(task, len(distinct), episodes, cpus)
    if not ray.is_initialized() or (len(distinct) == 1 and parts == 1):
        results = [_evaluate_one(task, c, seed, episodes, env) for c in distinct]
    elif parts == 1:
        remote = ray.remote(num_cpus=1)(_evaluate_one)
        results = ray.get([remote.remote(task, c, seed, episodes, env) for c in distinct])
    else:
        remote_chunk = ray.remote(num_cpus=1)(_run_chunk)
        pieces = episode_chunks(episodes, parts)
        refs = [[remote_chunk.remote(task, c, seed, env, r) for r in pieces] for c in distinct]
        results = [task.summarize([e for part in ray.get(per) for e in part]) for per in refs]
    by_ckpt = dict(zip(distinct, results))
    return [by_ckpt[c] for c in checkpoints]


def offline_test(prepared: Prepared, checkpoints: Sequence[str]) -> dict[str, Any] | None:
    """Your own data: the action loss (Eq. 3) of each policy on the test split, if there is one."""
    from mil_tune.validation import action_loss
    from trainables import load_policy

    cfg = prepared.dataset.config
    if "test" not in cfg.splits:
        return None
    test = load_extra_split(prepared.dataset, "test")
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


__all__ = ["MIN_CHUNK_EPISODES", "chunks_per_policy", "evaluate_policies", "offline_test", "policies_of", "test_mask"]
