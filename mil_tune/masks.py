"""Masks: one bit per modality, in the modalities' order. The one definition every layer uses."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from mil_tune.errors import ConfigError, quoted

Mask = tuple[int, ...]
MaskSpec = str | Mapping[str, Any]  # "proprio=1,goal=0", "10", or {proprio: 1, goal: 0}
MaskField = str | dict[str, int]  # a mask as an experiment file writes it (a MaskSpec pydantic can validate)


def flip(mask: Mask, j: int, bit: int) -> Mask:
    """`mask` with bit `j` set to `bit`."""
    return mask[:j] + (bit,) + mask[j + 1:]


def mask_str(mask: Sequence[int]) -> str:
    """(1, 0, 1) -> "101"."""
    return "".join(str(int(b)) for b in mask)


def mask_dict(mask: Sequence[int], names: Sequence[str]) -> dict[str, int]:
    return {n: int(b) for n, b in zip(names, mask, strict=True)}


def _pairs(spec: str, names: Sequence[str]) -> dict[str, Any]:
    spec = spec.strip()
    if spec and set(spec) <= {"0", "1"}:  # a bit string in the modalities' order
        if len(spec) != len(names):
            raise ConfigError(f"mask {quoted(spec)} has {len(spec)} bits for {len(names)} modalities "
                              f"({', '.join(names)})")
        return dict(zip(names, spec))
    pairs: dict[str, Any] = {}
    for part in filter(None, (p.strip() for p in spec.split(","))):
        name, sep, bit = part.partition("=")
        if not sep:
            raise ConfigError(f"mask entry {quoted(part)} is not NAME=0|1")
        if name.strip() in pairs:
            raise ConfigError(f"mask names modality {quoted(name.strip())} twice")
        pairs[name.strip()] = bit.strip()
    return pairs


def parse_mask(spec: MaskSpec, names: Sequence[str]) -> Mask:
    """A bit per modality, in order, from `"proprio=1,goal=0"`, `"10"` or `{proprio: 1, goal: 0}`.

    Every modality must be named, and only those.
    """
    pairs = _pairs(spec, names) if isinstance(spec, str) else dict(spec)
    unknown = [n for n in pairs if n not in names]
    if unknown:
        raise ConfigError(f"mask names unknown modality {quoted(unknown[0])}; modalities are {', '.join(names)}")
    missing = [n for n in names if n not in pairs]
    if missing:
        raise ConfigError(f"mask does not name modality {missing[0]!r}; it needs all of {', '.join(names)}")
    bits = []
    for n in names:
        v = pairs[n]
        if isinstance(v, bool) or str(v).strip() not in ("0", "1"):
            raise ConfigError(f"mask bit for {n!r} is {quoted(v)}, not 0 or 1")
        bits.append(int(str(v).strip()))
    return tuple(bits)


__all__ = ["Mask", "MaskField", "MaskSpec", "flip", "mask_dict", "mask_str", "parse_mask"]
