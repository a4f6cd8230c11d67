"""A split: one environment's demonstrations, whatever format they came from, concatenated over demos.

The HDF5 reader (`mil_tune.data.hdf5`) and the LeRobot reader (`mil_tune.data.lerobot`) both produce a
`Split`; everything downstream (training, the validation losses, the forward model) reads only this.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mil_tune.data.spec import SplitSource

MAX_ABS = 1e18  # beyond this, squares overflow float32 (the policy's inputs and losses): a unit mistake


def beyond_float32(values: np.ndarray, where: str) -> str | None:
    """`where` has finite values too large for the policy (above MAX_ABS), as a message; None if it has none.
    Checked before a cast to float32, which would turn 1e300 into inf and report a unit mistake as NaN."""
    if values.dtype.kind != "f" or values.size == 0:
        return None
    finite = np.abs(values[np.isfinite(values)])
    peak = float(finite.max()) if finite.size else 0.0
    if peak <= MAX_ABS:
        return None
    return f"{where} has values up to {peak:.3g}; beyond {MAX_ABS:.0e} their squares overflow float32 (rescale it)"


def _take(values: np.ndarray | None, index: np.ndarray) -> np.ndarray | None:
    """The rows `index` of an optional field (None stays None)."""
    return None if values is None else values[index]


@dataclass
class Split:
    """One environment's demonstrations, concatenated over demos, with demo boundaries kept.

    Beyond what training reads (obs, next_obs, actions, the boundaries), a split keeps what its source had
    of robomimic's other fields, for users and future losses: per-step `rewards`, `dones` and simulator
    `states`; per-demo `num_samples`; the file's `env_args` (parsed from its JSON). Each is None where the
    source lacks it (in any demo).
    """

    name: str
    path: Path
    obs: dict[str, np.ndarray]
    next_obs: dict[str, np.ndarray]
    actions: np.ndarray
    starts: np.ndarray
    lengths: np.ndarray
    attrs: dict[str, Any]
    success: np.ndarray | None = None  # per demo, from the demo attribute 'success' (MIL-aug's labels)
    rewards: np.ndarray | None = None  # per step
    dones: np.ndarray | None = None  # per step
    states: np.ndarray | None = None  # per step: robomimic's simulator states (T, S)
    num_samples: np.ndarray | None = None  # per demo: robomimic's attribute
    env_args: dict[str, Any] | None = None  # robomimic's data/@env_args
    demos: tuple[str, ...] = ()  # each demo's name in its source: robomimic's demo_N, LeRobot's episode_N
    source: SplitSource | None = None  # where it was read from
    files: tuple[Path, ...] = ()  # the files read: its content digest
    selection: tuple[str, ...] | None = None  # the demos taken, where not every demo of `files`
    _digest: str | None = field(default=None, init=False, repr=False, compare=False)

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
        names = tuple(self.demos[int(d)] for d in demo_ids) if self.demos else ()
        return Split(name or self.name, self.path, {k: v[idx] for k, v in self.obs.items()},
                     {k: v[idx] for k, v in self.next_obs.items()}, self.actions[idx], starts, lengths,
                     dict(self.attrs), _take(self.success, demo_ids), rewards=_take(self.rewards, idx),
                     dones=_take(self.dones, idx), states=_take(self.states, idx),
                     num_samples=_take(self.num_samples, demo_ids), env_args=self.env_args, demos=names,
                     source=self.source, files=self.files,
                     selection=names or tuple(str(int(d)) for d in demo_ids))

    def content_digest(self) -> str:
        """The split's identity (16 hex digits) in the training store and in MLflow: a whole HDF5 file's is
        its file's digest, as before filter keys existed (stored trainings stay valid); a selection of demos
        (a filter key, LeRobot episodes) or a multi-file source hashes the files' digests with the demos
        taken, so two filter keys of one file never share trainings. Hashed once per split: a search asks
        for it three times (the store key, the run folder, MLflow), and an own dataset may be gigabytes."""
        from mil_tune.store import file_digest

        if self._digest is None:
            files = self.files or (self.path,)
            if len(files) == 1 and self.selection is None:
                self._digest = file_digest(files[0])
            else:
                blob = json.dumps({"files": [file_digest(f) for f in files], "demos": list(self.selection or ())})
                self._digest = hashlib.sha256(blob.encode()).hexdigest()[:16]
        return self._digest


__all__ = ["Split"]
