"""Validation losses as numbers. A failed or diverged training is an infinite loss to the searchers, and
`None` (JSON null) in what the user reads. The one place both conventions live."""

from __future__ import annotations

import math
from typing import Any


def as_loss(x: Any) -> float:
    """A loss the searchers can compare: inf for None, NaN, or anything that is not a number."""
    try:
        v = float(x)
    except (TypeError, ValueError):
        return math.inf
    return v if math.isfinite(v) else math.inf


def finite_or_none(x: Any) -> float | None:
    """A loss for JSON and MLflow: None unless it is a finite number."""
    v = as_loss(x)
    return None if math.isinf(v) else v


def fmt_loss(x: Any, digits: int = 4) -> str:
    v = finite_or_none(x)
    return "inf" if v is None else f"{v:.{digits}g}"


__all__ = ["as_loss", "finite_or_none", "fmt_loss"]
