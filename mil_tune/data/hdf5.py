"""robomimic-layout HDF5: write splits atomically, load and validate them against a DataConfig.

Layout: ``data/<demo>/obs/<key>`` (T, ...), ``data/<demo>/next_obs/<key>`` (optional),
``data/<demo>/actions`` (T, A), optional ``dones``/``rewards``. Images are uint8 HWC, low-dim float.
Every problem with a file is raised as a DataError that names the file, demo and key.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from mil_tune.data.spec import DataConfig, Feature, Kind, infer_kind
from mil_tune.errors import DataError


@dataclass
class Demo:
    """One demonstration, as a task writes it."""

    obs: dict[str, np.ndarray]
    actions: np.ndarray
    next_obs: dict[str, np.ndarray] | None = None
    rewards: np.ndarray | None = None
    dones: np.ndarray | None = None
    attrs: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def episode(cls, rows: Sequence[Mapping[str, np.ndarray]], actions: Sequence[np.ndarray],
                next_rows: Sequence[Mapping[str, np.ndarray]] | None = None,
                rewards: Sequence[float] | np.ndarray | None = None, **attrs: Any) -> Demo:
        """One recorded episode from its per-step observation dicts: keys stacked over time, done at the
        last step.

            Demo.episode(rows, actions, nexts, rewards, success=1)
        """
        def stack(steps: Sequence[Mapping[str, np.ndarray]]) -> dict[str, np.ndarray]:
            return {k: np.stack([s[k] for s in steps]) for k in steps[0]}

        dones = np.zeros(len(rows), np.int64)
        dones[-1] = 1
        return cls(stack(rows), np.asarray(actions, np.float32), stack(next_rows) if next_rows else None,
                   None if rewards is None else np.asarray(rewards, np.float32), dones, dict(attrs))


def write_split(path: str | Path, demos: Iterable[Demo], attrs: Mapping[str, Any] | None = None) -> Path:
    """Write demos to `path` through a temporary file, so a crash never leaves a half-written split."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    total = 0
    try:
        with h5py.File(tmp, "w") as f:
            data = f.create_group("data")
            for i, demo in enumerate(demos):
                g = data.create_group(f"demo_{i}")
                g.attrs["num_samples"] = len(demo.actions)
                total += len(demo.actions)
                for k, v in demo.attrs.items():
                    g.attrs[k] = v
                g.create_dataset("actions", data=np.asarray(demo.actions, np.float32))
                for k, v in demo.obs.items():
                    g.create_dataset(f"obs/{k}", data=v, compression="lzf" if v.dtype == np.uint8 else None)
                for k, v in (demo.next_obs or {}).items():
                    g.create_dataset(f"next_obs/{k}", data=v, compression="lzf" if v.dtype == np.uint8 else None)
                if demo.rewards is not None:
                    g.create_dataset("rewards", data=np.asarray(demo.rewards, np.float32))
                if demo.dones is not None:
                    g.create_dataset("dones", data=np.asarray(demo.dones, np.int64))
            data.attrs["total"] = total
            for k, v in (attrs or {}).items():
                data.attrs[k] = v
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


@dataclass
class Split:
    """One environment's demonstrations, concatenated over demos, with demo boundaries kept."""

    name: str
    path: Path
    obs: dict[str, np.ndarray]
    next_obs: dict[str, np.ndarray]
    actions: np.ndarray
    starts: np.ndarray
    lengths: np.ndarray
    attrs: dict[str, Any]
    success: np.ndarray | None = None  # per demo, from the demo attribute 'success' (MIL-aug's labels)

    @property
    def num_demos(self) -> int:
        return len(self.starts)

    def __len__(self) -> int:
        return len(self.actions)

    def select_demos(self, demo_ids: np.ndarray, name: str | None = None) -> Split:
        """The sub-split made of the given demos (for a held-out slice of the training data)."""
        idx = np.concatenate([np.arange(self.starts[d], self.starts[d] + self.lengths[d]) for d in demo_ids])
        lengths = self.lengths[demo_ids]
        starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
        return Split(name or self.name, self.path, {k: v[idx] for k, v in self.obs.items()},
                     {k: v[idx] for k, v in self.next_obs.items()}, self.actions[idx], starts, lengths,
                     dict(self.attrs), None if self.success is None else self.success[demo_ids])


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


