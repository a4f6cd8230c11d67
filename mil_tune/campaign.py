"""A campaign: many searches of one experiment (a comparison, a study), in one output directory, nested
under one MLflow parent run. Each search is a run directory of its own; a finished one is read back, an
interrupted one resumed, so rerunning the same command continues where it stopped.

    plan = plan_campaign(experiment, cache)              # checks everything; writes nothing
    with open_campaign("compare", plan, output) as c:    # the directory, Ray, the MLflow parent run
        s = c.reuse_or_run(c.out / "seed0" / "MIL", lambda: run_search(e, c.options(...), c.parent))
        c.finish({"MIL.mean": ...}, [c.out / "comparison.md"])
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import re
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from mil_tune.config import Experiment, TrackingSpec, dump_experiment, explain
from mil_tune.errors import ConfigError, MilTuneError
from mil_tune.fields import is_json
from mil_tune.locks import exclusive
from mil_tune.methods import SEED_RANGES, seed_ranges_text
from mil_tune.pipeline.rundir import CAMPAIGN_STATE, RUN_STATE, RunOptions, other_entries, resume_experiment, some_of
from mil_tune.report import counted, read_json, write_json
from mil_tune.tasks import Metric, Task

OFFLINE = Metric("offline_action_loss", higher_is_better=False, label="offline test action loss", percent=False)


@dataclasses.dataclass
class CampaignPlan:
    """A campaign's resolved experiment, its task (None for your own data), modalities and test metric."""

    experiment: Experiment
    task: Task | None
    names: list[str]
    metric: Metric
    cache: str | None = None

    def check_search(self, kind: str, **changes: Any) -> Experiment:
        """The experiment of one of the campaign's searches, refused in one line before anything is written
        where it does not fit: its search, and a loss of its own against the data (MIL-aug's labelled val
        demos: the task's options, or your own val file, read now)."""
        from mil_tune.pipeline.prepare import data_config, load, resolve

        exp = search_variant(self.experiment, kind, **changes)
        if exp.validation.loss == self.experiment.validation.loss:
            return exp
        cache_dir = RunOptions(cache=self.cache).cache_dir
        try:
            if self.task is not None:
                resolve(exp, data_config(exp, self.task, cache_dir), self.task)
            else:
                load(exp, None, cache_dir, progress=False)
        except MilTuneError as e:  # a ConfigError or a DataError, said as the search's
            raise type(e)(f"{kind}: {e}") from None
        return exp


def plan_campaign(exp: Experiment, cache: str | None = None) -> CampaignPlan:
    """The experiment resolved against its data (the task's oracle, the methods the data can run, as the
    campaign's experiment.yaml records them), its task, modalities and test metric. Your own files are read
    and checked here; a task's data is synthesized by each seed's search."""
    from mil_tune.methods import compare_methods
    from mil_tune.pipeline.prepare import data_config, load, make_task, resolve

    task = make_task(exp)
    cache_dir = RunOptions(cache=cache).cache_dir
    cfg = data_config(exp, task, cache_dir)
    if task is None and "test" not in cfg.splits:
        raise ConfigError("data.test: a comparison or study scores every policy on your test split; the "
                          "experiment names none")
    exp = resolve(exp, cfg, task)
    if task is None:  # your files read and checked now, before Ray starts and the campaign is written
        load(exp, None, cache_dir, progress=False)
    methods = compare_methods(exp, has_env=task is not None)
    exp = dataclasses.replace(exp, compare=dataclasses.replace(exp.compare, methods=methods))
    return CampaignPlan(exp, task, list(cfg.names), task.metric if task is not None else OFFLINE, cache)


