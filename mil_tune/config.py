"""Experiments as files: one typed spec, parsed from YAML, that `run`, `compare` and every task share.

    python -m mil_tune.run --config configs/bookshelf.yaml --set train.max_epochs=20 --searcher random

An experiment is a tree of frozen dataclasses validated by pydantic (already installed with MLflow, so it
costs no new dependency; it validates stdlib-style dataclasses, so each section stays a plain typed
dataclass next to the code that reads it: `TrainConfig` in `mil_tune.train_config` (the loop is
`mil_tune.bc`), `PolicyConfig` in `mil_tune.policy.config`, `ValidationSpec` in `mil_tune.validation`,
`CompareSpec` in `mil_tune.methods`). The names a section may hold (searchers, rules, losses, methods) come
from those modules' registries. None of it imports torch, so a bad experiment is refused in about a second.
Unknown keys, wrong types and values out of range are refused with one line naming the file and the key
(and, for a misspelt key, the nearest known one).

Keys: `name` and `seed`, then the sections: the data (a built-in `task` with its `options`, or HDF5 `data` +
`modalities` + `kinds`), `oracle_mask`, `policy`, `train`, `validation`, `search`, `resources`, `tracking`,
`evaluation`, `compare`, `store` (`StoreSpec` in `mil_tune.store`).
A file with only `data`/`modalities`/`validation`/`oracle_mask`/`kinds` is a whole experiment too: every
other section has defaults.
"""

from __future__ import annotations

import contextlib
import dataclasses
import difflib
import importlib.util
import re
import types
import typing
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Annotated, Any, Literal, Union

import yaml
from pydantic import AfterValidator, Field, TypeAdapter, ValidationError, field_validator, model_validator

from mil_tune.checks import check_path_fits, file_problem, resolved_path, sqlite_file
from mil_tune.data import Hdf5Source, Kind, LeRobotSource, SplitSource
from mil_tune.errors import ConfigError, quoted
from mil_tune.fields import NonNegFloat, NonNegInt, PosFloat, PosInt, Seed, spec, to_plain
from mil_tune.masks import MaskField
from mil_tune.methods import SEED_RANGES, CompareSpec, seed_ranges_text
from mil_tune.policy import PolicyConfig
from mil_tune.store import StoreSpec
from mil_tune.train_config import TrainConfig
from mil_tune.validation import ValidationSpec
from searchers.plan import MAX_REPEATS, Evidence
from searchers.registry import (
    BUDGETED,
    COORD_DESCENT,
    DECISIONS,
    DEFAULT_TIE,
    RULES,
    SEARCHER_NAMES,
    TESTED_DECISIONS,
    TIES,
)

Repeats = Annotated[int, Field(gt=0, le=MAX_REPEATS, strict=True)]  # training seeds per mask
Confidence = Annotated[float, Field(strict=True)]  # YAML's '0.9' is a string, not a level; its range: _check_search


def _configs_dir() -> Path | None:
    """Where the built-in tasks' experiment files are: the package data `mil_tune.configs`, which pyproject
    maps onto the repository's top-level configs/. Found through importlib.resources, so an editable install
    reads the repository's files and `pip install .` the installed copy; None where the package is missing
    (an install older than the mapping: reinstall)."""
    from importlib import resources

    try:
        root = resources.files("mil_tune.configs")
    except ModuleNotFoundError:
        return None
    return root if isinstance(root, Path) else None  # a zipped install has no folder to pass as --config


CONFIGS = _configs_dir()  # the experiment files of the built-in tasks


@spec
class TaskSpec:
    """A built-in task (`mil_tune.tasks`) and its options (sizes, noise, ...; see the task's module)."""

    name: str
    options: dict[str, Any] = dataclasses.field(default_factory=dict)


# Tested decisions' seeds per candidate (first, cap) unless the experiment says: pooled starts a later step on
# one seed (it may be decided there against the noise pooled so far), a plain paired test needs two; each cap
# is the one its bench chose (bench/decisions.py). Mean decisions read neither (sequential's stand in).
DEFAULT_REPEATS = {"pooled": (1, 3), "sequential": (2, 4)}


