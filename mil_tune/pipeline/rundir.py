"""The run directory: where one search keeps everything, and how a search is continued.

    DIR/experiment.yaml    the resolved experiment (every setting; `--config` it to reproduce the run)
    DIR/run.json           status (running | interrupted | finished), attempt, MLflow ids, wall time, cache
    DIR/trials.jsonl       one line per finished trial, appended as trials end: what a resumed search reuses
    DIR/search_state.json  coordinate descent's decisions so far
    DIR/tune/attempt-N/    Tune's experiment of attempt N (the trials' checkpoints)
    DIR/summary.json, DIR/plots/, DIR/mlflow.db, DIR/mlartifacts/

A finished search is never overwritten: the default directory gets a `-2`, `-3`, ... suffix. Nothing is
written before the experiment, the data and the cluster have been checked (`RunDir.create`).
"""

from __future__ import annotations

import json
import re
from collections.abc import Collection, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mil_tune.checks import resolved_path
from mil_tune.config import Experiment, dump_experiment, load_experiment, read_yaml
from mil_tune.errors import ConfigError
from mil_tune.fields import is_json
from mil_tune.locks import holder, in_use
from mil_tune.report import read_json, write_json
from mil_tune.store import file_digest

RUN_STATE = "run.json"
EXPERIMENT_FILE = "experiment.yaml"
TRIALS_FILE = "trials.jsonl"
SEARCH_STATE = "search_state.json"
# What a search keeps in its directory, by kind: one replaced by the other kind stops a resume at once,
# not after Ray has started and run.json has been rewritten.
RUN_FILES = (RUN_STATE, EXPERIMENT_FILE, TRIALS_FILE, SEARCH_STATE, "summary.json", "mlflow.db")
TUNE_DIR = "tune"  # Tune's experiments, one per attempt (tune/attempt-N), where no resources.storage is set
RUN_FOLDERS = (TUNE_DIR, "plots", "export", "mlartifacts")


# What a resume whose MLflow store or server is gone for good can do instead
RETRACK_HINT = "resume into another store or server with --tracking-uri URI (the earlier trials are logged there)"


@dataclass
class RunOptions:
    """How to run an experiment (not what it is): where its files go, and whether to continue one."""

    output: str | None = None  # default runs/<name>-<searcher>-seed<seed>
    cache: str | None = None  # synthesized datasets; default runs/cache
    resume: bool = False
    quiet: bool = False
    trial_lines: bool = False  # quiet, but each trial's, step's and test's line still shown, indented (a campaign's)
    in_campaign: bool = False  # one search of a campaign: its command, not `run --resume`, continues it
    extend: bool = False  # resume a finished run too: a comparison's baselines, given the trainings of added methods
    retrack: bool = False  # resume logging to another MLflow store or server (`--resume --tracking-uri`)

    @property
    def cache_dir(self) -> Path:
        return resolved_path(self.cache or "runs/cache", "--cache")


