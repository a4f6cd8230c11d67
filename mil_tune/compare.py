"""The paper's comparison (Table I): MIL against its baselines, and the mask searches against each other.

    python -m mil_tune.compare --task bookshelf --seeds 5
    python -m mil_tune.compare --task toy --seeds 1 --methods MIL,BC-NoMask --searchers coord_descent,random

Baselines share MIL's encoders, head, data and inner loop (Appendix C):
- BC-NoMask: the all-ones mask.            - OracleMask: the mask the task's designer declares.
- MaskAverage: the mean over fixed masks (every non-zero mask when there are at most 7, else 5 draws).
- MaskDropout: a fresh random mask per sample and update; tested with every modality on.
- ContinuousMask: a mask in [0, 1] (a sigmoid per modality) learnt jointly with the policy.
- MIL: coord_descent with the task's validation loss.
- MIL-online: coord_descent whose outer loss is minus the success rate of rollouts in e_val (an upper bound).

Each seed's baselines train as concurrent trials of one Tune run; every search is a `run_search`. A run
directory that holds a finished summary is reused, an interrupted one is resumed: rerunning the same
command continues where it stopped. Everything is logged under one MLflow parent run.
"""

from __future__ import annotations

import itertools
import json
import math
import sys
import time
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mil_tune.errors import ConfigError, MilTuneError
from mil_tune.report import write_json

METHODS = ("BC-NoMask", "MaskDropout", "MaskAverage", "OracleMask", "ContinuousMask", "MIL", "MIL-online")
BASELINES = ("BC-NoMask", "MaskDropout", "MaskAverage", "OracleMask", "ContinuousMask")
SEARCHERS = ("coord_descent", "random", "optuna")
MASK_AVERAGE_DRAWS = 5


def mask_average_masks(num_bits: int, seed: int) -> list[tuple[int, ...]]:
    """Every non-zero mask when there are at most 7 of them (the paper's Bookshelf), else 5 seeded draws."""
    masks = [m for m in itertools.product((0, 1), repeat=num_bits) if any(m)]
    if len(masks) <= 7:
        return masks
    rng = np.random.default_rng([seed, 17])
    return [masks[i] for i in sorted(rng.choice(len(masks), MASK_AVERAGE_DRAWS, replace=False))]


def baseline_points(names: Sequence[str], oracle: tuple[int, ...] | None, seed: int,
                    methods: Sequence[str]) -> tuple[list[dict[str, Any]], dict[str, list[int]]]:
    """Trial configs for the baselines (a mask trained once serves every method that needs it)."""
    ones = (1,) * len(names)
    wanted: dict[str, list[tuple[tuple[int, ...], str]]] = {
        "BC-NoMask": [(ones, "none")], "MaskDropout": [(ones, "dropout")], "ContinuousMask": [(ones, "continuous")],
        "MaskAverage": [(m, "none") for m in mask_average_masks(len(names), seed)]}
    if oracle is not None:
        wanted["OracleMask"] = [(oracle, "none")]
    points: list[dict[str, Any]] = []
    index: dict[tuple[tuple[int, ...], str], int] = {}
    uses: dict[str, list[int]] = {}
    for method in methods:
        for mask, variant in wanted.get(method, []):
            if (mask, variant) not in index:
                index[(mask, variant)] = len(points)
                points.append({"mask": dict(zip(names, mask)), "repeat": 0, "variant": variant, "method": method})
            uses.setdefault(method, []).append(index[(mask, variant)])
    return points, uses


def _search(opts_kw: dict[str, Any], out: Path) -> dict[str, Any]:
    """A finished run is read back, an interrupted one resumed, a missing one run."""
    from mil_tune.search import SearchOptions, run_search

    if (out / "summary.json").exists():
        return json.loads((out / "summary.json").read_text())
    resume = (out / "run.json").exists()
    opts = SearchOptions(output=str(out), resume=resume, **({} if resume else opts_kw))
    summary = run_search(opts)
    if summary is None:
        raise KeyboardInterrupt
    return summary


def _to_best(summary: dict[str, Any]) -> tuple[int, float]:
    """Trainings and wall time until the trial that first trained the final mask finished."""
    final = "".join(str(summary["mask"][n]) for n in summary["modalities"])
    rows = sorted((t for t in summary["trial_table"] if t.get("end_ts")), key=lambda t: t["end_ts"])
    for i, t in enumerate(rows):
        if t["mask"] == final:
            return i + 1, float(t["end_ts"] - summary["started_at"])
    return summary["trainings"], float(summary["wall_s"])


def _masks_str(masks: Sequence[str]) -> str:
    counts: dict[str, int] = {}
    for m in masks:
        counts[m] = counts.get(m, 0) + 1
    return ", ".join(f"{m}×{c}" if c > 1 else m for m, c in sorted(counts.items(), key=lambda kv: -kv[1]))