@spec
class SearchSpec:
    """The outer loop: which searcher, and its settings (see `searchers/`)."""

    searcher: Literal[SEARCHER_NAMES] = COORD_DESCENT  # type: ignore[valid-type]
    rule: Literal[RULES] = "gauss_southwell"  # type: ignore[valid-type]  # bench/rules.py
    reuse: bool = True
    decision: Literal[DECISIONS] = "pooled"  # type: ignore[valid-type]  # coord_descent: bench/decisions.py
    min_repeats: Repeats | None = None  # tested decisions: seeds every candidate starts with (default start_repeats)
    max_repeats: Repeats | None = None  # tested decisions: the cap, not separated by then a tie (default cap_repeats)
    confidence: Confidence = 0.8  # tested decisions: level of the interval that separates two masks
    tie: Literal[TIES] = DEFAULT_TIE  # type: ignore[valid-type]  # tested decisions: what a tie keeps (TIE_RULES)
    repeats: Repeats = 1  # decision mean (and the other searchers): training seeds per mask, compared on the mean
    eps: NonNegFloat = 1e-6
    max_passes: PosInt = 5
    num_samples: PosInt | None = None  # random / optuna budget; default 2M+1
    mask: MaskField | None = None  # the fixed searcher's mask
    order: tuple[str, ...] | None = None  # cyclic coord_descent: the modalities' visiting order

    @property
    def tested(self) -> bool:
        """coord_descent's steps test paired differences (sequential, pooled) rather than compare means."""
        return self.decision in TESTED_DECISIONS

    @property
    def _default_repeats(self) -> tuple[int, int]:
        return DEFAULT_REPEATS.get(self.decision, DEFAULT_REPEATS["sequential"])

    @property
    def start_repeats(self) -> int:
        """`min_repeats`, else the decision's own (DEFAULT_REPEATS)."""
        return self.min_repeats if self.min_repeats is not None else self._default_repeats[0]

    @property
    def cap_repeats(self) -> int:
        """`max_repeats`, else the decision's own (DEFAULT_REPEATS)."""
        return self.max_repeats if self.max_repeats is not None else self._default_repeats[1]

    def evidence(self) -> Evidence:
        """How coord_descent's steps decide: sequential paired tests, or the mean of `repeats` seeds."""
        if self.tested:
            return Evidence(sequential=True, min_repeats=self.start_repeats, max_repeats=self.cap_repeats,
                            confidence=self.confidence, tie=self.tie, pooled=self.decision == "pooled")
        return Evidence(min_repeats=self.repeats, max_repeats=self.repeats, confidence=self.confidence)

    def for_searcher(self, **changes: Any) -> SearchSpec:
        """This section with `changes` (a campaign's method or study: another searcher, rule, loss), less
        what fits only the searcher, rule or decision it leaves: the fixed searcher's mask, cyclic descent's
        order, seeds per mask where a budgeted searcher spends its trainings on masks, and the tie rule where
        a decision compares means (and its first number of seeds)."""
        searcher, rule = changes.get("searcher", self.searcher), changes.get("rule", self.rule)
        fitted: dict[str, Any] = {}
        if searcher != "fixed":
            fitted["mask"] = None
        if searcher != COORD_DESCENT or rule != "cyclic":
            fitted["order"] = None
        if searcher in BUDGETED:
            fitted["repeats"] = 1
        if changes.get("decision", self.decision) not in TESTED_DECISIONS:
            fitted["tie"] = DEFAULT_TIE  # a mean decision has no tie to break, nor a first or last number of seeds
            fitted["min_repeats"] = fitted["max_repeats"] = None
        return dataclasses.replace(self, **{**fitted, **changes})


# Half a GPU per trial where the cluster has GPUs, so that the pair of masks a comparison trains shares one GPU
# (mil_tune.pipeline.tuner.trial_resources applies it; --gpus-per-trial and resources.gpus_per_trial set it).
DEFAULT_GPUS_PER_TRIAL = 0.5


def _local_is_none(address: str | None) -> str | None:
    return None if address in ("", "local") else address


# One meaning for a local Ray: every check and `connect_ray` read None, whichever way a file says it.
RayAddress = Annotated[str | None, AfterValidator(_local_is_none)]


@spec
class ResourcesSpec:
    """What each trial asks Ray for, and where Ray runs."""

    cpus_per_trial: PosFloat = 1.0
    gpus_per_trial: NonNegFloat | None = None  # default: DEFAULT_GPUS_PER_TRIAL where the cluster has GPUs, else 0
    max_concurrent: PosInt | None = None  # default: the CPUs Ray sees / cpus_per_trial
    address: RayAddress = None  # a Ray cluster's HOST:PORT or ray://HOST:PORT; default ("local" too): a local Ray
    storage: str | None = None  # the trials' checkpoints: a path or URI every node sees; default <output>/tune