def _demo_order(name: str) -> tuple[int, str]:
    m = re.search(r"(\d+)$", name)
    return (int(m.group(1)) if m else -1, name)


def _check_demos_agree(name: str, obs: dict[str, list[np.ndarray]], actions: list[np.ndarray]) -> None:
    """Every demo's obs key has one shape and dtype, and every demo one action dimension."""
    for k, parts in obs.items():
        shapes = {p.shape[1:] for p in parts}
        dtypes = {p.dtype for p in parts}
        if len(shapes) > 1 or len(dtypes) > 1:
            raise DataError(f"{name} split: obs key {k!r} has shapes/dtypes that disagree across demos: "
                            f"{sorted(map(str, shapes))} {sorted(map(str, dtypes))}")
    if len({a.shape[1] for a in actions}) > 1:
        raise DataError(f"{name} split: action dimensions disagree across demos")


def _read_split(name: str, path: Path, keys: tuple[str, ...], state_keys: tuple[str, ...],
                keep_augmented: bool = True) -> Split:
    """One split's demos, in order; without `keep_augmented`, demos marked ``augmented=1`` are skipped."""
    if not path.exists():
        raise DataError(f"{name} split: file not found: {path}")
    try:
        f = h5py.File(path, "r")
    except OSError:
        raise DataError(f"{name} split: {path} is not a readable HDF5 file") from None
    with f:
        if "data" not in f or not isinstance(f["data"], h5py.Group):
            raise DataError(f"{name} split: {path} has no 'data' group (robomimic layout: data/<demo>/obs/<key>)")
        demos = sorted(f["data"].keys(), key=_demo_order)
        if not keep_augmented:
            demos = [d for d in demos if not int(f["data"][d].attrs.get("augmented", 0))]
        if not demos:
            raise DataError(f"{name} split: {path} holds no demonstrations (empty split)")
        obs: dict[str, list[np.ndarray]] = {k: [] for k in keys}
        nxt: dict[str, list[np.ndarray]] = {k: [] for k in state_keys}
        actions, lengths, success = [], [], []
        has_next = True
        try:
            for d in demos:
                g = f["data"][d]
                if "actions" not in g:
                    raise DataError(f"{name} split: {path}: {d} has no 'actions'")
                a = np.asarray(g["actions"], dtype=np.float32)
                if a.ndim != 2 or len(a) == 0:
                    raise DataError(f"{name} split: {path}: {d}/actions has shape {a.shape}, expected (T>0, A)")
                for k in keys:
                    if "obs" not in g or k not in g["obs"]:
                        raise DataError(f"{name} split: {path}: {d} lacks obs key {k!r}")
                    v = np.asarray(g["obs"][k])
                    if len(v) != len(a):
                        raise DataError(f"{name} split: {path}: {d}/obs/{k} has {len(v)} steps but "
                                        f"actions has {len(a)}")
                    obs[k].append(v)
                for k in state_keys:
                    if "next_obs" in g and k in g["next_obs"]:
                        nxt[k].append(np.asarray(g["next_obs"][k]))
                    else:
                        has_next = False
                actions.append(a)
                lengths.append(len(a))
                success.append(int(g.attrs["success"]) if "success" in g.attrs else None)
        except (OSError, KeyError, RuntimeError) as e:
            raise DataError(f"{name} split: {path} is corrupt ({type(e).__name__}: {e})") from None
        attrs = {k: (v.item() if hasattr(v, "item") and np.ndim(v) == 0 else v) for k, v in f["data"].attrs.items()}
    _check_demos_agree(name, obs, actions)
    lengths_arr = np.asarray(lengths, dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(lengths_arr)[:-1]]).astype(np.int64)
    cat = {k: np.concatenate(v) for k, v in obs.items()}
    next_obs = {k: np.concatenate(v) for k, v in nxt.items()} if has_next and state_keys else {}
    labels = None if any(x is None for x in success) else np.asarray(success, dtype=bool)
    return Split(name, path, cat, next_obs, np.concatenate(actions), starts, lengths_arr, attrs, labels)


