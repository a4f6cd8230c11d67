"""What a searcher hands the Tuner (`SearchPlan`) and what it is built from (`SearchSettings`).

Every searcher emits configs ``{"mask": {modality: 0|1}, "repeat": r, "variant": v}``, so trials,
trainings and the MLflow record look the same whichever searcher ran.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mil_tune.masks import Mask
from searchers.registry import DEFAULT_TIE, TIES

if TYPE_CHECKING:
    from ray.tune.search import Searcher

# The training variants a trial names: the plain masked policy (every search's, BC-NoMask's, OracleMask's),
# MaskDropout's and ContinuousMask's. Every variant name comes from here.
NO_VARIANT, DROPOUT, CONTINUOUS = "none", "dropout", "continuous"
VARIANTS: tuple[str, ...] = (NO_VARIANT, DROPOUT, CONTINUOUS)

Done = tuple[Mask, int, str, float]  # (mask, repeat, variant, loss) of a finished training

# The most training seeds a mask may get: far past where a paired test stops gaining (docs/benchmarks.md),
# and a bound that keeps a mistyped setting from planning an endless search.
MAX_REPEATS = 100


@dataclass(frozen=True)
class Evidence:
    """How a step decides. `sequential`: every candidate trains `min_repeats` seeds;
    while the best mean is not separated from a rival by a paired t-interval at `confidence`, the masks
    still in contention train one more seed, up to `max_repeats`; a rival separated as worse drops out.
    Not separated at the cap is a tie, broken by `tie`. `pooled` tests the log losses against the noise
    pooled over the search's earlier comparisons as well (`mil_tune.stats.pooled_difference`), so a step
    may start on one seed (`min_repeats` 1) and be decided on it (mil_tune's default). Otherwise (`sequential`
    False) each mask trains `min_repeats` seeds and the lower mean wins, as Algorithm 1 (one seed) does."""

    sequential: bool = False
    min_repeats: int = 1
    max_repeats: int = 1
    confidence: float = 0.9
    tie: str = DEFAULT_TIE  # a name in searchers.registry.TIE_RULES, which says what each keeps
    pooled: bool = False

    def __post_init__(self) -> None:
        if not 1 <= self.min_repeats <= self.max_repeats <= MAX_REPEATS:
            raise ValueError(f"repeats: need 1 <= min_repeats <= max_repeats <= {MAX_REPEATS}")
        if self.pooled and not self.sequential:
            raise ValueError("pooled noise is a form of sequential decisions: set sequential too")
        if self.sequential and self.min_repeats < 2 and not (self.pooled and self.max_repeats >= 2):
            raise ValueError("sequential decisions need min_repeats >= 2 (one seed per mask cannot be tested), "
                             "or pooled noise and max_repeats >= 2")
        if not 0 < self.confidence < 1:
            raise ValueError("confidence must lie in (0, 1)")
        if self.tie not in TIES:
            raise ValueError(f"unknown tie rule {self.tie!r}; choose one of {', '.join(TIES)}")


@dataclass(frozen=True)
class SearchSettings:
    """A searcher's settings (the experiment's `search` section, resolved), and the trainings already done
    (`done`: a resumed search does not train them again)."""

    seed: int = 0
    metric: str = "val_loss"
    rule: str = "cyclic"
    reuse: bool = True
    repeats: int = 1
    eps: float = 1e-6
    max_passes: int = 5
    num_samples: int | None = None
    fixed_mask: Sequence[int] | None = None
    state_file: str | Path | None = None
    done: Sequence[Done] = ()
    order: Sequence[str] | None = None
    evidence: Evidence | None = None  # coord_descent: how a step decides (None: the mean of `repeats`)


@dataclass
class SearchPlan:
    """What the Tuner needs from a searcher choice, and what the pipeline asks of the search afterwards.
    `num_samples` 0: nothing is left to train; -1: the searcher stops itself."""

    search_alg: Searcher
    param_space: dict[str, Any]
    num_samples: int

    def complete(self, results: int) -> bool:
        """Whether the search ran to its end, given the number of trials Tune finished."""
        return results >= self.num_samples

    def decisions(self) -> list[dict[str, Any]] | None:
        """The outer steps decided so far, for searchers that decide step by step (None for a fixed list)."""
        return None

    def outcome(self) -> tuple[dict[str, int], float | None, list[dict[str, Any]]] | None:
        """The searcher's own answer (mask, loss, steps), or None: the best mean loss over the trials decides."""
        return None


def trial_config(names: Sequence[str], mask: Sequence[int], repeat: int = 0, variant: str = NO_VARIANT) -> dict:
    return {"mask": dict(zip(names, (int(b) for b in mask))), "repeat": int(repeat), "variant": variant}


__all__ = ["CONTINUOUS", "DROPOUT", "NO_VARIANT", "VARIANTS", "Done", "Evidence", "SearchPlan", "SearchSettings",
           "trial_config"]