@spec
class TrackingSpec:
    """MLflow: default a SQLite store in the run directory, experiment `mil_tune-<name>`. `system_metrics`
    logs CPU, memory, disk and network (and GPU) use on the search's parent run (needs psutil);
    `wait_for_server_s` is how long a search's end waits for an unreachable server before it lists what
    was not logged (`python -m mil_tune.sync` logs it later)."""

    uri: str | None = None
    experiment: str | None = None
    system_metrics: bool = False
    wait_for_server_s: NonNegFloat = 30.0

    @field_validator("uri")
    @classmethod
    def _sqlite_file_absolute(cls, uri: str | None) -> str | None:
        """A relative SQLite file is the working directory's, as `--output` is, recorded so: left relative, a
        later `sync` or `ui` from another folder created an empty store there."""
        db = sqlite_file(uri) if uri else None
        if db is None or db.is_absolute() or not db.name or db.name == ":memory:":
            return uri
        return f"sqlite:///{resolved_path(db, 'tracking.uri')}"

    @model_validator(mode="after")
    def _monitor_installed(self) -> TrackingSpec:
        if self.experiment is not None and not self.experiment.strip():
            raise ValueError("tracking.experiment is blank: name the MLflow experiment, or leave it unset")
        if self.system_metrics and importlib.util.find_spec("psutil") is None:
            raise ValueError("system_metrics needs psutil, which MLflow's monitor reads: pip install psutil")
        return self


@spec
class EvaluationSpec:
    """Closed-loop test episodes in the task's test environment."""

    episodes: PosInt = 50


EPISODE_RANGE = re.compile(r"^\s*(\d*)\s*:\s*(\d*)\s*$")


@spec
class SplitSpec:
    """A split given as a mapping: a robomimic HDF5 `file` and one of its `filter_key`s (``mask/<key>``),
    or a `lerobot` dataset root and its `episodes` (a list of indices, or ``"start:stop"`` as Python slices
    them, stop excluded, either end open: ``"0:40"``, ``"40:"``). Paths are relative to the YAML file."""

    file: str | None = None
    filter_key: str | None = None
    lerobot: str | None = None
    episodes: list[NonNegInt] | str | None = None

    @model_validator(mode="after")
    def _one_source(self) -> SplitSpec:
        if (self.file is None) == (self.lerobot is None):
            raise ValueError("a split names either 'file' (an HDF5 file, with an optional filter_key) or 'lerobot' "
                             "(a LeRobot dataset's root, with optional episodes)")
        if self.filter_key is not None and self.file is None:
            raise ValueError("filter_key names demos of a robomimic HDF5 file: give it with 'file'")
        if self.episodes is not None and self.lerobot is None:
            raise ValueError("episodes select from a LeRobot dataset: give them with 'lerobot'")
        if isinstance(self.episodes, str):
            m = EPISODE_RANGE.match(self.episodes)
            if m is None or (m.group(1) and m.group(2) and int(m.group(2)) <= int(m.group(1))):
                raise ValueError(f"episodes {self.episodes!r}: expected a list of indices or 'start:stop' with "
                                 "start < stop (either may be left out)")
        return self

    def source(self) -> SplitSource:
        """The data layer's description of this split."""
        if self.file is not None:
            return Hdf5Source(Path(self.file), self.filter_key)
        assert self.lerobot is not None
        if isinstance(self.episodes, str):
            m = EPISODE_RANGE.match(self.episodes)
            assert m is not None
            return LeRobotSource(Path(self.lerobot), None, int(m.group(1) or 0),
                                 int(m.group(2)) if m.group(2) else None)
        return LeRobotSource(Path(self.lerobot), None if self.episodes is None else tuple(self.episodes))


def split_sources(data: dict[str, SplitSpec | str]) -> dict[str, SplitSource]:
    """The `data` section as the data layer reads it: a plain path is a whole HDF5 file."""
    return {name: Path(value) if isinstance(value, str) else value.source() for name, value in data.items()}


@spec
class Experiment:
    """One experiment: what `python -m mil_tune.run --config FILE` runs and `experiment.yaml` records."""

    name: str | None = None
    seed: Seed = 0
    task: TaskSpec | None = None
    data: dict[str, SplitSpec | str] | None = None  # split -> HDF5 file, {file, filter_key}, {lerobot, episodes}
    modalities: dict[str, list[str] | str] | None = None
    kinds: dict[str, Kind] = dataclasses.field(default_factory=dict)
    oracle_mask: MaskField | None = None
    policy: PolicyConfig = PolicyConfig()
    train: TrainConfig = TrainConfig()
    validation: ValidationSpec = ValidationSpec()
    search: SearchSpec = SearchSpec()
    resources: ResourcesSpec = ResourcesSpec()
    tracking: TrackingSpec = TrackingSpec()
    evaluation: EvaluationSpec = EvaluationSpec()
    compare: CompareSpec = CompareSpec()
    store: StoreSpec = StoreSpec()

    @model_validator(mode="after")
    def _consistent(self) -> Experiment:
        _check_source(self)
        _check_search(self.search)
        _check_compare(self.compare)
        if self.task is None and self.evaluation != EvaluationSpec():
            raise ValueError("evaluation.episodes (--test-episodes) sets a built-in task's closed-loop test; your "
                             "own data is tested offline, on every demo of data.test")
        if self.validation.kind.needs_env and self.task is None:
            raise ValueError(f"validation.loss {self.validation.loss!r} rolls policies out in a task's validation "
                             "environment; your own data has none")
        return self

    @property
    def source(self) -> str:
        return self.name or (self.task.name if self.task else "experiment")


