"""What a dataset holds: obs keys as typed features, modalities as named groups of keys, split files.

An experiment's YAML (see `mil_tune.config`) names the splits and groups the keys::

    data: {train: {file: demos/all.hdf5, filter_key: train}, val: demos/val.hdf5}
    modalities:
      proprio: [robot0_eef_pos, robot0_gripper_qpos]
      rgb_side: [side_image]
    kinds: {side_image: rgb}            # optional; otherwise inferred from shape and dtype

A split's source is an HDF5 file (`Path`), an HDF5 file's filter key (`Hdf5Source`) or a LeRobot dataset's
episodes (`LeRobotSource`); `mil_tune.data.dataset.load_dataset` reads any of them into a `Split`.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mil_tune.errors import ConfigError
from mil_tune.masks import Mask, MaskSpec, parse_mask


class Kind(str, enum.Enum):
    """What an obs key holds; it picks the encoder."""

    LOW_DIM = "low_dim"
    RGB = "rgb"
    DEPTH = "depth"


KIND_NAMES = tuple(k.value for k in Kind)  # as files spell them: robomimic's obs modalities, summary.json


@dataclass(frozen=True)
class Feature:
    """One obs key: its kind and per-step shape (images HWC)."""

    key: str
    kind: Kind
    shape: tuple[int, ...]

    @property
    def dim(self) -> int:
        return int(np.prod(self.shape))


def is_depth_shape(shape: Sequence[int]) -> bool:
    """A depth map's per-step shape: H x W, or H x W x 1."""
    return len(shape) == 2 or (len(shape) == 3 and shape[-1] == 1)


def infer_kind(shape: Sequence[int], dtype: np.dtype) -> Kind:
    """uint8 HxWx3 is RGB, HxWx1 (or HxW) is depth, a vector is low-dim."""
    if len(shape) == 3 and shape[-1] == 3 and dtype == np.uint8:
        return Kind.RGB
    if is_depth_shape(shape):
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
class Hdf5Source:
    """A robomimic HDF5 file, or the demos one of its filter keys names (``mask/<filter_key>``)."""

    path: Path
    filter_key: str | None = None

    def describe(self) -> str:
        return str(self.path) if self.filter_key is None else f"{self.path} (filter key {self.filter_key!r})"


@dataclass(frozen=True)
class LeRobotSource:
    """A LeRobot dataset's root folder (``meta/info.json``, ``data/``, ``videos/``) and the episodes taken
    from it: the listed episode indices, or else those in [first, stop) (stop None: to the last)."""

    root: Path
    episodes: tuple[int, ...] | None = None
    first: int = 0
    stop: int | None = None

    def describe(self) -> str:
        return f"LeRobot dataset {self.root}"


SplitSource = Path | Hdf5Source | LeRobotSource  # a bare Path is a whole HDF5 file, as the tasks write them


def describe_source(source: SplitSource) -> str:
    """A source as the error lines name it: the file, with its filter key, or the LeRobot root."""
    return str(source) if isinstance(source, Path) else source.describe()


@dataclass(frozen=True)
class DataConfig:
    """Where the splits are and how their obs keys group into modalities."""

    splits: Mapping[str, SplitSource]
    modalities: tuple[Modality, ...]
    oracle_mask: MaskSpec | None = None
    kinds: Mapping[str, Kind] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for split in ("train", "val"):
            if split not in self.splits:
                raise ConfigError(f"data names no {split!r} split")
        if not self.modalities:
            raise ConfigError("data names no modalities")
        names = [m.name for m in self.modalities]
        if len(set(names)) != len(names):
            raise ConfigError(f"modality names repeat: {names}")
        seen: dict[str, str] = {}
        for m in self.modalities:
            if not m.keys:
                raise ConfigError(f"modality {m.name!r} lists no obs keys", key="modalities")
            for k in m.keys:
                if k in seen:
                    raise ConfigError(f"obs key {k!r} is in both {seen[k]!r} and {m.name!r}", key="modalities")
                seen[k] = m.name
        for k in self.kinds:
            if k not in seen:
                raise ConfigError(f"'kinds' declares {k!r}, which is in no modality", key="kinds")
        if self.oracle_mask is not None:
            try:
                parse_mask(self.oracle_mask, names)
            except ConfigError as e:
                raise ConfigError(f"oracle_mask: {e}", key="oracle_mask") from None

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(m.name for m in self.modalities)

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(k for m in self.modalities for k in m.keys)

    def oracle(self) -> Mask | None:
        return None if self.oracle_mask is None else parse_mask(self.oracle_mask, self.names)

    def modality_of(self, key: str) -> str | None:
        return next((m.name for m in self.modalities if key in m.keys), None)
