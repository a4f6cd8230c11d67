"""Which policies a search's test evaluates."""

from __future__ import annotations

from mil_tune.pipeline.evaluate import policies_of


def test_one_policy_per_distinct_repeat_of_the_mask():
    # Without reuse, coord_descent trains the kept mask again at every comparison: the same seed, the same
    # policy. Only the last training of each repeat is evaluated, not all five.
    trials = [{"mask": "1100", "repeat": 0, "variant": "none", "checkpoint": f"/c/{i}"} for i in range(5)]
    trials += [{"mask": "1100", "repeat": 1, "variant": "none", "checkpoint": "/c/r1"},
               {"mask": "1100", "repeat": 0, "variant": "dropout", "checkpoint": "/c/dropout"},
               {"mask": "1111", "repeat": 0, "variant": "none", "checkpoint": "/c/other"},
               {"mask": "1100", "repeat": 2, "variant": "none", "checkpoint": None}]  # a failed training
    assert policies_of(trials, "1100") == ["/c/4", "/c/r1"]