@dataclasses.dataclass
class Campaign:
    kind: str
    plan: CampaignPlan
    out: Path
    quiet: bool = False
    parent: str = ""
    client: Any = None
    started: float = dataclasses.field(default_factory=time.time)
    wall_before_s: float = 0.0  # the earlier sittings' seconds (campaign.json), however each ended

    @property
    def wall_s(self) -> float:
        """Seconds this campaign has run, over every sitting."""
        return self.wall_before_s + time.time() - self.started

    @property
    def experiment(self) -> Experiment:
        return self.plan.experiment

    @property
    def names(self) -> list[str]:
        return self.plan.names

    @property
    def metric(self) -> Metric:
        return self.plan.metric

    @property
    def tracking(self) -> TrackingSpec:
        """The experiment's `tracking` section (its server, system metrics, wait), for the campaign and each
        of its searches; by default a SQLite store in the campaign's folder, experiment mil_tune-<kind>-<task>."""
        from mil_tune.tracking import default_tracking_uri

        t = self.experiment.tracking
        return dataclasses.replace(t, uri=t.uri or default_tracking_uri(self.out),
                                   experiment=t.experiment or f"mil_tune-{self.kind}-{self.experiment.source}")

    def options(self, out: Path, resume: bool = False, extend: bool = False) -> RunOptions:
        return RunOptions(output=str(out), cache=self.plan.cache, resume=resume or extend, quiet=True,
                          trial_lines=not self.quiet, in_campaign=True, extend=extend)

    def search_experiment(self, seed: int, **changes: Any) -> Experiment:
        """The campaign's experiment for one search: its seed, this campaign's MLflow store, and changes to
        the search (`searcher`, `rule`, `order`) and the validation loss (`loss`)."""
        exp = search_variant(self.experiment, self.kind, **changes)
        return dataclasses.replace(exp, seed=seed, tracking=self.tracking)

    def say(self, what: str) -> None:
        if not self.quiet:
            print(f"[{time.time() - self.started:7.1f}s] {what}", flush=True)

    def reuse_or_run(self, out: Path, run: Callable[[], dict[str, Any] | None],
                     resume: Callable[[], dict[str, Any] | None] | None = None,
                     extend: Callable[[], dict[str, Any] | None] | None = None,
                     trainings: Sequence[tuple[str, int, str]] = ()) -> dict[str, Any]:
        """A finished run directory is read back, an interrupted one resumed (by `resume` where the run is not
        a search, such as a seed's baselines), a missing one run. A finished one that lacks some of
        `trainings` (mask, repeat, variant), since methods or repeats were added, is given them by `extend`."""
        from mil_tune.pipeline import run_search

        if (out / "summary.json").exists():
            finished = read_json(out / "summary.json", "a search summary")
            lacking = trainings_lacking(finished, trainings)
            if not lacking or extend is None:
                self.say("  finished before: read back")
                return finished
            self.say(f"  finished before, without {counted(lacking, 'training')} now asked for: trains them")
            summary = extend()
        elif (out / "run.json").exists() and (out / "experiment.yaml").exists():
            self.say("  interrupted before: resumed")
            summary = resume() if resume else run_search(resume_experiment(out), self.options(out, resume=True))
        else:
            summary = run()
        if summary is None:
            raise KeyboardInterrupt
        return summary

    def finish(self, metrics: dict[str, Any], artifacts: Sequence[Path]) -> None:
        from mil_tune.tracking import log_flat

        log_flat(self.client, self.parent, metrics)
        for p in [*artifacts, self.out / "experiment.yaml"]:
            self.client.log_artifact(self.parent, str(p))

    def publish(self, stem: str, result: dict[str, Any], markdown: str, metrics: dict[str, Any],
                plots: Sequence[Path] = ()) -> None:
        """<stem>.json and <stem>.md in the campaign's folder and on its MLflow run; the table printed."""
        write_json(self.out / f"{stem}.json", result)
        (self.out / f"{stem}.md").write_text(markdown)
        self.finish(metrics, [self.out / f"{stem}.md", self.out / f"{stem}.json", *plots])
        if not self.quiet:
            print(markdown)
            print(f"written: {self.out / f'{stem}.md'}, {self.out / f'{stem}.json'}")


def trainings_lacking(summary: dict[str, Any], trainings: Sequence[tuple[str, int, str]]) -> int:
    """How many of `trainings` (mask, repeat, variant) a finished run's summary has no trial of."""
    rows = summary.get("trial_table")
    held = {(t.get("mask"), t.get("repeat", 0), t.get("variant")) for t in rows if isinstance(t, dict)} \
        if isinstance(rows, list) else set()
    return sum(key not in held for key in trainings)


