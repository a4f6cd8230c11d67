"""Typed description of the inputs: obs keys as features, modalities as named groups of keys.

A YAML config (paths relative to the file) names the splits and groups the keys::

    data: {train: demos/train.hdf5, val: demos/val.hdf5}
    modalities:
      proprio: [robot0_eef_pos, robot0_gripper_qpos]
      rgb_side: [side_image]
    validation: {loss: action}          # or {loss: dynamics, state_keys: [robot0_eef_pos]}
                                        # or {loss: dynamics_aug, ...}: val demos carry attr success=0|1
    oracle_mask: {proprio: 1, rgb_side: 1}
    kinds: {side_image: rgb}            # optional; otherwise inferred from shape and dtype
"""

from __future__ import annotations

import enum
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from mil_tune.errors import ConfigError

Mask = tuple[int, ...]
VALIDATION_LOSSES = ("action", "dynamics", "dynamics_aug")


class Kind(str, enum.Enum):
    """What an obs key holds; it picks the encoder."""

    LOW_DIM = "low_dim"
    RGB = "rgb"
    DEPTH = "depth"


@dataclass(frozen=True)
class Feature:
    """One obs key: its kind and per-step shape (images HWC)."""

    key: str
    kind: Kind
    shape: tuple[int, ...]

    @property
    def dim(self) -> int:
        return int(np.prod(self.shape))


def infer_kind(shape: Sequence[int], dtype: np.dtype) -> Kind:
    """uint8 HxWx3 is RGB, HxWx1 (or HxW) is depth, a vector is low-dim."""
    if len(shape) == 3 and shape[-1] == 3 and dtype == np.uint8:
        return Kind.RGB
    if (len(shape) == 3 and shape[-1] == 1) or len(shape) == 2:
        return Kind.DEPTH
    if len(shape) == 1:
        return Kind.LOW_DIM
    raise ConfigError(f"cannot infer the kind of an obs of shape {tuple(shape)} and dtype {dtype}; "
                      "declare it under 'kinds:'")


@dataclass(frozen=True)
class Modality:
    """A named group of obs keys; the mask has one bit per modality."""

    name: str
    keys: tuple[str, ...]


@dataclass(frozen=True)
class ValidationSpec:
    """The outer loss: per-step action L2 (Eq. 3), rollouts through a forward model (Eq. 4-6), or those
    rollouts scored against successful and failed validation trajectories (MIL-aug, temperatures t1, t2)."""

    loss: str = "action"
    state_keys: tuple[str, ...] = ()
    t1: float = 0.2
    t2: float = 1.0

    def __post_init__(self) -> None:
        if self.loss not in VALIDATION_LOSSES:
            raise ConfigError(f"unknown validation loss {self.loss!r}; choose one of {', '.join(VALIDATION_LOSSES)}")
        if self.uses_dynamics and not self.state_keys:
            raise ConfigError(f"validation loss {self.loss!r} needs state_keys (the proprioceptive obs keys)")

    @property
    def uses_dynamics(self) -> bool:
        return self.loss in ("dynamics", "dynamics_aug")


