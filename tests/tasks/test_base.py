"""What every task shares: options validated with their key, the cache, the lazy registry, the synthesis
template."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

from mil_tune.data import DataConfig, Demo, Modality, load_dataset
from mil_tune.errors import ConfigError
from mil_tune.fields import PosInt, spec
from mil_tune.tasks import TASKS, task_class
from mil_tune.tasks.base import SPLIT_SEEDS, DemoJob, EvalResult, Task
from tests.helpers import split_digests


@spec
class FlagOptions:
    n: PosInt = 3
    shuffle: bool = True


class FlagTask(Task):
    name = "flags"
    Options = FlagOptions

    def data_config(self, root: Path):
        raise NotImplementedError

    def synthesize(self, root: Path, seed: int, progress: bool = True) -> None:
        raise NotImplementedError

    def evaluate(self, controller, seed: int, episodes: int, env: str = "test") -> EvalResult:
        raise NotImplementedError


@pytest.mark.parametrize("value, expected", [("False", False), ("false", False), ("0", False), ("True", True),
                                             (False, False)])
def test_bool_options_read_false_as_false(value, expected):
    """`--task-option shuffle=False` once became bool("False") == True."""
    assert FlagTask(shuffle=value).options.shuffle is expected


@pytest.mark.parametrize("options, message", [
    ({"n": 0}, "option n: Input should be greater than 0"),
    ({"n": "many"}, "option n: Input should be a valid integer"),
    ({"shuffle": "perhaps"}, "option shuffle: Input should be a valid boolean"),
    ({"nn": 3}, "has no option 'nn'"),
])
def test_bad_options_name_their_key(options, message):
    with pytest.raises(ConfigError, match=message):
        FlagTask(**options)


def test_fingerprint_follows_options_and_seed():
    a, b = FlagTask(n=3), FlagTask(n=4)
    assert a.fingerprint(0) != b.fingerprint(0) != b.fingerprint(1)
    assert a.fingerprint(0) == FlagTask().fingerprint(0)


def test_registry_names_classes_by_import_path():
    assert all(":" in target for target in TASKS.values())
    assert task_class("toy").name == "toy"
    with pytest.raises(ConfigError, match="unknown task 'kitchen'"):
        task_class("kitchen")


SYNTHESIS_UNDER_RAY = """
import sys, time
from pathlib import Path
from mil_tune.config import ResourcesSpec
from mil_tune.pipeline.tuner import connect_ray
from mil_tune.tasks.base import fork_is_safe, pool_map
before = fork_is_safe()
connect_ray(ResourcesSpec(), Path(sys.argv[1]))
print(before, fork_is_safe(), list(pool_map(time.sleep, [0.2] * 4, 2, "jobs", False)))
import ray
ray.shutdown()
"""


def test_synthesis_workers_end_quietly_under_ray(tmp_path):
    """A driver connected to Ray (a campaign synthesizing a seed's data) spawns its pool: a forked child can
    inherit a lock one of Ray's threads held, and hang. Its workers end quietly: a forked one inherited Ray's
    fatal-signal handler, and without `quiet_worker` printed a stack trace for the pool's closing SIGTERM."""
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-c", SYNTHESIS_UNDER_RAY, str(tmp_path / "key")], capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == "True False [None, None, None, None]"
    assert "SIGTERM" not in done.stderr


@spec
class DrawOptions:
    n_train: PosInt = 5
    n_val: PosInt = 3
    n_test: PosInt = 2
    workers: PosInt = 1


class DrawTask(Task):
    """A task that writes only its per-demo job: one row, two draws from the job's generator. Val demos come
    with one replay each (a job may return several demos, as MIL-aug's do)."""

    name = "draws"
    Options = DrawOptions

    def data_config(self, root: Path) -> DataConfig:
        return DataConfig(splits=self.split_paths(root), modalities=(Modality("x", ("x",)),))

    def evaluate(self, controller, seed: int, episodes: int, env: str = "test") -> EvalResult:
        raise NotImplementedError

    def make_demo(self, job: DemoJob) -> list[Demo]:
        x = job.rng().standard_normal(2).astype(np.float32)
        demo = Demo.episode([{"x": x}], [x], index=job.index, replay=0)
        return [demo, Demo.episode([{"x": -x}], [-x], index=job.index, replay=1)] if job.split == "val" else [demo]


def test_template_writes_each_split_from_its_own_seed_whatever_the_workers(tmp_path):
    one, two = DrawTask(workers=1), DrawTask(workers=2)
    one.synthesize(tmp_path / "one", seed=7, progress=False)
    two.synthesize(tmp_path / "two", seed=7, progress=False)
    assert split_digests(tmp_path / "one") == split_digests(tmp_path / "two")
    data = load_dataset(one.data_config(tmp_path / "one"), ("train", "val", "test"))
    for split, per_job in (("train", 1), ("val", 2), ("test", 1)):
        rows, jobs = data.splits[split].obs["x"], getattr(one.options, f"n_{split}")
        assert len(rows) == jobs * per_job
        first = [np.random.default_rng([7, SPLIT_SEEDS[split], i]).standard_normal(2) for i in range(jobs)]
        assert np.array_equal(rows[::per_job], np.array(first, np.float32))
        with h5py.File(tmp_path / "one" / f"{split}.hdf5") as f:
            assert (f["data"].attrs["env"], f["data"].attrs["task"], f["data"].attrs["seed"]) == (split, "draws", 7)
    DrawTask().synthesize(tmp_path / "other", seed=8, progress=False)
    assert split_digests(tmp_path / "other") != split_digests(tmp_path / "one")


def test_episode_chunks_cover_the_test_in_order():
    from mil_tune.tasks import episode_chunks

    for episodes, parts in ((50, 4), (7, 7), (3, 8), (1, 1), (10, 3)):
        chunks = episode_chunks(episodes, parts)
        assert [i for c in chunks for i in c] == list(range(episodes))
        assert len(chunks) == min(parts, episodes)
        assert max(map(len, chunks)) - min(map(len, chunks)) <= 1


def test_summary_counts_groups_and_averages_measures():
    from mil_tune.tasks import Episode

    class Grouped(FlagTask):
        episode_groups = ("per_colour", ("red", "blue", "green"))

    episodes = [Episode(True, -1.0, "red", {"mean_length": 10}), Episode(False, -3.0, "red", {"mean_length": 20}),
                Episode(True, -2.0, "blue", {"mean_length": 30})]
    result = Grouped().summarize(episodes)
    assert result.success_rate == 2 / 3 and result.episodes == 3 and result.mean_return == -2.0
    assert result.details == {"per_colour": {"red": [1, 2], "blue": [1, 1], "green": [0, 0]}, "mean_length": 20.0}
    assert Grouped().summarize([Episode(True), Episode(False)]).mean_return is None


class _Wander:
    """A controller of small random actions, the same draws each episode."""

    reads = None

    def __init__(self, dim: int) -> None:
        self.dim = dim

    def reset(self) -> None:
        self.rng = np.random.default_rng(0)

    def act(self, obs):
        return self.rng.uniform(-0.05, 0.05, self.dim)


@pytest.mark.parametrize("name", ["toy", "bookshelf"])  # Square's and Can's: in their own test files
def test_an_episode_is_the_same_in_any_chunk(name):
    from mil_tune.tasks import get_task
    from tests.helpers import assert_episodes_apart

    task = get_task(name)
    controller = task.expert_controller() if hasattr(task, "expert_controller") else _Wander(2)
    assert_episodes_apart(task, controller, {"toy": 9, "bookshelf": 4}[name])


def test_which_tasks_run_their_episodes_apart():
    """A task whose test draws sensor noise from the stream of its starts cannot be cut into chunks."""
    assert {name for name in TASKS if task_class(name).episodes_apart} == {"toy", "bookshelf", "square", "can"}


@pytest.mark.parametrize("damage, said", [
    ("copied-over", "is not the file synthesized there"), ("removed", "is not the file synthesized there"),
    ("record-garbage", "COMPLETE does not record the files synthesized there"),
    ("record-empty", "COMPLETE does not record the files synthesized there")])
def test_a_split_changed_in_the_cache_is_synthesized_again_not_read(damage, said, tmp_path, capsys):
    """`cp val.hdf5 train.hdf5` in a cached data folder used to be read as the task's data (20 train demos,
    0 % at test, exit 0): COMPLETE records each file's digest, and a file that is not it is made again. A
    damaged record vouched for nothing yet was trusted, so the same copy went unseen behind it."""
    import shutil

    from mil_tune.tasks import get_task

    task = get_task("toy", n_train=5, n_val=2, n_test=2)
    cfg = task.prepare(tmp_path, 0, progress=False)
    root = cfg.splits["train"].parent
    made = split_digests(root)
    if damage == "removed":
        cfg.splits["test"].unlink()
    else:
        shutil.copy(cfg.splits["val"], cfg.splits["train"])
    if damage.startswith("record"):
        (root / "COMPLETE").write_bytes(b"\x8f\x00garbage" if damage == "record-garbage" else b"{}")
    capsys.readouterr()
    again = task.prepare(tmp_path, 0, progress=False)
    assert f"{said}; synthesizing the toy data again" in capsys.readouterr().err
    assert split_digests(again.splits["train"].parent) == made
    task.prepare(tmp_path, 0, progress=False)
    assert capsys.readouterr().err == ""  # made again, it is the record's


# A write past RLIMIT_FSIZE fails with EFBIG as one into a full disk fails with ENOSPC; HDF5 segfaulted on both
CANNOT_WRITE = """
import resource, signal, sys
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
resource.setrlimit(resource.RLIMIT_FSIZE, (20_000, 20_000))
from mil_tune.cli import main
sys.exit(main(["run", "--task", "toy", "--cache", sys.argv[1], "--output", sys.argv[2]]))
"""


def test_a_synthesis_that_cannot_write_is_one_line_and_leaves_nothing(tmp_path):
    """A full disk during synthesis segfaulted in HDF5 (rc -11) and left its scratch folder behind, keeping
    the disk full: the file is built in memory and written by Python, whose OSError is one line."""
    import subprocess
    import sys

    cache, out = tmp_path / "cache", tmp_path / "out"
    done = subprocess.run([sys.executable, "-c", CANNOT_WRITE, str(cache), str(out)], capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 2, done.stderr[-2000:]
    assert done.stderr.strip() == (f"mil_tune: error: cannot write the toy data into {cache}: File too large; "
                                   "free space there or pass another --cache")
    assert list(cache.iterdir()) == [] and not out.exists()


def test_a_dead_writers_scratch_folder_is_removed_and_a_live_ones_kept(tmp_path):
    """A writer killed mid-synthesis (kill -9) left its `.<data>.<pid>.tmp` folder for ever. A writer holds
    a lock on its folder while it writes; the next synthesis removes the unlocked ones."""
    import fcntl
    import os

    from mil_tune.tasks import get_task

    task = get_task("toy", n_train=5, n_val=2, n_test=2)
    root = task.data_root(tmp_path, 0)
    dead, live = (root.with_name(f".{root.name}.{pid}.tmp") for pid in (4194301, 4194302))
    for folder in (dead, live):
        folder.mkdir(parents=True)
        (folder / "train.hdf5").write_bytes(b"x" * 100)
    fd = os.open(live, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)  # another process's lock: flock is per open file, not per process
        task.prepare(tmp_path, 0, progress=False)
    finally:
        os.close(fd)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([live.name, root.name])
    assert (live / "train.hdf5").exists() and (root / "COMPLETE").exists()