def search_variant(exp: Experiment, kind: str, **changes: Any) -> Experiment:
    """`exp` with a campaign's changes to its search (`SearchSpec.for_searcher`) and validation loss (`loss`);
    one that does not fit is one line, and a campaign checks its searches so before Ray starts."""
    search = exp.search.for_searcher(**{k: v for k, v in changes.items() if k != "loss"})
    validation = exp.validation.with_loss(changes.get("loss", exp.validation.loss))
    try:
        return dataclasses.replace(exp, search=search, validation=validation)
    except ValidationError as e:
        raise explain(e, f"{kind}'s search {changes}") from None


def spread(values: Sequence[float | None]) -> dict[str, Any]:
    """Mean, sample std (ddof 1) and the 95 % t-interval of the values there are (None where undefined)."""
    from mil_tune.stats import mean_interval

    v = [float(x) for x in values if x is not None]
    if not v:
        return {"mean": None, "std": None, "ci": None, "n": 0}
    m = mean_interval(v)
    std = m.std if math.isfinite(m.std) else None
    return {"mean": m.mean, "std": std, "ci": [m.low, m.high] if m.n > 1 else None, "n": m.n}


def _a(word: str) -> str:
    """`word` with its article: a compare, an ordering."""
    return f"{'an' if word[:1].lower() in 'aeiou' else 'a'} {word}"


def _campaign_state(out: Path, kind: str) -> dict[str, Any]:
    """The saved state of the campaign in `out`, if any; a comparison from before `CAMPAIGN_STATE` kept it in
    compare.json."""
    for path in (out / CAMPAIGN_STATE, out / f"{kind}.json"):
        state = read_json(path, f"the state of a mil_tune {kind}") if path.exists() else {}
        if state.get("kind", kind) != kind:  # its parent run, tables and searches are another campaign's
            raise ConfigError(f"{out} holds {_a(str(state['kind']))} campaign, not {_a(kind)}; choose another --output")
        if "parent_run_id" in state:
            if not isinstance(state["parent_run_id"], str):
                raise ConfigError(f"{path} names no MLflow run (parent_run_id: {state['parent_run_id']!r})")
            wall = state.get("wall_before_s", 0.0)
            if not is_json(wall, float) or not 0 <= wall < math.inf:
                raise ConfigError(f"{path}: wall_before_s {wall!r} is not a number of seconds")
            return state
    return {}


def check_campaign_dir(out: Path, kind: str) -> None:
    """Before anything starts: `out` is not a single search's directory, and the campaign's state and each
    finished search's summary in it read back (a damaged one is named, and nothing is changed)."""
    if (out / RUN_STATE).exists():
        raise ConfigError(f"{out} holds a single search ({RUN_STATE}), not {_a(kind)}; choose another --output")
    _check_holds_only_campaigns(out)
    for path in sorted(out.glob("*")):  # the tables, plots, state and store a campaign writes are files
        if path.suffix in (".json", ".md", ".yaml", ".db", ".png") and not path.is_file():
            raise ConfigError(f"{path} is not a file (a {kind} writes its {path.name} there); move it away")
        if re.fullmatch(r"seed\d+", path.name) and not path.is_dir():
            raise ConfigError(f"{path} is not a folder (a {kind} keeps the searches of {path.name} there); "
                              "move it away")
    _campaign_state(out, kind)
    for summary in sorted(out.glob("**/summary.json")):
        read_json(summary, "a search summary")


VARIANT_FILE = "variant.yaml"  # a study's variant, beside experiment.yaml: another --with is refused, not read back
# What a campaign writes before its state file, so that a folder it died in before that is still its own
BEFORE_STATE = ("experiment.yaml", VARIANT_FILE, "mlflow.db", "mlflow.db-journal", "mlartifacts")


def _check_holds_only_campaigns(out: Path) -> None:
    """A folder without a campaign's state is new, empty or one a campaign died in before writing it: a
    comparison wrote its seeds among a user's own files, and a study into a comparison's seed folder."""
    if not out.is_dir() or any((out / name).is_file() for name in (CAMPAIGN_STATE, "compare.json")):
        return
    others = other_entries(out, BEFORE_STATE)
    if others:
        raise ConfigError(f"--output {out} is not empty and holds no comparison or study (it holds "
                          f"{some_of(others)}); give a new or empty folder")


