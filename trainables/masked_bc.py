"""One trial = one mask: the BC inner loop on D_train, then the mask's validation loss on D_val.

Everything a trial needs but the mask comes in one `SearchContext`, put once into Ray's object store
(`tune.with_parameters`), so the dataset and the forward model are shared, not copied per trial.
"""

from __future__ import annotations

import dataclasses
import os
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import ray
import torch
from ray import tune

from mil_tune.bc import EpochLog, FitResult, fit
from mil_tune.data import Dataset
from mil_tune.masks import Mask
from mil_tune.policy import MaskedPolicy, Normalizer, PolicyConfig
from mil_tune.policy.checkpoint import load_policy as load_policy_dir
from mil_tune.policy.checkpoint import save_policy
from mil_tune.scores import as_loss
from mil_tune.store import PolicyStore, fit_record, scratch_dir, store_key
from mil_tune.train_config import TrainConfig
from mil_tune.validation import Scorer
from searchers.plan import CONTINUOUS, DROPOUT, NO_VARIANT, VARIANTS

METRIC = "val_loss"


@dataclass
class SearchContext:
    """What every trial of a search shares: data, networks, inner-loop settings, the built outer loss."""

    dataset: Dataset
    policy: PolicyConfig
    train: TrainConfig
    scorer: Scorer  # the experiment's validation loss (`mil_tune.validation`), built on D_val
    seed: int
    normalizer: Normalizer
    store_uri: str | None = None  # the training store (`mil_tune.store`); None: every trial trains
    data_key: str = ""  # what every policy here depends on beyond its mask and seed (`store.data_key`)
    report_interval_s: float = 1.0  # Tune gets an epoch's metrics at most this often; all epochs come at the end

    @property
    def names(self) -> tuple[str, ...]:
        return self.dataset.config.names

    def mask_of(self, config: dict[str, Any]) -> Mask:
        bits = config.get("mask", {})
        missing = [n for n in self.names if n not in bits]
        if missing:
            raise ValueError(f"trial config has no bit for modality {missing[0]!r}")
        return tuple(int(bits[n]) for n in self.names)

    def training_seed(self, repeat: int) -> int:
        """The same seed for every mask of a repeat: comparisons differ in the mask alone."""
        return int(np.random.SeedSequence([self.seed, repeat]).generate_state(1)[0])

    def store(self) -> PolicyStore | None:
        return None if self.store_uri is None else _open_store(self.store_uri)


_STORES: dict[str, PolicyStore] = {}


def _open_store(uri: str) -> PolicyStore:
    """One store object per process and URI (a trial's worker opens it once, not per trial)."""
    if uri not in _STORES:
        _STORES[uri] = PolicyStore.open(uri)
    return _STORES[uri]



DEFAULT_MASK_DROPOUT = 0.5  # MaskDropout's rate where train.mask_dropout is 0


def train_config_of(train: TrainConfig, variant: str) -> TrainConfig:
    """The inner loop of one variant: `train.mask_dropout` is MaskDropout's rate, and no other training drops
    modalities out (0, the default, means `DEFAULT_MASK_DROPOUT`)."""
    if variant == DROPOUT:
        return dataclasses.replace(train, mask_dropout=train.mask_dropout or DEFAULT_MASK_DROPOUT)
    return dataclasses.replace(train, mask_dropout=0.0)


def build_policy(context: SearchContext, mask: Mask, variant: str = NO_VARIANT) -> MaskedPolicy:
    """`variant`: one of `VARIANTS` (the plain policy; MaskDropout's; ContinuousMask's learnt bits)."""
    ds = context.dataset
    return MaskedPolicy(ds.config.modalities, ds.features, ds.action_dim, mask, context.policy,
                        context.normalizer, continuous=variant == CONTINUOUS)


def train_mask(config: dict[str, Any], context: SearchContext) -> None:
    """Tune function trainable: train one mask, report each epoch, then the final loss and the policy.

    A training that raises (a bad shape, a diverged loss) ends as a result carrying its error: the searcher
    counts it as an infinite loss and the search goes on. Only a lost worker or node fails the trial in
    Tune's sense, and Tune retries those.
    """
    torch.set_num_threads(1)  # trials share the machine's cores; more threads per trial only contend
    base = {"mask": "".join(str(config.get("mask", {}).get(n, "?")) for n in context.names),
            "repeat": int(config.get("repeat", 0)), "variant": str(config.get("variant", NO_VARIANT)),
            "node": ray.get_runtime_context().get_node_id(), "entered": time.time()}
    try:
        _train(config, context, base)
    except Exception as e:
        tune.report({**base, METRIC: float("inf"), "done": True, "epoch": -1,
                     "error": f"{type(e).__name__}: {e}"[:1000]})


@dataclass
class Trained:
    """One mask's inner loop and outer loss: the early-stopped policy, its fit, and its validation loss."""

    policy: MaskedPolicy
    fit: FitResult
    val_loss: float
    seconds: float
    from_store: bool = False  # the policy was trained before, by this or another search, and re-scored
    score_s: float = 0.0  # of `seconds`, in the validation loss
    store_note: str | None = None  # why its stored entry was discarded (corrupt), said in the trial's line


def _stored(context: SearchContext, key: str, seed: int, device: torch.device) -> Trained | None:
    """The stored training of `key`, re-scored under this search's validation loss; None if not stored."""
    store = context.store()
    assert store is not None
    t0 = time.perf_counter()
    with scratch_dir() as d:
        hit = store.get(key, Path(d))
        if hit is None:
            return None
        try:
            policy = load_policy_dir(hit.policy_dir).to(device)
        except Exception as e:  # checksums match but the files do not load (written so, or forged): train again
            store.discard(key, f"its policy does not load: {type(e).__name__}")
            return None
    rec = hit.fit
    result = FitResult(policy, rec["epochs"], rec["best_epoch"], rec["best_holdout"], None, rec["samples"],
                       rec["train_s"], [EpochLog(**h) for h in rec["history"]])
    t1 = time.perf_counter()
    result.val_loss = context.scorer(policy, seed, device)
    now = time.perf_counter()
    return Trained(policy, result, as_loss(result.val_loss), now - t0, from_store=True, score_s=now - t1)


