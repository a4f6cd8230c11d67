"""The trials of a search as the driver records them: one JSON line per finished trial, appended as each
ends, with one trial numbering across attempts. A progress line per trial, and per decision of the searcher.

The records are the search's memory: a resumed search starts its searcher from them (a trained mask is
never trained again) and its report reads them, whatever Tune's own files say.
"""

from __future__ import annotations

import errno
import json
import math
import os
import re
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

from ray.tune import Callback

from mil_tune.checks import disk_nearly_full
from mil_tune.errors import disk_full
from mil_tune.report import counted
from mil_tune.scores import as_loss, finite_or_none, fmt_loss
from searchers.plan import NO_VARIANT

ANSI = re.compile(r"\x1b\[[0-9;]*m")


def error_line(text: str | None) -> str | None:
    """The exception line of a Ray error report (not its banner)."""
    if not text:
        return None
    lines = [ANSI.sub("", x).strip() for x in str(text).splitlines()]
    lines = [x for x in lines if x and not x.startswith(("Failure #", "Traceback", "File ", "^"))]
    errors = [x for x in lines if re.match(r"^[\w.]+(Error|Exception|Interrupt)\b", x)]
    return (errors[-1] if errors else lines[-1] if lines else "unknown error")[:500]


def append_line(path: Path, line: str) -> None:
    """Append one line whole, or nothing: a write cut short (a full disk) is cut off again, so the file never
    ends in half a record that a resume would refuse."""
    data = (line + "\n").encode()
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)
    try:
        end = os.lseek(fd, 0, os.SEEK_END)
        try:
            written = 0
            while written < len(data):  # unbuffered: what os.write returns is what is on disk
                written += os.write(fd, data[written:])
        except OSError:
            os.ftruncate(fd, end)
            raise
    finally:
        os.close(fd)


def checkpoint_uri(checkpoint: Any, storage: str | None) -> str:
    """Where a trial's checkpoint lives, as `tune.Checkpoint(uri)` reads it back: a local path, or the
    storage's scheme with the path in its filesystem (s3://bucket/...)."""
    scheme = urlparse(storage).scheme if storage else ""
    return checkpoint.path if scheme in ("", "file") else f"{scheme}://{checkpoint.path}"


def _timings(worker: dict[str, float] | None, started: float) -> dict[str, float] | None:
    """Where a trial's time went: start-up (the driver's start to the trainable's first line), the
    trainable's total, the inner loop (`fit_s`) and the validation loss (`score_s`) inside it."""
    if not worker:
        return None
    return {"startup_s": round(worker["entered"] - started, 3), "total_s": round(worker["total_s"], 3),
            "fit_s": round(worker["fit_s"], 3), "score_s": round(worker["score_s"], 3),
            "exit": round(worker["entered"] + worker["total_s"], 3)}


def _record(trial: Any, index: int, attempt: int, names: Sequence[str], started: float,
            storage: str | None, clock_origin: float) -> dict[str, Any]:
    r = trial.last_result or {}
    mask = trial.config.get("mask", {})
    ckpt = trial.checkpoint
    error = r.get("error")
    return {"index": index, "attempt": attempt, "trial_id": trial.trial_id,
            "mask": "".join(str(int(mask[n])) for n in names), "repeat": int(trial.config.get("repeat", 0)),
            "variant": trial.config.get("variant", NO_VARIANT),
            "val_loss": finite_or_none(r.get("val_loss")) if r.get("done") and not error else None,
            "trained": bool(r.get("done")) and not error, "error": error, "epochs": int(r.get("epoch", -1)) + 1,
            "best_epoch": r.get("best_epoch"), "started": started, "ended": time.time(),
            "search_s": round(time.time() - clock_origin, 2),
            "checkpoint": checkpoint_uri(ckpt, storage) if ckpt is not None and r.get("done") and not error else None,
            "node": r.get("node"), "device": r.get("device"), "retries": int(trial.num_failures),
            "train_samples_per_s": r.get("train_samples_per_s"), "continuous_mask": r.get("continuous_mask"),
            "from_store": bool(r.get("from_store", False)), "timings": _timings(r.get("timings"), started),
            "store_note": r.get("store_note"),
            "history": r.get("history") if r.get("done") else None}  # per-epoch losses: what mil_tune.sync logs


