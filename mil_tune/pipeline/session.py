"""A search session: the phases every search shares, in order, as `run` and `compare` call them.

    with open_session(experiment, RunOptions(...)) as s:     # run dir -> prepare -> Ray -> tracking
        plan = s.plan()                                      # the searcher, started from recorded trials
        if s.fit(plan):                                      # the Tuner
            trials = s.trials()                              # collect
            ...                                              # evaluate, report (mil_tune.pipeline.search)

Opening checks everything that can be checked (the experiment, the data, the encoders, the cluster's
resources) before the run directory is created, and closing ends every MLflow run it opened.
"""

from __future__ import annotations

import contextlib
import dataclasses
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from mil_tune.checks import preflight
from mil_tune.config import Experiment
from mil_tune.errors import ConfigError
from mil_tune.locks import exclusive
from mil_tune.masks import Mask
from mil_tune.pipeline import tuner
from mil_tune.pipeline.prepare import Prepared, prepare
from mil_tune.pipeline.records import TrialRecords
from mil_tune.pipeline.rundir import SEARCH_STATE, RunDir, RunOptions, locate_run, lost_trials
from mil_tune.pipeline.tracking import SearchTracking, check_resumable_store, open_tracking
from mil_tune.scores import as_loss, fmt_loss
from searchers import SearchPlan, build_searcher, list_plan


@dataclass
class SearchSession:
    prepared: Prepared
    run: RunDir
    tracking: SearchTracking
    opts: RunOptions
    started: float
    timings: dict[str, float] = dataclasses.field(default_factory=dict)  # seconds per phase, in order
    clock_before: float = 0.0  # the search's wall time in earlier attempts (see `earlier_wall_s`)

    @contextlib.contextmanager
    def phase(self, name: str) -> Iterator[None]:
        """Time a phase of the search (`summary.json`'s `timings`; `bench/default_job.py` tables them)."""
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.timings[f"{name}_s"] = round(self.timings.get(f"{name}_s", 0.0) + time.perf_counter() - t0, 3)

    @property
    def experiment(self) -> Experiment:
        return self.prepared.experiment

    @property
    def names(self) -> list[str]:
        return self.prepared.names

    @property
    def wall_s(self) -> float:
        return self.clock_before + time.time() - self.started

    def say(self, message: str) -> None:
        if not self.opts.quiet:
            print(message, flush=True)

    def progress(self, message: str) -> None:
        """A line of the search's progress: shown unless quiet, and indented under a campaign's own lines."""
        if not self.opts.quiet or self.opts.trial_lines:
            print(("  " if self.opts.quiet else "") + message, flush=True)

    def _done(self) -> list[tuple[Mask, int, str, float]]:
        """The trials a resumed plan replays: a trial that failed (a full disk, a store it could not write, a
        lost node) trains again rather than counting as an infinite loss for ever."""
        return [(tuple(int(c) for c in t["mask"]), t["repeat"], t["variant"], as_loss(t["val_loss"]))
                for t in self.run.trials() if t.get("error") is None]

    def plan(self, trainings: Sequence[tuple[Mask, int, str]] | None = None) -> SearchPlan:
        """The experiment's searcher, or explicit `trainings` (mask, repeat, variant); either way, trials
        already recorded in the run directory are not trained again."""
        if trainings is not None:
            return list_plan(self.names, list(trainings), self._done())
        s = self.experiment.search
        return build_searcher(s.searcher, self.names, seed=self.experiment.seed, rule=s.rule, reuse=s.reuse,
                              repeats=s.repeats, eps=s.eps, max_passes=s.max_passes, num_samples=s.num_samples,
                              fixed_mask=self.prepared.fixed_mask, state_file=self.run.path / SEARCH_STATE,
                              done=self._done(), order=s.order, evidence=s.evidence())

    def fit(self, plan: SearchPlan, callbacks: Sequence[Any] = ()) -> bool:
        """Train the plan's trials; False (and the run marked interrupted) if the search was stopped.
        `callbacks`: more Tune callbacks (your own logging, say) beside the search's own."""
        shown = plan.decisions()  # None: the plan does not decide step by step
        decisions = (lambda: plan.decisions() or []) if shown is not None else None
        recorded = self.run.trials()
        records = TrialRecords(self.run.trials_file, self.names, self.run.attempt,
                               1 + max((t["index"] for t in recorded), default=0), decisions=decisions,
                               show=self.progress, steps_shown=len(shown) if shown is not None else 0,
                               storage=self.experiment.resources.storage,
                               clock_origin=time.time() - self.wall_s)
        mlflow_before = self.tracking.client.write_s
        with self.phase("tune"):
            finished = tuner.fit(self.prepared, self.run, plan, [self.tracking.trial_runs, records, *callbacks])
        self.timings["tune_mlflow_s"] = round(self.tracking.client.write_s - mlflow_before, 3)
        if not finished:
            self.run.mark("interrupted", wall_before_s=self.wall_s)
            self.tracking.status = "KILLED"
            if not self.opts.in_campaign:  # a campaign's command says how to continue it
                from mil_tune.cli import invoked_as

                print(f"mil_tune: search interrupted; continue with: {invoked_as() or 'python -m mil_tune.run'} "
                      f"--resume --output {self.run.path}", file=sys.stderr, flush=True)
        return finished

    def trials(self) -> list[dict[str, Any]]:
        return self.run.trials()

    def finish(self) -> None:
        self.run.mark("finished", wall_before_s=0.0, wall_s=round(self.wall_s, 2))
        self.tracking.status = "FINISHED"