def _open_parent(c: Campaign, params: dict[str, Any]) -> None:
    """The campaign's MLflow run, created or (rerun) reopened, through a client that queues what an
    unreachable server cannot take, as a search's does."""
    from mil_tune.tracking import RUN_DIR_TAG, BufferedClient, experiment_id, log_flat, source_tags

    tracking = c.tracking
    assert tracking.uri is not None and tracking.experiment is not None  # a campaign's tracking names both
    c.client = BufferedClient(tracking.uri, templates=RunOptions(cache=c.plan.cache).cache_dir)
    state_path = c.out / CAMPAIGN_STATE
    state = _campaign_state(c.out, c.kind)
    exp_id = experiment_id(c.client, tracking.experiment, None if c.experiment.tracking.uri else c.out / "mlartifacts")
    if "parent_run_id" in state and not _run_exists(c.client, state["parent_run_id"]):
        print(f"mil_tune: {tracking.uri} has no run {state['parent_run_id']}, the parent that {state_path} names "
              f"(another store, or one deleted): the {c.kind} logs to a new parent run", file=sys.stderr, flush=True)
        state = {}
    if "parent_run_id" in state:
        c.parent = state["parent_run_id"]
        c.wall_before_s = float(state.get("wall_before_s", 0.0))
        c.client.update_run(c.parent, status="RUNNING")
    else:
        source = c.experiment.source
        tags = {**source_tags(), RUN_DIR_TAG: str(c.out), "task": source, "kind": c.kind}
        c.parent = c.client.create_run(exp_id, run_name=f"{c.kind}-{source}", tags=tags).info.run_id
        log_flat(c.client, c.parent, params={"task": source, "modalities": ",".join(c.names), **params})
    _save_state(c)


def _save_state(c: Campaign) -> None:
    """campaign.json: the parent run a rerun reopens, and the seconds of the sittings so far."""
    write_json(c.out / CAMPAIGN_STATE, {"parent_run_id": c.parent, "task": c.experiment.source, "kind": c.kind,
                                        "wall_before_s": round(c.wall_s, 1)})


def _run_exists(client: Any, run_id: str) -> bool:
    """False only where the store answers that it has no such run (an unreachable one is not a missing run)."""
    from mlflow.exceptions import MlflowException

    try:
        client.get_run(run_id)
    except MlflowException as e:
        return e.error_code != "RESOURCE_DOES_NOT_EXIST"
    except Exception:  # noqa: BLE001  # unreachable: the client queues the writes that follow
        return True
    return True


def _flat(tree: Any, prefix: str = "") -> dict[str, Any]:
    if not isinstance(tree, dict):
        return {prefix: tree}
    return {k: v for key, sub in tree.items() for k, v in _flat(sub, f"{prefix}{key}.").items()}


# What a rerun may change in a campaign folder: more seeds, methods or searchers extend it. Everything else
# (compare.mask_average too: MaskAverage's finished searches averaged the folder's masks) must match.
EXTENDS = ("compare.seeds.", "compare.first_seed.", "compare.methods.", "compare.searchers.")


def check_same_experiment(exp: Experiment, out: Path, name: str = "experiment.yaml") -> None:
    """A campaign folder reads its finished runs back, so it must hold the same experiment (in `name`; a
    redundant study's variant in its own file): a folder made with another one (a changed rule, loss,
    option, averaged masks, variant) is refused, naming the keys that differ (a folder made under an earlier
    default differs in each key that default set), and so is one of another seed range (one table reports one
    range)."""
    from mil_tune.config import read_yaml, to_plain

    path = out / name
    if not path.exists():
        return
    old, new = _flat(read_yaml(path)), _flat(_yaml_roundtrip(to_plain(exp)))
    what = "experiment" if name == "experiment.yaml" else f"experiment in {name}"
    differ = [key for key in sorted(set(old) | set(new)) if key not in EXTENDS and old.get(key) != new.get(key)]
    if differ:
        shown = "; ".join(f"{key.rstrip('.')}: {old.get(key)!r} there, {new.get(key)!r} now" for key in differ[:4])
        more = f"; and {len(differ) - 4} more" if len(differ) > 4 else ""
        resume = ", or --set the keys as they were there to continue it" if name == "experiment.yaml" else ""
        raise ConfigError(f"{out} holds a campaign of another {what} ({shown}{more}); choose another --output"
                          f"{resume}")
    was, now = seed_range(old.get("compare.first_seed.")), seed_range(exp.compare.first_seed)
    if was is not None and was != now:
        raise ConfigError(f"{out} holds a campaign on {was} seeds; this one is on {now} seeds "
                          f"({seed_ranges_text()}): choose another --output")


