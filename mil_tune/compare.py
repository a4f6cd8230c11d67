"""The paper's comparison (Table I): MIL against its baselines, and the mask searches against each other.

    python -m mil_tune.compare --config configs/bookshelf.yaml --seeds 5
    python -m mil_tune.compare --task toy --seeds 1 --methods MIL,BC-NoMask --searchers coord_descent,random
    python -m mil_tune.compare --config my_data.yaml            # your own data: offline test loss

A loop over the experiment's methods (`mil_tune.methods`) per seed, each through the search pipeline:
the fixed-mask baselines of a seed train as concurrent trials of one session and each policy is tested;
every search method and every mask searcher is a `run_search`. The number of a method is the task's test
metric (success rate, or mean reward), or for your own data the offline action loss on the test split.
A run directory that holds a finished summary is reused, an interrupted one resumed: rerunning the same
command continues where it stopped. Everything is logged under one MLflow parent run.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mil_tune.campaign import Campaign, open_campaign, plan_campaign, spread
from mil_tune.config import Experiment
from mil_tune.masks import mask_str
from mil_tune.methods import MIL, Method, baseline_trainings, check_methods
from mil_tune.report import jitter, read_json, save_figure, write_json
from mil_tune.tasks import Metric
from searchers.registry import COORD_DESCENT


def test_each(prepared: Any, trials: Sequence[dict[str, Any]], metric: Metric) -> list[float | None]:
    """Every trained trial's test number (closed loop, or offline for your own data)."""
    from mil_tune.pipeline.evaluate import evaluate_policies, offline_losses

    done = [t for t in trials if t["checkpoint"]]
    values: list[float | None]
    if prepared.task is None:
        values = list(offline_losses(prepared, [t["checkpoint"] for t in done])[0])
    else:
        exp = prepared.experiment
        res = evaluate_policies(prepared.task, [t["checkpoint"] for t in done], exp.seed, exp.evaluation.episodes,
                                store=prepared.context.store_uri)
        values = [r.to_dict().get(metric.key) for r in res]
    by_index = {t["index"]: v for t, v in zip(done, values)}
    return [by_index.get(t["index"]) for t in trials]


def run_baselines(exp: Experiment, out: Path, trainings: list, c: Campaign, resume: bool = False,
                  extend: bool = False) -> dict[str, Any]:
    """The fixed-mask baselines of one seed: one session of concurrent trials, then every policy tested.
    `resume`: an interrupted baselines run goes on with the trainings it lacks; `extend`: a finished one does
    (methods were added to the comparison)."""
    from mil_tune.pipeline import open_session

    with open_session(exp, c.options(out, resume=resume, extend=extend), c.parent) as s:
        if not s.fit(s.plan([(mask, 0, variant) for mask, variant in trainings])):
            raise KeyboardInterrupt
        trials = s.trials()
        what = "closed-loop" if s.prepared.task is not None else "on the test split"
        c.say(f"seed {exp.seed}: baselines: testing {sum(bool(t['checkpoint']) for t in trials)} policies {what}")
        for t, value in zip(trials, test_each(s.prepared, trials, c.metric)):
            t["test"] = value
        summary = {"seed": exp.seed, "modalities": s.names, "metric": c.metric.key, "trial_table": trials,
                   "wall_s": round(s.wall_s, 2), "mlflow": s.tracking.info}
        write_json(out / "summary.json", summary)
        s.finish()
    return summary


def _mask(summary: dict[str, Any]) -> str:
    return "".join(str(summary["mask"][n]) for n in summary["modalities"])


def _test_value(summary: dict[str, Any], metric: Metric) -> float | None:
    return (summary.get("test") or {}).get(metric.key)


def _test_episodes(summary: dict[str, Any]) -> int:
    """The episodes behind a search's test number: each of the chosen mask's policies ran `episodes`."""
    t = summary.get("test") or {}
    return int(t.get("episodes", 0)) * max(1, len(t.get("per_repeat", [])))


def _to_best(summary: dict[str, Any]) -> tuple[int, float | None]:
    """Trainings and the search's wall time until the trial that first trained the final mask finished. The
    time is the row's `search_s` (all attempts, less the pauses between them); a row written before
    `search_s` was recorded has only its own attempt's clock, which gives the time only for a search that
    ran in one attempt (else None: not known)."""
    final = _mask(summary)
    rows = sorted((t for t in summary["trial_table"] if t.get("ended")), key=lambda t: t["ended"])
    for i, t in enumerate(rows):
        if t["mask"] == final:
            at = t.get("search_s")
            if at is None and all(r.get("attempt", 1) == 1 for r in summary["trial_table"]):
                at = t["ended"] - summary["started_at"]
            return i + 1, None if at is None else float(at)
    return summary["trainings"] + summary.get("from_store", 0), float(summary["wall_s"])