def welch_p(a: Sequence[float], b: Sequence[float]) -> float | None:
    """Welch's t-test p-value of a against b (None where it is undefined: one seed, or no variance)."""
    from scipy import stats

    if len(a) < 2 or len(b) < 2:
        return None
    with warnings.catch_warnings():  # near-constant samples: scipy warns, and the p-value says so itself
        warnings.simplefilter("ignore", RuntimeWarning)
        p = float(stats.ttest_ind(a, b, equal_var=False).pvalue)
    return None if math.isnan(p) else p


def run_compare(task: str, seeds: int, methods: Sequence[str] = METHODS, searchers: Sequence[str] = SEARCHERS,
                output: str | None = None, max_epochs: int | None = None, test_episodes: int | None = None,
                task_options: dict[str, Any] | None = None, cache: str | None = None,
                online_episodes: int = 20, quiet: bool = False) -> dict[str, Any]:
    import ray
    from mlflow.tracking import MlflowClient

    from mil_tune.search import SearchOptions, resolve_data
    from mil_tune.tracking import close_parent, default_tracking_uri, experiment_id, log_flat

    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise ConfigError(f"unknown method {unknown[0]!r}; choose from {', '.join(METHODS)}")
    bad = [s for s in searchers if s not in SEARCHERS]
    if bad:
        raise ConfigError(f"unknown searcher {bad[0]!r} for the comparison; choose from {', '.join(SEARCHERS)}")
    if seeds < 1:
        raise ConfigError("--seeds must be at least 1")
    out = Path(output or f"runs/compare-{task}").resolve()
    started = time.time()
    common = {"task": task, "max_epochs": max_epochs, "test_episodes": test_episodes,
              "task_options": dict(task_options or {}), "cache": cache, "quiet": True}
    cfg, _ = resolve_data(SearchOptions(**common, seed=0), progress=False)
    names, oracle = list(cfg.names), cfg.oracle()
    out.mkdir(parents=True, exist_ok=True)  # only once the input is known to be good

    uri = default_tracking_uri(out)
    client = MlflowClient(uri)
    state_path = out / "compare.json"
    state = json.loads(state_path.read_text()) if state_path.exists() else {}
    exp_id = experiment_id(client, f"mil_tune-compare-{task}", out / "mlartifacts")
    if "parent_run_id" in state:
        parent = state["parent_run_id"]
        client.update_run(parent, status="RUNNING")
    else:
        parent = client.create_run(exp_id, run_name=f"compare-{task}-{seeds}seeds",
                                   tags={"task": task, "kind": "comparison"}).info.run_id
        log_flat(client, parent, params={"task": task, "seeds": seeds, "methods": ",".join(methods),
                                         "searchers": ",".join(searchers), "modalities": ",".join(names)})
    write_json(state_path, {"parent_run_id": parent, "task": task})
    shared = {**common, "tracking_uri": uri, "experiment": f"mil_tune-compare-{task}", "parent_run_id": parent}

    status = "FAILED"
    try:
        if not ray.is_initialized():
            ray.init(include_dashboard=False, log_to_driver=False, logging_level="ERROR")
        per_method: dict[str, dict[str, list]] = {m: {"per_seed": [], "masks": []} for m in methods}
        per_search: dict[str, dict[str, list]] = {s: {"trainings": [], "wall_s": [], "masks": [], "test": [],
                                                      "trainings_to_best": [], "wall_s_to_best": [],
                                                      "found_oracle": []} for s in searchers}
        mil_summaries: list[dict[str, Any]] = []
        for seed in range(seeds):
            def say(what: str, seed: int = seed) -> None:
                if not quiet:
                    print(f"[{time.time() - started:7.1f}s] seed {seed}: {what}", flush=True)

            base = [m for m in methods if m in BASELINES]
            if base:
                points, uses = baseline_points(names, oracle, seed, base)
                say(f"baselines ({len(points)} trainings: {', '.join(base)})")
                s = _search({**shared, "searcher": "points", "points": points, "seed": seed, "evaluate_all": True},
                            out / f"seed{seed}" / "baselines")
                rows = {(t["mask"], t["variant"]): t for t in s["trial_table"]}
                for method, idx in uses.items():
                    trials = [rows[("".join(str(points[i]["mask"][n]) for n in names), points[i]["variant"])]
                              for i in idx]
                    rates = [t["test_success"] if t.get("test_success") is not None else 0.0 for t in trials]
                    per_method[method]["per_seed"].append(float(np.mean(rates)))
                    if method == "ContinuousMask" and trials[0].get("continuous_mask"):
                        per_method[method]["masks"].append(
                            "[" + ", ".join(f"{v:.2f}" for v in trials[0]["continuous_mask"]) + "]")
                    else:
                        per_method[method]["masks"].extend(t["mask"] for t in trials)
            need_mil = "MIL" in methods or "coord_descent" in searchers
            if need_mil:
                say("MIL (coord_descent)")
                s = _search({**shared, "searcher": "coord_descent", "seed": seed}, out / f"seed{seed}" / "MIL")
                mil_summaries.append(s)
                if "MIL" in methods:
                    per_method["MIL"]["per_seed"].append(s["test"]["success_rate"])
                    per_method["MIL"]["masks"].append(_mask(s))
            if "MIL-online" in methods:
                say("MIL-online (coord_descent, rollouts in e_val)")
                s = _search({**shared, "searcher": "coord_descent", "seed": seed, "online_validation": True,
                             "online_episodes": online_episodes}, out / f"seed{seed}" / "MIL-online")
                per_method["MIL-online"]["per_seed"].append(s["test"]["success_rate"])
                per_method["MIL-online"]["masks"].append(_mask(s))
            for name in searchers:
                if name == "coord_descent":
                    s = mil_summaries[-1]
                else:
                    say(f"{name} mask search")
                    s = _search({**shared, "searcher": name, "seed": seed}, out / f"seed{seed}" / name)
                n_best, w_best = _to_best(s)
                row = per_search[name]
                row["trainings"].append(s["trainings"])
                row["wall_s"].append(s["wall_s"])
                row["trainings_to_best"].append(n_best)
                row["wall_s_to_best"].append(w_best)
                row["masks"].append(_mask(s))
                row["test"].append(s["test"]["success_rate"])
                row["found_oracle"].append(s["found_oracle"])

        result = _aggregate(task, seeds, names, oracle, per_method, per_search)
        result["wall_s"] = round(time.time() - started, 1)
        write_json(out / "comparison.json", result)
        plots = _plots(result, mil_summaries[:1], names, out, cfg)
        (out / "comparison.md").write_text(render_markdown(result))
        metrics = {f"{m}.mean": r["mean"] for m, r in result["methods"].items()}
        log_flat(client, parent, metrics)
        for p in [out / "comparison.md", out / "comparison.json", *plots]:
            client.log_artifact(parent, str(p))
        status = "FINISHED"
        if not quiet:
            print(render_markdown(result))
            print(f"written: {out / 'comparison.md'}, {out / 'comparison.json'}")
        return result
    except KeyboardInterrupt:
        status = "KILLED"
        raise
    finally:
        close_parent(client, parent, status)


