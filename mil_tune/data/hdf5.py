"""robomimic-layout HDF5: write splits atomically, read them (whole, or the demos of a filter key).

Layout: ``data/<demo>/obs/<key>`` (T, ...), ``data/<demo>/next_obs/<key>`` (optional),
``data/<demo>/actions`` (T, A), optional ``dones``/``rewards``/``states`` (T, ...) and the attribute
``num_samples``; ``data/@env_args`` (JSON); ``mask/<filter key>``: arrays of demo names (bytes), robomimic's
named subsets of one file (``train``/``valid``, the operators' ``better``/``okay``/``worse``). Images are
uint8 HWC, low-dim float. Every problem with a file is raised as a DataError that names the file, demo and
key.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from mil_tune.checks import file_problem
from mil_tune.data.spec import Hdf5Source
from mil_tune.data.split import Split, beyond_float32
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
    states: np.ndarray | None = None  # robomimic's simulator states (T, S)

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


def write_split(path: str | Path, demos: Iterable[Demo], attrs: Mapping[str, Any] | None = None,
                filter_keys: Mapping[str, Sequence[str]] | None = None) -> Path:
    """Write demos to `path` through a temporary file, so a crash never leaves a half-written split.

    The file is built in memory and written by Python: HDF5 writing into a full disk segfaults, where a
    plain write raises an OSError (ENOSPC) the caller can report. The bytes are those of a file written
    in place. Demos are named demo_0, demo_1, ...; `filter_keys` (name -> demo names) become robomimic's
    ``mask/<name>`` arrays of bytes.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    total = 0
    try:
        with h5py.File(tmp.name, "w", driver="core", backing_store=False) as f:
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
                if demo.states is not None:
                    g.create_dataset("states", data=np.asarray(demo.states))
            data.attrs["total"] = total
            for k, v in (attrs or {}).items():
                data.attrs[k] = v
            for key, names in (filter_keys or {}).items():
                f.create_dataset(f"mask/{key}", data=np.array([n.encode() for n in names], dtype="S"))
            f.flush()
            image = f.id.get_file_image()
        with open(tmp, "wb") as out:
            out.write(image)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path



def _demo_order(name: str) -> tuple[int, str]:
    m = re.search(r"(\d+)$", name)
    return (int(m.group(1)) if m else -1, name)


def _open(name: str, path: Path) -> h5py.File:
    """The file, open for reading, with a robomimic 'data' group; else one DataError."""
    if (problem := file_problem(path)) is not None:
        raise DataError(f"{name} split: {path} {problem}")
    try:
        f = h5py.File(path, "r")
    except OSError:
        raise DataError(f"{name} split: {path} is not a readable HDF5 file") from None
    if "data" not in f or not isinstance(f["data"], h5py.Group):
        f.close()
        raise DataError(f"{name} split: {path} has no 'data' group (robomimic layout: data/<demo>/obs/<key>)")
    return f


def _filter_key_demos(name: str, f: h5py.File, source: Hdf5Source) -> list[str]:
    """The demo names of robomimic's ``mask/<filter_key>``, each checked against the file's demos."""
    masks = f["mask"] if "mask" in f and isinstance(f["mask"], h5py.Group) else None
    if masks is None or source.filter_key not in masks:
        have = ", ".join(sorted(masks.keys())) if masks is not None and len(masks) else None
        raise DataError(f"{name} split: {source.path} has no filter key {source.filter_key!r}; "
                        + (f"its filter keys: {have}" if have else "it has no filter keys (no 'mask' group)"))
    try:
        raw = np.asarray(masks[source.filter_key][()]).reshape(-1)
    except (OSError, KeyError, RuntimeError, TypeError) as e:
        raise DataError(f"{name} split: {source.describe()} is unreadable ({type(e).__name__}: {e})") from None
    try:
        names = [n.decode() if isinstance(n, bytes) else str(n) for n in raw]
    except UnicodeDecodeError:
        raise DataError(f"{name} split: filter key {source.filter_key!r} of {source.path} holds a name that is "
                        "not UTF-8") from None
    members = set(f["data"].keys())  # the demos' own names: h5py would also resolve "./demo_0" or "demo_0/"
    for n in names:
        if n not in members:
            raise DataError(f"{name} split: filter key {source.filter_key!r} of {source.path} names demo {n!r}, "
                            "which is not a demo of its 'data' group")
    return sorted(dict.fromkeys(names), key=_demo_order)


