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


def _saved_policy(dataset, seed: int, mask, folder: Path) -> str:
    import torch

    from mil_tune.policy import MaskedPolicy
    from mil_tune.policy.checkpoint import save_policy

    torch.manual_seed(seed)
    folder.mkdir(parents=True)
    save_policy(MaskedPolicy(dataset.config.modalities, dataset.features, dataset.action_dim, mask), folder)
    return str(folder)


def test_a_policy_tested_once_is_read_back_from_the_store(toy_dataset, tmp_path, capsys):
    """The same policy in another search's folder, tested the same way, is not rolled out again; another
    seed, length or environment is; a corrupt result is reported and tested again."""
    import shutil

    from mil_tune.store import TEST_RESULTS, PolicyStore
    from mil_tune.tasks import get_task

    task, store = get_task("toy"), str(tmp_path / "store")
    first = _saved_policy(toy_dataset, 0, (1, 1, 0, 0), tmp_path / "a" / "ckpt")
    copy = str(shutil.copytree(first, tmp_path / "b" / "ckpt"))  # what a search gets from the store
    tested = evaluate_policies(task, [first], seed=4, episodes=12, store=store)
    assert not tested[0].from_store and len(PolicyStore.open(store)) == 0  # results are not trainings
    again = evaluate_policies(task, [copy], seed=4, episodes=12, store=store)
    assert again[0].from_store and again[0] == tested[0] == _evaluate_one(task, first, 4, 12, "test")
    for other in (dict(seed=5, episodes=12), dict(seed=4, episodes=13), dict(seed=4, episodes=12, env="val")):
        assert not evaluate_policies(task, [copy], store=store, **other)[0].from_store
    other_policy = _saved_policy(toy_dataset, 1, (1, 1, 1, 1), tmp_path / "c" / "ckpt")
    assert not evaluate_policies(task, [other_policy], seed=4, episodes=12, store=store)[0].from_store
    for f in (tmp_path / "store" / TEST_RESULTS).glob("*.json"):
        f.write_text("{trunc")
    redone = evaluate_policies(task, [first], seed=4, episodes=12, store=store)
    assert not redone[0].from_store and redone[0] == tested[0]
    assert "is corrupt" in capsys.readouterr().err
    assert evaluate_policies(task, [copy], seed=4, episodes=12, store=store)[0].from_store
