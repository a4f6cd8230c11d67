"""The comparisons: random search, Optuna (TPE), exhaustive, and a fixed mask, over the same trainable.

Every searcher emits configs ``{"mask": {modality: 0|1}, "repeat": r, "variant": v}`` so trials, trainings
and the MLflow record look the same whichever searcher ran. A resumed search passes the trainings already
done (`done`): they are not trained again.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from ray import tune
from ray.tune.search import Searcher
from ray.tune.search.optuna import OptunaSearch

from mil_tune.masks import Mask
from mil_tune.scores import as_loss
from searchers.coord_descent import CoordinateDescentSearcher

SEARCHERS = ("coord_descent", "random", "optuna", "exhaustive", "fixed")
Done = tuple[Mask, int, str, float]  # (mask, repeat, variant, loss) of a finished training


@dataclass
class SearchPlan:
    """What the Tuner needs from a searcher choice. `num_samples` 0: nothing is left to train."""

    search_alg: Searcher
    param_space: dict[str, Any]
    num_samples: int


def trial_config(names: Sequence[str], mask: Sequence[int], repeat: int = 0, variant: str = "none") -> dict:
    return {"mask": dict(zip(names, (int(b) for b in mask))), "repeat": int(repeat), "variant": variant}


class ListSearcher(Searcher):
    """Suggests a fixed list of trial configs in order, then finishes (random, exhaustive, fixed, baselines).

    >>> searcher = ListSearcher([{"mask": {"a": 1, "b": 0}, "repeat": 0, "variant": "none"}])
    >>> tune.Tuner(trainable, tune_config=tune.TuneConfig(search_alg=searcher, num_samples=-1))
    """

    def __init__(self, configs: Sequence[dict[str, Any]], metric: str = "val_loss", mode: str = "min") -> None:
        super().__init__(metric=metric, mode=mode)
        self.configs = list(configs)
        self.next = 0
        self.live: set[str] = set()

    def suggest(self, trial_id: str) -> dict[str, Any] | str | None:
        if self.next >= len(self.configs):
            return Searcher.FINISHED
        self.next += 1
        self.live.add(trial_id)
        return self.configs[self.next - 1]

    def on_trial_complete(self, trial_id: str, result: dict | None = None, error: bool = False) -> None:
        self.live.discard(trial_id)

    def get_state(self) -> dict[str, Any]:
        return {"configs": self.configs, "next": self.next}

    def set_state(self, state: dict[str, Any]) -> None:
        self.configs, self.next = list(state["configs"]), int(state["next"])


def default_budget(num_bits: int) -> int:
    """Trainings for random and Optuna: what coord_descent with reuse spends on two passes (M+1, then M)."""
    return min(2 ** num_bits, 2 * num_bits + 1)


def random_masks(num_bits: int, budget: int, seed: int) -> list[Mask]:
    """`budget` distinct masks drawn uniformly without replacement (as scikit-learn's ParameterSampler
    does for a finite grid): a random search that draws the same mask twice wastes a training."""
    # A prefix of one seeded permutation: a larger budget tries a superset of the masks a smaller one tries.
    picks = np.random.default_rng(seed).permutation(2 ** num_bits)[:budget]
    return [tuple((int(p) >> (num_bits - 1 - j)) & 1 for j in range(num_bits)) for p in picks]


def _remaining(names: Sequence[str], wanted: Sequence[tuple[Mask, int, str]], done: Sequence[Done]) -> list[dict]:
    """The wanted trainings not done yet (each done one crosses off one wanted copy)."""
    left = [(tuple(m), r, v) for m, r, v, _ in done]
    out = []
    for mask, repeat, variant in wanted:
        if (mask, repeat, variant) in left:
            left.remove((mask, repeat, variant))
        else:
            out.append(trial_config(names, mask, repeat, variant))
    return out


def list_plan(names: Sequence[str], wanted: Sequence[tuple[Mask, int, str]], done: Sequence[Done] = (),
              metric: str = "val_loss") -> SearchPlan:
    configs = _remaining(names, wanted, done)
    return SearchPlan(ListSearcher(configs, metric=metric), {}, len(configs))


def _optuna_plan(names: Sequence[str], budget: int, seed: int, done: Sequence[Done], metric: str) -> SearchPlan:
    import optuna

    sampler = optuna.samplers.TPESampler(seed=seed, n_startup_trials=max(2, len(names)))
    # Trainings already done seed the study, as if Optuna had proposed them (a resumed search).
    finished = [(m, loss) for m, _, _, loss in done][:budget]
    points = [{f"mask/{n}": b for n, b in zip(names, m)} for m, _ in finished] or None  # Optuna's flat names
    rewards = [min(as_loss(x), 1e300) for _, x in finished] or None  # Optuna refuses inf
    search = OptunaSearch(metric=metric, mode="min", sampler=sampler, points_to_evaluate=points,
                          evaluated_rewards=rewards)
    space = {"mask": {n: tune.choice([0, 1]) for n in names}, "repeat": 0, "variant": "none"}
    return SearchPlan(search, space, budget - len(finished))


def build_searcher(name: str, modalities: Sequence[str], *, seed: int = 0, metric: str = "val_loss",
                   rule: str = "cyclic", reuse: bool = True, repeats: int = 1, eps: float = 1e-6,
                   max_passes: int = 5, num_samples: int | None = None,
                   fixed_mask: Sequence[int] | None = None, state_file: str | Path | None = None,
                   done: Sequence[Done] = (), order: Sequence[str] | None = None) -> SearchPlan:
    """The search algorithm, param space and sample count for searcher `name`.

    >>> plan = build_searcher("optuna", ["proprio", "goal"], seed=0)
    >>> tune.Tuner(trainable, param_space=plan.param_space,
    ...            tune_config=tune.TuneConfig(search_alg=plan.search_alg, num_samples=plan.num_samples))
    """
    names = list(modalities)
    budget = num_samples or default_budget(len(names))
    if name == "coord_descent":
        told = [(m, r, loss) for m, r, _, loss in done]
        searcher = CoordinateDescentSearcher(names, metric=metric, mode="min", rule=rule, eps=eps, reuse=reuse,
                                             repeats=repeats, max_passes=max_passes, seed=seed,
                                             state_file=state_file, told=told, order=order)
        return SearchPlan(searcher, {}, -1)  # it stops itself (Searcher.FINISHED)
    if name == "random":
        return list_plan(names, [(m, 0, "none") for m in random_masks(len(names), budget, seed)], done, metric)
    if name == "optuna":
        return _optuna_plan(names, budget, seed, done, metric)
    if name == "exhaustive":
        masks = itertools.product((0, 1), repeat=len(names))
        return list_plan(names, [(m, r, "none") for m in masks for r in range(repeats)], done, metric)
    if name == "fixed":
        if fixed_mask is None:
            raise ValueError("the fixed searcher needs a mask")
        return list_plan(names, [(tuple(fixed_mask), r, "none") for r in range(repeats)], done, metric)
    raise ValueError(f"unknown searcher {name!r}")