@dataclass
class RunDir:
    path: Path
    resume: bool
    state: dict[str, Any] = field(default_factory=dict)
    extend: bool = False  # a finished run given more trainings, under the experiment as it now is
    retrack: bool = False  # resumed into another MLflow store: a new parent run there, the experiment rewritten

    @property
    def attempt(self) -> int:
        return int(self.state.get("attempt", 1))

    @property
    def trials_file(self) -> Path:
        return self.path / TRIALS_FILE

    @property
    def tune_dir(self) -> Path:
        return self.path / TUNE_DIR

    def create(self, experiment: Experiment, cache_dir: Path, data_digests: dict[str, str] | None = None) -> None:
        """Make the directory and record the experiment and its data cache (its training store's default home,
        which `--resume` goes on with): the first write of a search."""
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise ConfigError(f"cannot create the output directory {self.path}: {e.strerror}") from None
        if self.resume:
            self.state = {**self.state, "attempt": self.attempt + 1}
            if self.extend or self.retrack:  # its trainings so far are the same under it
                dump_experiment(experiment, self.path / EXPERIMENT_FILE)
                self.state["experiment_sha256"] = file_digest(self.path / EXPERIMENT_FILE, 64)
        else:
            dump_experiment(experiment, self.path / EXPERIMENT_FILE)
            self.state = {"attempt": 1, "cache": str(cache_dir),
                          "experiment_sha256": file_digest(self.path / EXPERIMENT_FILE, 64),
                          **({"data_digests": data_digests} if data_digests else {})}
        self.mark("running")

    def mark(self, status: str, **extra: Any) -> None:
        self.state = {**self.state, "status": status, **extra}
        write_json(self.path / RUN_STATE, self.state)

    def trials(self) -> list[dict[str, Any]]:
        """Every finished trial of every attempt, in trial order."""
        return read_trials(self.trials_file)

    def check_data(self, digests: dict[str, str]) -> None:
        """The splits are the ones the search began on (by content): a resume on another cache, or one whose
        files were replaced, would train the rest of the search on other data. Runs from before run.json
        recorded them skip the check."""
        recorded = self.state.get("data_digests")
        if not self.resume or not isinstance(recorded, dict):
            return
        for split, digest in digests.items():
            if recorded.get(split, digest) != digest:
                raise ConfigError(f"--resume: the {split} split is not the data the search in {self.path} began "
                                  f"on (content {digest}, recorded {recorded[split]}): resume with the --cache it "
                                  "started with, or start a new search")

    def check_trials(self, names: list[str]) -> None:
        """The recorded trials are of these modalities: an experiment.yaml swapped for another one's would
        otherwise append its masks to this search's."""
        for t in self.trials():
            if len(t["mask"]) != len(names):
                raise ConfigError(f"{self.trials_file}: trial {t['index']} has the {len(t['mask'])}-bit mask "
                                  f"{t['mask']}, but the experiment has {len(names)} modalities "
                                  f"({', '.join(names)}): the directory holds another experiment's search")


TRIAL_FIELDS = {"index": int, "mask": str, "repeat": int, "variant": str}


def local_checkpoint(checkpoint: Any, run_dir: Path) -> Any:
    """A trial's checkpoint as recorded, or the same checkpoint under `run_dir` where the folder was moved or
    copied since (the record names another folder's tune/attempt-N/...). Remote ones stay as they are."""
    if not isinstance(checkpoint, str) or "://" in checkpoint or Path(checkpoint).is_relative_to(run_dir):
        return checkpoint
    parts = Path(checkpoint).parts
    if TUNE_DIR not in parts:
        return checkpoint
    here = run_dir.joinpath(*parts[len(parts) - 1 - parts[::-1].index(TUNE_DIR):])
    return str(here) if here.exists() else checkpoint


def read_trials(path: Path) -> list[dict[str, Any]]:
    """The trials recorded in `path` (trials.jsonl), in trial order; a ConfigError naming the first line that
    is not one (truncated, not JSON, a field missing), before anything is started or written."""
    try:
        lines = path.read_text().splitlines() if path.exists() else []
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path} cannot be read as text ({' '.join(str(e).split())[:120]})") from None
    rows: list[dict[str, Any]] = []
    line_of: dict[int, int] = {}  # trial index -> the line that recorded it
    for n, line in enumerate(lines, 1):
        if line.strip():
            row = _trial_row(path, n, line)
            if row["index"] in line_of:  # each trial gets the next index: a repeat is a hand's or a copy's
                raise ConfigError(f"{path}, line {n}: trial {row['index']} is recorded a second time (line "
                                  f"{line_of[row['index']]}); delete one of the two")
            line_of[row["index"]] = n
            rows.append({**row, "checkpoint": local_checkpoint(row.get("checkpoint"), path.parent)})
    return sorted(rows, key=lambda r: r["index"])


