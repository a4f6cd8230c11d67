"""How should a coordinate-descent step decide? One draw per mask (the paper), a fixed 3 seeds per mask,
sequential paired tests (a grid of min/max repeats, confidence and tie rule), or sequential tests against the
noise pooled over the search's earlier steps (`pool*`), on design seeds (or, to check a choice, fresh seeds from 200).

Every variant runs the same algorithm (`searchers.CoordinateDescent`, the one the Tune searcher runs, with
each task's own rule) on the same table of losses: a mask's loss depends on (experiment, seed, mask, repeat)
only, so each (mask, repeat) any variant asks for is trained once, without Ray, and kept in a JSON table per
(experiment, seed) under --output; an interrupted bench resumes from those tables, and `--tables-only` reports
what they hold without training (a long bench's finished part). The reference is the 5-seed mean: every
candidate of every step of the `--reference` variants also trains seeds 0-4, and

- "oracle": how often a variant ends at the task's oracle mask;
- "best5": how often it ends at the mask with the lowest 5-seed mean among all masks trained;
- "agree": the share of its steps whose kept mask is the one the 5-seed means would keep (same rule);
- trainings and training seconds (one thread each, summed): the compute it spends.

The pick is the sequential or pooled variant at a confidence of at least 0.8 that finds the oracle at least as
often as fixed-3 with the fewest trainings relative to fixed-3; ties go to the higher agreement. Whether it
stays within issue 19's 0.6x is printed beside it. Lower confidences are in the grid to show what they would
save: a step "decided" at 50-70 % is no decision a reader calls significant, and the oracle counts of a few
seeds cannot price the errors such a level buys, so the rule does not walk down to them. It is a
default's evidence only when the tasks in the table include noisy ones (Bookshelf, Square): on toy and trap
every variant finds the oracle, so the pick rests on trainings alone.

    .venv/bin/python bench/decisions.py [--configs toy,trap,...] [--seeds 0,1,2,3,4] [--workers 2]
                                        [--output runs/bench/decisions]

Seeds must be design seeds (< 100), where this bench chooses defaults, or fresh ones (>= 200), where it checks a
choice whose motivation came from report seeds; report seeds (100-199) are refused.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import math
import multiprocessing as mp
import re
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

CONFIGS = ("toy", "trap", "reacher_setting1", "reacher_setting2", "bookshelf", "square", "can")
REFERENCE_SEEDS = 5
TARGET_RATIO = 0.6
MIN_CONFIDENCE = 0.8  # the lowest level a pick may decide at (the module docstring says why)


def variants() -> dict[str, Any]:
    from searchers.plan import Evidence
    from searchers.registry import TIES

    out = {"single": Evidence(), "fixed3": Evidence(min_repeats=3, max_repeats=3)}
    for lo, hi, conf, tie in itertools.product((2, 3), (4, 6), (0.8, 0.9), TIES):
        out[f"seq{lo}-{hi}@{conf:g}/{tie}"] = Evidence(sequential=True, min_repeats=lo, max_repeats=hi,
                                                       confidence=conf, tie=tie)
    for lo, hi, conf, tie in itertools.product((1, 2), (2, 3, 4), (0.5, 0.6, 0.7, 0.8, 0.9, 0.95), TIES):
        out[f"pool{lo}-{hi}@{conf:g}/{tie}"] = Evidence(sequential=True, pooled=True, min_repeats=lo, max_repeats=hi,
                                                        confidence=conf, tie=tie)
    return out


class NotInTable(Exception):
    """--tables-only: the (mask, repeat) a variant needs next was never trained."""


class TableError(ValueError):
    """A file where a loss table should be that is not one: said in one line, before anything trains."""


TABLE_KEY = re.compile(r"[01]+/[0-9]+")  # "mask/repeat"


def read_table(path: Path) -> dict[str, list[float]]:
    """The loss table at `path` ({} where there is none yet), checked entry by entry: a corrupt or hand-edited
    table is refused whole rather than half-read, and a NaN loss is never ranked."""
    if not path.exists() and not path.is_symlink():
        return {}
    try:
        rows = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise TableError(f"{path} is not a readable loss table ({type(e).__name__})") from None
    if not isinstance(rows, dict):
        raise TableError(f"{path}: a loss table maps 'mask/repeat' to [loss, seconds], not a {type(rows).__name__}")
    for key, value in rows.items():
        numbers = isinstance(value, list) and len(value) == 2 and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
        if not TABLE_KEY.fullmatch(key) or not numbers or math.isnan(value[0]) or not (
                math.isfinite(value[1]) and value[1] >= 0):
            raise TableError(f"{path}: entry {key!r}: {value!r} is not [loss, seconds] (a loss that is not NaN, "
                             "seconds >= 0)")
    return rows


def parse_seeds(text: str) -> list[int]:
    """A comma-separated list of design (< 100) or fresh (>= 200) seeds; ValueError naming what is wrong."""
    from mil_tune.methods import FRESH_SEEDS_FROM, REPORT_SEEDS_FROM

    parts = [p.strip() for p in text.split(",")]
    if not parts or not all(re.fullmatch(r"[0-9]+", p) for p in parts):
        raise ValueError(f"--seeds {text!r} is not a comma-separated list of seeds")
    seeds = [int(p) for p in parts]
    if any(s >= 2 ** 32 for s in seeds):
        raise ValueError("--seeds: a seed is below 2^32")
    if any(REPORT_SEEDS_FROM <= s < FRESH_SEEDS_FROM for s in seeds):
        raise ValueError(f"seeds {REPORT_SEEDS_FROM}-{FRESH_SEEDS_FROM - 1} are report seeds, for the tables; choose "
                         f"on design seeds (< {REPORT_SEEDS_FROM}) and check a choice on fresh ones "
                         f"(>= {FRESH_SEEDS_FROM})")
    return seeds


def parse_configs(text: str) -> list[str]:
    """A comma-separated list of the bench's tasks; ValueError naming what is wrong."""
    configs = [c.strip() for c in text.split(",") if c.strip()]
    if not configs or not set(configs) <= set(CONFIGS):
        raise ValueError(f"--configs {text!r}: name one or more of {', '.join(CONFIGS)}")
    return configs