@dataclasses.dataclass
class Tally:
    """Per seed, what each method and each searcher scored."""

    methods: dict[str, dict[str, list]]
    searchers: dict[str, dict[str, list]]
    first_mil: dict[str, Any] | None = None  # the first seed's MIL search, for Fig. 5
    first_mil_tested: list[float | None] | None = None  # its kept masks' test results, by step

    @classmethod
    def empty(cls, methods: Sequence[str], searchers: Sequence[str]) -> Tally:
        return cls({m: {"per_seed": [], "masks": [], "episodes": []} for m in methods},
                   {s: {k: [] for k in ("trainings", "wall_s", "masks", "test", "trainings_to_best",
                                        "wall_s_to_best", "found_oracle")} for s in searchers})

    def add_search(self, name: str, s: dict[str, Any], metric: Metric) -> None:
        n_best, w_best = _to_best(s)
        row = self.searchers[name]
        asked = s["trainings"] + s.get("from_store", 0)  # the searcher's cost, wherever its policies came from
        for k, v in (("trainings", asked), ("wall_s", s["wall_s"]), ("trainings_to_best", n_best),
                     ("wall_s_to_best", w_best), ("masks", _mask(s)), ("test", _test_value(s, metric)),
                     ("found_oracle", s["found_oracle"])):
            row[k].append(v)


def _baselines(methods: list[Method], seed: int, c: Campaign, tally: Tally) -> None:
    trainings, uses = baseline_trainings(methods, c.names, c.experiment, seed)
    if not trainings:
        return
    c.say(f"seed {seed}: baselines ({len(trainings)} trainings: {', '.join(uses)})")
    base, out = c.search_experiment(seed), c.out / f"seed{seed}" / "baselines"
    s = c.reuse_or_run(out, lambda: run_baselines(base, out, trainings, c),
                       resume=lambda: run_baselines(base, out, trainings, c, resume=True),
                       extend=lambda: run_baselines(base, out, trainings, c, extend=True),  # methods added
                       trainings=[(mask_str(mask), 0, variant) for mask, variant in trainings])
    rows = {(t["mask"], t["variant"]): t for t in s["trial_table"]}
    for name, idx in uses.items():
        picked = [rows.get((mask_str(trainings[i][0]), trainings[i][1])) for i in idx]
        values = [t["test"] for t in picked if t is not None and t.get("test") is not None]
        tally.methods[name]["per_seed"].append(float(np.mean(values)) if values else None)
        tally.methods[name]["episodes"].append(len(values) * c.experiment.evaluation.episodes)
        cm = picked[0].get("continuous_mask") if picked and picked[0] else None
        tally.methods[name]["masks"].extend(
            ["[" + ", ".join(f"{v:.2f}" for v in cm) + "]"] if cm else [t["mask"] for t in picked if t])


def search_changes(methods: list[Method], searchers: Sequence[str], exp: Experiment) -> list[tuple[str, dict]]:
    """Each search of a seed, by name, as changes to the experiment's search and validation loss."""
    from mil_tune.methods import METHODS

    mil_loss = METHODS[MIL].validation(exp)  # type: ignore[misc]
    runs = [(m.name, {"searcher": COORD_DESCENT, "loss": m.validation(exp), **dict(m.search)})
            for m in methods if m.validation is not None]
    if COORD_DESCENT in searchers and MIL not in [n for n, _ in runs]:
        runs.append((MIL, {"searcher": COORD_DESCENT, "loss": mil_loss}))
    # The other searchers search with MIL's validation loss, so only the search differs.
    return runs + [(s, {"searcher": s, "loss": mil_loss}) for s in searchers if s != COORD_DESCENT]


