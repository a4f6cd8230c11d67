"""The comparisons: random search, Optuna (TPE), exhaustive, and a fixed mask, over the same trainable.

Every searcher emits configs ``{"mask": {modality: 0|1}, "repeat": r}`` so trials, trainings and the
MLflow record look the same whichever searcher ran.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from ray import tune
from ray.tune.search import BasicVariantGenerator, Searcher
from ray.tune.search.optuna import OptunaSearch

from searchers.coord_descent import CoordinateDescentSearcher

SEARCHERS = ("coord_descent", "random", "optuna", "exhaustive", "fixed")
POINTS = "points"  # explicit trial configs (the baselines of mil_tune.compare); not a CLI choice


@dataclass
class SearchPlan:
    """What the Tuner needs from a searcher choice."""

    search_alg: Searcher | BasicVariantGenerator
    param_space: dict[str, Any]
    num_samples: int


def default_budget(num_bits: int) -> int:
    """Trainings for random and Optuna: what coord_descent with reuse spends on two passes (M+1, then M)."""
    return min(2 ** num_bits, 2 * num_bits + 1)


def random_masks(names: Sequence[str], budget: int, seed: int) -> list[dict[str, int]]:
    """`budget` distinct masks drawn uniformly without replacement (as scikit-learn's ParameterSampler
    does for a finite grid): a random search that draws the same mask twice wastes a training."""
    # A prefix of one seeded permutation: a larger budget tries a superset of the masks a smaller one tries.
    picks = np.random.default_rng(seed).permutation(2 ** len(names))[:budget]
    return [{name: (int(p) >> (len(names) - 1 - j)) & 1 for j, name in enumerate(names)} for p in picks]


def build_searcher(name: str, modalities: Sequence[str], *, seed: int = 0, metric: str = "val_loss",
                   rule: str = "cyclic", reuse: bool = True, repeats: int = 1, eps: float = 1e-6,
                   max_passes: int = 5, num_samples: int | None = None,
                   fixed_mask: Sequence[int] | None = None, state_file: str | Path | None = None,
                   points: Sequence[dict[str, Any]] | None = None) -> SearchPlan:
    """The search algorithm, param space and sample count for searcher `name`.

    >>> plan = build_searcher("optuna", ["proprio", "goal"], seed=0)
    >>> tune.Tuner(trainable, param_space=plan.param_space,
    ...            tune_config=tune.TuneConfig(search_alg=plan.search_alg, num_samples=plan.num_samples))
    """
    names = list(modalities)
    bits = {n: tune.choice([0, 1]) for n in names}
    budget = num_samples or default_budget(len(names))
    if name == "coord_descent":
        searcher = CoordinateDescentSearcher(names, metric=metric, mode="min", rule=rule, eps=eps, reuse=reuse,
                                             repeats=repeats, max_passes=max_passes, seed=seed,
                                             state_file=state_file)
        return SearchPlan(searcher, {}, -1)  # it stops itself (Searcher.FINISHED)
    if name == "random":
        space = {"mask": tune.grid_search(random_masks(names, budget, seed)), "repeat": 0}
        return SearchPlan(BasicVariantGenerator(random_state=seed), space, 1)
    if name == "optuna":
        import optuna

        sampler = optuna.samplers.TPESampler(seed=seed, n_startup_trials=max(2, len(names)))
        return SearchPlan(OptunaSearch(metric=metric, mode="min", sampler=sampler), {"mask": bits}, budget)
    if name == "exhaustive":
        space = {"mask": {n: tune.grid_search([0, 1]) for n in names},
                 "repeat": tune.grid_search(list(range(repeats)))}
        return SearchPlan(BasicVariantGenerator(random_state=seed), space, 1)
    if name == "fixed":
        if fixed_mask is None:
            raise ValueError("the fixed searcher needs a mask")
        space = {"mask": dict(zip(names, (int(b) for b in fixed_mask))),
                 "repeat": tune.grid_search(list(range(repeats)))}
        return SearchPlan(BasicVariantGenerator(random_state=seed), space, 1)
    if name == POINTS:
        if not points:
            raise ValueError("the points searcher needs trial configs")
        space = {"mask": bits, "repeat": 0, "variant": "none", "method": ""}
        return SearchPlan(BasicVariantGenerator(points_to_evaluate=list(points), random_state=seed), space,
                          len(points))
    raise ValueError(f"unknown searcher {name!r}")