class LossTable:
    """(mask, repeat) -> (loss, seconds), trained on demand (train None: never) and written after every training."""

    def __init__(self, path: Path, train: Any) -> None:
        self.path, self.train = path, train
        self.rows: dict[str, list[float]] = read_table(path)

    def __call__(self, mask: tuple[int, ...], repeat: int) -> float:
        key = f"{''.join(map(str, mask))}/{repeat}"
        if key not in self.rows:
            if self.train is None:
                raise NotInTable(key)
            t = self.train(mask, repeat)
            self.rows[key] = [t.val_loss, t.seconds]
            tmp = self.path.with_suffix(".tmp")
            tmp.write_text(json.dumps(self.rows))
            tmp.replace(self.path)
            print(f"  {self.path.stem}: {key} loss {t.val_loss:.5g} ({t.seconds:.0f} s; {len(self.rows)} in the "
                  "table)", file=sys.stderr, flush=True)  # a noisy task's table takes hours: show each training
        return self.rows[key][0]

    def seconds(self, mask: tuple[int, ...], repeat: int) -> float:
        return self.rows[f"{''.join(map(str, mask))}/{repeat}"][1]

    def mean5(self, mask: tuple[int, ...]) -> float:
        values = [self(mask, r) for r in range(REFERENCE_SEEDS)]
        return math.inf if any(not math.isfinite(v) for v in values) else statistics.fmean(values)


def reference_kept(step: Any, current: tuple[int, ...], rule: str, eps: float, table: LossTable) -> tuple:
    """The mask the 5-seed means keep among the step's candidates, by the same rule."""
    means = {m: table.mean5(m) for m in step.candidates}
    if rule == "gauss_southwell":
        best = min(step.candidates[1:], key=lambda m: means[m])
        return best if means[best] < means[current] - eps else current
    psi0, psi1 = step.candidates
    return psi0 if means[psi0] < means[psi1] else psi1


def run_variant(name: str, evidence: Any, exp: Any, names: list[str], table: LossTable) -> dict[str, Any]:
    """One variant's search on the table; its steps are kept for the reference (`score_agreement`)."""
    from searchers.coord_descent import CoordinateDescent

    s = exp.search
    order = None if s.order is None else [names.index(n) for n in s.order]
    algo = CoordinateDescent(len(names), rule=s.rule, eps=s.eps, reuse=True, max_passes=s.max_passes,
                             seed=exp.seed, order=order, evidence=evidence)
    asked: set[tuple[tuple[int, ...], int]] = set()
    while not algo.finished:
        for mask, repeat in algo.ask():
            asked.add((mask, repeat))
            algo.tell(mask, repeat, table(mask, repeat))
    return {"variant": name, "mask": "".join(map(str, algo.mask)), "trainings": algo.trainings,
            "train_s": sum(table.seconds(m, r) for m, r in asked), "steps": len(algo.steps), "agree": None,
            "decided": sum(st.evidence == "decided" for st in algo.steps), "_steps": algo.steps}