def _searches(methods: list[Method], seed: int, c: Campaign, tally: Tally) -> None:
    from mil_tune.pipeline import run_search
    from mil_tune.pipeline.prepare import store_uri

    runs = [(name, c.search_experiment(seed, **changes))
            for name, changes in search_changes(methods, c.experiment.compare.searchers, c.experiment)]
    for name, e in runs:
        c.say(f"seed {seed}: {name} ({e.search.searcher}, validation {e.validation.loss})")
        d = c.out / f"seed{seed}" / name
        s = c.reuse_or_run(d, functools.partial(run_search, e, c.options(d), c.parent))
        if name in tally.methods:
            tally.methods[name]["per_seed"].append(_test_value(s, c.metric))
            tally.methods[name]["episodes"].append(_test_episodes(s))
            tally.methods[name]["masks"].append(_mask(s))
        if name == MIL and tally.first_mil is None:
            tally.first_mil = s
            if c.metric.percent:  # tested while this search's policies are here
                tally.first_mil_tested = test_by_step(d, s, c.plan.task, c.metric,
                                                      store_uri(e, c.options(d).cache_dir), say=c.say)
        searcher = COORD_DESCENT if name == MIL else name
        if searcher in tally.searchers:
            tally.add_search(searcher, s, c.metric)


def method_rows(tally: Tally, metric: Metric) -> dict[str, dict[str, Any]]:
    """Per method: mean, sample std and 95 % CI over seeds; per seed, the Wilson interval of a success rate;
    against MIL, the paired t-test over the seeds both have, Holm-corrected across the methods."""
    from mil_tune.stats import holm, paired_difference, wilson_interval

    mil = tally.methods.get(MIL, {}).get("per_seed", [])
    rows: dict[str, dict[str, Any]] = {}
    for m, r in tally.methods.items():
        row = {**spread(r["per_seed"]), "per_seed": r["per_seed"], "masks": r["masks"], "episodes": r["episodes"]}
        if metric.key == "success_rate":
            row["per_seed_ci"] = [None if v is None or not n else list(wilson_interval(round(v * n), n))
                                  for v, n in zip(r["per_seed"], r["episodes"])]
            if row["ci"] is not None:  # few seeds: the t-interval runs past what a rate can be
                row["ci"] = [max(0.0, row["ci"][0]), min(1.0, row["ci"][1])]
        pairs = [(a, b) for a, b in zip(mil, r["per_seed"]) if a is not None and b is not None]
        if m != MIL and len(pairs) >= 2:
            d = paired_difference([a for a, _ in pairs], [b for _, b in pairs], 0.95)
            row["vs_MIL"] = {k: v for k, v in d.to_dict().items() if k != "scale"}  # JSON: no Infinity
        rows[m] = row
    tested = [m for m, row in rows.items() if "vs_MIL" in row]
    for m, adjusted in zip(tested, holm([rows[m]["vs_MIL"]["p"] for m in tested])):
        rows[m]["vs_MIL"].update(p_holm=adjusted, significant=adjusted < 0.05)
    return rows


def aggregate(exp: Experiment, names: Sequence[str], tally: Tally, metric: Metric) -> dict[str, Any]:
    searchers: dict[str, dict[str, Any]] = {}
    for s, r in tally.searchers.items():
        searchers[s] = {k: float(np.mean(r[k])) for k in ("trainings", "wall_s", "trainings_to_best")}
        known = [w for w in r["wall_s_to_best"] if w is not None]  # a resumed old search's is not known
        searchers[s]["wall_s_to_best"] = float(np.mean(known)) if known else None
        searchers[s]["wall_s_to_best_seeds"] = len(known)
        searchers[s].update(test_mean=spread(r["test"])["mean"], masks=r["masks"],
                            found_oracle=int(sum(bool(x) for x in r["found_oracle"])),
                            per_seed={k: r[k] for k in ("trainings", "wall_s", "test")})
    oracle = exp.oracle_mask
    return {"task": exp.source, "seeds": exp.compare.seeds, "first_seed": exp.compare.first_seed,
            "modalities": list(names),
            "metric": dataclasses.asdict(metric),
            "oracle_mask": "".join(str(oracle[n]) for n in names) if isinstance(oracle, dict) else None,
            "methods": method_rows(tally, metric), "searchers": searchers}


def _masks_str(masks: Sequence[str]) -> str:
    counts: dict[str, int] = {}
    for m in masks:
        counts[m] = counts.get(m, 0) + 1
    return ", ".join(f"{m}×{c}" if c > 1 else m for m, c in sorted(counts.items(), key=lambda kv: -kv[1]))


