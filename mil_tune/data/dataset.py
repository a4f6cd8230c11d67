"""Load and validate a search's splits, from any source, against its DataConfig.

A split's source is a whole HDF5 file, an HDF5 file's filter key or a LeRobot dataset's episodes (see
`mil_tune.data.spec`). Before any array is read, the splits are checked to be held out from each other: a
val split that shares a demo with train, or a test split that shares one with either, is refused (a demo is
its file and its name there, so two filter keys of one file may overlap and two files never do).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mil_tune.data.hdf5 import hdf5_demo_identities, read_hdf5_split
from mil_tune.data.spec import (
    DataConfig,
    Feature,
    Hdf5Source,
    Kind,
    LeRobotSource,
    SplitSource,
    describe_source,
    infer_kind,
    is_depth_shape,
)
from mil_tune.data.split import Split, beyond_float32
from mil_tune.errors import ConfigError, DataError


@dataclass
class Dataset:
    """The splits of one search, validated against its config, with each key's feature."""

    config: DataConfig
    splits: dict[str, Split]
    features: dict[str, Feature]

    @property
    def train(self) -> Split:
        return self.splits["train"]

    @property
    def val(self) -> Split:
        return self.splits["val"]

    @property
    def action_dim(self) -> int:
        return int(self.train.actions.shape[1])


def as_source(source: SplitSource) -> Hdf5Source | LeRobotSource:
    """A bare Path (how the tasks name their files) is a whole HDF5 file."""
    return Hdf5Source(source) if isinstance(source, Path) else source


def demo_identities(name: str, source: SplitSource) -> dict[tuple[str, str], str]:
    """Each demo a split takes, keyed by what it is (its file or dataset, resolved, and the demo there), with
    its name in this split; read without loading any array. Also checks that the filter key or the episodes
    exist (one DataError naming what is there)."""
    src = as_source(source)
    if isinstance(src, LeRobotSource):
        from mil_tune.data.lerobot import lerobot_episodes

        return {(str(src.root.resolve()), f"episode_{i}"): f"episode_{i}" for i in lerobot_episodes(name, src)}
    return hdf5_demo_identities(name, src)


def check_held_out(splits: Mapping[str, SplitSource]) -> None:
    """Val shares no demo with train, and test none with train or val: otherwise the validation loss (or
    the test) scores policies on the demos they were trained on."""
    ids = {name: demo_identities(name, src) for name, src in splits.items()}
    for later, earlier in (("val", ("train",)), ("test", ("train", "val"))):
        for other in earlier:
            if later not in ids or other not in ids:
                continue
            shared = ids[later].keys() & ids[other].keys()
            if shared:
                example = ids[later][min(shared)]
                elsewhere = ("other episodes (or another LeRobot dataset)" if isinstance(as_source(splits[later]),
                             LeRobotSource) else "other demos (another file or filter key)")
                raise DataError(f"the {later} split shares {len(shared)} of its {len(ids[later])} demos with the "
                                f"{other} split (e.g. {example!r} of {describe_source(splits[later])}); it must be "
                                f"held out: point it at {elsewhere}")


def read_split(name: str, source: SplitSource, keys: tuple[str, ...], state_keys: tuple[str, ...],
               keep_augmented: bool = True) -> Split:
    """One split from its source, whichever format it is."""
    src = as_source(source)
    if isinstance(src, LeRobotSource):
        from mil_tune.data.lerobot import read_lerobot_split

        return read_lerobot_split(name, src, keys)
    return read_hdf5_split(name, src, keys, state_keys, keep_augmented)


def _first_bad_step(split: Split, values: np.ndarray) -> str:
    """Where the first non-finite row is: its demo's name and the step in it."""
    row = int(np.argmax(~np.isfinite(values.reshape(len(values), -1)).all(axis=1)))
    demo = int(np.searchsorted(split.starts, row, side="right")) - 1
    name = split.demos[demo] if demo < len(split.demos) else f"demo {demo}"
    return f"first in {name}, step {row - int(split.starts[demo])}"


def _check_values(split: Split) -> None:
    """Finite, and small enough that the normaliser's and the losses' squares stay finite."""
    groups = [("actions", {"": split.actions}), ("obs", split.obs), ("next_obs", split.next_obs)]
    for group, arrays in groups:
        for k, v in arrays.items():
            if not np.issubdtype(v.dtype, np.floating) or v.size == 0:
                continue
            where = f"{group}/{k}" if k else group
            if not np.isfinite(v).all():
                raise DataError(f"{split.name} split: {split.path}: {where} contains NaN or inf "
                                f"({_first_bad_step(split, v)})")
            if (problem := beyond_float32(v, where)) is not None:
                raise DataError(f"{split.name} split: {split.path}: {problem}")