def _mask(summary: dict[str, Any]) -> str:
    return "".join(str(summary["mask"][n]) for n in summary["modalities"])


def _aggregate(task, seeds, names, oracle, per_method, per_search) -> dict[str, Any]:
    methods = {}
    mil = per_method.get("MIL", {}).get("per_seed", [])
    for m, r in per_method.items():
        v = r["per_seed"]
        methods[m] = {"mean": float(np.mean(v)) if v else None, "std": float(np.std(v)) if v else None,
                      "per_seed": v, "masks": r["masks"],
                      "p_vs_MIL": None if m == "MIL" or not mil else welch_p(mil, v)}
    searchers = {}
    for s, r in per_search.items():
        searchers[s] = {"trainings": float(np.mean(r["trainings"])), "wall_s": float(np.mean(r["wall_s"])),
                        "trainings_to_best": float(np.mean(r["trainings_to_best"])),
                        "wall_s_to_best": float(np.mean(r["wall_s_to_best"])), "masks": r["masks"],
                        "test_mean": float(np.mean(r["test"])), "found_oracle": int(sum(bool(x) for x in
                                                                                         r["found_oracle"])),
                        "per_seed": {k: r[k] for k in ("trainings", "wall_s", "test")}}
    return {"task": task, "seeds": seeds, "modalities": names,
            "oracle_mask": "".join(map(str, oracle)) if oracle else None, "methods": methods,
            "searchers": searchers}