def _seed_cell(metric: Metric, value: float | None, ci: list[float] | None) -> str:
    if value is None:
        return "—"
    return metric.show(value) + ("" if ci is None else f" [{metric.show(ci[0])}, {metric.show(ci[1])}]")


def _method_line(m: str, row: dict[str, Any], metric: Metric) -> str:
    std = "" if row["std"] is None else f" ± {metric.show(row['std'])}"
    ci = "—" if row["ci"] is None else f"[{metric.show(row['ci'][0])}, {metric.show(row['ci'][1])}]"
    cis = row.get("per_seed_ci") or [None] * len(row["per_seed"])
    seeds = ", ".join(_seed_cell(metric, v, c) for v, c in zip(row["per_seed"], cis))
    v = row.get("vs_MIL")
    test = "— | — | — | —" if v is None else (
        f"{metric.show(v['diff'])} | {v['p']:.3g}{' (sign)' if v.get('tested_by') == 'sign' else ''} | "
        f"{v['p_holm']:.3g} | {'yes' if v['significant'] else 'no'}")
    return f"| {m} | {metric.show(row['mean'])}{std} | {ci} | {seeds} | {_masks_str(row['masks'])} | {test} |"


def _to_best_cell(row: dict[str, Any], seeds: int) -> str:
    """The mean wall time to the best mask, over the seeds where it is known (a search resumed before
    mil_tune recorded `search_s` has none)."""
    known = row.get("wall_s_to_best_seeds", seeds)
    if row["wall_s_to_best"] is None:
        return "n/a"
    return f"{row['wall_s_to_best']:.0f}" + (f" ({known} of {seeds} seeds)" if known < seeds else "")


def _methods_table(r: dict[str, Any], metric: Metric) -> list[str]:
    """The methods' rows under their caption; a line saying so where the comparison ran none (searchers only)."""
    rows = [_method_line(m, row, metric) for m, row in r["methods"].items() if row["mean"] is not None]
    if not rows:
        return ["No methods were compared (compare.methods is empty, or none has a result yet)."]
    episode_ci = " [Wilson 95 % interval over its episodes]" if metric.key == "success_rate" else ""
    return [f"{metric.label} of each method ({'higher' if metric.higher_is_better else 'lower'} is better); "
            f"masks are bits in the order `{' '.join(r['modalities'])}`"
            + (f" (oracle `{r['oracle_mask']}`)." if r["oracle_mask"] else ".") + " ± is the sample std over "
            "seeds, CI the 95 % t-interval of the mean" + (" (cut to 0–100 %)" if metric.key == "success_rate"
                                                              else "") + ". MIL minus each method: paired "
            "t-test over the seeds both ran (the exact sign test, marked, where every seed gives the same "
            "difference), p Holm-corrected across the methods.", "",
            f"| method | mean ± std | 95 % CI | per seed{episode_ci} | masks | MIL − method | p (paired t) | "
            "p (Holm) | significant at 0.05 |", "|---|---|---|---|---|---|---|---|---|", *rows]


def render_markdown(r: dict[str, Any]) -> str:
    metric = Metric(**r["metric"])
    first, last = r.get("first_seed", 0), r.get("first_seed", 0) + r["seeds"] - 1
    seeds = f" (seed {first})" if first == last else f" (seeds {first}-{last})"
    lines = [f"# Masked Imitation Learning on `{r['task']}`: {r['seeds']} seed(s){seeds}", "",
             *_methods_table(r, metric)]
    if r["searchers"]:
        lines += ["", "Mask searches through the same trainable (means over seeds):", "",
                  "| searcher | found oracle | trainings | trainings to best | wall s | wall s to best | "
                  f"{metric.label} | masks |", "|---|---|---|---|---|---|---|---|"]
        for s, row in r["searchers"].items():
            lines.append(f"| {s} | {row['found_oracle']}/{r['seeds']} | {row['trainings']:.1f} | "
                         f"{row['trainings_to_best']:.1f} | {row['wall_s']:.0f} | {_to_best_cell(row, r['seeds'])} | "
                         f"{metric.show(row['test_mean'])} | {_masks_str(row['masks'])} |")
    return "\n".join(lines) + "\n"


