"""Prepare a search: the task, the data (synthesized and cached, or your own files), the checks that need
the data, the forward model and the context every trial shares. Nothing is written to the run directory
here, and neither Ray nor MLflow has started: bad input ends the run before either.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from mil_tune.config import Experiment, TaskSpec, split_sources
from mil_tune.data import DataConfig, Dataset, Modality, load_dataset, load_extra_split
from mil_tune.dynamics import ForwardModel
from mil_tune.errors import ConfigError
from mil_tune.masks import Mask, MaskSpec, mask_dict, parse_mask
from mil_tune.store import data_key
from mil_tune.tasks import Task, get_task
from mil_tune.validation import ScoringInputs, ValidationSpec
from searchers.registry import check_search_size
from trainables import SearchContext


@dataclass
class Prepared:
    """Everything a search needs before Ray starts."""

    experiment: Experiment  # resolved: the task's full options, state keys, oracle mask
    task: Task | None
    dataset: Dataset
    context: SearchContext
    forward_model: ForwardModel | None = None  # where the validation loss rolls out through one
    forward_error: float | None = None

    @property
    def names(self) -> list[str]:
        return list(self.dataset.config.names)

    @property
    def oracle(self) -> Mask | None:
        return self.dataset.config.oracle()

    @property
    def fixed_mask(self) -> Mask | None:
        s = self.experiment.search
        return parse_mask(s.mask, self.names) if s.mask is not None else None


def make_task(exp: Experiment) -> Task | None:
    return None if exp.task is None else get_task(exp.task.name, **exp.task.options)


def data_config(exp: Experiment, task: Task | None, cache: Path) -> DataConfig:
    """The splits and modalities, before any synthesis (a task's files need not exist yet)."""
    if task is not None:
        return task.data_config(task.data_root(cache, exp.seed))
    assert exp.data is not None and exp.modalities is not None
    mods = tuple(Modality(n, (k,) if isinstance(k, str) else tuple(k)) for n, k in exp.modalities.items())
    return DataConfig(split_sources(exp.data), mods, exp.oracle_mask, dict(exp.kinds))


def _masks(where: str, specs: Iterable[MaskSpec], names: list[str]) -> list[Mask]:
    try:
        return [parse_mask(s, names) for s in specs]
    except ConfigError as e:
        raise ConfigError(f"{where}: {e}", key=where) from None


def _validation(v: ValidationSpec, cfg: DataConfig, task: Task | None) -> ValidationSpec:
    keys = v.state_keys or (task.state_keys if task is not None else ())
    if v.kind.needs_forward_model and not keys:
        raise ConfigError(f"validation.loss {v.loss!r} needs validation.state_keys (the proprioceptive obs keys)",
                          key="validation.loss")
    for k in keys:
        if k not in cfg.keys:
            raise ConfigError(f"validation.state_keys: {k!r} is in no modality (obs keys: {', '.join(cfg.keys)})",
                              key="validation.state_keys")
    for k in v.score_keys:
        if k not in keys:
            raise ConfigError(f"validation.score_keys: {k!r} is not a state key (state_keys: {', '.join(keys)})",
                              key="validation.score_keys")
    problem = task.failed_val_problem() if task is not None and v.kind.needs_labels else None
    if problem is not None:
        raise ConfigError(f"validation.loss {v.loss!r} compares each rollout with a successful and a failed val "
                          f"trajectory from its start, and {problem}", key="validation.loss")
    return dataclasses.replace(v, state_keys=tuple(keys))


def resolve(exp: Experiment, cfg: DataConfig, task: Task | None) -> Experiment:
    """The experiment with the task's defaults filled in and every mask checked against the modalities."""
    names = list(cfg.names)
    oracle = exp.oracle_mask if exp.oracle_mask is not None else cfg.oracle_mask
    oracle_mask = mask_dict(_masks("oracle_mask", [oracle], names)[0], names) if oracle is not None else None
    _masks("search.mask", [exp.search.mask] if exp.search.mask is not None else [], names)
    if exp.search.order is not None and sorted(exp.search.order) != sorted(names):
        raise ConfigError(f"search.order {list(exp.search.order)} must name each modality once: {', '.join(names)}",
                          key="search.order")
    _masks("compare.mask_average", exp.compare.mask_average or (), names)
    try:
        check_search_size(exp.search.searcher, len(names), exp.search.num_samples)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    task_spec = exp.task
    if task is not None:
        task_spec = TaskSpec(task.name, dataclasses.asdict(task.options))
    return dataclasses.replace(exp, task=task_spec, oracle_mask=oracle_mask,
                               validation=_validation(exp.validation, cfg, task))


def _check_encoders(exp: Experiment, dataset: Dataset) -> None:
    from mil_tune.policy import check_encoder

    for feature in dataset.features.values():
        try:
            check_encoder(feature, exp.policy.encoders)
        except ConfigError as e:
            modality = dataset.config.modality_of(feature.key)
            raise ConfigError(f"modality {modality!r}: {e}") from None


def load(exp: Experiment, task: Task | None, cache: Path, progress: bool = True) -> tuple[Experiment, Dataset]:
    """Resolve, synthesize where needed, load and validate the data."""
    cfg = data_config(exp, task, cache)
    exp = resolve(exp, cfg, task)
    if exp.oracle_mask is not None:
        cfg = dataclasses.replace(cfg, oracle_mask=exp.oracle_mask)
    if task is not None:
        cfg = dataclasses.replace(task.prepare(cache, exp.seed, progress=progress), oracle_mask=exp.oracle_mask)
    v = exp.validation
    dataset = load_dataset(cfg, ("train", "val"), v.state_keys if v.kind.needs_forward_model else (),
                           need_labels=v.kind.needs_labels)
    if task is None and "test" in cfg.splits:  # read and checked now, so a bad test split stops the search
        load_extra_split(dataset, "test")      # before it trains, not hours later (tested from the file)
    _check_encoders(exp, dataset)
    return exp, dataset


def store_uri(exp: Experiment, cache: Path) -> str | None:
    """Where the training store lives: `store.path`, else `policies` in the trials' storage on a cluster (every
    node reads it), else under the dataset cache. None where the store is off."""
    if not exp.store.enabled:
        return None
    if exp.store.path is not None:
        return exp.store.path
    storage = exp.resources.storage
    return f"{storage.rstrip('/')}/policies" if storage else str(Path(cache).resolve() / "policies")


def prepare(exp: Experiment, cache: Path, progress: bool = True) -> Prepared:
    """The task, data, forward model and trial context of `exp`: the validation loss is built here, from
    the registry, with what it declares it needs."""
    from mil_tune.dynamics import fit_forward_model
    from mil_tune.policy import Normalizer
    from mil_tune.validation.rollouts import check_rollout_steps

    task = make_task(exp)
    exp, dataset = load(exp, task, cache, progress)
    v = exp.validation
    forward, err = None, None
    if v.kind.needs_forward_model:
        check_rollout_steps(dataset.val, v.kind.name)
        forward, err = fit_forward_model([dataset.train, dataset.val], v.state_keys, exp.seed)
    scorer = v.build_loss().build(ScoringInputs(dataset.val, forward, task))
    context = SearchContext(dataset=dataset, policy=exp.policy, train=exp.train, scorer=scorer, seed=exp.seed,
                            normalizer=Normalizer.fit(dataset), store_uri=store_uri(exp, cache),
                            data_key=data_key(dataset.train.content_digest(), dataset.features,
                                              dataset.config.modalities, exp.policy, exp.train))
    return Prepared(exp, task, dataset, context, forward, err)


__all__ = ["Prepared", "data_config", "load", "make_task", "prepare", "resolve"]