@dataclass(frozen=True)
class DataConfig:
    """Where the splits are and how their obs keys group into modalities."""

    splits: Mapping[str, Path]
    modalities: tuple[Modality, ...]
    validation: ValidationSpec = field(default_factory=ValidationSpec)
    oracle_mask: Mapping[str, int] | None = None
    kinds: Mapping[str, Kind] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for split in ("train", "val"):
            if split not in self.splits:
                raise ConfigError(f"data config names no {split!r} split")
        if not self.modalities:
            raise ConfigError("data config names no modalities")
        names = [m.name for m in self.modalities]
        if len(set(names)) != len(names):
            raise ConfigError(f"modality names repeat: {names}")
        seen: dict[str, str] = {}
        for m in self.modalities:
            if not m.keys:
                raise ConfigError(f"modality {m.name!r} lists no obs keys")
            for k in m.keys:
                if k in seen:
                    raise ConfigError(f"obs key {k!r} is in both {seen[k]!r} and {m.name!r}")
                seen[k] = m.name
        for k in self.validation.state_keys:
            if k not in seen:
                raise ConfigError(f"state key {k!r} of the dynamics loss is in no modality")
        for k in self.kinds:
            if k not in seen:
                raise ConfigError(f"'kinds' declares {k!r}, which is in no modality")
        if self.oracle_mask is not None:
            parse_mask(self.oracle_mask, names)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(m.name for m in self.modalities)

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(k for m in self.modalities for k in m.keys)

    def oracle(self) -> Mask | None:
        return None if self.oracle_mask is None else parse_mask(self.oracle_mask, self.names)

    @classmethod
    def from_dict(cls, raw: Mapping[str, Any], base: Path) -> DataConfig:
        known = {"data", "modalities", "validation", "oracle_mask", "kinds", "task"}
        unknown = set(raw) - known
        if unknown:
            raise ConfigError(f"unknown config field(s): {', '.join(sorted(unknown))}")
        data = raw.get("data")
        if not isinstance(data, Mapping):
            raise ConfigError("config needs 'data: {train: FILE, val: FILE}'")
        mods = raw.get("modalities")
        if not isinstance(mods, Mapping) or not mods:
            raise ConfigError("config needs 'modalities: {name: [obs keys]}'")
        modalities = []
        for name, keys in mods.items():
            keys = [keys] if isinstance(keys, str) else keys
            if not isinstance(keys, list) or not all(isinstance(k, str) for k in keys):
                raise ConfigError(f"modality {name!r} must list obs keys")
            modalities.append(Modality(str(name), tuple(keys)))
        val = raw.get("validation") or {}
        if not isinstance(val, Mapping) or set(val) - {"loss", "state_keys", "t1", "t2"}:
            raise ConfigError("'validation' takes {loss: action|dynamics|dynamics_aug, state_keys: [...], t1, t2}")
        kinds = {}
        for key, kind in (raw.get("kinds") or {}).items():
            try:
                kinds[str(key)] = Kind(kind)
            except ValueError:
                raise ConfigError(f"unknown kind {kind!r} for {key!r}; choose low_dim, rgb or depth") from None
        return cls(
            splits={str(s): (base / str(p)).resolve() for s, p in data.items()},
            modalities=tuple(modalities),
            validation=ValidationSpec(str(val.get("loss", "action")), tuple(val.get("state_keys") or ()),
                                      float(val.get("t1", 0.2)), float(val.get("t2", 1.0))),
            oracle_mask=raw.get("oracle_mask"),
            kinds=kinds,
        )

    @classmethod
    def from_yaml(cls, path: str | Path) -> DataConfig:
        path = Path(path).resolve()
        try:
            raw = yaml.safe_load(path.read_text())
        except OSError as e:
            raise ConfigError(f"cannot read config {path}: {e.strerror}") from None
        except yaml.YAMLError as e:
            raise ConfigError(f"config {path} is not valid YAML: {str(e).splitlines()[0]}") from None
        if not isinstance(raw, Mapping):
            raise ConfigError(f"config {path} must be a mapping")
        return cls.from_dict(raw, path.parent)


def parse_mask(spec: str | Mapping[str, Any], names: Sequence[str]) -> Mask:
    """`"proprio=1,goal=0"` or `{proprio: 1, goal: 0}` -> a bit per modality, in order; every name required."""
    if isinstance(spec, str):
        pairs: dict[str, Any] = {}
        for part in filter(None, (p.strip() for p in spec.split(","))):
            name, sep, bit = part.partition("=")
            if not sep:
                raise ConfigError(f"mask entry {part!r} is not NAME=0|1")
            pairs[name.strip()] = bit.strip()
        spec = pairs
    unknown = [n for n in spec if n not in names]
    if unknown:
        raise ConfigError(f"mask names unknown modality {unknown[0]!r}; modalities are {', '.join(names)}")
    missing = [n for n in names if n not in spec]
    if missing:
        raise ConfigError(f"mask does not name modality {missing[0]!r}; it needs all of {', '.join(names)}")
    bits = []
    for n in names:
        v = str(spec[n]).strip()
        if v not in ("0", "1"):
            raise ConfigError(f"mask bit for {n!r} is {spec[n]!r}, not 0 or 1")
        bits.append(int(v))
    return tuple(bits)


def mask_str(mask: Mask) -> str:
    return "".join(str(b) for b in mask)


def mask_dict(mask: Mask, names: Sequence[str]) -> dict[str, int]:
    return {n: int(b) for n, b in zip(names, mask)}
