"""mil_tune: Masked Imitation Learning as a Ray Tune search.

Data flows tasks -> data -> policy -> trainables (inner loop, BC) -> searchers (outer loop, the mask) -> run.
"""

import os

# Tune as every command wants it, set before Ray Tune is first imported (each entry point imports this
# package first): no TensorBoard/CSV loggers, no per-trial stdout fan-in, and the classic output, which
# `verbose=0` silences (the newer engine prints its configuration table whatever the verbosity).
os.environ.setdefault("TUNE_DISABLE_AUTO_CALLBACK_LOGGERS", "1")
os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")
os.environ.setdefault("TUNE_MAX_PENDING_TRIALS_PG", "64")
os.environ.setdefault("RAY_DEDUP_LOGS", "0")
os.environ.setdefault("PYTHONWARNINGS", "ignore::DeprecationWarning")

__version__ = "0.1.0"
