"""One search, end to end: what `python -m mil_tune.run` calls.

    summary = run_search(load_experiment("configs/toy.yaml"), RunOptions(output="runs/toy"))

Phases: open the session (run dir, data, Ray, MLflow) -> plan the searcher -> fit -> collect the trials
-> decide the mask -> evaluate it in the test environment -> report (summary.json, plots, MLflow).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from mil_tune.errors import MilTuneError
from mil_tune.masks import mask_dict, mask_str
from mil_tune.pipeline.evaluate import test_mask
from mil_tune.pipeline.records import best_by_mean
from mil_tune.pipeline.rundir import RunOptions
from mil_tune.pipeline.session import SearchSession, open_session
from mil_tune.report import plot_mask_history, plot_trial_losses, write_json
from mil_tune.scores import fmt_loss
from searchers import SearchPlan

TRIAL_COLUMNS = ("index", "trial_id", "attempt", "mask", "repeat", "variant", "val_loss", "epochs", "error",
                 "started", "ended", "checkpoint", "node", "device", "retries", "test", "continuous_mask",
                 "from_store")


@dataclass
class Outcome:
    """The searcher's answer: the mask, its validation loss, and the mask after each outer step."""

    mask: str
    val_loss: float | None
    history: list[dict[str, Any]]


def decide(plan: SearchPlan, trials: list[dict[str, Any]], names: list[str]) -> Outcome:
    own = plan.outcome()
    if own is not None:
        mask, loss, history = own
        return Outcome(mask_str([mask[n] for n in names]), loss, history)
    final, loss, history = best_by_mean([t for t in trials if t["variant"] == "none"])
    if final is None:
        raise MilTuneError("no trial finished")
    return Outcome(final, loss, history)


def build_summary(session: SearchSession, outcome: Outcome, test: dict[str, Any] | None,
                  trials: list[dict[str, Any]]) -> dict[str, Any]:
    exp, names, p = session.experiment, session.names, session.prepared
    mask = tuple(int(c) for c in outcome.mask)
    oracle = p.oracle
    cd = exp.search.searcher == "coord_descent"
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
        "repeats": exp.search.repeats, "mlflow": session.tracking.info, "output": str(session.run.path),
        "experiment": str(session.run.path / "experiment.yaml"),
        "trial_table": [{k: t.get(k) for k in TRIAL_COLUMNS} for t in trials],
    }


def report(session: SearchSession, summary: dict[str, Any]) -> None:
    """summary.json and the plots; the outcome, the plots and the chosen policy in MLflow. Writes the
    tracking server could not take are waited for a while, and the runs still unlogged are named in the
    summary (`mlflow.unlogged`)."""
    from ray import tune

    from mil_tune.mlflow_model import log_policy_model
    from mil_tune.pipeline.evaluate import policies_of
    from mil_tune.tracking import log_search

    out, names, exp = session.run.path, session.names, session.experiment
    plots = out / "plots"
    plots.mkdir(exist_ok=True)
    made = [plot_mask_history(summary["mask_history"], names, plots / "mask_history.png",
                              f"{exp.search.searcher} on {exp.source} (seed {exp.seed})"),
            plot_trial_losses(summary["trial_table"], plots / "trial_losses.png")]
    t = session.tracking
    ckpts = policies_of(summary["trial_table"], "".join(str(summary["mask"][n]) for n in names))
    if ckpts and not t.flush():  # the model is written directly: only once the server has taken the rest
        with tune.Checkpoint(ckpts[0]).as_directory() as policy_dir:
            summary["mlflow"]["model_id"] = log_policy_model(t.client, t.experiment_id, t.parent_id, policy_dir)
    write_json(out / "summary.json", summary)
    log_search(t.client, t.parent_id, summary, [out / "summary.json", *[m for m in made if m is not None]])
    unlogged = t.flush()
    if ckpts and "model_id" not in summary["mlflow"]:
        unlogged.append("the chosen policy's MLflow model")
    if unlogged:
        summary["mlflow"]["unlogged"] = unlogged
        write_json(out / "summary.json", summary)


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
            session.say(f"  evaluating mask {outcome.mask} closed-loop in the test environment")
        with session.phase("test"):
            test = test_mask(session.prepared, trials, outcome.mask)
        summary = build_summary(session, outcome, test, trials)
        with session.phase("report"):
            report(session, summary)
        summary["timings"] = dict(session.timings)
        write_json(session.run.path / "summary.json", summary)
        session.finish()
    if not opts.quiet:
        print_summary(summary)
    return summary


def print_summary(s: dict[str, Any]) -> None:
    mask = "  ".join(f"{n}={b}" for n, b in s["mask"].items())
    print(f"\nmask found ({s['searcher']}): {mask}")
    if s["oracle_mask"] is not None:
        print(f"oracle mask: {'  '.join(f'{n}={b}' for n, b in s['oracle_mask'].items())}"
              f"  -> {'found' if s['found_oracle'] else 'not found'}")
    stored = f" ({s['from_store']} from the training store)" if s.get("from_store") else ""
    print(f"validation loss {fmt_loss(s['val_loss'])}; {s['trials']} trials, {s['trainings']} trainings{stored}, "
          f"{s['wall_s']:.1f} s")
    t = s["test"]
    repeats = f" x {len(t['per_repeat'])} policies" if t and len(t.get("per_repeat", [])) > 1 else ""
    if t and "offline_action_loss" in t:
        print(f"test action loss (offline): {t['offline_action_loss']:.5g}")
    elif t and s["metric"] != "success_rate":
        print(f"test {s['metric'].replace('_', ' ')}: {t[s['metric']]:.3f} over {t['episodes']} episodes{repeats} "
              f"(success {100 * t['success_rate']:.1f}%)")
    elif t:
        print(f"test success: {100 * t['success_rate']:.1f}% over {t['episodes']} episodes{repeats}")
    print(f"summary: {s['output']}/summary.json   mlflow: {s['mlflow']['tracking_uri']}")


__all__ = ["Outcome", "build_summary", "decide", "print_summary", "report", "run_search"]