def _keep(context: SearchContext, key: str, result: FitResult) -> None:
    store = context.store()
    assert store is not None
    with scratch_dir() as d:
        save_policy(result.policy, Path(d))
        store.put(key, Path(d), fit_record(result))


def train_one(context: SearchContext, mask: Mask, repeat: int = 0, variant: str = NO_VARIANT,
              device: torch.device | None = None,
              on_epoch: Callable[[EpochLog], None] | None = None) -> Trained:
    """Train `mask` on D_train (BC, early-stopped on the held-out demos) and score it on D_val.

    The training seed depends on (the search's seed, `repeat`) only, so a mask's loss does not depend on
    which trial, searcher or process trains it.
    """
    t0 = time.perf_counter()
    device = device or torch.device("cpu")
    if variant not in VARIANTS:
        raise ValueError(f"unknown training variant {variant!r}; choose one of {', '.join(VARIANTS)}")
    seed = context.training_seed(repeat)
    store = context.store()
    if store is None:
        return _trained(context, mask, variant, seed, device, on_epoch, t0)
    key = store_key(context.data_key, mask, variant, seed)
    with store.claim(key):  # another search training this key is waited for: its entry is then read
        discarded = len(store.discarded)
        if (hit := _stored(context, key, seed, device)) is not None:
            return hit
        trained = _trained(context, mask, variant, seed, device, on_epoch, t0)
        _keep(context, key, trained.fit)
    trained.store_note = store.discarded[-1] if len(store.discarded) > discarded else None
    return trained


def _trained(context: SearchContext, mask: Mask, variant: str, seed: int, device: torch.device,
             on_epoch: Callable[[EpochLog], None] | None, t0: float) -> Trained:
    """`mask` trained with `seed` and scored; `t0`: when the trial's work began."""
    torch.manual_seed(seed)
    policy = build_policy(context, mask, variant)
    train_cfg = train_config_of(context.train, variant)
    spent = [0.0]

    def score(p: MaskedPolicy) -> float:
        t = time.perf_counter()
        try:
            return context.scorer(p, seed, device)
        finally:
            spent[0] += time.perf_counter() - t

    per_epoch_val = score if context.scorer.per_epoch else None
    result = fit(policy, context.dataset.train, train_cfg, seed, val_loss=per_epoch_val, on_epoch=on_epoch,
                 device=device)
    if per_epoch_val is None:  # a costly loss (rollouts in a simulator) is measured once, on the early-stopped policy
        result.val_loss = score(result.policy)
    return Trained(result.policy, result, as_loss(result.val_loss), time.perf_counter() - t0, score_s=spent[0])


def _train(config: dict[str, Any], context: SearchContext, base: dict[str, Any]) -> None:
    device = torch.device("cuda" if torch.cuda.is_available() and tune.get_context().get_trial_resources()
                          .required_resources.get("GPU", 0) > 0 else "cpu")
    history: list[dict[str, float]] = []
    last_report = time.monotonic()

    def on_epoch(log: EpochLog) -> None:
        # A report is a round trip to the driver; on small data an epoch is shorter than that, so the
        # epochs are reported in time-throttled samples while training and all together at the end.
        nonlocal last_report
        row = {"epoch": log.epoch, "train_loss": log.train_loss, "holdout_loss": log.holdout_loss,
               "best_holdout": log.best_holdout, METRIC: as_loss(log.val_loss), "time": time.time()}
        history.append(row)
        if time.monotonic() - last_report >= context.report_interval_s:
            last_report = time.monotonic()
            tune.report({**base, **row, "done": False})

    trained = train_one(context, context.mask_of(config), base["repeat"], base["variant"], device, on_epoch)
    result, policy = trained.fit, trained.policy
    if trained.from_store:  # the stored curves of the inner loop; its val losses were another loss's
        history = [{"epoch": h.epoch, "train_loss": h.train_loss, "holdout_loss": h.holdout_loss,
                    "best_holdout": h.best_holdout} for h in result.history]
    final = {**base, "epoch": result.epochs - 1, "best_epoch": result.best_epoch,
             "best_holdout": result.best_holdout, METRIC: trained.val_loss, "trained": True, "done": True,
             "train_samples_per_s": result.samples / max(result.train_s, 1e-9), "history": history,
             "device": str(device), "from_store": trained.from_store, "store_note": trained.store_note,
             "timings": {"entered": base["entered"], "total_s": trained.seconds, "fit_s": result.train_s,
                         "score_s": trained.score_s}}
    if base["variant"] == CONTINUOUS:
        final["continuous_mask"] = [float(b) for b in policy.bits().detach().cpu()]
    with tempfile.TemporaryDirectory() as d:
        save_policy(policy, Path(d))
        tune.report(final, checkpoint=tune.Checkpoint.from_directory(d))


def load_policy(checkpoint: str | os.PathLike | tune.Checkpoint) -> MaskedPolicy:
    """The policy a trial saved: its checkpoint's path or URI (s3://..., as the trial records hold it),
    read through Tune's Checkpoint API, so the storage may be remote."""
    if not isinstance(checkpoint, tune.Checkpoint):
        checkpoint = tune.Checkpoint(str(checkpoint))
    with checkpoint.as_directory() as d:
        return load_policy_dir(d)
