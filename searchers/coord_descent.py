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
- ``evidence``: how a step decides (`Evidence`). The paper trains each mask once and keeps the lower
  loss; a mask's loss varies over training seeds as much as the gaps between masks do, so mil_tune's
  default decisions are *sequential*: the candidates train on shared seeds (seed r is the same for every mask, so
  the comparison is paired), and while the best mean is not separated from a rival by a paired
  t-interval, the masks still in contention train one more seed, up to a cap; at the cap it is a tie,
  which keeps the contender with the lowest mean loss (or, by ``Evidence.tie``, the one reading fewer
  modalities, or the current mask). Each step records its seeds, the paired
  difference to every rival, the interval, p, and whether it was decided. With ``pooled`` evidence the
  test is on log losses and its variance pools every earlier comparison of the search, so a step whose
  masks differ by far more than the pooled noise is decided on one seed each (mil_tune's default).

The decision logic (`CoordinateDescent`) knows nothing of Ray; `CoordinateDescentSearcher` feeds it
Tune's trials. The searcher's whole state is the list of losses it was told, in order: replaying them
through a fresh `CoordinateDescent` (same settings, same seed) rebuilds every decision. That list is what
`save` writes (as JSON, nothing executable) and what a resumed search starts from.
"""

from __future__ import annotations

import dataclasses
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
from mil_tune.report import write_json
from mil_tune.scores import as_loss, finite_or_none
from mil_tune.stats import NoisePool, PairedDifference, paired_difference, pooled_difference
from searchers.plan import Evidence, SearchPlan, SearchSettings
from searchers.registry import RULES


@dataclass
class Step:
    """One outer step: the bits considered, the masks tried (with their losses per training seed), the mask
    kept, and the evidence: how many seeds the decision used and whether it was significant."""

    index: int
    pass_index: int
    bits: list[int]
    candidates: list[Mask]
    seed_losses: dict[Mask, list[float]] = field(default_factory=dict)
    kept: Mask | None = None
    loss: float | None = None
    evidence: str = "untested"  # decided | tie | untested (one seed each: nothing to test)
    versus: dict[Mask, PairedDifference] = field(default_factory=dict)  # each other candidate - kept

    @property
    def losses(self) -> dict[Mask, float]:
        return {m: _mean(v) for m, v in self.seed_losses.items()}

    def to_dict(self, names: Sequence[str]) -> dict[str, Any]:
        tried = []
        for m in self.candidates:
            row: dict[str, Any] = {"mask": mask_str(m), "loss": finite_or_none(self.losses.get(m, math.inf)),
                                   "seeds": len(self.seed_losses.get(m, []))}
            if m in self.versus:
                row["vs_kept"] = self.versus[m].to_dict()
            tried.append(row)
        return {"step": self.index, "pass": self.pass_index, "bits": [names[j] for j in self.bits], "tried": tried,
                "kept": mask_str(self.kept) if self.kept is not None else None, "loss": finite_or_none(self.loss),
                "evidence": self.evidence, "seeds": max((len(v) for v in self.seed_losses.values()), default=0),
                "closest": _closest(self)}


class CoordinateDescent:
    """The outer loop, as an ask/tell state machine over masks.

    >>> cd = CoordinateDescent(num_bits=3, evidence=Evidence(sequential=True, min_repeats=2, max_repeats=5))
    >>> while not cd.finished:
    ...     for mask, repeat in cd.ask():
    ...         cd.tell(mask, repeat, validation_loss(mask, repeat))
    >>> cd.mask
    """

    def __init__(self, num_bits: int, rule: str = "cyclic", eps: float = 1e-6, reuse: bool = True,
                 repeats: int = 1, max_passes: int = 5, seed: int = 0, order: Sequence[int] | None = None,
                 evidence: Evidence | None = None) -> None:
        if rule not in RULES:
            raise ValueError(f"unknown rule {rule!r}; choose one of {', '.join(RULES)}")
        if num_bits < 1 or repeats < 1 or max_passes < 1:
            raise ValueError("num_bits, repeats and max_passes must be positive")
        if order is not None and sorted(order) != list(range(num_bits)):
            raise ValueError(f"order {list(order)} is not a permutation of the {num_bits} bits")
        self.fixed_order = None if order is None else [int(j) for j in order]  # cyclic: the bits' visiting order
        self.num_bits, self.rule, self.eps, self.reuse = num_bits, rule, eps, reuse
        self.evidence = evidence or Evidence(min_repeats=repeats, max_repeats=repeats)
        self.repeats, self.max_passes = self.evidence.min_repeats, max_passes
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
        self.contenders: list[Mask] = []
        self.seeds = self.repeats
        self.pool = NoisePool()  # pooled evidence: the paired log-loss noise of the steps decided so far
        self._queue: list[tuple[Mask, int]] = []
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
        self.contenders, self.seeds = list(candidates), self.evidence.min_repeats
        self._request()

    def _request(self) -> None:
        """Queue what the contenders lack at the current number of seeds; weigh the step when nothing is."""
        step = self.steps[-1]
        while True:
            self.pending = set()
            for m in self.contenders:
                for r in range(self.seeds):
                    if (m, r) in self.step_results:
                        continue
                    if self.reuse and (m, r) in self.cache:
                        self.step_results[(m, r)] = self.cache[(m, r)]
                    else:
                        self.pending.add((m, r))
            if self.pending:
                self._queue = sorted(self.pending, key=lambda mr: (step.candidates.index(mr[0]), mr[1]))
                return
            if self._weigh():
                return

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
            self._request()

    # --- the evidence -------------------------------------------------------------------------------
    def _weigh(self) -> bool:
        """Drop the rivals separated as worse than the best mean; decide (True) or ask for one more seed."""
        step, ev = self.steps[-1], self.evidence
        step.seed_losses = {m: [self.step_results[(m, r)] for r in range(self.seeds)
                                if (m, r) in self.step_results] for m in step.candidates}
        best = min(self.contenders, key=lambda m: (_mean(step.seed_losses[m]), step.candidates.index(m)))
        if ev.sequential:
            pool = self._step_pool(step, best)
            versus = {m: self._difference(step.seed_losses[m], step.seed_losses[best], pool)
                      for m in self.contenders if m != best}
            self.contenders = [best] + [m for m, d in versus.items() if not (d.separated and d.mean > 0)]
            if len(self.contenders) > 1 and self.seeds < ev.max_repeats:
                self.seeds += 1
                return False
        self._decide(best)
        return True

    def _step_pool(self, step: Step, ref: Mask) -> NoisePool:
        """The earlier steps' pooled noise and this step's own: every candidate against `ref`, on shared seeds."""
        pool = self.pool
        if self.evidence.pooled:
            for m, v in step.seed_losses.items():
                n = min(len(v), len(step.seed_losses[ref]))
                if m != ref and n >= 2:
                    pool = pool.add(v[:n], step.seed_losses[ref][:n])
        return pool

    def _difference(self, a: Sequence[float], b: Sequence[float], pool: NoisePool) -> PairedDifference:
        if self.evidence.pooled:
            return pooled_difference(a, b, pool, self.evidence.confidence)
        return paired_difference(a, b, self.evidence.confidence)

    def _tie_break(self, best: Mask) -> Mask:
        """The contender a tie keeps, by `Evidence.tie`, for either rule (cyclic's two candidates are psi0,
        the one reading fewer modalities, and psi1; the current mask is one of them)."""
        if self.evidence.tie == "lowest":
            return best
        if self.evidence.tie == "fewer":
            fewest = min(sum(m) for m in self.contenders)
            pool = [m for m in self.contenders if sum(m) == fewest]
        else:
            pool = list(self.contenders)
        return self.mask if self.mask in pool else min(pool, key=lambda m: self.steps[-1].losses[m])

    def _decide(self, best: Mask) -> None:
        step, ev = self.steps[-1], self.evidence
        tied = ev.sequential and len(self.contenders) > 1
        if tied:
            kept = self._tie_break(best)
        elif self.rule == "gauss_southwell":  # move only for an improvement of more than eps
            kept = best if step.losses[best] < step.losses[self.mask] - self.eps else self.mask
        else:  # Algorithm 1, lines 19-25: keep Psi^0 only if it is strictly better.
            psi0, psi1 = step.candidates
            kept = psi0 if step.losses[psi0] < step.losses[psi1] else psi1
        self._record(step, kept, tied)
        if self.rule == "gauss_southwell":
            self._after_gauss_southwell(kept)
        else:
            self._after_cyclic(kept)

    def _record(self, step: Step, kept: Mask, tied: bool) -> None:
        step.kept, step.loss = kept, step.losses[kept]
        ref = step.seed_losses[kept]
        pool = self._step_pool(step, kept)
        for m, v in step.seed_losses.items():
            n = min(len(v), len(ref))  # a rival that dropped out early is compared on the seeds it trained
            if m != kept and n >= (1 if pool.df else 2):
                step.versus[m] = self._difference(v[:n], ref[:n], pool)
        self.pool = pool
        if tied:
            step.evidence = "tie"
        elif not step.versus:
            step.evidence = "untested"
        else:
            step.evidence = "decided" if all(d.separated for d in step.versus.values()) else "tie"

    def _after_gauss_southwell(self, kept: Mask) -> None:
        moved = kept != self.mask
        self.mask, self.loss_current = kept, self.steps[-1].losses[kept]
        if not moved or len(self.steps) >= self.max_passes * self.num_bits:
            self.finished = True
            return
        self.pass_index += 1
        self._start_step()

    def _after_cyclic(self, kept: Mask) -> None:
        step = self.steps[-1]
        self.mask, self.loss_current = kept, step.losses[kept]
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


def _mean(values: Sequence[float]) -> float:
    return math.inf if not values or any(math.isinf(v) for v in values) else float(np.mean(values))


def _closest(step: Step) -> dict[str, Any] | None:
    """The rival whose difference from the kept mask is least certain (the largest p): the comparison that
    the decision's evidence rests on."""
    if not step.versus:
        return None
    mask, d = max(step.versus.items(), key=lambda kv: (kv[1].p, -abs(kv[1].mean) if math.isfinite(kv[1].mean)
                                                       else 0.0))
    return {"mask": mask_str(mask), **d.to_dict()}


class CoordinateDescentSearcher(Searcher):
    """Coordinate descent over the mask (Algorithm 1), as a Tune searcher.

    Each suggested config is ``{"mask": {modality: 0|1}, "repeat": r}``; the two masks of a comparison
    (or all flips, under Gauss-Southwell) are suggested together, so run with
    ``TuneConfig(max_concurrent_trials=k)``. Failed trials count as an infinite loss. `told` replays losses
    already known (a resumed search): masks whose loss is known are not trained again, and where one is
    missing (a failed trial, which a resume trains again) the losses after it answer once it is told.

    >>> searcher = CoordinateDescentSearcher(["proprio", "goal", "goal_copy"], metric="val_loss", mode="min")
    >>> tuner = tune.Tuner(trainable, tune_config=tune.TuneConfig(search_alg=searcher,
    ...                    max_concurrent_trials=2, num_samples=-1))
    """

    def __init__(self, modalities: Sequence[str], metric: str = "val_loss", mode: str = "min",
                 rule: str = "cyclic", eps: float = 1e-6, reuse: bool = True, repeats: int = 1,
                 max_passes: int = 5, seed: int = 0, state_file: str | os.PathLike | None = None,
                 told: Iterable[tuple[Mask, int, float]] = (), order: Sequence[str] | None = None,
                 evidence: Evidence | None = None) -> None:
        if mode != "min":
            raise ValueError("coordinate descent minimises a validation loss: mode must be 'min'")
        super().__init__(metric=metric, mode=mode)
        self.names = list(modalities)
        self.settings: dict[str, Any] = {
            "rule": rule, "eps": eps, "reuse": reuse, "repeats": repeats, "max_passes": max_passes, "seed": seed,
            "order": None if order is None else [self.names.index(n) for n in order],
            "evidence": None if evidence is None else dataclasses.asdict(evidence)}
        self.state_file = str(Path(state_file).resolve()) if state_file else None
        self.live: dict[str, tuple[Mask, int]] = {}
        self._rebuild(list(told))

    def _rebuild(self, told: list[tuple[Mask, int, float]]) -> None:
        """A fresh algorithm with `told` replayed: every decision they allow is made again, in order."""
        settings = dict(self.settings)
        evidence = settings.pop("evidence", None)  # absent from a state saved before evidence was recorded
        self.algo = CoordinateDescent(len(self.names), **settings,
                                      evidence=None if evidence is None else Evidence(**evidence))
        self.told: list[tuple[Mask, int, float]] = []
        self.queue: deque[tuple[Mask, int]] = deque()
        # Told losses the algorithm has not asked for yet: where a trial before them is missing (one that
        # failed trains again on resume), they answer its asks once it gets there, rather than training again.
        self.known: dict[tuple[Mask, int], deque[float]] = defaultdict(deque)
        for mask, repeat, loss in told:
            self.known[(tuple(mask), int(repeat))].append(as_loss(loss))
        self._ask()
        self._write_state()

    def _unasked(self) -> list[tuple[Mask, int, float]]:
        """The known losses the algorithm has not asked for yet: state too, so a restore keeps them."""
        return [(m, r, x) for (m, r), xs in self.known.items() for x in xs]

    def _ask(self) -> None:
        """What the algorithm asks for: answered from the known losses where it was told before, else queued."""
        while batch := self.algo.ask():
            for mask, repeat in batch:
                if self.known[(mask, repeat)]:
                    self._tell(mask, repeat, self.known[(mask, repeat)].popleft())
                else:
                    self.queue.append((mask, repeat))

    def _tell(self, mask: Mask, repeat: int, loss: float) -> None:
        self.told.append((mask, repeat, loss))
        self.algo.tell(mask, repeat, loss)

    # Ray's Searcher.suggest is annotated dict | None, yet Searcher.FINISHED (a str) is how a searcher says it is done
    def suggest(self, trial_id: str) -> dict[str, Any] | str | None:  # type: ignore[override]
        self._ask()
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
                "repeats": a.repeats, "evidence": dataclasses.asdict(a.evidence), "mask_history": a.history(self.names)}

    def _write_state(self) -> None:
        """Decisions so far, for the run's report and for anyone watching a long search."""
        if self.state_file is not None:
            write_json(Path(self.state_file), self.summary())

    # --- save/restore (Tune's searcher checkpoint): the told losses, as JSON ------------------------------
    def get_state(self) -> dict[str, Any]:
        return {"names": self.names, "settings": self.settings, "metric": self.metric, "mode": self.mode,
                "state_file": self.state_file,
                "told": [[mask_str(m), r, finite_or_none(x)] for m, r, x in [*self.told, *self._unasked()]],
                "live": {tid: [mask_str(m), r] for tid, (m, r) in self.live.items()}}

    def set_state(self, state: dict[str, Any]) -> None:
        if (state["metric"], state["mode"]) != (self.metric, self.mode):
            raise ValueError(f"the saved search minimised {state['metric']!r}, this searcher {self.metric!r}")
        self.names, self.settings = list(state["names"]), dict(state["settings"])
        self.state_file = state["state_file"]
        self._rebuild([(_bits(m), int(r), as_loss(x)) for m, r, x in state["told"]])
        # Trials that were running when the state was saved are re-run by Tune under their old ids.
        self.live = {tid: (_bits(m), int(r)) for tid, (m, r) in state["live"].items()}
        self._ask()
        for key in self.live.values():
            if key in self.queue:
                self.queue.remove(key)

    def save(self, checkpoint_path: str) -> None:
        write_json(Path(checkpoint_path), self.get_state())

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
                                         state_file=s.state_file, told=told, order=s.order, evidence=s.evidence)
    return CoordinateDescentPlan(searcher, {}, -1)


def _bits(mask: str) -> Mask:
    return tuple(int(c) for c in mask)


__all__ = ["CoordinateDescent", "CoordinateDescentPlan", "CoordinateDescentSearcher", "Evidence", "Step",
           "plan_coord_descent"]
