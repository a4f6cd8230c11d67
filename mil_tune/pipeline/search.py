"""One search, end to end: what `python -m mil_tune.run` calls.

    summary = run_search(load_experiment("configs/toy.yaml"), RunOptions(output="runs/toy"))

Phases: open the session (run dir, data, Ray, MLflow) -> plan the searcher -> fit -> collect the trials
-> decide the mask -> evaluate it in the test environment -> report (summary.json, plots, MLflow).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from mil_tune.errors import MilTuneError
from mil_tune.export import EXPORT_DIR, features_record, write_export
from mil_tune.masks import mask_dict, mask_str
from mil_tune.pipeline.evaluate import test_mask
from mil_tune.pipeline.records import best_by_mean
from mil_tune.pipeline.rundir import RunOptions
from mil_tune.pipeline.session import SearchSession, open_session
from mil_tune.report import counted, plot_mask_history, plot_trial_losses, write_json
from mil_tune.scores import fmt_loss
from searchers import SearchPlan
from searchers.plan import NO_VARIANT
from searchers.registry import COORD_DESCENT, TESTED_DECISIONS, TIE_RULES

if TYPE_CHECKING:
    from mil_tune.config import Experiment

TRIAL_COLUMNS = ("index", "trial_id", "attempt", "mask", "repeat", "variant", "val_loss", "epochs", "error",
                 "started", "ended", "search_s", "checkpoint", "node", "device", "retries", "test", "continuous_mask",
                 "from_store")


@dataclass
class Outcome:
    """The searcher's answer: the mask, its validation loss, and the mask after each outer step."""

    mask: str
    val_loss: float | None
    history: list[dict[str, Any]]