def hdf5_demo_names(name: str, source: Hdf5Source, keep_augmented: bool = True) -> list[str]:
    """The demos a split takes from its file, in order: its filter key's, or every demo; without
    `keep_augmented`, demos marked ``augmented=1`` are left out. Raises a DataError for an empty split."""
    with _open(name, source.path) as f:
        return _demo_names_in(f, name, source, keep_augmented)


def _demo_names_in(f: h5py.File, name: str, source: Hdf5Source, keep_augmented: bool = True) -> list[str]:
    demos = (_filter_key_demos(name, f, source) if source.filter_key is not None
             else sorted(f["data"].keys(), key=_demo_order))
    if not keep_augmented:
        try:
            demos = [d for d in demos if not _int_attr(f["data"][d], "augmented", f"{name} split: {source.path}: {d}")]
        except (OSError, KeyError, RuntimeError) as e:
            raise DataError(f"{name} split: {source.path} is corrupt ({type(e).__name__}: {e})") from None
    if not demos:
        what = (f"filter key {source.filter_key!r} of {source.path} names" if source.filter_key
                else f"{source.path} holds")
        raise DataError(f"{name} split: {what} no demonstrations (empty split)")
    return demos


def hdf5_demo_identities(name: str, source: Hdf5Source) -> dict[tuple[str, str], str]:
    """Each demo a split takes, keyed by the HDF5 object it is (its file, resolved, and its address there),
    with the name the split gives it: a demo that is a link to a train demo (hard, soft or external) is
    that demo, so it does not pass as a held-out one."""
    out: dict[tuple[str, str], str] = {}
    with _open(name, source.path) as f:
        for d in _demo_names_in(f, name, source):
            try:
                node = f["data"][d]
                key = (str(Path(node.file.filename).resolve()), str(h5py.h5o.get_info(node.id).addr))
            except (OSError, KeyError, RuntimeError) as e:
                raise DataError(f"{name} split: {source.path}: demo {d!r} cannot be opened (a link to nothing?): "
                                f"{type(e).__name__}: {e}") from None
            out.setdefault(key, d)
    return out


@dataclass
class _Parts:
    """One split's per-demo arrays, gathered demo by demo before they are concatenated."""

    obs: dict[str, list[np.ndarray]]
    next_obs: dict[str, list[np.ndarray]]
    actions: list[np.ndarray] = field(default_factory=list)
    success: list[int | None] = field(default_factory=list)
    num_samples: list[int | None] = field(default_factory=list)
    extras: dict[str, list[np.ndarray | None]] = field(
        default_factory=lambda: {"rewards": [], "dones": [], "states": []})
    has_next: bool = True


def _numeric(node: Any, where: str) -> h5py.Dataset:
    """An array of numbers (or booleans): strings or compound records are no observation or action."""
    if not isinstance(node, h5py.Dataset):
        raise DataError(f"{where} is a group, not an array")
    if node.dtype.kind not in "biuf":
        raise DataError(f"{where} holds {node.dtype} values, not numbers")
    return node


def _steps(node: Any, where: str) -> np.ndarray:
    """A per-step field as an array with one row per step: a scalar has no steps."""
    v = np.asarray(node)
    if v.ndim == 0:
        raise DataError(f"{where} is a single value, not one row per step")
    return v


