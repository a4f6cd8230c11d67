"""Experiments as files: one typed spec, parsed from YAML, that `run`, `compare` and every task share.

    python -m mil_tune.run --config configs/bookshelf.yaml --set train.max_epochs=20 --searcher random

An experiment is a tree of frozen dataclasses validated by pydantic (already installed with MLflow, so it
costs no new dependency; it validates stdlib-style dataclasses, so each section stays a plain typed
dataclass next to the code that reads it: `TrainConfig` in `mil_tune.bc`, `PolicyConfig` in
`mil_tune.policy`, `ValidationSpec` in `mil_tune.validation`, `CompareSpec` in `mil_tune.methods`). The
names a section may hold (searchers, rules, losses, methods) come from those modules' registries.
Unknown keys, wrong types and values out of range are refused with one line naming the file and the key
(and, for a misspelt key, the nearest known one).

Sections: the data (a built-in `task` with its `options`, or HDF5 `data` + `modalities` + `kinds`),
`oracle_mask`, `policy`, `train`, `validation`, `search`, `resources`, `tracking`, `evaluation`, `compare`.
A file with only `data`/`modalities`/`validation`/`oracle_mask`/`kinds` is a whole experiment too: every
other section has defaults.
"""

from __future__ import annotations

import dataclasses
import difflib
import types
import typing
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any, Literal, Union

import yaml
from pydantic import TypeAdapter, ValidationError, model_validator

from mil_tune.bc import TrainConfig
from mil_tune.data import Kind
from mil_tune.errors import ConfigError
from mil_tune.fields import NonNegFloat, NonNegInt, PosFloat, PosInt, spec, to_plain
from mil_tune.masks import MaskField
from mil_tune.methods import CompareSpec
from mil_tune.policy import PolicyConfig
from mil_tune.store import StoreSpec
from mil_tune.validation import ValidationSpec
from searchers.registry import RULES, SEARCHER_NAMES

CONFIGS = Path(__file__).resolve().parents[1] / "configs"  # the experiment files of the built-in tasks


@spec
class TaskSpec:
    """A built-in task (`mil_tune.tasks`) and its options (sizes, noise, ...; see the task's module)."""

    name: str
    options: dict[str, Any] = dataclasses.field(default_factory=dict)


@spec
class SearchSpec:
    """The outer loop: which searcher, and its settings (see `searchers/`)."""

    searcher: Literal[SEARCHER_NAMES] = "coord_descent"  # type: ignore[valid-type]
    rule: Literal[RULES] = "gauss_southwell"  # type: ignore[valid-type]  # bench/rules.py
    reuse: bool = True
    repeats: PosInt = 1
    eps: NonNegFloat = 1e-6
    max_passes: PosInt = 5
    num_samples: PosInt | None = None  # random / optuna budget; default 2M+1
    mask: MaskField | None = None  # the fixed searcher's mask
    order: tuple[str, ...] | None = None  # cyclic coord_descent: the modalities' visiting order


@spec
class ResourcesSpec:
    """What each trial asks Ray for, and where Ray runs."""

    cpus_per_trial: PosFloat = 1.0
    gpus_per_trial: NonNegFloat | None = None  # default: 1 where the cluster has GPUs, else 0
    max_concurrent: PosInt | None = None  # default: the CPUs Ray sees / cpus_per_trial
    address: str | None = None  # a Ray cluster; default: start Ray locally
    storage: str | None = None  # the trials' checkpoints: a path or URI every node sees; default <output>/tune


@spec
class TrackingSpec:
    """MLflow: default a SQLite store in the run directory, experiment `mil_tune-<name>`."""

    uri: str | None = None
    experiment: str | None = None


@spec
class EvaluationSpec:
    """Closed-loop test episodes in the task's test environment."""

    episodes: PosInt = 50


@spec
class Experiment:
    """One experiment: what `python -m mil_tune.run --config FILE` runs and `experiment.yaml` records."""

    name: str | None = None
    seed: NonNegInt = 0
    task: TaskSpec | None = None
    data: dict[str, str] | None = None  # split -> HDF5 file (relative to the YAML file)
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
        if self.validation.kind.needs_env and self.task is None:
            raise ValueError(f"validation.loss {self.validation.loss!r} rolls policies out in a task's validation "
                             "environment; your own data has none")
        return self

    @property
    def source(self) -> str:
        return self.name or (self.task.name if self.task else "experiment")


def _check_source(exp: Experiment) -> None:
    if (exp.task is None) == (exp.data is None):
        raise ValueError("an experiment needs either 'task' (a built-in task) or 'data' (your HDF5 splits)")
    if exp.task is not None and (exp.modalities or exp.kinds):
        raise ValueError("'modalities' and 'kinds' describe your own data; a task defines its own")
    if exp.data is not None and not exp.modalities:
        raise ValueError("'data' needs 'modalities: {name: [obs keys]}'")