def plot_comparison_bars(result: dict[str, Any], path: Path) -> Path | None:
    """Each method's mean over seeds (bar), its 95 % CI (whisker; a rate's is cut to 0-100 %) and every seed's
    own result (dot), from a comparison's result alone (`comparison.json`), so a recorded one can be redrawn."""
    from mil_tune.report import pyplot

    rows = [(m, r) for m, r in result["methods"].items() if r["mean"] is not None]
    if not rows:
        return None
    metric, plt = Metric(**result["metric"]), pyplot()
    scale = 100 if metric.percent else 1
    fig, ax = plt.subplots(figsize=(max(6.0, 1.1 * len(rows) + 2), 3.8))
    for i, (m, r) in enumerate(rows):
        mean = scale * r["mean"]
        ax.bar(i, mean, color="tab:green" if m.startswith("MIL") else "tab:gray", alpha=0.8)
        if r.get("ci") is not None:
            low, high = (scale * v for v in r["ci"])
            ax.errorbar(i, mean, yerr=[[mean - low], [high - mean]], color="black", capsize=4)
        each = [scale * v for v in r["per_seed"] if v is not None]
        offsets = jitter(len(each), 0.5)
        ax.scatter(i + offsets, each, s=12, color="black", zorder=3)
    ax.set_xticks(range(len(rows)), [m for m, _ in rows], rotation=25, ha="right")
    ax.set_ylabel(metric.label)
    if metric.percent:
        ax.set_ylim(-4, 104)  # a seed at 0 % or 100 % shows whole
    first = result.get("first_seed", 0)
    seeds = f"seed {first}" if result["seeds"] == 1 else f"seeds {first}-{first + result['seeds'] - 1}"
    ax.set_title(f"{result['task']}, {seeds}\nmean (bar), 95 % CI over seeds (whisker), each seed (dot)",
                 fontsize=10)
    return save_figure(fig, path)


def _plots(result: dict[str, Any], tally: Tally, c: Campaign) -> list[Path]:
    from mil_tune.report import plot_mask_history

    metric = c.metric
    made = [p for p in [plot_comparison_bars(result, c.out / "comparison_bars.png")] if p is not None]
    if (s := tally.first_mil) is not None:  # Fig. 5: the mask after each outer step, its val loss and its test
        p = plot_mask_history(s["mask_history"], c.names, c.out / "mil_trajectory.png",
                              f"MIL on {result['task']} (seed {s['seed']}): mask, val loss, {metric.label}",
                              test_success=tally.first_mil_tested, test_label=metric.label)
        if p:
            made.append(p)
    return made


TEST_BY_STEP = "test_by_step.json"  # in the first MIL search's folder: Fig. 5's test results, once


def test_by_step(folder: Path, summary: dict[str, Any], task: Any, metric: Metric, store: str | None = None,
                 say: Callable[[str], None] | None = None) -> list[float | None]:
    """The test result of the mask kept after each outer step (each was trained by the search), tested once and
    kept beside the search's summary: the comparison's last plot reads it even where the policies are gone
    (a comparison carried over to another machine keeps its summaries, not its policies). `say` announces a
    test that runs."""
    from mil_tune.pipeline.evaluate import evaluate_policies, policies_of

    saved = folder / TEST_BY_STEP
    if saved.exists():
        return read_json(saved, "a search's test results by step")["test_by_step"]
    if task is None:
        return [None] * len(summary["mask_history"])
    kept = list(dict.fromkeys(step["kept"] for step in summary["mask_history"]))
    ckpts = {m: [c for c in policies_of(summary["trial_table"], m)[:1] if Path(c).exists()] for m in kept}
    wanted = [m for m in kept if ckpts[m]]
    episodes = int((summary.get("test") or {}).get("episodes", 50))
    if say is not None:
        say(f"seed {summary['seed']}: MIL: testing the mask kept after each step (Fig. 5)")
    res = evaluate_policies(task, [ckpts[m][0] for m in wanted], summary["seed"], episodes, store=store)
    value = {m: r.to_dict().get(metric.key) for m, r in zip(wanted, res)}
    by_step = [value.get(step["kept"]) for step in summary["mask_history"]]
    if len(wanted) == len(kept):  # a gap is not kept: a later sitting that has the policies fills it
        write_json(saved, {"metric": metric.key, "episodes": episodes, "test_by_step": by_step})
    return by_step


