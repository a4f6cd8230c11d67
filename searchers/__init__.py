"""The outer loop: searchers over the mask. `coord_descent` is Algorithm 1; the others are comparisons
that run through the same trainable. Names come from `searchers.registry`, which imports no Ray; the
searchers themselves load on first use."""

from __future__ import annotations

import importlib
from typing import Any

from searchers.plan import Done, SearchPlan, SearchSettings, trial_config
from searchers.registry import COMPARE_SEARCHERS, RULES, SEARCHER_NAMES, SEARCHERS, build_searcher, searcher_builder

_LAZY = {
    "CoordinateDescent": "searchers.coord_descent", "CoordinateDescentSearcher": "searchers.coord_descent",
    "CoordinateDescentPlan": "searchers.coord_descent", "Step": "searchers.coord_descent",
    "ListSearcher": "searchers.comparisons", "list_plan": "searchers.comparisons",
}


def __getattr__(name: str) -> Any:  # PEP 562: Ray loads with the first searcher used, not with the names
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'searchers' has no attribute {name!r}")


__all__ = ["COMPARE_SEARCHERS", "RULES", "SEARCHERS", "SEARCHER_NAMES", "CoordinateDescent", "CoordinateDescentPlan",
           "CoordinateDescentSearcher", "Done", "ListSearcher", "SearchPlan", "SearchSettings", "Step",
           "build_searcher", "list_plan", "searcher_builder", "trial_config"]