def seed_range(seed: Any) -> str | None:
    """The name of the range (SEED_RANGES) a seed lies in; None for no seed."""
    if not is_json(seed, int):
        return None
    return next((name for name, (lo, hi) in SEED_RANGES.items() if lo <= seed < hi), None)


def _yaml_roundtrip(tree: Any) -> Any:
    """`tree` as it reads back from YAML (tuples become lists), so that it compares with a file."""
    import yaml

    return yaml.safe_load(yaml.safe_dump(tree, sort_keys=False))


@contextlib.contextmanager
def open_campaign(kind: str, plan: CampaignPlan, output: str | None = None, quiet: bool = False,
                  params: dict[str, Any] | None = None,
                  variants: Mapping[str, Experiment] | None = None) -> Iterator[Campaign]:
    """The campaign's directory, Ray and MLflow parent run; the parent is closed however the block ends.
    `variants`: more experiments the campaign runs (file name -> experiment), kept and checked as its own."""
    c = Campaign(kind, plan, Path(output or f"runs/{kind}-{plan.experiment.source}").resolve(), quiet)
    with exclusive(c.out), _opened(c, params, dict(variants or {})) as opened:  # one process per directory
        yield opened


@contextlib.contextmanager
def _opened(c: Campaign, params: dict[str, Any] | None, variants: dict[str, Experiment]) -> Iterator[Campaign]:
    """The campaign's directory, Ray and parent run, in a directory this process holds."""
    from mil_tune.checks import check_sqlite_store, preflight
    from mil_tune.pipeline.tuner import connect_ray

    plan = c.plan
    preflight(plan.experiment, c.out, RunOptions(cache=plan.cache).cache_dir)  # each one line, before Ray
    check_campaign_dir(c.out, c.kind)
    check_sqlite_store(c.tracking.uri or "", str(c.out), must_exist=False)  # its own store, where it has one
    experiments = {"experiment.yaml": plan.experiment, **variants}
    for name, exp in experiments.items():
        check_same_experiment(exp, c.out, name)
    connect_ray(plan.experiment.resources, c.out)
    c.out.mkdir(parents=True, exist_ok=True)  # only once the input is known to be good
    for name, exp in experiments.items():
        dump_experiment(exp, c.out / name)
    _open_parent(c, params or {})
    status = "FAILED"
    try:
        yield c
        status = "FINISHED"
    except KeyboardInterrupt:
        status = "KILLED"
        raise
    finally:
        _save_state(c)  # this sitting's seconds, whatever ended it
        _close_parent(c, status)


def _close_parent(c: Campaign, status: str) -> None:
    """End the campaign's run; what the server did not take (it went away) is said on stderr. Each search
    of the campaign has said its own, and `python -m mil_tune.sync DIR` logs a search's directory."""
    from mil_tune.tracking import close_parent

    close_parent(c.client, c.parent, status)
    unlogged = c.client.flush(c.experiment.tracking.wait_for_server_s)
    if unlogged:
        n = c.client.pending()
        print(f"mil_tune: mlflow: {c.tracking.uri} did not take {n['metrics']} metrics, {n['params']} params and "
              f"{n['artifacts']} files of the {c.kind} run {c.parent}", file=sys.stderr, flush=True)


__all__ = ["OFFLINE", "VARIANT_FILE", "Campaign", "CampaignPlan", "open_campaign", "plan_campaign", "search_variant",
           "spread"]