def render_markdown(r: dict[str, Any]) -> str:
    order = " ".join(r["modalities"])
    lines = [f"# Masked Imitation Learning on `{r['task']}`: {r['seeds']} seed(s)", "",
             f"Test success (%) of each method; masks are bits in the order `{order}`"
             + (f" (oracle `{r['oracle_mask']}`)." if r["oracle_mask"] else "."), "",
             "| method | test success % (mean ± std) | per seed | masks | p (Welch, MIL vs method) |",
             "|---|---|---|---|---|"]
    for m, row in r["methods"].items():
        if row["mean"] is None:
            continue
        p = row["p_vs_MIL"]
        lines.append(f"| {m} | {100 * row['mean']:.1f} ± {100 * row['std']:.1f} | "
                     f"{', '.join(f'{100 * x:.0f}' for x in row['per_seed'])} | {_masks_str(row['masks'])} | "
                     f"{'—' if p is None else f'{p:.3g}'} |")
    if r["searchers"]:
        lines += ["", "Mask searches through the same trainable (means over seeds):", "",
                  "| searcher | found oracle | trainings | trainings to best | wall s | wall s to best | "
                  "test success % | masks |", "|---|---|---|---|---|---|---|---|"]
        for s, row in r["searchers"].items():
            lines.append(f"| {s} | {row['found_oracle']}/{r['seeds']} | {row['trainings']:.1f} | "
                         f"{row['trainings_to_best']:.1f} | {row['wall_s']:.0f} | {row['wall_s_to_best']:.0f} | "
                         f"{100 * row['test_mean']:.1f} | {_masks_str(row['masks'])} |")
    return "\n".join(lines) + "\n"


def _plots(result: dict[str, Any], mil: list[dict[str, Any]], names: list[str], out: Path, cfg) -> list[Path]:
    import matplotlib.pyplot as plt

    from mil_tune.report import plot_mask_history

    made = []
    rows = [(m, r) for m, r in result["methods"].items() if r["mean"] is not None]
    if rows:
        fig, ax = plt.subplots(figsize=(1.1 * len(rows) + 2, 3.6))
        ax.bar(range(len(rows)), [100 * r["mean"] for _, r in rows], yerr=[100 * r["std"] for _, r in rows],
               capsize=4, color=["tab:green" if m.startswith("MIL") else "tab:gray" for m, _ in rows])
        ax.set_xticks(range(len(rows)), [m for m, _ in rows], rotation=25, ha="right")
        ax.set_ylabel("test success %")
        ax.set_ylim(0, 105)
        ax.set_title(f"{result['task']}: {result['seeds']} seed(s)")
        fig.tight_layout()
        fig.savefig(out / "comparison_bars.png", dpi=110)
        plt.close(fig)
        made.append(out / "comparison_bars.png")
    if mil:  # Fig. 5: the mask after each outer step, its validation loss and its test success
        s = mil[0]
        test_by_mask = _test_by_step(s, cfg)
        p = plot_mask_history(s["mask_history"], names, out / "mil_trajectory.png",
                              f"MIL on {result['task']} (seed {s['seed']}): mask, val loss, test success",
                              test_success=test_by_mask)
        if p:
            made.append(p)
    return made


def _test_by_step(summary: dict[str, Any], cfg) -> list[float | None]:
    """Test success of the mask kept after each outer step (each was trained by the search)."""
    from mil_tune.policy import PolicyController
    from mil_tune.tasks import get_task
    from trainables import load_policy

    try:
        task = get_task(summary["task"])
    except MilTuneError:
        return [None] * len(summary["mask_history"])
    ckpt = {t["mask"]: t["checkpoint"] for t in summary["trial_table"] if t.get("checkpoint")}
    cache: dict[str, float | None] = {}
    out = []
    for step in summary["mask_history"]:
        m = step["kept"]
        if m not in cache:
            cache[m] = (task.evaluate(PolicyController(load_policy(ckpt[m])), seed=summary["seed"]).success_rate
                        if m in ckpt else None)
        out.append(cache[m])
    return out


def main(argv: list[str] | None = None) -> int:
    from mil_tune.run import _Parser, parse_task_options
    from mil_tune.tasks import TASKS

    p = _Parser(prog="python -m mil_tune.compare", description="MIL against the paper's baselines and against "
                "random and Optuna mask searches; writes comparison.md, comparison.json and plots.")
    p.add_argument("--task", default="bookshelf", choices=sorted(TASKS))
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--methods", default=",".join(METHODS), help=f"comma list of {', '.join(METHODS)}")
    p.add_argument("--searchers", default=",".join(SEARCHERS), help="comma list (empty for none)")
    p.add_argument("--output", help="default runs/compare-<task>")
    p.add_argument("--cache", help="dataset cache (default runs/cache)")
    p.add_argument("--max-epochs", type=int)
    p.add_argument("--test-episodes", type=int)
    p.add_argument("--online-episodes", type=int, default=20, help="validation rollouts per MIL-online trial")
    p.add_argument("--task-option", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--quiet", action="store_true")
    args = p.parse_args(argv)
    try:
        task_options = parse_task_options(args.task_option)
        run_compare(args.task, args.seeds, [m.strip() for m in args.methods.split(",") if m.strip()],
                    [s.strip() for s in args.searchers.split(",") if s.strip()], args.output, args.max_epochs,
                    args.test_episodes, task_options, args.cache, args.online_episodes, args.quiet)
    except MilTuneError as e:
        print(f"mil_tune: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("mil_tune: interrupted; rerun the same command to continue", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