SPLIT_NAMES = ("train", "val", "test")  # what `data` may name: test is optional (no test, no closed-loop score)


NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")  # the experiment's name becomes a folder's: runs/<name>-...
MODALITY_PATTERN = re.compile(r"[A-Za-z0-9_.\-:/]+")  # a mask bit's name: in mask strings and MLflow keys
# MLflow's keys hold 250 characters, its experiment names 500: a name inside a key (`final_mask.<modality>`,
# `kinds.<obs key>`) leaves room for the key's prefix, and the experiment's name for its folder's suffix.
MAX_NAME_CHARS = 200
MAX_MLFLOW_EXPERIMENT_CHARS = 500


def _check_source(exp: Experiment) -> None:
    if exp.task is not None and exp.data is not None:
        raise ValueError("an experiment takes 'task' (a built-in task) or 'data' (your HDF5 splits), not both")
    if (exp.task is None) == (exp.data is None):
        raise ValueError("an experiment needs either 'task' (a built-in task) or 'data' (your HDF5 splits)")
    if exp.name is not None and not NAME_PATTERN.fullmatch(exp.name):
        raise ValueError(f"name {quoted(exp.name)}: a name is ASCII letters, digits, '_', '.' and '-', starting with "
                         "a letter or digit (it names the run's folder)")
    _check_lengths(exp)
    if exp.task is not None and (exp.modalities or exp.kinds):
        raise ValueError("'modalities' and 'kinds' describe your own data; a task defines its own")
    if exp.data is not None and not exp.modalities:
        raise ValueError("'data' needs 'modalities: {name: [obs keys]}'")
    bad = next((m for m in exp.modalities or {} if not MODALITY_PATTERN.fullmatch(m)), None)
    if bad is not None:  # '=' and ',' split a mask string; MLflow's keys take no other characters
        raise ValueError(f"modalities: {quoted(bad)}: a modality name is ASCII letters, digits, '_', '.', '-', ':' "
                         "and '/'")
    unknown = sorted(set(exp.data or {}) - set(SPLIT_NAMES))
    if unknown:
        raise ValueError(f"data: unknown split {', '.join(map(repr, unknown))}; a split is one of "
                         f"{', '.join(SPLIT_NAMES)}")
    if exp.train.min_epochs > exp.train.max_epochs:
        raise ValueError(f"train.min_epochs {exp.train.min_epochs} is above train.max_epochs {exp.train.max_epochs}")


def _check_lengths(exp: Experiment) -> None:
    """Names that MLflow would refuse, each refused here: a key too long for MLflow dropped every param of
    the batch it was in, and an experiment name too long failed the search after its folder was written."""
    named = [("name", exp.name), *(("modalities", m) for m in exp.modalities or {}),
             *(("kinds", k) for k in exp.kinds)]
    long = next(((where, n) for where, n in named if n is not None and len(n) > MAX_NAME_CHARS), None)
    if long is not None:
        raise ValueError(f"{long[0]}: {long[1][:40]!r}... has {len(long[1])} characters; at most {MAX_NAME_CHARS} "
                         "(MLflow's keys hold 250)")
    experiment = exp.tracking.experiment
    if experiment is not None and len(experiment) > MAX_MLFLOW_EXPERIMENT_CHARS:
        raise ValueError(f"tracking.experiment has {len(experiment)} characters; MLflow takes at most "
                         f"{MAX_MLFLOW_EXPERIMENT_CHARS}")


def _check_compare(c: CompareSpec) -> None:
    for what, names in (("methods", c.methods or ()), ("searchers", c.searchers)):
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise ValueError(f"compare.{what} lists {', '.join(twice)} more than once")
    if c.methods is not None and not c.methods and not c.searchers:
        raise ValueError("compare.methods and compare.searchers are both empty: nothing to compare")
    last = c.first_seed + c.seeds - 1
    if last >= 2 ** 32:
        raise ValueError(f"compare.first_seed {c.first_seed} and compare.seeds {c.seeds}: seeds {c.first_seed}.."
                         f"{last} go past the largest seed, 2^32 - 1")
    ranges = [name for name, (lo, hi) in SEED_RANGES.items() if lo <= last and c.first_seed < hi]
    if len(ranges) > 1:
        raise ValueError(f"compare.first_seed {c.first_seed} and compare.seeds {c.seeds}: seeds {c.first_seed}..{last} "
                         f"mix {' and '.join(ranges)} seeds; one table reports one range ({seed_ranges_text()})")


