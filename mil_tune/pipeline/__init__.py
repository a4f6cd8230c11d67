"""The search pipeline that `run`, `compare` and every task share:
run dir -> prepare -> Ray -> tracking -> tuner -> collect -> evaluate -> report."""

from mil_tune.pipeline.prepare import Prepared, prepare
from mil_tune.pipeline.rundir import RunDir, RunOptions, locate_run, resume_experiment
from mil_tune.pipeline.search import print_summary, run_search
from mil_tune.pipeline.session import SearchSession, open_session

__all__ = ["Prepared", "RunDir", "RunOptions", "SearchSession", "locate_run", "open_session", "prepare",
           "print_summary", "resume_experiment", "run_search"]
