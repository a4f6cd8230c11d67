"""The outer loop: searchers over the mask. `coord_descent` is Algorithm 1; the others are comparisons
that run through the same trainable."""

from searchers.comparisons import SEARCHERS, build_searcher
from searchers.coord_descent import RULES, CoordinateDescent, CoordinateDescentSearcher, Step

__all__ = ["RULES", "SEARCHERS", "CoordinateDescent", "CoordinateDescentSearcher", "Step", "build_searcher"]