def _check_search(s: SearchSpec) -> None:
    if s.searcher == "fixed" and s.mask is None:
        raise ValueError("search.searcher 'fixed' needs search.mask (NAME=0|1,... naming every modality)")
    if s.mask is not None and s.searcher != "fixed":
        raise ValueError("search.mask is only for search.searcher 'fixed'")
    if s.repeats > 1 and s.searcher in BUDGETED:
        raise ValueError("search.repeats applies to coord_descent, exhaustive and fixed")
    if s.repeats > 1 and s.searcher == COORD_DESCENT and s.tested:
        raise ValueError(f"search.repeats is for search.decision mean; {s.decision} decisions train "
                         "search.min_repeats..search.max_repeats seeds per mask")
    if s.tie != DEFAULT_TIE and s.searcher == COORD_DESCENT and not s.tested:
        raise ValueError(f"search.tie is for sequential and pooled decisions; {s.decision} decisions keep the lowest "
                         "mean and have no tie to break")
    if s.start_repeats > s.cap_repeats:
        low, high = (f" ({s.decision} decisions' default)" if value is None else ""
                     for value in (s.min_repeats, s.max_repeats))
        raise ValueError(f"search.min_repeats {s.start_repeats}{low} is above search.max_repeats {s.cap_repeats}{high}")
    for name in ("min_repeats", "max_repeats"):
        if getattr(s, name) is not None and s.searcher == COORD_DESCENT and not s.tested:
            raise ValueError(f"search.{name} is for sequential and pooled decisions; {s.decision} decisions train "
                             "search.repeats seeds per mask")
    if s.decision == "sequential" and s.searcher == COORD_DESCENT and s.start_repeats < 2:
        raise ValueError("sequential decisions need 2 <= search.min_repeats <= search.max_repeats (one seed per "
                         "mask cannot be tested; search.decision: mean trains search.repeats seeds each)")
    if s.decision == "pooled" and s.searcher == COORD_DESCENT and s.cap_repeats < 2:
        raise ValueError("pooled decisions need search.min_repeats <= search.max_repeats and search.max_repeats >= 2 "
                         "(the first step has no pooled noise yet: it tests two seeds of its own)")
    if not 0.5 <= s.confidence < 1:  # written to experiment.yaml whichever searcher reads it
        raise ValueError(f"search.confidence {s.confidence} must lie in [0.5, 1)")
    if s.order is not None and (s.searcher != COORD_DESCENT or s.rule != "cyclic"):
        raise ValueError("search.order is the visiting order of cyclic coord_descent: set search.rule to cyclic too")


