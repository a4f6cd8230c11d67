"""The paper's methods (Table I, Appendix C) as a registry: what each trains, and how its number is made.

Every method shares MIL's encoders, head, data and inner loop:
- BC-NoMask: the all-ones mask.              - OracleMask: the mask the experiment declares (`oracle_mask`).
- MaskAverage: the mean over fixed masks (`compare.mask_average`; default five seeded draws of non-zero masks).
- MaskDropout: a fresh random mask per sample and update; tested with every modality on.
- ContinuousMask: a mask in [0, 1] (a sigmoid per modality) learnt jointly with the policy.
- MIL: mil_tune's search (the experiment's rule and decisions) with the offline validation loss (action, or
  dynamics where the experiment uses MIL-aug).
- MIL-paper: Algorithm 1 as written: the same loss, the cyclic rule, one training seed per mask.
- MIL-aug: coordinate descent with the success/failure-augmented loss.
- MIL-online: coordinate descent whose outer loss comes from rollouts in e_val (an upper bound).

A *fixed* method is a list of (mask, training variant) trainings whose test results are averaged; a
*search* method is a coordinate-descent search with its own validation loss, scored by its chosen mask.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np

from mil_tune.errors import ConfigError
from mil_tune.fields import PosInt, Seed, spec
from mil_tune.masks import Mask, MaskField, parse_mask
from mil_tune.validation import ActionLoss, AugmentedLoss, DynamicsLoss, OnlineLoss, ValidationSpec
from searchers.plan import CONTINUOUS, DROPOUT, NO_VARIANT
from searchers.registry import COMPARE_SEARCHERS

Training = tuple[Mask, str]  # (mask, variant)
MASK_AVERAGE_DRAWS = 5


class Experiment(Protocol):
    """What a method reads of an experiment (`mil_tune.config.Experiment`)."""

    @property
    def oracle_mask(self) -> MaskField | None: ...
    @property
    def validation(self) -> ValidationSpec: ...
    @property
    def compare(self) -> CompareSpec: ...


@dataclass(frozen=True)
class Method:
    name: str
    trainings: Callable[[Sequence[str], Experiment, int], list[Training]] | None = None  # fixed methods
    validation: Callable[[Experiment], str] | None = None  # search methods: their outer loss
    needs_env: bool = False
    needs_oracle: bool = False
    search: tuple[tuple[str, object], ...] = ()  # search methods: changes to the experiment's `search` section

    def runs_on(self, exp: Experiment, has_env: bool) -> bool:
        """Whether the experiment's data can run it: a simulator where it needs one, an oracle mask likewise."""
        return (has_env or not self.needs_env) and (exp.oracle_mask is not None or not self.needs_oracle)

    @property
    def is_search(self) -> bool:
        return self.validation is not None


def mask_average_masks(names: Sequence[str], exp: Experiment, seed: int) -> list[Mask]:
    """The experiment's `compare.mask_average`, else five seeded draws of non-zero masks (all of them where
    there are at most five)."""
    if exp.compare.mask_average:
        return [parse_mask(m, names) for m in exp.compare.mask_average]
    masks = [m for m in itertools.product((0, 1), repeat=len(names)) if any(m)]
    if len(masks) <= MASK_AVERAGE_DRAWS:
        return masks
    rng = np.random.default_rng([seed, 17])
    return [masks[i] for i in sorted(rng.choice(len(masks), MASK_AVERAGE_DRAWS, replace=False))]


def _ones(names: Sequence[str]) -> Mask:
    return (1,) * len(names)


def _oracle(names: Sequence[str], exp: Experiment, seed: int) -> list[Training]:
    if exp.oracle_mask is None:
        raise ConfigError("OracleMask needs the experiment's oracle_mask; drop it from compare.methods")
    return [(parse_mask(exp.oracle_mask, names), NO_VARIANT)]


def _offline_loss(exp: Experiment) -> str:
    """MIL's loss: the experiment's own where it needs only recorded demos, else its offline counterpart
    (the rollouts without the success labels, or the actions)."""
    kind = exp.validation.kind
    if not (kind.needs_labels or kind.needs_env):
        return exp.validation.loss
    return DynamicsLoss.name if kind.needs_forward_model else ActionLoss.name


