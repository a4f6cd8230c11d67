"""What a task is: it synthesizes train/val/test splits (one environment each) and evaluates a policy
closed-loop in its test environment. Data are cached by (task, options, seed).

A new task is one module plus one YAML file (see the README, "Adding a task"): a `Task` subclass with a
`name`, an `Options` dataclass (decorated with `mil_tune.fields.spec`, so bad options are refused with
their key), the proprioceptive `state_keys` of the dynamics loss, its test `metric`, `data_config`,
`run_episodes` (or `evaluate`), and the one demo a `DemoJob` names (`make_demo`). The template here does
the rest: split seeds, split paths, the test's summary, and the synthesis loop (one job per demo, in worker
processes, written split by split), so the same seed gives the same bytes whatever the worker count.
Everything else about the experiment (policy, training, validation, search) lives in `configs/<name>.yaml`.
"""

from __future__ import annotations

import abc
import contextlib
import dataclasses
import fcntl
import glob
import hashlib
import json
import multiprocessing as mp
import os
import shutil
import signal
import sys
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Literal, Protocol, TypeVar

import numpy as np
from pydantic import TypeAdapter, ValidationError

from mil_tune.checks import is_plain_name
from mil_tune.data import DataConfig, Demo, write_split
from mil_tune.errors import ConfigError
from mil_tune.locks import turn
from mil_tune.store import file_digest
from mil_tune.tasks.simulators import Simulator, require

T = TypeVar("T")

# Every generator of a split (its demos, its evaluation episodes) starts from [seed, SPLIT_SEEDS[split], ...],
# so the environments never share a random stream.
SPLIT_SEEDS: Mapping[str, int] = {"train": 0, "val": 1, "test": 2}


def progress(iterable: Iterable[T], total: int, desc: str, enabled: bool = True) -> Iterator[T]:
    """A progress bar for synthesis, on a terminal only: piped or logged stderr stays free of bar frames, so
    an error is one line there."""
    from tqdm import tqdm

    yield from tqdm(iterable, total=total, desc=desc, leave=False, disable=not (enabled and sys.stderr.isatty()))


def quiet_worker() -> None:
    """Pool initializer: a worker ends on the SIGTERM every pool sends its workers on exit without a crash
    report. A worker forked from a driver that runs Ray inherits Ray's fatal-signal handler, which printed a
    stack trace per worker and pool."""
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def fork_is_safe() -> bool:
    """fork copies the calling thread alone. In a process connected to Ray (a campaign's driver synthesizes
    each seed's data after Ray started), a lock that one of Ray's gRPC threads held stays held in the child,
    which can then hang for ever: such a process spawns its workers."""
    ray = sys.modules.get("ray")
    return os.name != "nt" and not (ray is not None and ray.is_initialized())


def pool_map(fn: Callable[[Any], T], jobs: list[Any], workers: int, desc: str, progress_enabled: bool,
             start: str = "fork", chunksize: int = 1) -> Iterator[T]:
    """`fn` over `jobs` in order, in `workers` processes (each builds its own simulator), with a progress bar.
    A process that has rendered must not fork renderers (a forked EGL context hangs): rendering tasks pass
    ``start="spawn"``. So does a process connected to Ray (`fork_is_safe`)."""
    workers = min(workers, max(len(jobs), 1))
    if workers <= 1 or mp.current_process().daemon:   # daemonic processes may not have children
        yield from progress(map(fn, jobs), len(jobs), desc, progress_enabled)
        return
    ctx = mp.get_context(start if start == "spawn" or fork_is_safe() else "spawn")
    with ctx.Pool(workers, initializer=quiet_worker) as pool:
        yield from progress(pool.imap(fn, jobs, chunksize=chunksize), len(jobs), desc, progress_enabled)


class Controller(Protocol):
    """A policy as an environment sees it: one observation dict in, one action out. `reads` names the obs
    keys `act` looks at (None: any of them), so that a task may skip making the others (a camera's image)."""

    reads: frozenset[str] | None

    def reset(self) -> None: ...

    def act(self, obs: Mapping[str, np.ndarray]) -> np.ndarray: ...


@dataclass(frozen=True)
class Metric:
    """What a task's test environment measures: a key of `EvalResult.to_dict()`, and its direction."""

    key: str = "success_rate"
    higher_is_better: bool = True
    label: str = "test success %"
    percent: bool = True

    def show(self, value: float | None) -> str:
        if value is None:
            return "—"
        return f"{100 * value:.1f}" if self.percent else f"{value:.3f}"


SUCCESS = Metric()


