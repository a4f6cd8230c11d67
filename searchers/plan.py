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

if TYPE_CHECKING:
    from ray.tune.search import Searcher

Done = tuple[Mask, int, str, float]  # (mask, repeat, variant, loss) of a finished training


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


def trial_config(names: Sequence[str], mask: Sequence[int], repeat: int = 0, variant: str = "none") -> dict:
    return {"mask": dict(zip(names, (int(b) for b in mask))), "repeat": int(repeat), "variant": variant}


__all__ = ["Done", "SearchPlan", "SearchSettings", "trial_config"]