def _trial_row(path: Path, n: int, line: str) -> dict[str, Any]:
    fix = "each line is one finished trial: delete this one to train that trial again"
    try:
        row = json.loads(line)
    except (ValueError, RecursionError):
        raise ConfigError(f"{path}, line {n}: not JSON (truncated?); {fix}") from None
    if not isinstance(row, dict):
        raise ConfigError(f"{path}, line {n}: not a trial record; {fix}")
    for key, kind in TRIAL_FIELDS.items():
        if not is_json(row.get(key), kind):
            raise ConfigError(f"{path}, line {n}: no {kind.__name__} {key!r}; {fix}")
    if not row["mask"] or set(row["mask"]) - {"0", "1"} or "val_loss" not in row:
        raise ConfigError(f"{path}, line {n}: not a trial record (mask {row['mask']!r}); {fix}")
    loss = row["val_loss"]
    if loss is not None and not is_json(loss, float):
        raise ConfigError(f"{path}, line {n}: val_loss {str(loss)[:40]!r} is not a number; {fix}")
    return row


# A comparison's or a study's folder (mil_tune.campaign): its MLflow parent run, kept apart from the tables
# (<stem>.json) it publishes
CAMPAIGN_STATE = "campaign.json"


def campaign_label(run_dir: Path) -> str | None:
    """The name of a campaign's search (<campaign>/seed<N>/<label>: MIL, MIL-paper, baselines, order2), which
    tells its MLflow run from the seed's other searches; None for a search of its own."""
    return run_dir.name if (run_dir.parent.parent / CAMPAIGN_STATE).is_file() else None


def _check_free(path: Path) -> None:
    """A new search's --output: a new or empty folder (or one a search died in before its run.json)."""
    if path.exists() and not path.is_dir():
        raise ConfigError(f"--output {path} is a file, not a directory")
    if (path / RUN_STATE).exists():
        pid = holder(path)
        if pid is not None:  # --resume would be refused too: say what is the matter now
            raise in_use(path, "--output", pid)
        raise ConfigError(f"{path} already holds a search: pass --resume to continue it, or another --output")
    if (path / CAMPAIGN_STATE).exists():
        raise ConfigError(f"{path} holds a comparison or a study ({CAMPAIGN_STATE}); choose another --output")
    others = other_entries(path, (EXPERIMENT_FILE,))
    if others:  # a search writes experiment.yaml, plots/, export/ ...: a user's own files would be overwritten
        raise ConfigError(f"--output {path} is not empty (it holds {some_of(others)}); give a new or empty folder")


def other_entries(path: Path, expected: Collection[str]) -> list[str]:
    """The names in folder `path` (none where it is no folder) but `expected` and hidden ones, sorted."""
    return sorted(p.name for p in path.iterdir() if p.name not in expected and not p.name.startswith(".")) \
        if path.is_dir() else []


def some_of(names: Sequence[str], shown: int = 3) -> str:
    """The first `shown` of `names`, and "..." where there are more: what a folder holds, for a message."""
    return ", ".join(names[:shown]) + (", ..." if len(names) > shown else "")


def check_layout(path: Path) -> None:
    """Each of a search's files and folders in `path` that exists is of its kind (RUN_FILES, RUN_FOLDERS)."""
    for name in RUN_FILES:
        if (path / name).exists() and not (path / name).is_file():
            raise ConfigError(f"--resume: {path / name} is not a file (a search keeps its {name} there)")
    for name in RUN_FOLDERS:
        if (path / name).exists() and not (path / name).is_dir():
            raise ConfigError(f"--resume: {path / name} is not a folder (a search keeps its {name}/ there)")


def default_output(exp: Experiment) -> Path:
    return Path("runs").resolve() / f"{exp.source}-{exp.search.searcher}-seed{exp.seed}"


def locate_run(exp: Experiment, opts: RunOptions) -> RunDir:
    """Where this run goes (nothing is written): a fresh directory, or the interrupted search to continue."""
    if opts.resume:
        path = resolved_path(opts.output, "--output") if opts.output else default_output(exp)
        return RunDir(path, True, read_state(path, finished_ok=opts.extend), extend=opts.extend, retrack=opts.retrack)
    if opts.output:
        path = resolved_path(opts.output, "--output")
        _check_free(path)
        return RunDir(path, False)
    path, k = default_output(exp), 1
    while (path / RUN_STATE).exists():
        k += 1
        path = default_output(exp).with_name(f"{default_output(exp).name}-{k}")
    return RunDir(path, False)