def run_compare(exp: Experiment, output: str | None = None, cache: str | None = None,
                quiet: bool = False) -> dict[str, Any]:
    """Every method and searcher of `exp.compare` over its seeds; writes comparison.{md,json} and plots."""
    plan = plan_campaign(exp, cache)
    exp = plan.experiment
    methods = check_methods(plan.names, exp, has_env=plan.task is not None)
    for name, changes in search_changes(methods, exp.compare.searchers, exp):
        plan.check_search(name, **changes)  # a search that does not fit is said before Ray starts
    params = {"seeds": exp.compare.seeds, "first_seed": exp.compare.first_seed,
              "methods": ",".join(m.name for m in methods), "searchers": ",".join(exp.compare.searchers)}
    with open_campaign("compare", plan, output, quiet, params) as c:
        tally = Tally.empty([m.name for m in methods], exp.compare.searchers)
        for seed in range(exp.compare.first_seed, exp.compare.first_seed + exp.compare.seeds):
            _baselines(methods, seed, c, tally)
            _searches(methods, seed, c, tally)
        result = aggregate(exp, plan.names, tally, c.metric)
        result["wall_s"] = round(c.wall_s, 1)  # over every sitting
        c.publish("comparison", result, render_markdown(result),
                  {f"{m}.mean": r["mean"] for m, r in result["methods"].items()}, _plots(result, tally, c))
    return result


def parser() -> Any:
    from mil_tune.cli import Parser, a_path
    from mil_tune.config import builtin_experiments
    from mil_tune.methods import METHOD_NAMES as METHODS
    from searchers.registry import COMPARE_SEARCHERS

    p = Parser(prog="python -m mil_tune.compare", description="MIL against the paper's baselines and against "
               "random and Optuna mask searches; writes comparison.md, comparison.json and plots.")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--config", help="an experiment YAML file (default configs/bookshelf.yaml)")
    src.add_argument("--task", choices=builtin_experiments(), help="a built-in experiment: configs/<name>.yaml")
    p.add_argument("--seeds", type=int, help="how many seeds (default: compare.seeds)")
    p.add_argument("--first-seed", type=int, help="the first seed (default compare.first_seed, 100: report "
                   "seeds, which no design choice looked at; design probes use seeds below 100)")
    p.add_argument("--methods", help=f"comma list of {', '.join(METHODS)}")
    p.add_argument("--searchers", help=f"comma list of {', '.join(COMPARE_SEARCHERS)} (empty for none)")
    p.add_argument("--output", type=a_path, help="default runs/compare-<name>")
    p.add_argument("--cache", type=a_path, help="dataset cache (default runs/cache)")
    p.add_argument("--max-epochs", type=int)
    p.add_argument("--test-episodes", type=int)
    p.add_argument("--task-option", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="SECTION.KEY=VALUE")
    p.add_argument("--quiet", action="store_true")
    return p


def _names(text: str, flag: str) -> list[str]:
    """A comma list; empty means none (`--searchers ""`), but an empty name inside one is a typo."""
    from mil_tune.errors import ConfigError

    names = [x.strip() for x in text.split(",")]
    if text.strip() and not all(names):
        raise ConfigError(f"--{flag} {text!r}: an empty name between commas")
    return [n for n in names if n]


def _overrides(args: Any) -> list[tuple[str, Any]]:
    from mil_tune.cli import key_values

    out: list[tuple[str, Any]] = []
    for flag, key in (("seeds", "compare.seeds"), ("first_seed", "compare.first_seed"),
                      ("max_epochs", "train.max_epochs"), ("test_episodes", "evaluation.episodes")):
        if getattr(args, flag) is not None:
            out.append((key, getattr(args, flag)))
    for flag in ("methods", "searchers"):
        if getattr(args, flag) is not None:
            out.append((f"compare.{flag}", _names(getattr(args, flag), flag)))
    return out + key_values(args.task_option, "--task-option", "task.options.") + key_values(args.sets, "--set")


def main(argv: list[str] | None = None) -> int:
    from mil_tune.cli import guarded

    args = parser().parse_args(argv)

    def body() -> int:
        from mil_tune.checks import ray_environment
        from mil_tune.config import builtin_config, check_task_options, load_experiment, provenance
        from mil_tune.tasks import DEFAULT_TASK

        path, changes = args.config or builtin_config(args.task or DEFAULT_TASK), _overrides(args)
        check_task_options(path, args.task_option)
        exp = load_experiment(path, changes)
        ray_environment(exp.resources.address)  # before ray is imported
        with provenance(path, changes).blamed():
            run_compare(exp, args.output, args.cache, args.quiet)
        return 0

    return guarded(body)


if __name__ == "__main__":
    from mil_tune.cli import exit_with

    exit_with(main())