MAX_ABS = 1e18  # beyond this, squares overflow float32 (the policy's inputs and losses): a unit mistake


def _check_values(split: Split) -> None:
    """Finite, and small enough that the normaliser's and the losses' squares stay finite."""
    groups = [("actions", {"": split.actions}), ("obs", split.obs), ("next_obs", split.next_obs)]
    for group, arrays in groups:
        for k, v in arrays.items():
            if not np.issubdtype(v.dtype, np.floating) or v.size == 0:
                continue
            where = f"{group}/{k}" if k else group
            if not np.isfinite(v).all():
                raise DataError(f"{split.name} split: {split.path}: {where} contains NaN or inf")
            peak = float(np.abs(v).max())
            if peak > MAX_ABS:
                raise DataError(f"{split.name} split: {split.path}: {where} has values up to {peak:.3g}; beyond "
                                f"{MAX_ABS:.0e} their squares overflow float32 (rescale the key)")


def _features(config: DataConfig, ref: Split) -> dict[str, Feature]:
    features: dict[str, Feature] = {}
    for k in config.keys:
        v = ref.obs[k]
        kind = config.kinds.get(k) or infer_kind(v.shape[1:], v.dtype)
        if kind is Kind.LOW_DIM and v.ndim != 2:
            raise DataError(f"obs key {k!r} is declared low_dim but has per-step shape {v.shape[1:]}")
        if kind is Kind.RGB and v.dtype != np.uint8:
            raise DataError(f"obs key {k!r} is declared rgb but holds {v.dtype}, not uint8 (0-255) pixels")
        features[k] = Feature(k, kind, tuple(int(s) for s in v.shape[1:]))
    return features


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


def load_dataset(config: DataConfig, splits: Iterable[str] = ("train", "val"), state_keys: Sequence[str] = (),
                 need_labels: bool = False) -> Dataset:
    """Load and validate the named splits; shapes and dtypes must agree across demos and across splits.

    `state_keys`: low-dim keys whose `next_obs` is read (for the forward model). `need_labels`: every val
    demo must carry a `success` attribute (MIL-aug). Val demos with the attribute ``augmented=1`` (MIL-aug's
    noisy replays, labelled success/failure) are MIL-aug's data only: they are read with `need_labels` and
    skipped otherwise, so the other losses (and their forward model) see the val demos alone, as in the paper.
    """
    keys, state_keys = config.keys, tuple(state_keys)
    for k in state_keys:
        if k not in keys:
            raise DataError(f"state key {k!r} of the dynamics loss is in no modality")
    loaded: dict[str, Split] = {}
    for name in splits:
        if name not in config.splits:
            raise DataError(f"data names no {name!r} split")
        split = _read_split(name, config.splits[name], keys, state_keys, keep_augmented=need_labels or name != "val")
        _check_values(split)
        loaded[name] = split
    ref = loaded["train"] if "train" in loaded else next(iter(loaded.values()))
    features = _features(config, ref)
    _check_agreement(loaded, ref, features)
    if need_labels and "val" in loaded:
        val = loaded["val"]
        if val.success is None:
            raise DataError(f"validation loss 'dynamics_aug' needs a 'success' attribute (0 or 1) on every demo of "
                            f"the val split ({val.path})")
        if not val.success.any():
            raise DataError(f"validation loss 'dynamics_aug' needs successful val demos (success=1); "
                            f"{val.path} has none")
    for k in state_keys:
        if features[k].kind is not Kind.LOW_DIM:
            raise DataError(f"state key {k!r} of the dynamics loss must be low-dim, not {features[k].kind.value}")
    return Dataset(config, loaded, features)
