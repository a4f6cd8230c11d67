"""Names a package re-exports from modules that import torch, loaded on first use: reading an experiment,
refusing a bad one and starting an unused Tune actor then pay no torch import (seconds on a laptop)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from importlib import import_module
from typing import Any


def lazy_exports(package: str, homes: Mapping[str, str]) -> Callable[[str], Any]:
    """A module-level `__getattr__` for `package`: each name of `homes` is read from its module (the value, a
    dotted module name) on first use.

        __getattr__ = lazy_exports(__name__, {"MaskedPolicy": "mil_tune.policy.masked"})
    """

    def __getattr__(name: str) -> Any:
        if name in homes:
            return getattr(import_module(homes[name]), name)
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    return __getattr__


__all__ = ["lazy_exports"]