def retried(trials: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The trials less the failed ones that a resume trained again (the same mask, repeat and variant)."""
    later = {(t["mask"], t["repeat"], t["variant"]) for t in trials if t.get("error") is None}
    return [t for t in trials if t.get("error") is None or (t["mask"], t["repeat"], t["variant"]) not in later]


def decide(plan: SearchPlan, trials: list[dict[str, Any]], names: list[str]) -> Outcome:
    own = plan.outcome()
    if own is not None:
        mask, loss, history = own
        return Outcome(mask_str([mask[n] for n in names]), loss, history)
    final, loss, history = best_by_mean([t for t in retried(trials) if t["variant"] == NO_VARIANT])
    if final is None:
        raise MilTuneError("no trial finished")
    return Outcome(final, loss, history)


def build_summary(session: SearchSession, outcome: Outcome, test: dict[str, Any] | None,
                  trials: list[dict[str, Any]]) -> dict[str, Any]:
    exp, names, p = session.experiment, session.names, session.prepared
    mask = tuple(int(c) for c in outcome.mask)
    oracle = p.oracle
    cd = exp.search.searcher == COORD_DESCENT
    return {
        "task": exp.source, "searcher": exp.search.searcher, "seed": exp.seed, "modalities": names,
        "mask": mask_dict(mask, names), "oracle_mask": mask_dict(oracle, names) if oracle else None,
        "found_oracle": (mask == oracle) if oracle else None, "val_loss": outcome.val_loss,
        "validation_loss": exp.validation.loss, "metric": p.task.metric.key if p.task else "offline_action_loss",
        "started_at": session.started, "trials": len(trials),
        "trainings": sum(t["trained"] and not t.get("from_store") for t in trials),
        "from_store": sum(bool(t.get("from_store")) for t in trials),
        "failed_trials": sum(t["error"] is not None for t in trials), "retries": sum(t["retries"] for t in trials),
        "wall_s": round(session.wall_s, 2), "mask_history": outcome.history, "test": test,
        "rule": exp.search.rule if cd else None, "reuse": exp.search.reuse if cd else None,
        "repeats": exp.search.repeats, "decision": decision_settings(exp) if cd else None,
        "evidence": evidence_counts(outcome.history) if cd else None,
        "mlflow": session.tracking.info, "output": str(session.run.path),
        "features": features_record(p.dataset.config.modalities, p.dataset.features),
        "experiment": str(session.run.path / "experiment.yaml"),
        "trial_table": [{k: t.get(k) for k in TRIAL_COLUMNS} for t in trials],
    }


def decision_settings(exp: Experiment) -> dict[str, Any]:
    s = exp.search
    if s.tested:
        return {"decision": s.decision, "min_repeats": s.start_repeats, "max_repeats": s.cap_repeats,
                "confidence": s.confidence, "tie": s.tie}
    return {"decision": "mean", "repeats": s.repeats}


def evidence_counts(history: Sequence[dict[str, Any]]) -> dict[str, int]:
    """How many of the search's decisions were significant (decided), ties, or untested (one seed each)."""
    counts = {"steps": len(history), "decided": 0, "tie": 0, "untested": 0}
    for step in history:
        counts[step.get("evidence", "untested")] += 1
    return counts


def report(session: SearchSession, summary: dict[str, Any]) -> bool:
    """The plots and the export (`mil_tune.export`); the outcome, the plots, the export and the chosen
    policy in MLflow. summary.json follows (`publish`), once the report's own time is known. True if the
    chosen mask has a policy to log as a model."""
    from mil_tune.pipeline.evaluate import policies_of
    from mil_tune.tracking import log_search

    out, names, exp = session.run.path, session.names, session.experiment
    plots = out / "plots"
    plots.mkdir(exist_ok=True)
    made = [plot_mask_history(summary["mask_history"], names, plots / "mask_history.png",
                              f"{exp.search.searcher} on {exp.source} (seed {exp.seed})"),
            plot_trial_losses(summary["trial_table"], plots / "trial_losses.png")]
    exported = write_export(summary, out / EXPORT_DIR)
    t = session.tracking
    ckpts = policies_of(summary["trial_table"], "".join(str(summary["mask"][n]) for n in names))
    if ckpts and not t.flush():  # the model is written directly: only once the server has taken the rest
        _log_model(session, summary, ckpts[0])
    log_search(t.client, t.parent_id, summary, [m for m in made if m is not None])
    for path in exported:
        t.client.log_artifact(t.parent_id, str(path), EXPORT_DIR)
    return bool(ckpts)


def publish(session: SearchSession, summary: dict[str, Any], has_policy: bool) -> None:
    """summary.json, written once with every phase's time and logged as the parent run's file. Writes the
    tracking server could not take are waited for a while (`tracking.wait_for_server_s`); what is still not
    logged then is counted in the summary (`mlflow.unlogged`, `mlflow.unlogged_counts`), which is written
    again, for the console and `mil_tune.sync`; so are the writes the server refused (`mlflow.refused`)."""
    out, t = session.run.path, session.tracking
    write_json(out / "summary.json", summary)
    t.client.log_artifact(t.parent_id, str(out / "summary.json"))
    unlogged = t.flush()
    model_missing = has_policy and "model_id" not in summary["mlflow"]
    if model_missing:
        unlogged.append("the chosen policy's MLflow model")
    if unlogged:
        summary["mlflow"]["unlogged"] = unlogged
        summary["mlflow"]["unlogged_counts"] = {**t.client.pending(), "model": int(model_missing)}
    if t.client.dropped:
        summary["mlflow"]["refused"] = {"count": len(t.client.dropped), "first": t.client.dropped[:5]}
    if unlogged or t.client.dropped:
        write_json(out / "summary.json", summary)


def _log_model(session: SearchSession, summary: dict[str, Any], checkpoint: str) -> None:
    """The chosen policy as an MLflow model (its id into the summary). A failure, such as the server going
    away during the upload, leaves the model unlogged (`mil_tune.sync` logs it) and the search finished."""
    from ray import tune

    from mil_tune.mlflow_model import log_policy_model

    t = session.tracking
    try:
        with tune.Checkpoint(checkpoint).as_directory() as policy_dir:
            summary["mlflow"]["model_id"] = log_policy_model(t.client, t.uri, t.experiment_id, t.parent_id,
                                                             policy_dir)
    except Exception as e:  # tracking must not fail a search whose answer is on disk
        summary["mlflow"]["model_error"] = f"{type(e).__name__}: {str(e)[:300]}"


def refused_line(s: dict[str, Any]) -> str | None:
    """The writes the tracking server refused (not a connection problem: `sync` would send them again to the
    same refusal), in one line; None if it refused none."""
    refused = s["mlflow"].get("refused")
    if not refused:
        return None
    return (f"mlflow: {s['mlflow']['tracking_uri']} refused {counted(refused['count'], 'write')}, not logged (the "
            f"first: {refused['first'][0]}); summary.json has the whole search")


def unlogged_line(s: dict[str, Any]) -> str | None:
    """What the tracking server did not take, in one line with the command that logs it; None if all was."""
    counts = s["mlflow"].get("unlogged_counts")
    if not s["mlflow"].get("unlogged") or not counts:
        return None
    parts = [f"{counts['runs']} runs" + (f" ({counts['new_runs']} never created)" if counts["new_runs"] else ""),
             f"{counts['metrics']} metrics", f"{counts['params']} params", f"{counts['artifacts']} files"]
    parts = [p for p in parts if not p.startswith("0 ")]
    if counts["model"]:
        error = s["mlflow"].get("model_error")
        parts.append("the chosen policy's model" + (f" ({error})" if error else ""))
    return (f"mlflow: {s['mlflow']['tracking_uri']} did not take {', '.join(parts) or 'some writes'}; once it "
            f"answers, log them with: python -m mil_tune.sync {s['output']}")


def run_search(exp: Any, opts: RunOptions, nested_in: str | None = None,
               callbacks: Sequence[Any] = ()) -> dict[str, Any] | None:
    """Run (or resume) one mask search; the summary, or None if it was interrupted (resumable).
    `nested_in`: an MLflow run to nest the search's parent run under; `callbacks`: more Tune callbacks."""
    with open_session(exp, opts, nested_in) as session:
        plan = session.plan()
        if not session.fit(plan, callbacks):
            return None
        trials = session.trials()
        if not any(t["trained"] for t in trials):
            errors = {t["error"] for t in trials if t["error"]}
            raise MilTuneError(f"no trial finished: every mask failed to train ({'; '.join(sorted(errors))[:300]})")
        outcome = decide(plan, trials, session.names)
        if session.prepared.task is not None:
            session.progress(f"  evaluating mask {outcome.mask} closed-loop in the test environment")
        with session.phase("test"):
            test = test_mask(session.prepared, trials, outcome.mask)
        summary = build_summary(session, outcome, test, trials)
        with session.phase("report"):
            has_policy = report(session, summary)
        summary["timings"] = dict(session.timings)
        publish(session, summary, has_policy)
        session.finish()
    if not opts.quiet:
        print_summary(summary)
    elif (line := unlogged_line(summary)) is not None:
        print(f"mil_tune: {line}", file=sys.stderr, flush=True)
    if (line := refused_line(summary)) is not None:
        print(f"mil_tune: {line}", file=sys.stderr, flush=True)
    return summary


def print_summary(s: dict[str, Any]) -> None:
    mask = "  ".join(f"{n}={b}" for n, b in s["mask"].items())
    print(f"\nmask found ({s['searcher']}): {mask}")
    if s["oracle_mask"] is not None:
        print(f"oracle mask: {'  '.join(f'{n}={b}' for n, b in s['oracle_mask'].items())}"
              f"  -> {'found' if s['found_oracle'] else 'not found'}")
    if s.get("evidence"):
        print(decisions_line(s))
    print(loss_line(s))
    t = s["test"]
    repeats = f" x {len(t['per_repeat'])} policies" if t and len(t.get("per_repeat", [])) > 1 else ""
    if t and t.get("from_store"):
        repeats += f" ({t['from_store']} read back from the training store)"
    if t and "offline_action_loss" in t:
        print(f"test action loss (offline): {t['offline_action_loss']:.5g}")
    elif t and s["metric"] != "success_rate":
        print(f"test {s['metric'].replace('_', ' ')}: {t[s['metric']]:.3f} over {t['episodes']} episodes{repeats} "
              f"(success {100 * t['success_rate']:.1f}%)")
    elif t:
        print(f"test success: {100 * t['success_rate']:.1f}% over {t['episodes']} episodes{repeats}")
    line = unlogged_line(s)
    if line is None:
        print(f"summary: {s['output']}/summary.json   mlflow: {s['mlflow']['tracking_uri']}")
    else:
        print(f"summary: {s['output']}/summary.json\n{line}")


def loss_line(s: dict[str, Any]) -> str:
    """The chosen mask's validation loss and the search's cost. The loss is the mean its last step compared,
    which may cover fewer seeds than the mask has policies (the test scores them all), so it says how many."""
    last = s["mask_history"][-1] if s.get("mask_history") else {}
    n = last.get("seeds")  # absent where steps are not tested (one draw per mask)
    over = "" if n is None else f" (mean of its last step's {n} seeds)" if n > 1 else " (its last step's 1 seed)"
    stored = f" ({s['from_store']} from the training store)" if s.get("from_store") else ""
    return (f"validation loss {fmt_loss(s['val_loss'])}{over}; {s['trials']} trials, {s['trainings']} "
            f"trainings{stored}, {s['wall_s']:.1f} s")


def decisions_line(s: dict[str, Any]) -> str:
    e, d = s["evidence"], s["decision"]
    tested = d["decision"] in TESTED_DECISIONS
    if not tested and d["repeats"] == 1:
        return f"decisions: {counted(e['steps'], 'step')}, one training seed per mask (untested, as in Algorithm 1)"
    level = f" at {100 * d['confidence']:.0f}% confidence" if tested else ""
    tie = f"; ties keep {TIE_RULES[d['tie']]}" if e["tie"] and tested else ""
    return f"decisions: {e['decided']} of {e['steps']} significant{level} ({e['tie']} not separated){tie}"


__all__ = ["Outcome", "build_summary", "decide", "decisions_line", "loss_line", "print_summary", "refused_line",
           "report", "run_search", "unlogged_line"]