@dataclass
class EvalResult:
    """Closed-loop result in one environment."""

    success_rate: float
    episodes: int
    details: dict[str, Any] = field(default_factory=dict)
    mean_return: float | None = None
    from_store: bool = field(default=False, compare=False)  # read back from the training store, not rolled out

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"success_rate": self.success_rate, "episodes": self.episodes, **self.details}
        if self.mean_return is not None:
            out["mean_return"] = self.mean_return
        return out


@dataclass(frozen=True)
class Episode:
    """One closed-loop episode's outcome. `group` names the count it adds to (Bookshelf's section, Can's
    colour); each of `measures` is averaged over the episodes into the result's details under its key."""

    success: bool
    ret: float | None = None
    group: str | None = None
    measures: Mapping[str, float] = field(default_factory=dict)


def episode_chunks(episodes: int, parts: int) -> list[range]:
    """`range(episodes)` cut into at most `parts` contiguous, near-equal chunks, in order."""
    parts = max(1, min(parts, episodes))
    bounds = [round(k * episodes / parts) for k in range(parts + 1)]
    return [range(a, b) for a, b in zip(bounds, bounds[1:]) if b > a]


class Task(abc.ABC):
    """A synthetic task. Subclasses set `name`, an `Options` dataclass, `data_config`, `run_episodes` (or
    `evaluate`), and `make_demo` (one demo per job), or `split_demos` where a split's demos share one generator."""

    name: ClassVar[str]
    Options: ClassVar[type]
    splits: ClassVar[tuple[str, ...]] = ("train", "val", "test")
    split_seeds: ClassVar[Mapping[str, int]] = SPLIT_SEEDS
    state_keys: ClassVar[tuple[str, ...]] = ()  # proprioceptive keys for the dynamics loss
    metric: ClassVar[Metric] = SUCCESS
    data_version: ClassVar[int] = 1  # bump when synthesis changes, so cached data are not reused
    cache_neutral: ClassVar[tuple[str, ...]] = ("workers",)  # options that do not change the data
    pool_start: ClassVar[Literal["fork", "spawn"]] = "fork"  # "spawn" where this process may have rendered
    pool_chunksize: ClassVar[int] = 1  # demo jobs per worker hand-out: more where a demo is quick
    simulators: ClassVar[tuple[Simulator, ...]] = ()  # what it imports; checked when the task is built
    # The option counting the noisy val replays, labelled success or failure, that MIL-aug's loss compares
    # each rollout with; None where the task makes no failed val trajectories.
    failure_replays_option: ClassVar[str | None] = None
    # Set where episode i depends on i alone (its start from its own draws, a full reset): `run_episodes`
    # then takes any chunk of a test, so chunks run on several workers and merge to the same result.
    episodes_apart: ClassVar[bool] = False
    episode_groups: ClassVar[tuple[str, tuple[str, ...]] | None] = None  # (details key, groups) of `Episode.group`

    def __init__(self, **options: Any) -> None:
        fields = {f.name for f in dataclasses.fields(self.Options)}
        unknown = sorted(set(options) - fields)
        if unknown:
            raise ConfigError(f"task {self.name!r} has no option {unknown[0]!r}; options: "
                              f"{', '.join(sorted(fields))}")
        try:
            self.options: Any = TypeAdapter(self.Options).validate_python(options)  # subclasses declare its type
        except ValidationError as e:
            err = e.errors()[0]
            key = ".".join(str(k) for k in err["loc"])
            raise ConfigError(f"task {self.name!r} option {key}: {err['msg']} (got {err.get('input')!r})") from None
        require(self.name, self.simulators)  # a missing one: one line naming its install, not an ImportError later

    def failed_val_problem(self) -> str | None:
        """Why the val split these options synthesize holds no failed trajectory (None where it will): a loss
        on success/failure-labelled demos is refused on it before any synthesis, not after."""
        option = self.failure_replays_option
        if option is None:
            return f"task {self.name!r} makes no failed val trajectories"
        if getattr(self.options, option) == 0:
            return (f"task {self.name!r} makes failed val trajectories only with task.options.{option} > 0 (it is "
                    f"0; --set task.options.{option}=N)")
        return None

    @abc.abstractmethod
    def data_config(self, root: Path) -> DataConfig:
        """Modalities, validation loss and oracle mask, with split files under `root` (`split_paths`)."""

    def evaluate(self, controller: Controller, seed: int, episodes: int, env: str = "test") -> EvalResult:
        """Roll the controller out closed-loop for `episodes` episodes in environment `env` ('test' or 'val').
        A task implements `run_episodes` (its episodes apart), or overrides this where its episodes share a
        random stream."""
        return self.summarize(self.run_episodes(controller, seed, env, range(episodes)))

    def run_episodes(self, controller: Controller, seed: int, env: str, indices: range) -> list[Episode]:
        """Episodes `indices` of the test of `evaluate(controller, seed, len, env)`, the same whichever chunk
        they are run in (see `episodes_apart`)."""
        raise NotImplementedError(f"task {self.name!r} overrides evaluate: its episodes share a random stream")

    def summarize(self, episodes: Sequence[Episode]) -> EvalResult:
        """The result of these episodes: success rate, mean return, group counts and mean measures."""
        n = len(episodes)
        details: dict[str, Any] = {}
        if self.episode_groups is not None:
            key, groups = self.episode_groups
            details[key] = {g: [sum(e.success for e in episodes if e.group == g),
                                sum(e.group == g for e in episodes)] for g in groups}
        for k in episodes[0].measures if episodes else ():
            details[k] = float(np.mean([e.measures[k] for e in episodes]))
        returns = [e.ret for e in episodes if e.ret is not None]
        mean_return = float(np.mean(returns)) if returns and len(returns) == n else None
        return EvalResult(sum(e.success for e in episodes) / n, n, details, mean_return=mean_return)

    # --- the template: seeds, paths, synthesis -------------------------------------------------------------
    def split_paths(self, root: Path) -> dict[str, Path]:
        """Each split's file under `root`: <split>.hdf5."""
        return {split: Path(root) / f"{split}.hdf5" for split in self.splits}

    def split_rng(self, seed: int, split: str, *words: int) -> np.random.Generator:
        """A generator of environment `split` for data seed `seed`, seeded [seed, split seed, *words] (the
        words keep a split's uses apart: demos, evaluation episodes)."""
        return np.random.default_rng([seed, self.split_seeds[split], *words])

    def split_sizes(self) -> dict[str, int]:
        """Demos per split, in writing order: the options n_train, n_val, n_test unless a task says otherwise."""
        return {split: getattr(self.options, f"n_{split}") for split in self.splits}

    def split_attrs(self, split: str) -> dict[str, Any]:
        """A split file's attributes besides env, task and seed: what describes that environment."""
        return {}

    def synthesis_workers(self) -> int:
        """Processes that make the demo jobs: the option `workers` where a task has one, else 1."""
        return int(getattr(self.options, "workers", 1))

    def synthesize(self, root: Path, seed: int, progress: bool = True) -> None:
        """Write one HDF5 file per split into `root` (train.hdf5, val.hdf5, test.hdf5)."""
        paths = self.split_paths(root)
        for split, count in self.split_sizes().items():
            demos = self.split_demos(seed, split, count, progress)
            write_split(paths[split], demos, {"env": split, "task": self.name, "seed": seed, **self.split_attrs(split)})

    def split_demos(self, seed: int, split: str, count: int, progress: bool) -> list[Demo]:
        """The `count` demos of `split`, one `DemoJob` each, in index order whatever the worker count. A task
        whose demos draw from one generator per split (toy, trap) overrides this instead of `make_demo`."""
        jobs = [DemoJob(self, seed, split, index) for index in range(count)]
        batches = pool_map(run_demo_job, jobs, self.synthesis_workers(), f"{self.name} {split}", progress,
                           start=self.pool_start, chunksize=self.pool_chunksize)
        return [demo for batch in batches for demo in batch]

    def make_demo(self, job: DemoJob) -> Demo | Sequence[Demo]:
        """The demo `job` names (or that demo and replays of it, as MIL-aug's), from `job.rng(...)` alone.
        Runs in a worker process, which builds its own simulator."""
        raise NotImplementedError(f"task {self.name!r} has no per-demo job: it overrides split_demos")

    def identity(self) -> dict[str, Any]:
        """What its data and its closed-loop tests depend on beside the seed: the task, its options (but those
        that change no demo or episode, `cache_neutral`) and its data version."""
        options = {k: v for k, v in dataclasses.asdict(self.options).items() if k not in self.cache_neutral}
        return {"task": self.name, "options": options, "version": self.data_version}

    def fingerprint(self, seed: int) -> str:
        blob = json.dumps({**self.identity(), "seed": seed}, sort_keys=True, default=str)
        return hashlib.sha1(blob.encode()).hexdigest()[:12]

    def data_root(self, cache: Path, seed: int) -> Path:
        """Where this task's data for `seed` live in `cache` (one folder per options and seed)."""
        return Path(cache).resolve() / f"{self.name}-{self.fingerprint(seed)}"

    def prepare(self, cache: Path, seed: int, progress: bool = True) -> DataConfig:
        """The task's data for `seed`, synthesized once into `cache` and reused afterwards. A second process
        that asks while the first synthesizes waits for it (`locks.turn`), then reads its data."""
        root = self.data_root(cache, seed)
        if (root / "COMPLETE").exists() and why_resynthesize(root) is None:
            return self.data_config(root)  # no lock: a cache that is there may be read-only
        try:
            with turn(root.with_name(f".{root.name}.lock")):
                self._synthesize_unless_there(root, seed, progress)
        except OSError as e:  # a full disk, a read-only cache: nothing of this synthesis is left behind
            raise ConfigError(f"cannot write the {self.name} data into {root.parent}: "
                              f"{e.strerror or e}; free space there or pass another --cache") from None
        return self.data_config(root)

    def _synthesize_unless_there(self, root: Path, seed: int, progress: bool) -> None:
        complete = (root / "COMPLETE").exists()
        changed = why_resynthesize(root) if complete else None
        if changed is not None:  # a copy over a split (val.hdf5 as train.hdf5) was read as the data
            print(f"mil_tune: {changed}; synthesizing the {self.name} data again", file=sys.stderr, flush=True)
        if changed is not None or not complete:
            if progress:
                print(f"  synthesizing {self.name} data (seed {seed}) into {root}", flush=True)
            remove_stale_scratch(root)
            self._synthesize_into(root, seed, progress)

    def _synthesize_into(self, root: Path, seed: int, progress: bool) -> None:
        """Synthesize in a scratch folder beside `root`, record each split's digest, then move it in place."""
        with scratch_folder(root) as tmp:
            self.synthesize(tmp, seed, progress=progress)
            files = {p.name: file_digest(p) for p in self.split_paths(tmp).values()}
            (tmp / "COMPLETE").write_text(json.dumps(
                {"task": self.name, "seed": seed, "options": dataclasses.asdict(self.options), "files": files},
                indent=1, default=str))
            shutil.rmtree(root, ignore_errors=True)
            os.replace(tmp, root)