# --- reading -----------------------------------------------------------------------------------------
def read_yaml(path: str | Path) -> dict[str, Any]:
    """The mapping in a YAML file, or a ConfigError naming the file."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            data = f.read(MAX_CONFIG_BYTES + 1)
        if len(data) > MAX_CONFIG_BYTES:
            raise ConfigError(f"config {path} is over {MAX_CONFIG_BYTES >> 20} MiB, where an experiment file is a "
                              "few kB: is it a data file?")
        text = data.decode("utf-8")
    except OSError as e:
        raise ConfigError(f"cannot read config {path}: {e.strerror}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"config {path} is not a text (UTF-8) YAML file") from None
    loader = yaml.SafeLoader(text)
    try:  # parsed once: the node tree gives the values and how each mask was written
        root = loader.get_single_node()
        _check_expansion(root, path)
        twice = _repeated_key(root)  # before construction, which writes a merge key's (<<) pairs into the tree
        raw = loader.construct_document(root) if root is not None else None
    except yaml.YAMLError as e:
        raise ConfigError(f"config {path} is not valid YAML: {' '.join(str(e).split())}") from None
    except RecursionError:
        raise ConfigError(f"config {path} is nested too deeply to be an experiment") from None
    finally:
        loader.dispose()
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise ConfigError(f"config {path} must be a mapping of sections, not {type(raw).__name__}")
    if twice is not None:  # YAML keeps the last silently: a section would vanish
        raise ConfigError(f"config {path}: key {twice!r} is given twice")
    for key, written in _mask_texts(root).items():
        set_key(raw, key, written)
    return raw


MAX_CONFIG_BYTES = 1 << 20  # composing YAML takes PyYAML seconds per MB, before any size check can run
MAX_CONFIG_NODES = 100_000  # an experiment has hundreds; YAML's aliases can expand a short file exponentially


def _check_expansion(root: yaml.Node | None, path: Path) -> None:
    """The tree's size once its aliases are expanded, counted shared nodes once each (memoised): an alias
    inside its own anchor, or an expansion past `MAX_CONFIG_NODES`, is refused before anything walks it."""
    sizes: dict[int, int] = {}
    open_nodes: set[int] = set()

    def size(node: yaml.Node) -> int:
        if id(node) in sizes:
            return sizes[id(node)]
        if id(node) in open_nodes:
            raise ConfigError(f"config {path}: a YAML alias refers to the value that contains it")
        open_nodes.add(id(node))
        children = (node.value if isinstance(node, yaml.SequenceNode) else
                    [n for pair in node.value for n in pair] if isinstance(node, yaml.MappingNode) else [])
        sizes[id(node)] = min(1 + sum(size(c) for c in children), MAX_CONFIG_NODES + 1)
        open_nodes.discard(id(node))
        return sizes[id(node)]

    if root is not None and size(root) > MAX_CONFIG_NODES:
        how = " through YAML aliases" if _has_alias(root) else ""
        raise ConfigError(f"config {path} expands to more than {MAX_CONFIG_NODES} values{how}; an experiment has "
                          "hundreds")


def _has_alias(root: yaml.Node) -> bool:
    """Whether a node appears twice in the tree (what an alias makes)."""
    seen: set[int] = set()
    stack = [root]
    while stack:
        node = stack.pop()
        if id(node) in seen:
            return True
        seen.add(id(node))
        stack += (node.value if isinstance(node, yaml.SequenceNode) else
                  [n for pair in node.value for n in pair] if isinstance(node, yaml.MappingNode) else [])
    return False


def _repeated_key(node: yaml.Node | None, where: str = "") -> str | None:
    """The dotted path of the first key a mapping gives twice, anywhere in the tree; None if none is."""
    if isinstance(node, yaml.SequenceNode):
        return next((k for i, v in enumerate(node.value) if (k := _repeated_key(v, f"{where}[{i}]"))), None)
    if not isinstance(node, yaml.MappingNode):
        return None
    seen: set[object] = set()
    for k, v in node.value:
        name = f"{where}.{k.value}" if where else str(k.value)
        if isinstance(k, yaml.ScalarNode) and k.value in seen:
            return name
        seen.add(k.value if isinstance(k, yaml.ScalarNode) else id(k))
        if (deeper := _repeated_key(v, name)) is not None:
            return deeper
    return None


def _mask_texts(root: yaml.Node | None) -> dict[str, str]:
    """Each mask key's value as written, where it is a plain (unquoted) scalar: YAML reads `mask: 0110` as
    the octal number 72 and `mask: 1100` as an int, but a mask is bits."""
    found: dict[str, str] = {}
    for key in MASK_KEYS:
        node = root
        for part in key.split("."):
            if not isinstance(node, yaml.MappingNode):
                node = None
                break
            node = next((v for k, v in node.value if isinstance(k, yaml.ScalarNode) and k.value == part), None)
        if isinstance(node, yaml.ScalarNode) and node.style is None and node.tag.endswith(":int"):
            found[key] = node.value
    return found


def builtin_experiments() -> list[str]:
    """The experiments of the built-in tasks: the files in configs/ that name a task (own_data.yaml does not)."""
    if CONFIGS is None or not CONFIGS.is_dir():
        return []
    return sorted(p.stem for p in CONFIGS.glob("*.yaml") if "\ntask:" in "\n" + p.read_text())


def builtin_config(name: str) -> Path:
    """configs/<name>.yaml, a built-in task's experiment file."""
    if CONFIGS is None:
        raise ConfigError("the built-in experiment files (package mil_tune.configs) are not installed; "
                          "reinstall mil_tune (pip install . or make setup)")
    path = CONFIGS / f"{name}.yaml"
    if not path.exists():
        raise ConfigError(f"no experiment file {path}; built-in experiments: {', '.join(builtin_experiments())}")
    return path


def set_key(raw: dict[str, Any], dotted: str, value: Any) -> None:
    """raw[a][b][c] = value for 'a.b.c', creating sections on the way."""
    parts = [p for p in dotted.split(".")]
    if not all(parts):
        raise ConfigError(f"--set {dotted}=...: the key has an empty part")
    node = raw
    for i, p in enumerate(parts[:-1]):
        nxt = node.get(p)
        if nxt is None:
            nxt = node[p] = {}
        if not isinstance(nxt, dict):
            raise ConfigError(f"--set {dotted}=...: {'.'.join(parts[:i + 1])} is a value, not a section")
        node = nxt
    node[parts[-1]] = value


MASK_KEYS = ("search.mask", "oracle_mask")  # bit strings: YAML would read 0110 as the octal number 72