def read_state(path: Path, finished_ok: bool = False) -> dict[str, Any]:
    """The state of the search to resume in `path`, refusing a foreign one, and a finished one unless
    `finished_ok`."""
    state_file = path / RUN_STATE
    if not state_file.exists() or not (path / EXPERIMENT_FILE).exists():
        raise ConfigError(f"--resume: {path} holds no search to resume")
    check_layout(path)
    state = read_json(state_file, "a mil_tune search")
    if state.get("status") == "finished" and not finished_ok:
        raise ConfigError(f"the search in {path} already finished; its summary is {path / 'summary.json'}")
    attempt, ids = state.get("attempt", 1), state.get("mlflow", {})
    if not is_json(attempt, int) or attempt < 1:
        raise ConfigError(f"--resume: {state_file} records no attempt number (attempt: {attempt!r})")
    later = max((int(m[1]) for p in (path / TUNE_DIR).glob("attempt-*")
                 if (m := re.fullmatch(r"attempt-([0-9]+)", p.name))), default=0)
    if later > attempt:  # the next attempt would open an earlier attempt's Tune experiment as its own
        raise ConfigError(f"--resume: {state_file} records attempt {attempt}, but {path / 'tune'} holds attempt "
                          f"{later}: run.json was replaced or edited")
    if not isinstance(state.get("cache", ""), str):
        raise ConfigError(f"--resume: {state_file} records no cache folder (cache: {str(state['cache'])[:60]})")
    if not isinstance(ids, dict) or not all(isinstance(v, str) for v in ids.values()):
        raise ConfigError(f"--resume: {state_file} records no MLflow ids (mlflow: {str(ids)[:60]})")
    recorded = state.get("experiment_sha256")  # None: a search from before run.json kept it
    if recorded is not None and recorded != file_digest(path / EXPERIMENT_FILE, 64):
        raise ConfigError(f"--resume: {path / EXPERIMENT_FILE} was changed after the search began, and its trials "
                          "were trained under the first one: restore it, or start a new search in another --output")
    read_trials(path / TRIALS_FILE)
    return state


def lost_trials(path: Path) -> str | None:
    """What a resume would train again because trials.jsonl lacks trials that the decisions of
    search_state.json were made from (an emptied or older trials.jsonl), said as a line; None where it has
    them all. The search replays what trials.jsonl holds, so the rest train again (or come from the store)."""
    try:
        counted = json.loads((path / SEARCH_STATE).read_text()).get("trainings")
    except (OSError, UnicodeDecodeError, ValueError, AttributeError):
        return None  # no decisions recorded to compare with (another searcher, or never written)
    held = len(read_trials(path / TRIALS_FILE))
    if not is_json(counted, int) or counted <= held:
        return None
    return (f"{path / TRIALS_FILE} holds {held} trials, but {SEARCH_STATE} counts {counted} trainings: the "
            f"search replays the {held} and trains the rest again (from the training store where it has them)")


def resume_experiment(path: Path, changes: Sequence[tuple[str, Any]] = ()) -> Experiment:
    """The experiment an interrupted search in `path` was started with, with `changes` (a resume's flags). A
    run written before `search.decision` existed decided each step on one seed per mask, and resumes that
    way, not under today's default."""
    read_state(path)
    file = path / EXPERIMENT_FILE
    search = read_yaml(file).get("search")
    legacy = isinstance(search, dict) and "decision" not in search
    return load_experiment(file, [*([("search.decision", "mean")] if legacy else []), *changes])


__all__ = ["CAMPAIGN_STATE", "EXPERIMENT_FILE", "RETRACK_HINT", "RUN_FILES", "RUN_FOLDERS", "RUN_STATE",
           "SEARCH_STATE", "TRIALS_FILE", "RunDir", "RunOptions", "campaign_label", "check_layout", "default_output",
           "locate_run", "lost_trials", "other_entries", "read_state", "read_trials", "resume_experiment", "some_of"]
