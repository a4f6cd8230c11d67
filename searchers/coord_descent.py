"""Algorithm 1 of the paper (Masked Imitation Learning) as a Ray Tune searcher.

Start at Psi = 1^M. For bit j, train Psi^0 (bit j = 0) and Psi^1 (bit j = 1) as two concurrent trials;
keep the one with the lower validation loss; go to the next bit; repeat passes until a whole pass
changes the loss by at most eps (or a pass cap is reached).

Options beyond the paper:
- ``reuse`` (default on): a mask already trained is not trained again, so a pass costs at most M+1
  trainings instead of 2M. ``reuse=False`` retrains both masks of every comparison, as in the paper.
- ``rule``: the coordinate rule (Wright 2015). ``cyclic`` is the paper's; ``random`` draws a new bit
  order each pass; ``gauss_southwell`` trains every single-bit flip of the current mask concurrently,
  moves to the best one, and stops when no flip improves by more than eps.
- ``repeats``: each mask is trained with that many seeds and compared on the mean loss.

The decision logic (`CoordinateDescent`) knows nothing of Ray; `CoordinateDescentSearcher` feeds it
Tune's trials. The searcher's whole state is the list of losses it was told, in order: replaying them
through a fresh `CoordinateDescent` (same settings, same seed) rebuilds every decision. That list is what
`save` writes (as JSON, nothing executable) and what a resumed search starts from.
"""

from __future__ import annotations

import json
import math
import os
from collections import defaultdict, deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from ray.tune.search import Searcher

from mil_tune.masks import Mask, flip, mask_str
from mil_tune.scores import as_loss, finite_or_none
from searchers.plan import SearchPlan, SearchSettings
from searchers.registry import RULES


@dataclass
class Step:
    """One outer step: the bits considered, the masks tried, the mask kept."""

    index: int
    pass_index: int
    bits: list[int]
    candidates: list[Mask]
    losses: dict[Mask, float] = field(default_factory=dict)
    kept: Mask | None = None
    loss: float | None = None

    def to_dict(self, names: Sequence[str]) -> dict[str, Any]:
        return {"step": self.index, "pass": self.pass_index, "bits": [names[j] for j in self.bits],
                "tried": [{"mask": mask_str(m), "loss": finite_or_none(self.losses.get(m))} for m in self.candidates],
                "kept": mask_str(self.kept) if self.kept is not None else None, "loss": finite_or_none(self.loss)}