def _obs_steps(node: Any, where: str) -> np.ndarray:
    """An obs key's rows: a scalar per step, (T,), is read as a vector of one, (T, 1)."""
    v = _steps(_numeric(node, where), where)
    return v[:, None] if v.ndim == 1 else v


def _int_attr(g: Any, key: str, where: str) -> int | None:
    """A demo's integer attribute (robomimic's `num_samples`, mil_tune's `success`, `augmented`); None where
    absent. A string, an array or a fraction is refused by name rather than cast."""
    if key not in g.attrs:
        return None
    v = np.asarray(g.attrs[key])
    if v.ndim != 0 or v.dtype.kind not in "biuf" or not np.isfinite(v) or float(v) != int(v):
        raise DataError(f"{where}: attribute {key!r} is {v.tolist()!r}, not an integer")
    return int(v)


def _read_demo(where: str, g: Any, parts: _Parts) -> None:
    """Append one demo's arrays to `parts`, each obs and per-step field checked against its actions."""
    if not isinstance(g, h5py.Group):
        raise DataError(f"{where} is not a group of a demo's arrays")
    if "actions" not in g:
        raise DataError(f"{where} has no 'actions'")
    if "obs" in g and not isinstance(g["obs"], h5py.Group):
        raise DataError(f"{where}/obs is not a group of obs keys")
    raw = np.asarray(_numeric(g["actions"], f"{where}/actions"))
    if (problem := beyond_float32(raw, f"{where}/actions")) is not None:
        raise DataError(problem)
    a = raw.astype(np.float32)
    if a.ndim != 2 or len(a) == 0:
        raise DataError(f"{where}/actions has shape {a.shape}, expected (T>0, A)")
    for k, out in parts.obs.items():
        if "obs" not in g or k not in g["obs"]:
            raise DataError(f"{where} lacks obs key {k!r}")
        v = _obs_steps(g["obs"][k], f"{where}/obs/{k}")
        if len(v) != len(a):
            raise DataError(f"{where}/obs/{k} has {len(v)} steps but actions has {len(a)}")
        out.append(v)
    for k, out in parts.next_obs.items():
        if "next_obs" in g and k in g["next_obs"]:
            nxt = _obs_steps(g["next_obs"][k], f"{where}/next_obs/{k}")
            if len(nxt) != len(a):
                raise DataError(f"{where}/next_obs/{k} has {len(nxt)} steps but actions has {len(a)}")
            out.append(nxt)
        else:
            parts.has_next = False
    for k, out_extra in parts.extras.items():
        extra = _steps(g[k], f"{where}/{k}") if k in g and isinstance(g[k], h5py.Dataset) else None
        if extra is not None and len(extra) != len(a):
            raise DataError(f"{where}/{k} has {len(extra)} steps but actions has {len(a)}")
        out_extra.append(extra)
    parts.actions.append(a)
    parts.success.append(_int_attr(g, "success", where))
    parts.num_samples.append(_int_attr(g, "num_samples", where))


def _concat_or_none(name: str, field_name: str, parts: list[np.ndarray | None]) -> np.ndarray | None:
    """The per-demo arrays concatenated, or None where any demo lacks the field."""
    present = [p for p in parts if p is not None]
    if not present or len(present) != len(parts):
        return None
    if len({p.shape[1:] for p in present}) > 1:
        raise DataError(f"{name} split: {field_name!r} has shapes that disagree across demos: "
                        f"{sorted({str(p.shape[1:]) for p in present})}")
    return np.concatenate(present)


def _env_args(attrs: Mapping[str, Any]) -> dict[str, Any] | None:
    """robomimic's ``data/@env_args``, a JSON object; None where absent or not JSON (kept raw in attrs)."""
    raw = attrs.get("env_args")
    try:
        parsed = json.loads(raw) if isinstance(raw, (str, bytes)) else None
    except (ValueError, RecursionError):
        return None
    return parsed if isinstance(parsed, dict) else None