def earlier_wall_s(run: RunDir) -> float:
    """The search's wall time before this attempt: what an interrupted attempt marked, or, after one that
    was killed before it could mark anything, the clock of the last trial it recorded."""
    recorded = [float(t["search_s"]) for t in run.trials() if "search_s" in t]
    return max([float(run.state.get("wall_before_s", 0.0)), *recorded])


def _announce(session: SearchSession) -> None:
    p, exp = session.prepared, session.experiment
    v = exp.validation
    verb = "resuming" if session.run.resume else "output"
    session.say(f"mil_tune: {exp.search.searcher} on {exp.source}: modalities {', '.join(p.names)}; "
                f"{p.dataset.train.num_demos} train / {p.dataset.val.num_demos} val demos; validation loss "
                f"{v.loss}; {verb} {session.run.path}")
    if p.forward_error is not None:
        session.say(f"  forward model on {', '.join(v.state_keys)}: held-out one-step error "
                    f"{fmt_loss(p.forward_error, 3)} of the change variance")


def _say_what_trains_again(run: RunDir) -> None:
    """A resume's lines on stderr: trials the decisions counted that trials.jsonl lacks, and failed trials,
    both of which train again."""
    lost = lost_trials(run.path)
    if lost is not None:
        print(f"mil_tune: warning: {lost}", file=sys.stderr, flush=True)
    failed = [t for t in run.trials() if t.get("error") is not None]
    if failed:
        print(f"mil_tune: {len(failed)} trials that failed before train again (trial {failed[0]['index']}: "
              f"{str(failed[0]['error'])[:120]})", file=sys.stderr, flush=True)


@contextlib.contextmanager
def open_session(exp: Experiment, opts: RunOptions, nested_in: str | None = None) -> Iterator[SearchSession]:
    """Open the phases that precede the Tuner, and close what they opened when the block ends."""
    started = time.time()  # the wall time counts the data (synthesis, forward model) too
    first = locate_run(exp, opts)
    with exclusive(first.path):  # one process per run directory (mil_tune.locks)
        run = locate_run(exp, opts)  # again, now that no other process can start in it
        if run.path != first.path:
            raise ConfigError(f"another search started in {first.path} as this one did; run this one again")
        with _opened(exp, opts, run, started, nested_in) as session:
            yield session


@contextlib.contextmanager
def _opened(exp: Experiment, opts: RunOptions, run: RunDir, started: float,
            nested_in: str | None) -> Iterator[SearchSession]:
    """The phases before the Tuner, in a run directory this process holds."""
    preflight(exp, run.path, opts.cache_dir)
    if run.resume:
        check_resumable_store(exp, run)
    marks = [time.perf_counter()]

    def lap() -> float:  # seconds since the last lap
        marks.append(time.perf_counter())
        return round(marks[-1] - marks[-2], 3)

    joined = 0.0
    if exp.resources.address:  # joining is the address's last check: before the data is synthesized
        tuner.connect_ray(exp.resources, run.path)
        joined = lap()
    prepared = prepare(exp, opts.cache_dir, progress=not opts.quiet)
    digests = {split: prepared.dataset.splits[split].content_digest() for split in ("train", "val")}
    if run.resume:
        run.check_trials(prepared.names)  # before Ray starts and the attempt is counted
        run.check_data(digests)
        _say_what_trains_again(run)
    timings = {"data_s": lap()}
    tuner.connect_ray(prepared.experiment.resources, run.path)  # a local Ray starts only now
    timings["ray_start_s"] = round(joined + lap(), 3)
    run.create(prepared.experiment, opts.cache_dir, digests)
    tracking = open_tracking(prepared, run, opts.cache_dir, nested_in)
    run.mark("running", mlflow=tracking.info)
    timings["mlflow_open_s"] = lap()
    session = SearchSession(prepared, run, tracking, opts, started, timings, earlier_wall_s(run))
    _announce(session)
    try:
        yield session
    except KeyboardInterrupt:
        run.mark("interrupted", wall_before_s=session.wall_s)
        tracking.status = "KILLED"
        raise
    finally:
        tracking.close()


__all__ = ["SearchSession", "open_session"]