def parse_value(text: str, key: str = "") -> Any:
    """A command-line value as YAML reads it: 3 -> int, 0.5 -> float, false -> bool, [1, 2] -> list; the value
    of a mask key stays text, so `--set search.mask=0110` is the mask 0110."""
    if key in MASK_KEYS:
        return text
    try:
        return yaml.safe_load(text) if text.strip() else ""
    except yaml.YAMLError:
        return text


def check_task_options(path: str | Path, task_options: Sequence[str]) -> None:
    """`--task-option` names a built-in task's option: on a file of your own data it is one clear line."""
    if task_options and "task" not in read_yaml(path):
        raise ConfigError("--task-option applies to built-in tasks, not to your own data (use --set)")


@dataclasses.dataclass(frozen=True)
class Provenance:
    """Where an experiment's keys were set: its file (`source`), and the keys `overrides_source` set.

    >>> Provenance("my.yaml", frozenset({"search.mask"})).of("search.mask")
    'command line'
    """

    source: str
    overridden: frozenset[str] = frozenset()
    overrides_source: str = "command line"

    def of(self, key: str) -> str:
        """The source of `key`: the overrides' for a key set there, or one inside or above such a key."""
        if key and any(key == k or key.startswith((k + ".", k + "[")) or k.startswith(key + ".")
                       for k in self.overridden):
            return self.overrides_source
        return self.source

    @contextlib.contextmanager
    def blamed(self) -> Iterator[None]:
        """A ConfigError raised in the block for a key (`ConfigError.key`: a mask checked against the data's
        modalities) names where that key was set, as the file's own errors do."""
        try:
            yield
        except ConfigError as e:
            if e.key is None:
                raise
            raise ConfigError(f"{self.of(e.key)}: {e}") from None


def provenance(path: str | Path | None, overrides: Sequence[tuple[str, Any]] = (),
               label: str | None = None) -> Provenance:
    """The Provenance of `load_experiment(path, overrides, label)`."""
    return Provenance(label or (str(path) if path is not None else "experiment"),
                      frozenset(k for k, _ in overrides), label or "command line")


def load_experiment(path: str | Path | None, overrides: Sequence[tuple[str, Any]] = (),
                    label: str | None = None) -> Experiment:
    """The experiment in `path` (None: defaults only) with `overrides` ((dotted key, value), applied in order).

    Relative `data` paths are resolved against the file's folder; the name defaults to the file's stem.
    """
    raw = read_yaml(path) if path is not None else {}
    source = label or (str(path) if path is not None else "experiment")
    for key, value in overrides:
        set_key(raw, key, value)
    overridden = {key for key, _ in overrides}
    if path is not None:
        raw.setdefault("name", Path(path).stem)
        if isinstance(raw.get("data"), dict):
            raw["data"] = _resolve_data_paths(raw["data"], resolved_path(path, "config").parent)
    try:
        exp = TypeAdapter(Experiment).validate_python(raw)
    except ValidationError as e:
        raise explain(e, source, overridden, label or "command line") from None
    _check_data_paths(exp, source)
    return exp


def _resolve_data_paths(data: dict[str, Any], base: Path) -> dict[str, Any]:
    """Each split's path (a plain one, or a mapping's `file` or `lerobot`) resolved against `base`, the
    YAML file's folder; values of other types are left for validation to refuse."""
    def resolved(p: Any) -> Any:
        return str(resolved_path(base / str(p), "data")) if isinstance(p, (str, Path)) else p

    return {s: {k: resolved(v) if k in ("file", "lerobot") else v for k, v in p.items()} if isinstance(p, dict)
            else resolved(p) for s, p in data.items()}


def _check_data_paths(exp: Experiment, source: str) -> None:
    """Every split's file (or LeRobot root) exists: one line naming the key before anything is read."""
    for split, value in (exp.data or {}).items():
        if isinstance(value, str) or value.file is not None:
            file = value if isinstance(value, str) else value.file
            where = f"data.{split}" if isinstance(value, str) else f"data.{split}.file"
            check_path_fits(str(file), f"{source}: {where}")
            if (problem := file_problem(str(file))) is not None:
                raise ConfigError(f"{source}: {where}: {file} {problem}")
            continue
        check_path_fits(str(value.lerobot), f"{source}: data.{split}.lerobot")
        if not (Path(str(value.lerobot)) / "meta" / "info.json").is_file():
            raise ConfigError(f"{source}: data.{split}.lerobot: not a LeRobot dataset (no meta/info.json): "
                              f"{value.lerobot}")


# --- errors --------------------------------------------------------------------------------------------
def _members(tp: Any) -> list[Any]:
    """The types a field may hold, with Annotated, Optional and unions unwrapped."""
    if typing.get_origin(tp) is Annotated:
        return _members(typing.get_args(tp)[0])
    if typing.get_origin(tp) in (Union, types.UnionType):
        return [m for a in typing.get_args(tp) for m in _members(a)]
    return [tp]