class CoordinateDescent:
    """The outer loop, as an ask/tell state machine over masks.

    >>> cd = CoordinateDescent(num_bits=3)
    >>> while not cd.finished:
    ...     for mask, repeat in cd.ask():
    ...         cd.tell(mask, repeat, validation_loss(mask, repeat))
    >>> cd.mask
    """

    def __init__(self, num_bits: int, rule: str = "cyclic", eps: float = 1e-6, reuse: bool = True,
                 repeats: int = 1, max_passes: int = 5, seed: int = 0, order: Sequence[int] | None = None) -> None:
        if rule not in RULES:
            raise ValueError(f"unknown rule {rule!r}; choose one of {', '.join(RULES)}")
        if num_bits < 1 or repeats < 1 or max_passes < 1:
            raise ValueError("num_bits, repeats and max_passes must be positive")
        if order is not None and sorted(order) != list(range(num_bits)):
            raise ValueError(f"order {list(order)} is not a permutation of the {num_bits} bits")
        self.fixed_order = None if order is None else [int(j) for j in order]  # cyclic: the bits' visiting order
        self.num_bits, self.rule, self.eps, self.reuse = num_bits, rule, eps, reuse
        self.repeats, self.max_passes = repeats, max_passes
        self.rng = np.random.default_rng(seed)
        self.mask: Mask = (1,) * num_bits  # Psi <- 1^M
        self.loss_current = math.inf
        self.loss_last = math.inf
        self.pass_index = 0
        self.order = self._order()
        self.position = 0
        self.steps: list[Step] = []
        self.cache: dict[tuple[Mask, int], float] = {}  # (mask, repeat) -> loss, for reuse
        self.pending: set[tuple[Mask, int]] = set()
        self.step_results: dict[tuple[Mask, int], float] = {}
        self.finished = False
        self.trainings = 0
        self._start_step()

    # --- the rule -----------------------------------------------------------------------------------
    def _order(self) -> list[int]:
        if self.rule == "random":
            return [int(j) for j in self.rng.permutation(self.num_bits)]
        return list(self.fixed_order) if self.fixed_order is not None else list(range(self.num_bits))

    def _start_step(self) -> None:
        if self.rule == "gauss_southwell":
            bits = list(range(self.num_bits))
            candidates = [self.mask] + [flip(self.mask, j, 1 - self.mask[j]) for j in bits]
        else:
            j = self.order[self.position]
            bits, candidates = [j], [flip(self.mask, j, 0), flip(self.mask, j, 1)]  # Psi^0, Psi^1
        self.steps.append(Step(len(self.steps), self.pass_index, bits, candidates))
        self.step_results = {}
        self.pending = set()
        for m in candidates:
            for r in range(self.repeats):
                if self.reuse and (m, r) in self.cache:
                    self.step_results[(m, r)] = self.cache[(m, r)]
                else:
                    self.pending.add((m, r))
        self._queue = sorted(self.pending, key=lambda mr: (candidates.index(mr[0]), mr[1]))
        if not self.pending:
            self._decide()

    def ask(self) -> list[tuple[Mask, int]]:
        """Masks (with repeat index) to train now; they may all run concurrently."""
        out, self._queue = self._queue, []
        return out

    def tell(self, mask: Mask, repeat: int, loss: float) -> None:
        """Report a trained mask's validation loss (inf for a failed training)."""
        key = (tuple(mask), int(repeat))
        if key not in self.pending:
            return
        loss = as_loss(loss)
        self.pending.discard(key)
        self.trainings += 1
        self.cache[key] = loss
        self.step_results[key] = loss
        if not self.pending:
            self._decide()

    def _mean(self, mask: Mask) -> float:
        vals = [self.step_results[(mask, r)] for r in range(self.repeats)]
        return math.inf if any(math.isinf(v) for v in vals) else float(np.mean(vals))

    def _decide(self) -> None:
        step = self.steps[-1]
        step.losses = {m: self._mean(m) for m in step.candidates}
        if self.rule == "gauss_southwell":
            current = step.losses[self.mask]
            best = min(step.candidates[1:], key=lambda m: step.losses[m])
            improves = step.losses[best] < current - self.eps
            step.kept = best if improves else self.mask
            step.loss = step.losses[step.kept]
            self.mask, self.loss_current = step.kept, step.loss
            if not improves or len(self.steps) >= self.max_passes * self.num_bits:
                self.finished = True
                return
            self.pass_index += 1
            self._start_step()
            return
        psi0, psi1 = step.candidates
        # Algorithm 1, lines 19-25: keep Psi^0 only if it is strictly better.
        step.kept = psi0 if step.losses[psi0] < step.losses[psi1] else psi1
        step.loss = step.losses[step.kept]
        self.mask, self.loss_current = step.kept, step.loss
        self.position += 1
        if self.position == self.num_bits:  # end of a pass: until |L_current - L_last| <= eps
            converged = (math.isfinite(self.loss_last) and abs(self.loss_current - self.loss_last) <= self.eps) or (
                math.isinf(self.loss_current) and math.isinf(self.loss_last) and self.pass_index > 0)
            self.pass_index += 1
            if converged or self.pass_index >= self.max_passes:
                self.finished = True
                return
            self.loss_last = self.loss_current
            self.order, self.position = self._order(), 0
        self._start_step()

    def history(self, names: Sequence[str]) -> list[dict[str, Any]]:
        return [s.to_dict(names) for s in self.steps if s.kept is not None]


