"""Typed config fields. Every section of an experiment is a frozen dataclass validated by pydantic:
unknown keys, wrong types and values out of range are refused where the value is read, with its path.

    @spec
    class TrainConfig:
        lr: PosFloat = 1e-3
"""

from __future__ import annotations

import dataclasses
import enum
from collections.abc import Mapping
from dataclasses import field
from pathlib import Path
from typing import Annotated, Any, TypeVar

from pydantic import ConfigDict, Field, PrivateAttr
from pydantic.dataclasses import dataclass
from typing_extensions import dataclass_transform  # typing's from Python 3.11

T = TypeVar("T")

# Integers are strict: YAML's `true` is not an epoch count, and 2.5 is not a batch size.
PosInt = Annotated[int, Field(gt=0, strict=True)]
NonNegInt = Annotated[int, Field(ge=0, strict=True)]
PosFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Fraction = Annotated[float, Field(ge=0, lt=1, allow_inf_nan=False)]
Seed = Annotated[int, Field(ge=0, lt=2**32, strict=True)]  # numpy's seeds, stored in HDF5 attributes as integers

SPEC_CONFIG = ConfigDict(extra="forbid", arbitrary_types_allowed=False)


@dataclass_transform(frozen_default=True, field_specifiers=(field, Field, PrivateAttr))
def spec(cls: type[T]) -> type[T]:
    """A frozen, validated dataclass that refuses unknown keys."""
    return dataclass(frozen=True, config=SPEC_CONFIG)(cls)  # type: ignore[return-value]


def field_names(cls: Any) -> list[str]:
    return list(getattr(cls, "__dataclass_fields__", {}))


def to_plain(obj: Any) -> Any:
    """Dataclasses, tuples, enums and paths as YAML's plain mappings, lists and strings."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, Mapping):
        return {str(k): to_plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_plain(v) for v in obj]
    if isinstance(obj, enum.Enum):
        return obj.value
    if isinstance(obj, Path):
        return str(obj)
    return obj


def is_json(value: Any, kind: type) -> bool:
    """Whether a value read from JSON or YAML is a `kind`: a boolean is no number (Python's bool is an int),
    and an integer is a float (a file may hold 2 where a float is meant)."""
    if isinstance(value, bool):
        return kind is bool
    return isinstance(value, (int, float) if kind is float else kind)


__all__ = ["Fraction", "NonNegFloat", "NonNegInt", "PosFloat", "PosInt", "field_names", "is_json", "spec", "to_plain"]