def score_agreement(row: dict[str, Any], exp: Any, names: list[str], table: LossTable) -> None:
    """How many of the variant's steps keep the mask the 5-seed means keep: trains the reference."""
    agree, current = 0, (1,) * len(names)
    for step in row["_steps"]:
        agree += step.kept == reference_kept(step, current, exp.search.rule, exp.search.eps, table)
        current = step.kept
    row["agree"] = agree


def run_seed(config: str, seed: int, cache: str, output: str, chosen: list[str], reference: list[str],
             tables_only: bool = False) -> list[dict[str, Any]]:
    """The chosen variants on one (experiment, seed), on one resumable table of losses: every search first
    (their masks and trainings), then the 5-seed reference of the steps of the `reference` variants.
    `tables_only`: train nothing; a variant whose search needs a missing entry is left out, and so is
    every variant where fixed3 is, and a reference that needs one is left unscored."""
    import torch

    from mil_tune.config import builtin_config, load_experiment
    from mil_tune.pipeline.prepare import prepare
    from trainables import train_one

    torch.set_num_threads(1)
    with contextlib.redirect_stdout(sys.stderr):
        exp = load_experiment(builtin_config(config), [("seed", seed)])
        prepared = prepare(exp, Path(cache), progress=False)
    train = None if tables_only else (lambda m, r: train_one(prepared.context, m, r))
    table = LossTable(Path(output) / f"{config}-seed{seed}.json", train)
    every, rows = variants(), []
    for name in chosen:
        with contextlib.suppress(NotInTable):
            rows.append({"config": config, "seed": seed,
                         **run_variant(name, every[name], prepared.experiment, prepared.names, table)})
    if not any(r["variant"] == "fixed3" for r in rows):
        return []  # only with --tables-only: nothing to measure the others against
    for row in rows:
        row["found_oracle"] = prepared.oracle is not None and row["mask"] == "".join(map(str, prepared.oracle))
    for row in (r for r in rows if r["variant"] in reference):
        with contextlib.suppress(NotInTable):
            score_agreement(row, prepared.experiment, prepared.names, table)
    trained: set[tuple[int, ...]] = {tuple(int(c) for c in k.split("/")[0]) for k in table.rows}
    full = [m for m in trained if all(f"{''.join(map(str, m))}/{r}" in table.rows for r in range(REFERENCE_SEEDS))]
    best = min(full, key=table.mean5) if full else None
    best5 = None if best is None else "".join(map(str, best))
    for row in rows:
        del row["_steps"]
        row["best5"], row["found_best5"] = best5, row["mask"] == best5
    print(f"  {config} seed {seed}: {len(table.rows)} trainings in the table; best 5-seed mean {best5}", flush=True)
    return rows


def agreement(rows: list[dict[str, Any]]) -> float | None:
    """The share of steps that agree with the reference, over the runs that have one (None: no reference)."""
    scored = [r for r in rows if r["agree"] is not None]
    return sum(r["agree"] for r in scored) / max(1, sum(r["steps"] for r in scored)) if scored else None


