"""The outer loop: searchers over the mask. `coord_descent` is Algorithm 1; the others are comparisons
that run through the same trainable."""

from searchers.comparisons import SEARCHERS, Done, ListSearcher, SearchPlan, build_searcher, list_plan, trial_config
from searchers.coord_descent import RULES, CoordinateDescent, CoordinateDescentSearcher, Step

__all__ = ["RULES", "SEARCHERS", "CoordinateDescent", "CoordinateDescentSearcher", "Done", "ListSearcher",
           "SearchPlan", "Step", "build_searcher", "list_plan", "trial_config"]