def _child(tp: Any, key: Any) -> tuple[Any, bool] | None:
    """The type under `key` of a value of type `tp`, and whether `key` is shown in the path (a union's
    tag is not)."""
    for m in _members(tp):
        if dataclasses.is_dataclass(m) and isinstance(key, str):
            hints = typing.get_type_hints(m, include_extras=True)
            if key in hints:
                return hints[key], True
            tag = typing.get_type_hints(m).get("type")
            if tag is not None and key in typing.get_args(tag):
                return m, False
        origin = typing.get_origin(m)
        if origin in (list, tuple) and isinstance(key, int):
            return typing.get_args(m)[0], True
        if origin is dict:
            return typing.get_args(m)[1], True
    return None


def _is_member_tag(tp: Any, key: Any) -> bool:
    """Whether `key` is pydantic's name for the union member it tried (a type, or a dataclass wrapped by its
    model validator, e.g. 'function-after[_one_source(), SplitSpec]'), not a key of the file."""
    return (len(_members(tp)) > 1 and isinstance(key, str) and key not in _fields_of(tp)
            and (key in ("str", "int", "float", "bool") or key.startswith(("dict[", "list[", "tuple[", "function-"))))


def _fields_of(tp: Any) -> list[str]:
    return [f for m in _members(tp) if dataclasses.is_dataclass(m) for f in typing.get_type_hints(m)]


def explain(err: ValidationError, source: str, overridden: set[str] = frozenset(),  # type: ignore[assignment]
            overrides_source: str = "command line") -> ConfigError:
    """The first problem pydantic found, as one line naming the file (or `overrides_source`, for a key set
    there) and the dotted key."""
    e = err.errors()[0]
    tp: Any = Experiment
    shown: list[str] = []
    parent = tp
    for key in e["loc"]:
        if _is_member_tag(tp, key):
            continue  # pydantic names the union member it tried (e.g. 'str'): not a key of the file
        parent = tp
        found = _child(tp, key)
        if found is None:
            shown.append(str(key))
            break
        tp, visible = found
        if visible:
            shown.append(f"[{key}]" if isinstance(key, int) else str(key))
    dotted = ".".join(shown).replace(".[", "[")
    source = Provenance(source, frozenset(overridden), overrides_source).of(dotted)
    if e["type"] in ("unexpected_keyword_argument", "extra_forbidden"):
        near = difflib.get_close_matches(str(e["loc"][-1]), _fields_of(parent), n=1)
        hint = f"; did you mean {'.'.join(shown[:-1] + near)!r}?" if near else \
            f"; known keys: {', '.join(_fields_of(parent))}"
        return ConfigError(f"{source}: unknown key {dotted!r}{hint}")
    msg = e["msg"].removeprefix("Value error, ")
    if e["type"] == "union_tag_not_found":  # pydantic's "Unable to extract tag using discriminator 'type'"
        tag = e.get("ctx", {}).get("discriminator", "type").strip("'")
        return ConfigError(f"{source}: {dotted}: needs a {tag!r} key naming its kind")
    if e["type"] == "missing":
        return ConfigError(f"{source}: {dotted}: missing")
    if not dotted:  # a check across keys: the command line's where it names a key set there
        named = any(re.search(rf"(?<![\w.]){re.escape(k)}(?![\w.])", msg) for k in overridden)
        return ConfigError(f"{'command line' if named else source}: {msg}")
    got = e.get("input")
    shown_input = "" if isinstance(got, (dict, list)) else f" (got {quoted(got)})"
    return ConfigError(f"{source}: {dotted}: {msg}{shown_input}")


# --- writing -------------------------------------------------------------------------------------------
def dump_experiment(exp: Experiment, path: Path) -> Path:
    header = ("# The resolved experiment of this run: every setting, defaults included.\n"
              "# python -m mil_tune.run --config <this file> reproduces it (same seed -> same mask).\n")
    path.write_text(header + yaml.safe_dump(to_plain(exp), sort_keys=False, width=110))
    return path


__all__ = ["CONFIGS", "DEFAULT_GPUS_PER_TRIAL", "MASK_KEYS", "CompareSpec", "EvaluationSpec",
           "Experiment", "Provenance", "ResourcesSpec", "SearchSpec", "SplitSpec", "TaskSpec", "TrackingSpec",
           "ValidationSpec",
           "builtin_config", "builtin_experiments", "dump_experiment", "explain", "load_experiment", "parse_value",
           "provenance", "read_yaml", "set_key", "split_sources", "to_plain"]