def summarise(rows: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per variant, over every (task, seed): oracle and best5 counts, step agreement, and trainings relative
    to fixed-3 on the same (task, seed), averaged."""
    out: dict[str, dict[str, Any]] = {}
    fixed = {(r["config"], r["seed"]): r for r in rows if r["variant"] == "fixed3"}
    for name in dict.fromkeys(r["variant"] for r in rows):
        mine = [r for r in rows if r["variant"] == name]
        out[name] = {"runs": len(mine), "oracle": sum(r["found_oracle"] for r in mine),
                     "best5": sum(r["found_best5"] for r in mine),
                     "agree": agreement(mine),
                     "decided": sum(r["decided"] for r in mine) / max(1, sum(r["steps"] for r in mine)),
                     "trainings": statistics.fmean(r["trainings"] for r in mine),
                     "vs_fixed3": statistics.fmean(r["trainings"] / fixed[r["config"], r["seed"]]["trainings"]
                                                   for r in mine),
                     "train_s": statistics.fmean(r["train_s"] for r in mine)}
    return out


def choose(summary: dict[str, dict[str, Any]]) -> str | None:
    bar, grid = summary["fixed3"]["oracle"], variants()
    ok = [n for n, v in summary.items() if n.startswith(("seq", "pool")) and v["oracle"] >= bar
          and grid[n].confidence >= MIN_CONFIDENCE]
    return min(ok, key=lambda n: (summary[n]["vs_fixed3"], -(summary[n]["agree"] or 0.0))) if ok else None


def report(rows: list[dict[str, Any]], configs: list[str]) -> dict[str, Any]:
    result: dict[str, Any] = {"all": summarise(rows)}
    for config in configs:
        mine = [r for r in rows if r["config"] == config]
        if mine:
            result[config] = summarise(mine)
    for scope, summary in result.items():
        print(f"\n{scope}: {summary['fixed3']['runs']} (task, seed) runs")
        print(f"{'variant':26s} {'oracle':>7s} {'best5':>6s} {'agree':>6s} {'decided':>8s} {'trainings':>10s} "
              f"{'vs fixed3':>10s} {'train s':>8s}")
        for name, v in summary.items():
            agree = "-" if v["agree"] is None else f"{100 * v['agree']:.0f}%"
            print(f"{name:26s} {v['oracle']:>3d}/{v['runs']:<3d} {v['best5']:>6d} {agree:>6s} "
                  f"{100 * v['decided']:>7.0f}% {v['trainings']:>10.1f} {v['vs_fixed3']:>9.2f}x {v['train_s']:>8.0f}")
    result["default"] = pick = choose(result["all"])
    within = ""
    if pick is not None:
        within = " (within" if result["all"][pick]["vs_fixed3"] <= TARGET_RATIO else " (not within"
        within += f" {TARGET_RATIO}x of fixed3's trainings)"
    print(f"\npick (confidence >= {MIN_CONFIDENCE}, oracle >= fixed3's, fewest trainings vs fixed3): {pick}{within}")
    return result


def checked(args: argparse.Namespace) -> tuple[list[str], list[str], list[str], list[int]]:
    """The chosen and reference variants, tasks and seeds, each checked, and every table the run would read,
    so that bad input is one line before any data is prepared or any folder made; ValueError says what."""
    every = list(variants())
    chosen = every if args.variants == "all" else [v.strip() for v in args.variants.split(",") if v.strip()]
    reference = chosen if args.reference == "all" else [v.strip() for v in args.reference.split(",") if v.strip()]
    needed = {"single", "fixed3"}  # the paper's rule and the bar the others are measured against
    unknown = sorted(set(chosen + reference) - set(every) | set(reference) - set(chosen) | needed - set(chosen))
    if unknown:
        raise ValueError(f"unknown, missing or unchosen variants {', '.join(unknown)} (single and fixed3 are always "
                         "needed; the variants are single, fixed3, seqA-B@C/TIE and poolA-B@C/TIE)")
    configs, seeds = parse_configs(args.configs), parse_seeds(args.seeds)
    if args.workers < 1:
        raise ValueError(f"--workers {args.workers}: at least 1")
    if args.output.exists() and not args.output.is_dir():
        raise ValueError(f"--output {args.output} is a file, not a folder of loss tables")
    if args.tables_only and not args.output.is_dir():
        raise ValueError(f"--tables-only: {args.output} holds no tables (train them first, without --tables-only)")
    for config, seed in itertools.product(configs, seeds):
        read_table(args.output / f"{config}-seed{seed}.json")
    return chosen, reference, configs, seeds


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--configs", default=",".join(CONFIGS))
    ap.add_argument("--seeds", default="0,1,2,3,4")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--output", type=Path, default=Path("runs/bench/decisions"))
    ap.add_argument("--cache", type=Path, default=Path("runs/cache"))
    ap.add_argument("--tables-only", action="store_true",
                    help="train nothing: report what the tables under --output already hold")
    ap.add_argument("--variants", default="all", help="comma-separated variant names (default: every one)")
    ap.add_argument("--reference", default="all",
                    help="variants whose steps get the 5-seed reference, the costly part (default: every one)")
    args = ap.parse_args(argv)
    try:
        chosen, reference, configs, seeds = checked(args)
    except ValueError as e:
        print(f"bench/decisions.py: error: {e}", file=sys.stderr)
        return 2
    args.output.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    jobs = [(c, s) for c in configs for s in seeds]
    with ProcessPoolExecutor(args.workers, mp_context=mp.get_context("spawn")) as pool:
        n = len(jobs)
        rows = [r for rs in pool.map(run_seed, *zip(*jobs), [str(args.cache)] * n, [str(args.output)] * n,
                                     [chosen] * n, [reference] * n, [args.tables_only] * n) for r in rs]
    if not rows:
        print("bench/decisions.py: error: no (task, seed) has fixed3's search complete in its table yet",
              file=sys.stderr)
        return 2
    result = report(rows, configs)
    path = args.output / f"decisions-{'-'.join(configs)}{'-tables' if args.tables_only else ''}.json"
    path.write_text(json.dumps({"seeds": seeds, "configs": configs, **result, "runs": rows,
                                "wall_s": time.perf_counter() - t0}, indent=1))
    print(f"written: {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
