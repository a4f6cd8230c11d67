"""The searchers by name: every searcher and rule name in an experiment and the CLI comes from here.

The table holds import paths, as the task registry does, so naming a searcher (validating a config,
listing the CLI's choices) does not import Ray; the builder's module loads when a search is planned.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # plan.py reads this module's names
    from searchers.plan import SearchPlan, SearchSettings

COORD_DESCENT = "coord_descent"  # Algorithm 1's searcher, MIL's

# name -> "module:function", a builder (modalities, SearchSettings) -> SearchPlan
SEARCHERS: dict[str, str] = {
    COORD_DESCENT: "searchers.coord_descent:plan_coord_descent",
    "random": "searchers.comparisons:plan_random",
    "optuna": "searchers.comparisons:plan_optuna",
    "exhaustive": "searchers.comparisons:plan_exhaustive",
    "fixed": "searchers.comparisons:plan_fixed",
}
SEARCHER_NAMES: tuple[str, ...] = tuple(SEARCHERS)
COMPARE_SEARCHERS: tuple[str, ...] = (COORD_DESCENT, "random", "optuna")  # the mask searches `compare` runs
RULES: tuple[str, ...] = ("cyclic", "random", "gauss_southwell")  # coordinate descent's rules (Wright 2015)
DECISIONS: tuple[str, ...] = ("sequential", "pooled", "mean")  # how a coord_descent step decides (plan.Evidence)
TESTED_DECISIONS: tuple[str, ...] = ("sequential", "pooled")  # those that test paired differences, seed by seed
TIE_RULES: dict[str, str] = {  # a sequential step not separated at the cap keeps ...
    "lowest": "the mask with the lowest mean loss",
    "fewer": "the mask reading fewer modalities",
    "current": "the current mask",
}
TIES: tuple[str, ...] = tuple(TIE_RULES)
DEFAULT_TIE = "lowest"  # chosen on design seeds: bench/decisions.py, docs/benchmarks.md "Tie rules"


EXHAUSTIVE_MAX_BITS = 16  # 65,536 masks: an exhaustive search of more modalities would not finish
BUDGETED: tuple[str, ...] = ("random", "optuna")  # the searchers that spend `search.num_samples` trainings


def check_search_size(name: str, num_bits: int, num_samples: int | None) -> None:
    """A search that could not finish, or that asks for more distinct masks than exist, refused in one line."""
    if name == "exhaustive" and num_bits > EXHAUSTIVE_MAX_BITS:
        raise ValueError(f"the exhaustive searcher would train every one of the {2 ** num_bits:,} masks of "
                         f"{num_bits} modalities; it takes at most {EXHAUSTIVE_MAX_BITS} (coord_descent, random "
                         "and optuna search larger sets)")
    if name in BUDGETED and num_samples is not None and num_samples > 2 ** num_bits:
        raise ValueError(f"search.num_samples {num_samples}: {num_bits} modalities have only {2 ** num_bits} "
                         "distinct masks")


def searcher_builder(name: str) -> Callable[[list[str], SearchSettings], SearchPlan]:
    """The plan builder of searcher `name`."""
    if name not in SEARCHERS:
        raise ValueError(f"unknown searcher {name!r}; choose one of {', '.join(SEARCHER_NAMES)}")
    module, function = SEARCHERS[name].split(":")
    return getattr(importlib.import_module(module), function)


def build_searcher(name: str, modalities: Sequence[str], **settings: Any) -> SearchPlan:
    """The search algorithm, param space and sample count for searcher `name`; `settings` are
    `SearchSettings`' fields.

    >>> plan = build_searcher("optuna", ["proprio", "goal"], seed=0)
    >>> tune.Tuner(trainable, param_space=plan.param_space,
    ...            tune_config=tune.TuneConfig(search_alg=plan.search_alg, num_samples=plan.num_samples))
    """
    from searchers.plan import SearchSettings

    return searcher_builder(name)(list(modalities), SearchSettings(**settings))


__all__ = ["BUDGETED", "COMPARE_SEARCHERS", "DECISIONS", "DEFAULT_TIE", "EXHAUSTIVE_MAX_BITS", "RULES", "SEARCHERS",
           "SEARCHER_NAMES", "TESTED_DECISIONS", "TIES", "TIE_RULES", "build_searcher", "check_search_size",
           "searcher_builder"]
