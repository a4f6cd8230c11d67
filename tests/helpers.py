"""Helpers for tests: small robomimic-layout files and YAML configs written on the fly."""

from __future__ import annotations

import contextlib
import hashlib
import os
import subprocess
from collections.abc import Iterator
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
                 modalities: dict | None = None, test: list[Demo] | None = None, **extra) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    (root / "demos").mkdir(exist_ok=True)
    write_split(root / "demos" / "train.hdf5", train if train is not None else demos(6, seed=1))
    write_split(root / "demos" / "val.hdf5", val if val is not None else demos(3, seed=2))
    data = {"train": "demos/train.hdf5", "val": "demos/val.hdf5"}
    if test is not None:
        write_split(root / "demos" / "test.hdf5", test)
        data["test"] = "demos/test.hdf5"
    cfg = {"data": data, "modalities": modalities or {"proprio": ["eef_pos"], "gripper": ["gripper"]}, **extra}
    path = root / "config.yaml"
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return path


TOY_MODALITIES = {"proprio": ["pos", "vel"], "target": ["goal"], "marker": ["goal_marker"]}


def toy_as_own_data(toy_config, root: Path) -> dict:
    """The toy task's synthesized splits copied to `root/demos` as a user's files, and the `data` and
    `modalities` sections of a config beside them (paths relative to it, other names than the task's)."""
    import shutil

    (root / "demos").mkdir(parents=True)
    for split in ("train", "val", "test"):
        shutil.copy(toy_config.splits[split], root / "demos" / f"{split}.hdf5")
    return {"data": {s: f"demos/{s}.hdf5" for s in ("train", "val", "test")}, "modalities": TOY_MODALITIES}


def empty_split(path: Path) -> None:
    with h5py.File(path, "w") as f:
        f.create_group("data")


def experiment(source: str | Path, *overrides: tuple[str, object], **sets: object):
    """An experiment: a built-in task's (configs/<task>.yaml) or a YAML file, with `section__key=value`
    overrides (double underscores for dots)."""
    from mil_tune.config import builtin_config, load_experiment

    path = Path(source) if str(source).endswith((".yaml", ".yml")) else builtin_config(str(source))
    changes = list(overrides) + [(k.replace("__", "."), v) for k, v in sets.items()]
    return load_experiment(path, changes)


def search(source: str | Path, output: Path, cache: Path | None = None, *overrides: tuple[str, object],
           **sets: object):
    """run_search on an experiment, quietly, into `output`. The training store is off unless `sets` turn it
    on: a test's trainings must not depend on which tests ran before it on the same cache. Steps decide on one
    seed per mask (`search.decision` mean) unless `sets` say otherwise: a test of the pipeline needs a search,
    not the 2-4x trainings of sequential decisions, which tests/searchers and test_run's CLI searches cover.
    The closed-loop test runs 20 episodes per policy unless `sets` say otherwise (toy's 100 take ~10 s)."""
    from mil_tune.pipeline import RunOptions, run_search

    sets.setdefault("store__enabled", False)
    sets.setdefault("search__decision", "mean")
    if experiment(source, *overrides, **sets).task is not None:  # your own data is tested offline
        sets.setdefault("evaluation__episodes", 20)
    return run_search(experiment(source, *overrides, **sets),
                      RunOptions(output=str(output), cache=None if cache is None else str(cache), quiet=True))


def data_config_of(path: Path):
    """The DataConfig of an own-data experiment file, checked as a search checks it (no Ray, no MLflow)."""
    from mil_tune.config import load_experiment
    from mil_tune.pipeline.prepare import data_config, resolve

    exp = load_experiment(path)
    cfg = data_config(exp, None, Path("unused-cache"))
    resolve(exp, cfg, None)
    return cfg


def dataset_of(path: Path, splits=("train", "val")):
    """load_experiment -> load_dataset, as a search does before any trial."""
    from mil_tune.config import load_experiment
    from mil_tune.pipeline.prepare import load

    exp, ds = load(load_experiment(path), None, Path("unused-cache"), progress=False)
    if tuple(splits) != ("train", "val"):
        from mil_tune.data import load_dataset

        return load_dataset(ds.config, splits)
    return ds


def files_of(root: Path) -> dict[Path, bytes]:
    """Every file under `root` and its bytes: what a refused command must leave exactly as it was."""
    return {p: p.read_bytes() for p in Path(root).rglob("*") if p.is_file()}


def file_digest(path: Path) -> str:
    """SHA-1 over every dataset of an HDF5 file, names and bytes, in h5py's (sorted) visiting order."""
    h = hashlib.sha1()

    def visit(name: str, obj) -> None:
        if isinstance(obj, h5py.Dataset):
            h.update(name.encode())
            h.update(np.ascontiguousarray(obj[()]).tobytes())

    with h5py.File(path, "r") as f:
        f.visititems(visit)
    return h.hexdigest()


def split_digests(root: Path) -> dict[str, str]:
    """`file_digest` of each split file under `root`."""
    return {split: file_digest(Path(root) / f"{split}.hdf5") for split in ("train", "val", "test")}


def assert_episodes_apart(task, controller, n: int) -> None:
    """A task that says its episodes run apart: a late chunk run first, in this process's simulator as the
    chunk found it, gives the very episodes that the whole test gives after the earlier ones."""
    assert task.episodes_apart
    late = task.run_episodes(controller, 3, "test", range(n // 2, n))
    whole = task.run_episodes(controller, 3, "test", range(n))
    assert len(whole) == n and whole[n // 2:] == late
    assert len({(e.success, e.ret, e.group, tuple(e.measures.items())) for e in whole}) > 1  # not all alike


def truncated_database(path: Path) -> None:
    """A SQLite file cut after its first pages, as a copy interrupted midway leaves it."""
    import contextlib
    import sqlite3

    with contextlib.closing(sqlite3.connect(path)) as con:
        con.execute("CREATE TABLE runs (id INTEGER PRIMARY KEY, name TEXT)")
        con.executemany("INSERT INTO runs (name) VALUES (?)", [("x" * 200,) for _ in range(500)])
        con.commit()
    path.write_bytes(path.read_bytes()[:8192])


@contextlib.contextmanager
def unwritable(path: Path) -> Iterator[None]:
    """`path` cannot be opened for writing, by its owner or by root (who passes every mode bit: the file is
    made immutable there, which a root user's `chattr +i` does)."""
    path.chmod(0o444)
    immutable = os.geteuid() == 0
    if immutable:
        subprocess.run(["chattr", "+i", str(path)], check=True)
    try:
        yield
    finally:
        if immutable:
            subprocess.run(["chattr", "-i", str(path)], check=True)
        path.chmod(0o644)
