"""What a task is: it synthesizes train/val/test splits (one environment each) and evaluates a policy
closed-loop in its test environment. Data are cached by (task, options, seed)."""

from __future__ import annotations

import abc
import dataclasses
import hashlib
import json
import os
import shutil
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Protocol

import numpy as np

from mil_tune.bc import TrainConfig
from mil_tune.data import DataConfig
from mil_tune.errors import ConfigError
from mil_tune.policy import PolicyConfig


class Controller(Protocol):
    """A policy as an environment sees it: one observation dict in, one action out."""

    def reset(self) -> None: ...

    def act(self, obs: Mapping[str, np.ndarray]) -> np.ndarray: ...


@dataclass
class EvalResult:
    """Closed-loop result in one environment."""

    success_rate: float
    episodes: int
    details: dict[str, Any] = field(default_factory=dict)
    mean_return: float | None = None

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"success_rate": self.success_rate, "episodes": self.episodes, **self.details}
        if self.mean_return is not None:
            out["mean_return"] = self.mean_return
        return out


class Task(abc.ABC):
    """A synthetic task. Subclasses set `name`, an `Options` dataclass, and the three methods."""

    name: ClassVar[str]
    Options: ClassVar[type]
    splits: ClassVar[tuple[str, ...]] = ("train", "val", "test")

    def __init__(self, **options: Any) -> None:
        fields = {f.name for f in dataclasses.fields(self.Options)}
        unknown = set(options) - fields
        if unknown:
            raise ConfigError(f"task {self.name!r} has no option {sorted(unknown)[0]!r}; options: "
                              f"{', '.join(sorted(fields))}")
        self.options = self.Options(**options)

    @abc.abstractmethod
    def data_config(self, root: Path) -> DataConfig:
        """Modalities, validation loss and oracle mask, with split files under `root`."""

    @abc.abstractmethod
    def synthesize(self, root: Path, seed: int, progress: bool = True) -> None:
        """Write one HDF5 file per split into `root` (train.hdf5, val.hdf5, test.hdf5)."""

    @abc.abstractmethod
    def evaluate(self, controller: Controller, seed: int, episodes: int | None = None,
                 env: str = "test") -> EvalResult:
        """Roll the controller out closed-loop in environment `env` ('test' or 'val')."""

    state_keys: ClassVar[tuple[str, ...]] = ()  # proprioceptive keys for the dynamics loss

    def train_config(self) -> TrainConfig:
        """Inner-loop settings that suit this task's data."""
        return TrainConfig()

    def policy_config(self) -> PolicyConfig:
        """Network sizes that suit this task's data."""
        return PolicyConfig()

    def fingerprint(self, seed: int) -> str:
        blob = json.dumps({"task": self.name, "options": dataclasses.asdict(self.options), "seed": seed,
                           "version": getattr(self, "data_version", 1)}, sort_keys=True)
        return hashlib.sha1(blob.encode()).hexdigest()[:12]

    def prepare(self, cache: Path, seed: int, progress: bool = True) -> DataConfig:
        """The task's data for `seed`, synthesized once into `cache` and reused afterwards."""
        root = Path(cache).resolve() / f"{self.name}-{self.fingerprint(seed)}"
        if not (root / "COMPLETE").exists():
            tmp = root.with_name(f".{root.name}.{os.getpid()}.tmp")
            shutil.rmtree(tmp, ignore_errors=True)
            tmp.mkdir(parents=True)
            try:
                self.synthesize(tmp, seed, progress=progress)
                (tmp / "COMPLETE").write_text(json.dumps(
                    {"task": self.name, "seed": seed, "options": dataclasses.asdict(self.options)}, indent=1))
                shutil.rmtree(root, ignore_errors=True)
                os.replace(tmp, root)
            finally:
                shutil.rmtree(tmp, ignore_errors=True)
        return self.data_config(root)
