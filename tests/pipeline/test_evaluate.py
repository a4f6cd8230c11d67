"""Which policies a search's test evaluates, and how its episodes are shared out over the workers."""

from __future__ import annotations

from pathlib import Path

from mil_tune.pipeline.evaluate import (
    MIN_CHUNK_EPISODES,
    _evaluate_one,
    chunks_per_policy,
    evaluate_policies,
    policies_of,
)


def test_one_policy_per_distinct_repeat_of_the_mask():
    # Without reuse, coord_descent trains the kept mask again at every comparison: the same seed, the same
    # policy. Only the last training of each repeat is evaluated, not all five.
    trials = [{"mask": "1100", "repeat": 0, "variant": "none", "checkpoint": f"/c/{i}"} for i in range(5)]
    trials += [{"mask": "1100", "repeat": 1, "variant": "none", "checkpoint": "/c/r1"},
               {"mask": "1100", "repeat": 0, "variant": "dropout", "checkpoint": "/c/dropout"},
               {"mask": "1111", "repeat": 0, "variant": "none", "checkpoint": "/c/other"},
               {"mask": "1100", "repeat": 2, "variant": "none", "checkpoint": None}]  # a failed training
    assert policies_of(trials, "1100") == ["/c/4", "/c/r1"]


def test_chunks_share_the_cpus_out_over_the_policies():
    from mil_tune.tasks import get_task

    toy, trap = get_task("toy"), get_task("trap")
    assert chunks_per_policy(toy, policies=1, episodes=100, cpus=8) == 8
    assert chunks_per_policy(toy, policies=3, episodes=100, cpus=8) == 2
    assert chunks_per_policy(toy, policies=1, episodes=12, cpus=8) == 12 // MIN_CHUNK_EPISODES
    assert chunks_per_policy(toy, policies=4, episodes=100, cpus=2) == 1
    assert chunks_per_policy(trap, policies=1, episodes=100, cpus=8) == 1  # its episodes share a stream


def test_a_test_cut_into_chunks_across_workers_is_the_same_test(ray_session, toy_dataset, tmp_path):
    """Chunks of a policy's episodes run as Ray tasks and merge to what one process measures."""
    import torch

    from mil_tune.policy import MaskedPolicy
    from mil_tune.policy.checkpoint import save_policy
    from mil_tune.tasks import get_task

    task, ckpts = get_task("toy"), []
    for seed, mask in ((0, (1, 1, 0, 0)), (1, (1, 1, 1, 1))):
        torch.manual_seed(seed)
        ds = toy_dataset
        policy = MaskedPolicy(ds.config.modalities, ds.features, ds.action_dim, mask)
        ckpts.append(str(tmp_path / f"p{seed}"))
        Path(ckpts[-1]).mkdir()
        save_policy(policy, Path(ckpts[-1]))
    chunked = evaluate_policies(task, [ckpts[1], ckpts[0], ckpts[1]], seed=4, episodes=23, cpus=8)
    alone = [_evaluate_one(task, c, 4, 23, "test") for c in ckpts]
    assert [r.to_dict() for r in chunked] == [alone[1].to_dict(), alone[0].to_dict(), alone[1].to_dict()]
    assert chunked[0].episodes == 23 and chunked[0].to_dict() != chunked[1].to_dict()