class TrialRecords(Callback):
    """Appends each finished trial to `path` and shows a progress line through `show` (None: no lines);
    `decisions` gives the searcher's outer steps so far (shown as they happen). Each row's `search_s` is the
    search's wall time when the trial ended, over all its attempts: `time.time() - clock_origin` (the
    attempt's start less the attempts before it), so a resumed search's times add up without the pause
    between attempts."""

    def __init__(self, path: Path, names: Sequence[str], attempt: int, first_index: int,
                 decisions: Callable[[], list[dict[str, Any]]] | None = None, show: Callable[[str], None] | None = None,
                 steps_shown: int = 0, storage: str | None = None, clock_origin: float | None = None) -> None:
        self.path, self.names, self.attempt, self.show = Path(path), list(names), attempt, show
        self.storage = storage
        self.clock_origin = time.time() if clock_origin is None else clock_origin
        self.next_index, self.decisions, self.steps_shown = first_index, decisions, steps_shown
        self.index: dict[str, tuple[int, float]] = {}
        self.start = time.time()

    def on_trial_start(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        self._number(trial)

    def _number(self, trial: Any) -> None:
        """The trial's number, the next one, unless it has one: a retried trial keeps its number."""
        if trial.trial_id not in self.index:
            self.index[trial.trial_id] = (self.next_index, time.time())
            self.next_index += 1

    def _finish(self, trial: Any, error: str | None = None) -> None:
        self._number(trial)  # one never seen to start (a head lost mid-trial) gets a number of its own
        index, started = self.index.pop(trial.trial_id)
        row = _record(trial, index, self.attempt, self.names, started, self.storage, self.clock_origin)
        if error is not None:
            row.update(error=error, trained=False, val_loss=None, checkpoint=None)
        append_line(self.path, json.dumps(row))
        if self.show is not None:
            self.show(_line(row, time.time() - self.start))
            self._show_decisions()

    def on_trial_complete(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        self._finish(trial)

    def on_trial_error(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        error = error_line(trial.get_error()) or "the trial failed"
        self._finish(trial, error)
        _stop_if_disk_full(error)

    def on_step_end(self, iteration: int, trials: list, **info: Any) -> None:
        """A run folder's disk that is (nearly) full fails every trial at its end, each after its retries,
        and often the error reports too, so no trial says why: the search stops at the step it fills."""
        low = disk_nearly_full(self.path.parent)
        if low is not None:
            raise OSError(errno.ENOSPC, f"{os.strerror(errno.ENOSPC)}: {low}")

    def on_trial_recover(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        """A trial that failed and is to be retried (its worker died, or its checkpoint could not be
        written); unrecorded, it trains again on resume."""
        _stop_if_disk_full(error_line(trial.get_error()) or "")

    def _show_decisions(self) -> None:
        if self.decisions is None or self.show is None:
            return
        steps = self.decisions()
        for step in steps[self.steps_shown:]:
            self.show(step_line(step))
        self.steps_shown = len(steps)


def _stop_if_disk_full(error: str) -> None:
    """Every later trial, and each retry, would fail the same way: the search stops at the first."""
    full = disk_full(error)
    if full is not None:
        raise OSError(errno.ENOSPC, f"{full}; a trial failed: {error}")


def step_line(step: dict[str, Any]) -> str:
    """One outer step on the console: each mask's mean loss (and seeds), the kept mask, and the evidence."""
    seeds = step.get("seeds", 1)
    tried = ", ".join(f"{t['mask']}={fmt_loss(t['loss'])}" + (f" ({counted(t['seeds'], 'seed')})" if seeds > 1 else "")
                      for t in step["tried"])
    head = f"  step {step['step']} (pass {step['pass']}, bit {'/'.join(step['bits'])})"
    return f"{head}: {tried} -> keep {step['kept']}{evidence_text(step)}"


def evidence_text(step: dict[str, Any]) -> str:
    """': decided over 3 seeds (vs 1011: diff +0.0021, 80% CI [+0.0008, +0.0034], p 0.03)', or ''."""
    c, evidence = step.get("closest"), step.get("evidence", "untested")
    if evidence == "untested" or c is None:
        return ""
    lo, hi = c["ci"]
    ci = f"[{_signed(lo)}, {_signed(hi)}]"
    p = "n/a" if c["p"] is None else f"{c['p']:.2g}"
    diff = "log-ratio" if c.get("scale") == "log" else "diff"
    return (f": {evidence} over {counted(step['seeds'], 'seed')} (vs {c['mask']}: {diff} {_signed(c['diff'])}, "
            f"CI {ci}, p {p})")


def _signed(x: float | None) -> str:
    return "inf" if x is None else f"{x:+.4g}"


def _line(row: dict[str, Any], elapsed: float) -> str:
    head = f"  [{elapsed:6.1f}s] trial {row['index']:3d}  mask {row['mask']} r{row['repeat']}"
    if row["variant"] != NO_VARIANT:
        head += f" {row['variant']}"
    if row["error"]:
        return f"{head}  FAILED (counted as an infinite loss): {row['error']}"
    source = "from the store" if row.get("from_store") else f"{row['epochs']} epochs"
    note = f"; {row['store_note']}" if row.get("store_note") else ""  # a worker's stderr is not the console's
    return f"{head}  val_loss {fmt_loss(row['val_loss'], 5)}  ({source}{note})"


def best_by_mean(trials: Sequence[dict[str, Any]]) -> tuple[str | None, float | None, list[dict[str, Any]]]:
    """For the comparison searchers: after each trial, the mask with the lowest mean loss so far (ties keep
    the one tried first); the last of these is the final mask. A mask with a failed repeat has mean inf."""
    by_mask: dict[str, list[float]] = {}
    history: list[dict[str, Any]] = []
    for i, t in enumerate(trials):
        by_mask.setdefault(t["mask"], []).append(as_loss(t["val_loss"]))
        means = {m: (math.inf if any(math.isinf(x) for x in v) else sum(v) / len(v)) for m, v in by_mask.items()}
        best = min(means, key=lambda m: means[m])
        history.append({"step": i, "pass": 0, "bits": ["all"],
                        "tried": [{"mask": t["mask"], "loss": t["val_loss"]}], "kept": best,
                        "loss": finite_or_none(means[best])})
    if not history:
        return None, None, history
    return history[-1]["kept"], history[-1]["loss"], history


__all__ = ["TrialRecords", "append_line", "best_by_mean", "error_line", "evidence_text", "step_line"]