MIL = "MIL"  # mil_tune's search: the method every other is tested against
METHODS: dict[str, Method] = {m.name: m for m in (
    Method("BC-NoMask", trainings=lambda n, e, s: [(_ones(n), NO_VARIANT)]),
    Method("MaskDropout", trainings=lambda n, e, s: [(_ones(n), DROPOUT)]),
    Method("MaskAverage", trainings=lambda n, e, s: [(m, NO_VARIANT) for m in mask_average_masks(n, e, s)]),
    Method("OracleMask", trainings=_oracle, needs_oracle=True),
    Method("ContinuousMask", trainings=lambda n, e, s: [(_ones(n), CONTINUOUS)]),
    Method(MIL, validation=_offline_loss),
    Method("MIL-paper", validation=_offline_loss, search=(("rule", "cyclic"), ("decision", "mean"), ("repeats", 1))),
    Method("MIL-aug", validation=lambda e: AugmentedLoss.name),
    Method("MIL-online", validation=lambda e: OnlineLoss.name, needs_env=True),
)}
METHOD_NAMES: tuple[str, ...] = tuple(METHODS)
# What `compare` runs unless compare.methods says: less MIL-online on your own data (no simulator) and
# OracleMask where the experiment declares no oracle mask. MIL-aug needs success-labelled val demos.
DEFAULT_METHODS: tuple[str, ...] = ("BC-NoMask", "MaskDropout", "MaskAverage", "OracleMask", "ContinuousMask",
                                    "MIL-paper", MIL, "MIL-online")


REPORT_SEEDS_FROM = 100  # seeds below it are design seeds (probes, benches, studies); tables report from it
FRESH_SEEDS_FROM = 200  # a choice whose motivation came from report seeds is checked on seeds from here
# The three ranges, [low, high): what each seed may be used for.
SEED_RANGES: dict[str, tuple[int, int]] = {"design": (0, REPORT_SEEDS_FROM),
                                           "report": (REPORT_SEEDS_FROM, FRESH_SEEDS_FROM),
                                           "fresh": (FRESH_SEEDS_FROM, 2 ** 32)}


def seed_ranges_text() -> str:
    """The ranges as a reader sees them: 'design 0-99, report 100-199, fresh 200+'."""
    return (f"design 0-{REPORT_SEEDS_FROM - 1}, report {REPORT_SEEDS_FROM}-{FRESH_SEEDS_FROM - 1}, "
            f"fresh {FRESH_SEEDS_FROM}+")


@spec
class CompareSpec:
    """`mil_tune.compare`: the methods (default: those of `DEFAULT_METHODS` the data can run), the mask
    searches, the seeds (`seeds` of them from `first_seed`), and the masks MaskAverage averages (default: five
    seeded draws of non-zero masks, as the paper does where there are many)."""

    methods: tuple[Literal[METHOD_NAMES], ...] | None = None  # type: ignore[valid-type]  # None: DEFAULT_METHODS
    searchers: tuple[Literal[COMPARE_SEARCHERS], ...] = COMPARE_SEARCHERS  # type: ignore[valid-type]
    seeds: PosInt = 5
    first_seed: Seed = REPORT_SEEDS_FROM  # report seeds: every design choice looked at seeds below them
    mask_average: tuple[MaskField, ...] | None = None


def compare_methods(exp: Experiment, has_env: bool) -> tuple[str, ...]:
    """The methods `compare` runs: compare.methods as listed, else the defaults that the data can run."""
    if exp.compare.methods is not None:
        return tuple(exp.compare.methods)
    return tuple(n for n in DEFAULT_METHODS if METHODS[n].runs_on(exp, has_env))


def check_methods(names: Sequence[str], exp: Experiment, has_env: bool) -> list[Method]:
    """The experiment's methods, refusing the listed ones it cannot run."""
    out = []
    for name in compare_methods(exp, has_env):
        m = METHODS[name]
        if m.needs_env and not has_env:
            raise ConfigError(f"{name} rolls policies out in a validation environment; your own data has none: "
                              "drop it from compare.methods")
        if m.trainings is not None:
            m.trainings(names, exp, 0)  # raises for OracleMask without an oracle
        out.append(m)
    return out


def baseline_trainings(methods: Sequence[Method], names: Sequence[str], exp: Experiment,
                       seed: int) -> tuple[list[Training], dict[str, list[int]]]:
    """The fixed methods' trainings, each (mask, variant) once, and which of them each method averages."""
    trainings: list[Training] = []
    uses: dict[str, list[int]] = {}
    for m in methods:
        if m.trainings is None:
            continue
        for t in m.trainings(names, exp, seed):
            if t not in trainings:
                trainings.append(t)
            uses.setdefault(m.name, []).append(trainings.index(t))
    return trainings, uses


__all__ = ["DEFAULT_METHODS", "FRESH_SEEDS_FROM", "METHODS", "METHOD_NAMES", "REPORT_SEEDS_FROM", "SEED_RANGES",
           "CompareSpec", "Method", "baseline_trainings", "check_methods", "compare_methods", "mask_average_masks",
           "seed_ranges_text"]