def check_demos_agree(name: str, obs: Mapping[str, Sequence[np.ndarray]], actions: Sequence[np.ndarray]) -> None:
    """Every demo's obs key has one shape and dtype, and every demo one action dimension."""
    for k, arrays in obs.items():
        shapes = {p.shape[1:] for p in arrays}
        dtypes = {p.dtype for p in arrays}
        if len(shapes) > 1 or len(dtypes) > 1:
            raise DataError(f"{name} split: obs key {k!r} has shapes/dtypes that disagree across demos: "
                            f"{sorted(map(str, shapes))} {sorted(map(str, dtypes))}")
    if len({a.shape[1] for a in actions}) > 1:
        raise DataError(f"{name} split: action dimensions disagree across demos")


def _to_split(name: str, source: Hdf5Source, demos: list[str], parts: _Parts, attrs: dict[str, Any]) -> Split:
    """The gathered demos as one Split: arrays concatenated, boundaries, labels and robomimic's fields."""
    check_demos_agree(name, parts.obs, parts.actions)
    for k, present in parts.next_obs.items():
        if 0 < len(present) < len(demos):  # ignored, the next step's obs would stand in for the rest silently
            raise DataError(f"{name} split: {source.path}: next_obs/{k} is in {len(present)} of its {len(demos)} "
                            "demos; give it in every demo (the forward model's next states) or in none (each "
                            "next step's obs stand in)")
    if parts.has_next:
        check_demos_agree(name, parts.next_obs, parts.actions)
        for k in set(parts.next_obs) & set(parts.obs):
            if parts.next_obs[k][0].shape[1:] != parts.obs[k][0].shape[1:]:
                raise DataError(f"{name} split: next_obs key {k!r} has shape {parts.next_obs[k][0].shape[1:]}, "
                                f"its obs {parts.obs[k][0].shape[1:]}")
    lengths = np.asarray([len(a) for a in parts.actions], dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    next_obs = {k: np.concatenate(v) for k, v in parts.next_obs.items()} if parts.has_next else {}
    labels = None if any(x is None for x in parts.success) else np.asarray(parts.success, dtype=bool)
    counts = None if any(x is None for x in parts.num_samples) else np.asarray(parts.num_samples, np.int64)
    return Split(name, source.path, {k: np.concatenate(v) for k, v in parts.obs.items()}, next_obs,
                 np.concatenate(parts.actions), starts, lengths, attrs, labels,
                 rewards=_concat_or_none(name, "rewards", parts.extras["rewards"]),
                 dones=_concat_or_none(name, "dones", parts.extras["dones"]),
                 states=_concat_or_none(name, "states", parts.extras["states"]), num_samples=counts,
                 env_args=_env_args(attrs),
                 demos=tuple(demos), source=source, files=(source.path,),
                 selection=None if source.filter_key is None else tuple(demos))


def read_hdf5_split(name: str, source: Hdf5Source, keys: Sequence[str], state_keys: Sequence[str],
                    keep_augmented: bool = True) -> Split:
    """One split's demos (its filter key's, or the whole file's), in order; without `keep_augmented`, demos
    marked ``augmented=1`` are skipped."""
    demos = hdf5_demo_names(name, source, keep_augmented)
    parts = _Parts({k: [] for k in keys}, {k: [] for k in state_keys})
    with _open(name, source.path) as f:
        try:
            for d in demos:
                _read_demo(f"{name} split: {source.path}: {d}", f["data"][d], parts)
        except (OSError, KeyError, RuntimeError) as e:
            raise DataError(f"{name} split: {source.path} is corrupt ({type(e).__name__}: {e})") from None
        attrs = {k: (v.item() if hasattr(v, "item") and np.ndim(v) == 0 else v) for k, v in f["data"].attrs.items()}
    if not state_keys:
        parts.has_next = False
    return _to_split(name, source, demos, parts, attrs)


__all__ = ["Demo", "check_demos_agree", "hdf5_demo_identities", "hdf5_demo_names", "read_hdf5_split",
           "write_split"]
