"""The run directory: where one search keeps everything, and how a search is continued.

    DIR/experiment.yaml    the resolved experiment (every setting; `--config` it to reproduce the run)
    DIR/run.json           status (running | interrupted | finished), attempt, MLflow ids, wall time
    DIR/trials.jsonl       one line per finished trial, appended as trials end: what a resumed search reuses
    DIR/search_state.json  coordinate descent's decisions so far
    DIR/tune/attempt-N/    Tune's experiment of attempt N (the trials' checkpoints)
    DIR/summary.json, DIR/plots/, DIR/mlflow.db, DIR/mlartifacts/

A finished search is never overwritten: the default directory gets a `-2`, `-3`, ... suffix. Nothing is
written before the experiment, the data and the cluster have been checked (`RunDir.create`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mil_tune.config import Experiment, dump_experiment, load_experiment, read_yaml
from mil_tune.errors import ConfigError
from mil_tune.report import write_json

RUN_STATE = "run.json"
EXPERIMENT_FILE = "experiment.yaml"
TRIALS_FILE = "trials.jsonl"


@dataclass
class RunOptions:
    """How to run an experiment (not what it is): where its files go, and whether to continue one."""

    output: str | None = None  # default runs/<name>-<searcher>-seed<seed>
    cache: str | None = None  # synthesized datasets; default runs/cache
    resume: bool = False
    quiet: bool = False

    @property
    def cache_dir(self) -> Path:
        return Path(self.cache or "runs/cache").resolve()


@dataclass
class RunDir:
    path: Path
    resume: bool
    state: dict[str, Any] = field(default_factory=dict)

    @property
    def attempt(self) -> int:
        return int(self.state.get("attempt", 1))

    @property
    def trials_file(self) -> Path:
        return self.path / TRIALS_FILE

    @property
    def tune_dir(self) -> Path:
        return self.path / "tune"

    def create(self, experiment: Experiment) -> None:
        """Make the directory and record the experiment: the first write of a search."""
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise ConfigError(f"cannot create the output directory {self.path}: {e.strerror}") from None
        if self.resume:
            self.state = {**self.state, "attempt": self.attempt + 1}
        else:
            dump_experiment(experiment, self.path / EXPERIMENT_FILE)
            self.state = {"attempt": 1}
        self.mark("running")

    def mark(self, status: str, **extra: Any) -> None:
        self.state = {**self.state, "status": status, **extra}
        write_json(self.path / RUN_STATE, self.state)

    def trials(self) -> list[dict[str, Any]]:
        """Every finished trial of every attempt, in trial order."""
        if not self.trials_file.exists():
            return []
        rows = [json.loads(line) for line in self.trials_file.read_text().splitlines() if line.strip()]
        return sorted(rows, key=lambda r: r["index"])


def _check_free(path: Path) -> None:
    if path.exists() and not path.is_dir():
        raise ConfigError(f"--output {path} is a file, not a directory")
    if (path / RUN_STATE).exists():
        raise ConfigError(f"{path} already holds a search: pass --resume to continue it, or another --output")


def default_output(exp: Experiment) -> Path:
    return Path("runs").resolve() / f"{exp.source}-{exp.search.searcher}-seed{exp.seed}"


def locate_run(exp: Experiment, opts: RunOptions) -> RunDir:
    """Where this run goes (nothing is written): a fresh directory, or the interrupted search to continue."""
    if opts.resume:
        path = Path(opts.output).resolve() if opts.output else default_output(exp)
        return RunDir(path, True, read_state(path))
    if opts.output:
        path = Path(opts.output).resolve()
        _check_free(path)
        return RunDir(path, False)
    path, k = default_output(exp), 1
    while (path / RUN_STATE).exists():
        k += 1
        path = default_output(exp).with_name(f"{default_output(exp).name}-{k}")
    return RunDir(path, False)


def read_state(path: Path) -> dict[str, Any]:
    """The state of the search to resume in `path`, refusing a finished or foreign one."""
    state_file = path / RUN_STATE
    if not state_file.exists() or not (path / EXPERIMENT_FILE).exists():
        raise ConfigError(f"--resume: {path} holds no search to resume")
    try:
        state = json.loads(state_file.read_text())
    except (OSError, ValueError):
        raise ConfigError(f"--resume: {state_file} is not a mil_tune run state") from None
    if state.get("status") == "finished":
        raise ConfigError(f"the search in {path} already finished; its summary is {path / 'summary.json'}")
    return state


def resume_experiment(path: Path) -> Experiment:
    """The experiment an interrupted search in `path` was started with. A run written before `search.decision`
    existed decided each step on one seed per mask, and resumes that way, not under today's default."""
    read_state(path)
    file = path / EXPERIMENT_FILE
    search = read_yaml(file).get("search")
    legacy = isinstance(search, dict) and "decision" not in search
    return load_experiment(file, [("search.decision", "mean")] if legacy else [])


__all__ = ["EXPERIMENT_FILE", "RUN_STATE", "TRIALS_FILE", "RunDir", "RunOptions", "default_output", "locate_run",
           "read_state", "resume_experiment"]