def _features(config: DataConfig, ref: Split) -> dict[str, Feature]:
    features: dict[str, Feature] = {}
    for k in config.keys:
        v = ref.obs[k]
        shape = tuple(int(s) for s in v.shape[1:])
        declared = config.kinds.get(k)
        if (declared in (None, Kind.RGB, Kind.DEPTH)) and (hint := _channels_first(shape)) is not None:
            raise DataError(f"obs key {k!r} in {ref.path}: per-step shape {shape} {hint}")
        try:
            kind = declared or infer_kind(shape, v.dtype)
        except ConfigError as e:
            raise DataError(f"obs key {k!r} in {ref.path}: {e}") from None
        if kind is Kind.LOW_DIM and v.ndim != 2:
            raise DataError(f"obs key {k!r} is declared low_dim but has per-step shape {v.shape[1:]}")
        if kind is Kind.RGB and v.dtype != np.uint8:
            raise DataError(f"obs key {k!r} is declared rgb but holds {v.dtype}, not uint8 (0-255) pixels")
        if kind is Kind.DEPTH and not is_depth_shape(shape):
            raise DataError(f"obs key {k!r} is declared depth but has per-step shape {shape}: depth is H x W or "
                            "H x W x 1 (an H x W x 3 uint8 image is rgb)")
        if kind is Kind.DEPTH and not np.issubdtype(v.dtype, np.floating):
            raise DataError(f"obs key {k!r} in {ref.path} is depth stored as {v.dtype}: depth reaches its "
                            "convolutions as stored, so give it as float32 metres (e.g. x.astype(np.float32) / "
                            "1000 for millimetres); a grayscale camera is declared rgb under 'kinds:'")
        features[k] = Feature(k, kind, shape)
    return features


def _channels_first(shape: tuple[int, ...]) -> str | None:
    """What to do with an image stored C x H x W (PyTorch's layout), which mil_tune reads as H x W x C."""
    if len(shape) == 3 and shape[0] in (1, 3, 4) and shape[-1] not in (1, 3, 4) and min(shape[1:]) > 4:
        return (f"looks channels-first (C x H x W); store images H x W x C, e.g. np.moveaxis(x, 1, -1) on the "
                f"(T, C, H, W) array, to get per-step shape {(*shape[1:], shape[0])}")
    return None


def _check_agreement(loaded: dict[str, Split], ref: Split, features: dict[str, Feature]) -> None:
    for split in loaded.values():
        for k, feat in features.items():
            if split.obs[k].shape[1:] != feat.shape:
                raise DataError(f"obs key {k!r} has shape {split.obs[k].shape[1:]} in the {split.name} split but "
                                f"{feat.shape} in the {ref.name} split")
            if split.obs[k].dtype != ref.obs[k].dtype:
                raise DataError(f"obs key {k!r} is {split.obs[k].dtype} in the {split.name} split but "
                                f"{ref.obs[k].dtype} in the {ref.name} split")
        if split.actions.shape[1] != ref.actions.shape[1]:
            raise DataError(f"actions have dimension {split.actions.shape[1]} in the {split.name} split but "
                            f"{ref.actions.shape[1]} in the {ref.name} split")


def _check_labels(val: Split) -> None:
    """MIL-aug's labels: every val demo has `success`, and some succeeded."""
    if val.success is None:
        raise DataError(f"validation loss 'dynamics_aug' needs a 'success' attribute (0 or 1) on every demo of "
                        f"the val split ({val.path})")
    if not val.success.any():
        raise DataError(f"validation loss 'dynamics_aug' needs successful val demos (success=1); "
                        f"{val.path} has none")


def load_dataset(config: DataConfig, splits: Iterable[str] = ("train", "val"), state_keys: Sequence[str] = (),
                 need_labels: bool = False) -> Dataset:
    """Load and validate the named splits; shapes and dtypes must agree across demos and across splits.

    Every split of `config` (test too, loaded or not) is first checked to be held out (`check_held_out`),
    so a bad test split stops a search before it trains. `state_keys`: low-dim keys whose `next_obs` is read
    (for the forward model). `need_labels`: every val demo must carry a `success` attribute (MIL-aug). Val
    demos with the attribute ``augmented=1`` (MIL-aug's noisy replays, labelled success/failure) are MIL-aug's
    data only: they are read with `need_labels` and skipped otherwise, so the other losses (and their forward
    model) see the val demos alone, as in the paper.
    """
    keys, state_keys = config.keys, tuple(state_keys)
    for k in state_keys:
        if k not in keys:
            raise DataError(f"state key {k!r} of the dynamics loss is in no modality")
    check_held_out(config.splits)
    loaded: dict[str, Split] = {}
    for name in splits:
        if name not in config.splits:
            raise DataError(f"data names no {name!r} split")
        split = read_split(name, config.splits[name], keys, state_keys, keep_augmented=need_labels or name != "val")
        _check_values(split)
        loaded[name] = split
    ref = loaded["train"] if "train" in loaded else next(iter(loaded.values()))
    features = _features(config, ref)
    _check_agreement(loaded, ref, features)
    if need_labels and "val" in loaded:
        _check_labels(loaded["val"])
    for k in state_keys:
        if features[k].kind is not Kind.LOW_DIM:
            raise DataError(f"state key {k!r} of the dynamics loss must be low-dim, not {features[k].kind.value}")
    return Dataset(config, loaded, features)


def load_extra_split(dataset: Dataset, name: str) -> Split:
    """Another split of `dataset`'s config (the test split), read and checked against the splits already
    loaded (finite values; the train split's shapes, dtypes and action dimension) without reading them again."""
    if name not in dataset.config.splits:
        raise DataError(f"data names no {name!r} split")
    split = read_split(name, dataset.config.splits[name], dataset.config.keys, (), keep_augmented=True)
    _check_values(split)
    _check_agreement({name: split}, dataset.train, dataset.features)
    return split


__all__ = ["Dataset", "as_source", "check_held_out", "demo_identities", "load_dataset", "load_extra_split",
           "read_split"]