@contextlib.contextmanager
def scratch_folder(root: Path) -> Iterator[Path]:
    """A new folder `.<root>.<pid>.tmp` beside `root`, locked (flock) while this process writes it, and
    removed afterwards unless it was moved. The lock is what `remove_stale_scratch` asks: the kernel drops
    it however the writer ends, kill -9 included. The folder is locked before it gets its scratch name, so
    no cleanup ever sees it unlocked."""
    tmp = root.with_name(f".{root.name}.{os.getpid()}.tmp")
    new = tmp.with_suffix(".new")
    for old in (tmp, new):
        shutil.rmtree(old, ignore_errors=True)
    new.mkdir(parents=True)
    fd = os.open(new, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        os.replace(new, tmp)
        yield tmp
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
        shutil.rmtree(new, ignore_errors=True)
        os.close(fd)


def remove_stale_scratch(root: Path) -> None:
    """Remove the scratch folders of `root` whose writer has died (kill -9, a crash): a full one would
    keep the disk full for ever. A folder another process is writing is locked, and left alone."""
    for tmp in root.parent.glob(f".{glob.escape(root.name)}.*.tmp"):
        try:
            fd = os.open(tmp, os.O_RDONLY | os.O_DIRECTORY)
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            shutil.rmtree(tmp, ignore_errors=True)
        except BlockingIOError:
            pass
        finally:
            os.close(fd)


def why_resynthesize(root: Path) -> str | None:
    """Why a synthesized data folder is not what was written there: its first split file whose content its
    COMPLETE record does not name, or a record that names no files (damaged, or from before records kept
    digests); None where every file is as written. A record that cannot vouch for the files trusts none."""
    try:
        files = json.loads((root / "COMPLETE").read_text()).get("files")
    except (OSError, UnicodeDecodeError, ValueError, AttributeError):
        files = None
    if not isinstance(files, dict) or not files:
        return f"{root / 'COMPLETE'} does not record the files synthesized there"
    for name, digest in files.items():
        if not is_plain_name(name) or not (root / name).is_file() or file_digest(root / name) != digest:
            return f"{root / str(name)} is not the file synthesized there"
    return None


@dataclass(frozen=True)
class DemoJob:
    """Demo `index` of `split` for data seed `seed`, made by `task` (pickled into the worker that runs it)."""

    task: Task
    seed: int
    split: str
    index: int

    def entropy(self, *words: int) -> list[int]:
        """Seed words no other demo shares: [seed, split seed, index, *words]."""
        return [self.seed, self.task.split_seeds[self.split], self.index, *words]

    def rng(self, *words: int) -> np.random.Generator:
        """The generator seeded with `entropy(*words)` (words: a demo's separate streams, e.g. its retries)."""
        return np.random.default_rng(self.entropy(*words))


def run_demo_job(job: DemoJob) -> list[Demo]:
    """A worker's entry point (module level: a spawned worker unpickles it by name): the job's demos."""
    made = job.task.make_demo(job)
    return [made] if isinstance(made, Demo) else list(made)