class CoordinateDescentSearcher(Searcher):
    """Coordinate descent over the mask (Algorithm 1), as a Tune searcher.

    Each suggested config is ``{"mask": {modality: 0|1}, "repeat": r}``; the two masks of a comparison
    (or all flips, under Gauss-Southwell) are suggested together, so run with
    ``TuneConfig(max_concurrent_trials=k)``. Failed trials count as an infinite loss. `told` replays losses
    already known (a resumed search): masks whose loss is known are not trained again.

    >>> searcher = CoordinateDescentSearcher(["proprio", "goal", "goal_copy"], metric="val_loss", mode="min")
    >>> tuner = tune.Tuner(trainable, tune_config=tune.TuneConfig(search_alg=searcher,
    ...                    max_concurrent_trials=2, num_samples=-1))
    """

    def __init__(self, modalities: Sequence[str], metric: str = "val_loss", mode: str = "min",
                 rule: str = "cyclic", eps: float = 1e-6, reuse: bool = True, repeats: int = 1,
                 max_passes: int = 5, seed: int = 0, state_file: str | os.PathLike | None = None,
                 told: Iterable[tuple[Mask, int, float]] = (), order: Sequence[str] | None = None) -> None:
        if mode != "min":
            raise ValueError("coordinate descent minimises a validation loss: mode must be 'min'")
        super().__init__(metric=metric, mode=mode)
        self.names = list(modalities)
        self.settings: dict[str, Any] = {
            "rule": rule, "eps": eps, "reuse": reuse, "repeats": repeats, "max_passes": max_passes, "seed": seed,
            "order": None if order is None else [self.names.index(n) for n in order]}
        self.state_file = str(Path(state_file).resolve()) if state_file else None
        self.live: dict[str, tuple[Mask, int]] = {}
        self._rebuild(list(told))

    def _rebuild(self, told: list[tuple[Mask, int, float]]) -> None:
        """A fresh algorithm with `told` replayed: every decision they allow is made again, in order."""
        self.algo = CoordinateDescent(len(self.names), **self.settings)
        self.told: list[tuple[Mask, int, float]] = []
        self.queue: deque[tuple[Mask, int]] = deque()
        known: dict[tuple[Mask, int], deque[float]] = defaultdict(deque)
        for mask, repeat, loss in told:
            known[(tuple(mask), int(repeat))].append(as_loss(loss))
        while batch := self.algo.ask():
            for mask, repeat in batch:
                if known[(mask, repeat)]:
                    self._tell(mask, repeat, known[(mask, repeat)].popleft())
                else:
                    self.queue.append((mask, repeat))
        self._write_state()

    def _tell(self, mask: Mask, repeat: int, loss: float) -> None:
        self.told.append((mask, repeat, loss))
        self.algo.tell(mask, repeat, loss)

    # Ray's Searcher.suggest is annotated dict | None, yet Searcher.FINISHED (a str) is how a searcher says it is done
    def suggest(self, trial_id: str) -> dict[str, Any] | str | None:  # type: ignore[override]
        self.queue.extend(self.algo.ask())
        if not self.queue:
            return Searcher.FINISHED if self.algo.finished and not self.live else None
        mask, repeat = self.queue.popleft()
        self.live[trial_id] = (mask, repeat)
        return {"mask": dict(zip(self.names, mask)), "repeat": repeat}

    def on_trial_complete(self, trial_id: str, result: dict | None = None, error: bool = False) -> None:
        if trial_id not in self.live:
            return
        mask, repeat = self.live.pop(trial_id)
        loss = math.inf if error or not result or self.metric not in result else as_loss(result[self.metric])
        self._tell(mask, repeat, loss)
        self._write_state()

    def summary(self) -> dict[str, Any]:
        a = self.algo
        return {"finished": a.finished, "mask": dict(zip(self.names, a.mask)), "loss": finite_or_none(a.loss_current),
                "passes": a.pass_index, "trainings": a.trainings, "rule": a.rule, "reuse": a.reuse,
                "repeats": a.repeats, "mask_history": a.history(self.names)}

    def _write_state(self) -> None:
        """Decisions so far, for the run's report and for anyone watching a long search."""
        if self.state_file is not None:
            _write_json(self.state_file, self.summary())

    # --- save/restore (Tune's searcher checkpoint): the told losses, as JSON ------------------------------
    def get_state(self) -> dict[str, Any]:
        return {"names": self.names, "settings": self.settings, "metric": self.metric, "mode": self.mode,
                "state_file": self.state_file,
                "told": [[mask_str(m), r, finite_or_none(x)] for m, r, x in self.told],
                "live": {tid: [mask_str(m), r] for tid, (m, r) in self.live.items()}}

    def set_state(self, state: dict[str, Any]) -> None:
        if (state["metric"], state["mode"]) != (self.metric, self.mode):
            raise ValueError(f"the saved search minimised {state['metric']!r}, this searcher {self.metric!r}")
        self.names, self.settings = list(state["names"]), dict(state["settings"])
        self.state_file = state["state_file"]
        self._rebuild([(_bits(m), int(r), as_loss(x)) for m, r, x in state["told"]])
        # Trials that were running when the state was saved are re-run by Tune under their old ids.
        self.live = {tid: (_bits(m), int(r)) for tid, (m, r) in state["live"].items()}
        self.queue.extend(self.algo.ask())
        for key in self.live.values():
            if key in self.queue:
                self.queue.remove(key)

    def save(self, checkpoint_path: str) -> None:
        _write_json(checkpoint_path, self.get_state())

    def restore(self, checkpoint_path: str) -> None:
        with open(checkpoint_path) as f:
            self.set_state(json.load(f))


@dataclass
class CoordinateDescentPlan(SearchPlan):
    """Coordinate descent stops itself (`num_samples` -1) and decides the mask step by step."""

    search_alg: CoordinateDescentSearcher

    def complete(self, results: int) -> bool:
        return self.search_alg.algo.finished

    def decisions(self) -> list[dict[str, Any]] | None:
        return self.search_alg.summary()["mask_history"]

    def outcome(self) -> tuple[dict[str, int], float | None, list[dict[str, Any]]] | None:
        s = self.search_alg.summary()
        return s["mask"], s["loss"], s["mask_history"]


def plan_coord_descent(names: list[str], s: SearchSettings) -> CoordinateDescentPlan:
    told = [(m, r, loss) for m, r, _, loss in s.done]
    searcher = CoordinateDescentSearcher(names, metric=s.metric, mode="min", rule=s.rule, eps=s.eps, reuse=s.reuse,
                                         repeats=s.repeats, max_passes=s.max_passes, seed=s.seed,
                                         state_file=s.state_file, told=told, order=s.order)
    return CoordinateDescentPlan(searcher, {}, -1)


def _bits(mask: str) -> Mask:
    return tuple(int(c) for c in mask)


def _write_json(path: str, obj: Any) -> None:
    tmp = f"{path}.tmp"
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=1)
    os.replace(tmp, path)


__all__ = ["CoordinateDescent", "CoordinateDescentPlan", "CoordinateDescentSearcher", "Step", "plan_coord_descent"]
