"""Helpers for tests: small robomimic-layout files and YAML configs written on the fly."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import yaml

from mil_tune.data import Demo, write_split


def demos(n: int = 4, t: int = 6, seed: int = 0, image: bool = False) -> list[Demo]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        obs = {"eef_pos": rng.normal(size=(t, 3)).astype(np.float32),
               "gripper": rng.normal(size=(t, 2)).astype(np.float32)}
        if image:
            obs["side_image"] = rng.integers(0, 255, size=(t, 16, 16, 3), dtype=np.uint8)
        out.append(Demo(obs, rng.normal(size=(t, 2)).astype(np.float32)))
    return out


def write_config(root: Path, train: list[Demo] | None = None, val: list[Demo] | None = None,
                 modalities: dict | None = None, **extra) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    (root / "demos").mkdir(exist_ok=True)
    write_split(root / "demos" / "train.hdf5", train if train is not None else demos(6, seed=1))
    write_split(root / "demos" / "val.hdf5", val if val is not None else demos(3, seed=2))
    cfg = {"data": {"train": "demos/train.hdf5", "val": "demos/val.hdf5"},
           "modalities": modalities or {"proprio": ["eef_pos"], "gripper": ["gripper"]}, **extra}
    path = root / "config.yaml"
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return path


def empty_split(path: Path) -> None:
    with h5py.File(path, "w") as f:
        f.create_group("data")