def _check_search(s: SearchSpec) -> None:
    if s.searcher == "fixed" and s.mask is None:
        raise ValueError("search.searcher 'fixed' needs search.mask (NAME=0|1,... naming every modality)")
    if s.mask is not None and s.searcher != "fixed":
        raise ValueError("search.mask is only for search.searcher 'fixed'")
    if s.repeats > 1 and s.searcher in ("random", "optuna"):
        raise ValueError("search.repeats applies to coord_descent, exhaustive and fixed")
    if s.order is not None and (s.searcher != "coord_descent" or s.rule != "cyclic"):
        raise ValueError("search.order is the visiting order of cyclic coord_descent: set search.rule to cyclic too")


# --- reading -----------------------------------------------------------------------------------------
def read_yaml(path: str | Path) -> dict[str, Any]:
    """The mapping in a YAML file, or a ConfigError naming the file."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as e:
        raise ConfigError(f"cannot read config {path}: {e.strerror}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"config {path} is not a text (UTF-8) YAML file") from None
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise ConfigError(f"config {path} is not valid YAML: {' '.join(str(e).split())}") from None
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise ConfigError(f"config {path} must be a mapping of sections, not {type(raw).__name__}")
    return raw


def builtin_experiments() -> list[str]:
    """The experiments of the built-in tasks: the files in configs/ that name a task (own_data.yaml does not)."""
    if not CONFIGS.is_dir():
        return []
    return sorted(p.stem for p in CONFIGS.glob("*.yaml") if "\ntask:" in "\n" + p.read_text())


def builtin_config(name: str) -> Path:
    """configs/<name>.yaml, a built-in task's experiment file."""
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


def parse_value(text: str) -> Any:
    """A command-line value as YAML reads it: 3 -> int, 0.5 -> float, false -> bool, [1, 2] -> list."""
    try:
        return yaml.safe_load(text) if text.strip() else ""
    except yaml.YAMLError:
        return text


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
            base = Path(path).resolve().parent
            raw["data"] = {s: str((base / str(p)).resolve()) if isinstance(p, (str, Path)) else p
                           for s, p in raw["data"].items()}
    try:
        exp = TypeAdapter(Experiment).validate_python(raw)
    except ValidationError as e:
        raise explain(e, source, overridden) from None
    for split, file in (exp.data or {}).items():
        if not Path(file).is_file():
            raise ConfigError(f"{source}: data.{split}: file not found: {file}")
    return exp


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
    return (len(_members(tp)) > 1 and isinstance(key, str) and key not in _fields_of(tp)
            and (key in ("str", "int", "float", "bool") or key.startswith(("dict[", "list[", "tuple["))))


def _fields_of(tp: Any) -> list[str]:
    return [f for m in _members(tp) if dataclasses.is_dataclass(m) for f in typing.get_type_hints(m)]


def explain(err: ValidationError, source: str, overridden: set[str] = frozenset()) -> ConfigError:  # type: ignore[assignment]
    """The first problem pydantic found, as one line naming the file (or the command line, for a key set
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
    if any(dotted == k or dotted.startswith((k + ".", k + "[")) or k.startswith(dotted + ".")
           for k in overridden if dotted):
        source = "command line"
    if e["type"] in ("unexpected_keyword_argument", "extra_forbidden"):
        near = difflib.get_close_matches(str(e["loc"][-1]), _fields_of(parent), n=1)
        hint = f"; did you mean {'.'.join(shown[:-1] + near)!r}?" if near else \
            f"; known keys: {', '.join(_fields_of(parent))}"
        return ConfigError(f"{source}: unknown key {dotted!r}{hint}")
    msg = e["msg"].removeprefix("Value error, ")
    if e["type"] == "missing":
        return ConfigError(f"{source}: {dotted}: missing")
    if not dotted:
        return ConfigError(f"{source}: {msg}")
    got = e.get("input")
    shown_input = "" if isinstance(got, (dict, list)) else f" (got {got!r})"
    return ConfigError(f"{source}: {dotted}: {msg}{shown_input}")


# --- writing -------------------------------------------------------------------------------------------
def dump_experiment(exp: Experiment, path: Path) -> Path:
    header = ("# The resolved experiment of this run: every setting, defaults included.\n"
              "# python -m mil_tune.run --config <this file> reproduces it (same seed -> same mask).\n")
    path.write_text(header + yaml.safe_dump(to_plain(exp), sort_keys=False, width=110))
    return path


__all__ = ["CONFIGS", "CompareSpec", "EvaluationSpec",
           "Experiment", "ResourcesSpec", "SearchSpec", "TaskSpec", "TrackingSpec", "ValidationSpec",
           "builtin_config", "builtin_experiments", "dump_experiment", "explain", "load_experiment", "parse_value",
           "read_yaml", "set_key", "to_plain"]
