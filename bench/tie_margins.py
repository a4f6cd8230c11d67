"""How close are the ties the default rule settles? A margin question, answered from loss tables only.

The tie rule `lowest` keeps the contender with the lowest mean loss, however small its lead. A margin rule
("`lowest`, unless a contender reading fewer modalities is within x % of it") would differ from it only at
ties where such a contender is that close. This script replays a sequential variant of `bench/decisions.py`
on the loss tables that bench wrote (it trains nothing), and prints every tie: each contender's mean loss
relative to the lowest and how many modalities it reads, and the margin at which a margin rule would first
keep another mask there ("flips at"). The smallest such margin over a range of seeds is how far a margin
could go before it changed any search on them: below it, those seeds cannot choose one.

    .venv/bin/python bench/tie_margins.py --tables docs/runs/decisions-ties --configs reacher_setting2,can,square \
        --seeds 0,1,2 [--variant seq2-4@0.8/lowest]

Report seeds (100-199) are refused, as in `bench/decisions.py`.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import math
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
import decisions  # noqa: E402  (the bench's variants, loss tables and replay)


def relative_gap(loss: float, lowest: float) -> float:
    """How far `loss` lies above `lowest`, relative to it (a loss may be <= 0: MIL-aug's; then relative to its
    size; equal losses are 0 apart, whatever they are)."""
    if loss == lowest:
        return 0.0
    return (loss - lowest) / abs(lowest) if lowest != 0 else math.inf


def tie_rows(steps: list[Any]) -> list[dict[str, Any]]:
    """Each tie step's contenders (the kept mask and the rivals trained to its seeds and not separated above
    it: those the tie rule chose among), relative to the lowest mean."""
    rows = []
    for st in (s for s in steps if s.evidence == "tie"):
        most = len(st.seed_losses[st.kept])
        rivals = [m for m, d in st.versus.items()
                  if len(st.seed_losses[m]) == most and not (d.separated and d.mean > 0)]
        means = {m: st.losses[m] for m in [st.kept, *rivals]}
        lowest = min(means, key=means.__getitem__)
        gaps = {m: relative_gap(means[m], means[lowest]) for m in means}
        fewer = [g for m, g in gaps.items() if sum(m) < sum(lowest)]
        rows.append({"step": st.index, "kept": st.kept, "lowest": lowest, "seeds": most, "gaps": gaps,
                     "flips_at": min(fewer) if fewer else math.inf})
    return rows


def replay(config: str, seed: int, tables: Path, cache: Path, variant: str) -> list[dict[str, Any]] | None:
    """The variant's tie steps on one (task, seed) table; None where the table lacks an entry the search needs."""
    from mil_tune.config import builtin_config, load_experiment
    from mil_tune.pipeline.prepare import prepare

    with contextlib.redirect_stdout(sys.stderr):
        prepared = prepare(load_experiment(builtin_config(config), [("seed", seed)]), cache, progress=False)
    table = decisions.LossTable(tables / f"{config}-seed{seed}.json", None)
    try:
        row = decisions.run_variant(variant, decisions.variants()[variant], prepared.experiment, prepared.names,
                                    table)
    except decisions.NotInTable:
        return None
    return tie_rows(row["_steps"])


def show(config: str, seed: int, ties: list[dict[str, Any]] | None) -> float:
    """Print one seed's ties; return its smallest flip margin (inf: none)."""
    if ties is None:
        print(f"{config} seed {seed}: the table lacks entries the search needs")
        return math.inf
    print(f"{config} seed {seed}: {len(ties)} ties")
    for t in ties:
        bits = lambda m: "".join(map(str, m))  # noqa: E731
        gaps = ", ".join(f"{bits(m)} ({sum(m)}) {100 * g:+.2f}%" for m, g in sorted(t["gaps"].items(),
                                                                                   key=lambda kv: kv[1]))
        flips = "never" if math.isinf(t["flips_at"]) else f"{100 * t['flips_at']:.2f}%"
        kept = bits(t["kept"]) + ("" if t["kept"] == t["lowest"] else f" (lowest {bits(t['lowest'])})")
        print(f"  step {t['step']} at {t['seeds']} seeds, kept {kept}: {gaps}; flips at {flips}")
    return min((t["flips_at"] for t in ties), default=math.inf)


def checked(args: argparse.Namespace) -> tuple[list[str], list[int]]:
    """The tasks and seeds, and every table they name read and checked, before any data is prepared."""
    configs, seeds = decisions.parse_configs(args.configs), decisions.parse_seeds(args.seeds)
    if not args.tables.is_dir():
        raise ValueError(f"--tables {args.tables} is not a folder of bench/decisions.py's tables")
    if args.variant not in decisions.variants() or not args.variant.startswith(("seq", "pool")):
        raise ValueError(f"{args.variant} is not a sequential variant of bench/decisions.py")
    for config, seed in itertools.product(configs, seeds):
        path = args.tables / f"{config}-seed{seed}.json"
        if not decisions.read_table(path):
            raise ValueError(f"{path}: no loss table there (bench/decisions.py --output writes one per task and seed)")
    return configs, seeds


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--tables", type=Path, required=True, help="a bench/decisions.py --output folder")
    ap.add_argument("--configs", default="reacher_setting2,can,square")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--cache", type=Path, default=Path("runs/cache"))
    ap.add_argument("--variant", default="seq2-4@0.8/lowest")
    args = ap.parse_args(argv)
    try:
        configs, seeds = checked(args)
    except ValueError as e:
        print(f"bench/tie_margins.py: error: {e}", file=sys.stderr)
        return 2
    replayed = {(c, s): replay(c, s, args.tables, args.cache, args.variant) for c in configs for s in seeds}
    smallest = min(show(c, s, ties) for (c, s), ties in replayed.items())
    if all(ties is None for ties in replayed.values()):
        print("bench/tie_margins.py: error: no table holds the variant's whole search yet", file=sys.stderr)
        return 2
    where = "no tie has a contender reading fewer modalities" if math.isinf(smallest) else f"{100 * smallest:.2f}%"
    print(f"\nthe smallest margin that changes a kept mask on these seeds: {where}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
