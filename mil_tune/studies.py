"""The studies that say when MIL can be trusted, one command each (tables, plots, MLflow):

    python -m mil_tune.studies fidelity  --config configs/reacher_setting1.yaml --repeats 2
    python -m mil_tune.studies ordering  --config configs/reacher_setting1.yaml --orders 4 --seeds 2
    python -m mil_tune.studies redundant --config configs/reacher_setting1.yaml --with task.options.redundant=sincos

- **fidelity**: train every non-zero mask (with `--repeats` training seeds each) and score each policy by
  every validation loss (action, dynamics where there are state keys, online where there is a validation
  environment) and by the test metric. The table gives, per loss, the Spearman rank correlation between the
  loss and the test metric across masks, and whether the loss's best mask is the test's best. MIL rests on
  this agreement.
- **ordering** (the paper's Table "Varying Modality Order"): cyclic coordinate descent with `--orders`
  random bit orders per seed; the masks found, their test metric, the spread.
- **redundant** (the paper's Reacher claim): MIL with and without the experiment changes `--with` (e.g. a
  modality derived from another), seed by seed: does the mask found reach the same test metric?
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mil_tune.campaign import VARIANT_FILE, Campaign, open_campaign, plan_campaign, search_variant, spread
from mil_tune.config import Experiment
from mil_tune.errors import ConfigError
from mil_tune.masks import Mask, mask_str
from mil_tune.methods import REPORT_SEEDS_FROM
from mil_tune.report import jitter, save_figure, write_json
from searchers.plan import MAX_REPEATS, NO_VARIANT
from searchers.registry import COORD_DESCENT, check_search_size


def _mask(summary: dict[str, Any]) -> str:
    return "".join(str(summary["mask"][n]) for n in summary["modalities"])


def _metric_of(summary: dict[str, Any], key: str) -> float | None:
    return (summary.get("test") or {}).get(key)


# --- fidelity -----------------------------------------------------------------------------------------
def applicable_losses(p: Any) -> list[str]:
    """The registry's losses this study can score: those whose needs (state keys for a forward model, a
    validation environment) the prepared data meet. A loss on labelled val demos is scored where the
    experiment's own loss is one: only then are the labelled (augmented) demos loaded."""
    from mil_tune.validation import LOSSES

    v = p.experiment.validation
    return [name for name, kind in LOSSES.items()
            if not (kind.needs_forward_model and not v.state_keys) and not (kind.needs_env and p.task is None)
            and not (kind.needs_labels and not v.kind.needs_labels)]


def _offline_scorers(p: Any, names: Sequence[str]) -> dict[str, Any]:
    """The scorers of the losses in `names` that score recorded demos, built as a search builds its own."""
    from mil_tune.dynamics import fit_forward_model
    from mil_tune.validation import ScoringInputs

    exp = p.experiment
    specs = {n: exp.validation.with_loss(n) for n in names if not exp.validation.with_loss(n).kind.needs_env}
    forward = p.forward_model
    if forward is None and any(s.kind.needs_forward_model for s in specs.values()):
        forward = fit_forward_model([p.dataset.train, p.dataset.val], exp.validation.state_keys, exp.seed)[0]
    inputs = ScoringInputs(p.dataset.val, forward, p.task)
    return {n: s.build_loss().build(inputs) for n, s in specs.items()}


def _losses_of(session: Any, trials: list[dict[str, Any]], metric_key: str) -> list[str]:
    """Every applicable validation loss and the test metric of each trained trial, in place; the losses'
    names. The losses run in a simulator are rolled out for all policies at once, in parallel."""
    from mil_tune.pipeline.evaluate import evaluate_policies, offline_losses
    from mil_tune.validation import online_loss
    from trainables import load_policy

    p = session.prepared
    exp = p.experiment
    names = applicable_losses(p)
    scorers = _offline_scorers(p, names)
    done = [t for t in trials if t["checkpoint"]]
    for t in done:
        policy = load_policy(t["checkpoint"])
        t.update({n: scorer(policy, exp.seed) for n, scorer in scorers.items()})
    ckpts = [t["checkpoint"] for t in done]
    for n in names:
        if n not in scorers:  # MIL-online's: episodes in the validation environment
            for t, r in zip(done, evaluate_policies(p.task, ckpts, exp.seed, exp.validation.episodes, env="val",
                                                    store=p.context.store_uri)):
                t[n] = online_loss(r)
    if p.task is not None:
        for t, r in zip(done, evaluate_policies(p.task, ckpts, exp.seed, exp.evaluation.episodes,
                                                store=p.context.store_uri)):
            t["test"] = r.to_dict().get(metric_key)
    else:
        for t, loss in zip(done, offline_losses(p, ckpts)[0]):
            t["test"] = loss
    return names


def _every_mask(c: Campaign, repeats: int) -> list[tuple[Mask, int, str]]:
    """The fidelity study's trainings: every non-empty mask on `repeats` training seeds."""
    masks = [m for m in itertools.product((0, 1), repeat=len(c.names)) if any(m)]
    return [(m, r, NO_VARIANT) for m in masks for r in range(repeats)]


def _train_every_mask(c: Campaign, repeats: int, out: Path, resume: bool = False,
                      extend: bool = False) -> dict[str, Any]:
    """Every non-empty mask on `repeats` seeds, each policy scored by every loss (`resume`: an interrupted
    run goes on with the trainings it lacks; `extend`: a finished one does, `--repeats` raised)."""
    from mil_tune.pipeline import open_session

    exp = c.search_experiment(c.experiment.seed, searcher="exhaustive", repeats=repeats)
    with open_session(exp, c.options(out, resume=resume, extend=extend), c.parent) as s:
        if not s.fit(s.plan(_every_mask(c, repeats))):
            raise KeyboardInterrupt
        trials = s.trials()
        c.say(f"{len(trials)} trainings done; scoring every policy by every loss")
        losses = _losses_of(s, trials, c.metric.key)
        summary = {"modalities": c.names, "metric": c.metric.key, "losses": losses, "trial_table": trials,
                   "wall_s": s.wall_s}
        write_json(out / "summary.json", summary)
        s.finish()
    return summary


def fidelity_table(trials: Sequence[dict[str, Any]], higher_is_better: bool,
                   losses: Sequence[str] | None = None, reference: str | None = None) -> dict[str, Any]:
    """Per loss (default: every registered one the trials carry): Spearman rho (loss vs test, across masks:
    mean over repeats) with its 95 % interval and p, best-mask agreement, and, beside the `reference` loss
    (the experiment's), the difference of the two rhos with its bootstrap interval over the masks."""
    from mil_tune.stats import spearman_difference, spearman_interval
    from mil_tune.validation import LOSS_NAMES

    by_mask: dict[str, list[dict[str, Any]]] = {}
    for t in trials:
        if t.get("test") is not None:
            by_mask.setdefault(t["mask"], []).append(t)
    masks = sorted(by_mask)
    test = np.array([np.mean([t["test"] for t in by_mask[m]]) for m in masks])
    best_test = masks[int(np.argmax(test) if higher_is_better else np.argmin(test))]
    rows, means = {}, {}
    losses = list(LOSS_NAMES if losses is None else losses)
    for loss in losses:
        if any(t.get(loss) is None for m in masks for t in by_mask[m]):
            continue
        mean = means[loss] = np.array([np.mean([t[loss] for t in by_mask[m]]) for m in masks])
        rank = spearman_interval(mean, test).to_dict()
        best = masks[int(np.argmin(mean))]
        rows[loss] = {"spearman": rank["rho"], "ci": rank["ci"], "p": rank["p"], "best_mask": best,
                      "best_mask_test": float(test[masks.index(best)]), "agrees": best == best_test}
    if reference in means:
        for loss, row in rows.items():
            if loss != reference:
                row["vs_reference"] = {"loss": reference,
                                       **spearman_difference(means[loss], means[reference], test).to_dict()}
    return {"masks": masks, "test": test.tolist(), "best_test_mask": best_test,
            "best_test": float(test[masks.index(best_test)]), "losses": rows,
            "per_mask": {m: {k: float(np.mean([t[k] for t in by_mask[m]])) for k in [*losses, "test"]
                             if all(t.get(k) is not None for t in by_mask[m])} for m in masks}}


def render_fidelity(r: dict[str, Any], c: Campaign) -> str:
    m, ref = c.metric, c.experiment.validation.loss
    good = "−1" if m.higher_is_better else "+1"
    lines = [f"# Validation fidelity on `{c.experiment.source}`: {len(r['masks'])} masks", "",
             f"Spearman ρ between each validation loss and the {m.label} across masks (means over repeats); "
             f"a perfect loss has ρ = {good}. CI: Fisher's z (variance 1.06 / (n − 3)); p of ρ = 0. "
             f"ρ − ρ({ref}): the difference from the experiment's loss, with a percentile bootstrap interval "
             f"over the masks (2000 resamples). The test's best mask is `{r['best_test_mask']}` "
             f"({m.show(r['best_test'])}). Bits in the order `{' '.join(c.names)}`.", "",
             f"| validation loss | Spearman ρ | 95 % CI | p | ρ − ρ({ref}) [95 % CI] | loss's best mask | "
             f"its {m.label} | the test's best? |", "|---|---|---|---|---|---|---|---|"]
    for loss, row in r["losses"].items():
        lo, hi = row["ci"]
        p = "—" if row["p"] is None else f"{row['p']:.2g}"
        vs = row.get("vs_reference")
        diff = "—" if vs is None else f"{_signed(vs['diff'])} [{_signed(vs['ci'][0])}, {_signed(vs['ci'][1])}]"
        lines.append(f"| {loss} | {_signed(row['spearman'])} | [{_signed(lo)}, {_signed(hi)}] | {p} | {diff} | "
                     f"{row['best_mask']} | {m.show(row['best_mask_test'])} | {'yes' if row['agrees'] else 'no'} |")
    return "\n".join(lines) + "\n"


def _signed(x: float | None) -> str:
    return "—" if x is None else f"{x:+.2f}"



def _plot_fidelity(r: dict[str, Any], c: Campaign) -> Path:
    from mil_tune.report import pyplot

    plt, scale = pyplot(), _plot_scale(c)
    losses = list(r["losses"])
    fig, axes = plt.subplots(1, max(1, len(losses)), figsize=(4.2 * max(1, len(losses)), 3.6), squeeze=False)
    for ax, loss in zip(axes[0], losses):
        xs = [r["per_mask"][m][loss] for m in r["masks"]]
        ys = [None if y is None else scale * y for y in r["test"]]
        ax.scatter(xs, ys, s=18)
        for x, y, m in zip(xs, ys, r["masks"]):
            ax.annotate(m, (x, y), fontsize=6, alpha=0.7)
        if all(x > 0 for x in xs):
            ax.set_xscale("log")
        rho = r["losses"][loss]["spearman"]
        ax.set_title(f"{loss} (ρ = {'—' if rho is None else f'{rho:+.2f}'})")
        ax.set_xlabel(f"{loss} validation loss")
        _metric_axis(ax, c)
    return save_figure(fig, c.out / "fidelity.png")


def fidelity(exp: Experiment, output: str | None, cache: str | None, repeats: int, quiet: bool) -> dict[str, Any]:
    plan = plan_campaign(exp, cache)
    try:
        check_search_size("exhaustive", len(plan.names), None)  # the study trains every mask
    except ValueError as e:
        raise ConfigError(f"fidelity: {e}") from None
    search_variant(plan.experiment, "fidelity", searcher="exhaustive", repeats=repeats)  # said before it writes
    with open_campaign("fidelity", plan, output, quiet, {"repeats": repeats}) as c:
        masks = c.out / "masks"
        s = c.reuse_or_run(masks, lambda: _train_every_mask(c, repeats, masks),
                           resume=lambda: _train_every_mask(c, repeats, masks, resume=True),
                           extend=lambda: _train_every_mask(c, repeats, masks, extend=True),
                           trainings=[(mask_str(m), r, v) for m, r, v in _every_mask(c, repeats)])
        asked = [t for t in s["trial_table"] if t["repeat"] < repeats]  # a folder trained with more keeps them
        result = fidelity_table(asked, c.metric.higher_is_better, s.get("losses"),
                                reference=c.experiment.validation.loss)
        c.publish("fidelity", result, render_fidelity(result, c),
                  {f"{k}.spearman": v["spearman"] for k, v in result["losses"].items()}, [_plot_fidelity(result, c)])
    return result


# --- ordering -----------------------------------------------------------------------------------------
def distinct_orders(names: Sequence[str], seed: int, count: int) -> list[tuple[str, ...]]:
    """`count` different visiting orders of `names` for `seed`, drawn in turn; a draw already taken is drawn
    again (the same order twice repeated a search and counted it twice in the spread)."""
    rng = np.random.default_rng([seed, 1234])
    out: list[tuple[str, ...]] = []
    while len(out) < count:
        order = tuple(names[j] for j in rng.permutation(len(names)))
        if order not in out:
            out.append(order)
    return out


def ordering(exp: Experiment, output: str | None, cache: str | None, seeds: int, orders: int,
             quiet: bool) -> dict[str, Any]:
    from mil_tune.pipeline import run_search

    plan = plan_campaign(exp, cache)
    search_variant(plan.experiment, "ordering", searcher=COORD_DESCENT, rule="cyclic",
                   order=tuple(plan.names))  # a search that does not fit is said before anything is written
    distinct = math.factorial(len(plan.names))
    if orders > distinct:
        raise ConfigError(f"--orders {orders}: {len(plan.names)} modalities have only {distinct} bit orders")
    rows = []
    with open_campaign("ordering", plan, output, quiet, {"seeds": seeds, "orders": orders}) as c:
        for seed in range(seeds):
            for k, order in enumerate(distinct_orders(c.names, seed, orders)):
                e = c.search_experiment(seed, searcher=COORD_DESCENT, rule="cyclic", order=order)
                d = c.out / f"seed{seed}" / f"order{k}"
                c.say(f"seed {seed}, order {k + 1}/{orders}: {' '.join(order)}")
                s = c.reuse_or_run(d, functools.partial(run_search, e, c.options(d), c.parent))
                rows.append({"seed": seed, "order": list(order), "mask": _mask(s), "trainings": s["trainings"],
                             "test": _metric_of(s, c.metric.key)})
        result: dict[str, Any] = {"rows": rows,
                                  "per_seed": {str(sd): spread([r["test"] for r in rows if r["seed"] == sd])
                                               for sd in range(seeds)}, "all": spread([r["test"] for r in rows])}
        c.publish("ordering", result, render_ordering(result, c), {"mean": result["all"]["mean"],
                                                                   "std": result["all"]["std"]},
                  [_plot_ordering(result, c)])
    return result


def _plot_scale(c: Campaign) -> float:
    return 100.0 if c.metric.percent else 1.0


def _metric_axis(ax: Any, c: Campaign) -> None:
    ax.set_ylabel(c.metric.label)
    if c.metric.percent:
        ax.set_ylim(-4, 104)  # a rate of 0 % or 100 % shows whole


def _plot_ordering(r: dict[str, Any], c: Campaign) -> Path:
    """Per seed, each visiting order's test metric (dot, labelled with the mask it found) and their mean."""
    from mil_tune.report import pyplot

    plt, scale = pyplot(), _plot_scale(c)
    seeds = sorted({row["seed"] for row in r["rows"]})
    fig, ax = plt.subplots(figsize=(1.4 * len(seeds) + 3, 3.6))
    for x, seed in enumerate(seeds):
        rows = [row for row in r["rows"] if row["seed"] == seed and row["test"] is not None]
        offsets = jitter(len(rows), 0.4)
        for dx, row in zip(offsets, rows):
            ax.scatter(x + dx, scale * row["test"], s=18, color="tab:blue")
            ax.annotate(row["mask"], (x + dx, scale * row["test"]), fontsize=7, xytext=(3, 2),
                        textcoords="offset points")
        if (mean := r["per_seed"][str(seed)]["mean"]) is not None:
            ax.hlines(scale * mean, x - 0.3, x + 0.3, color="black")
    ax.set_xticks(range(len(seeds)), [f"seed {s}" for s in seeds])
    _metric_axis(ax, c)
    ax.set_title(f"{c.experiment.source}: each visiting order's mask (dot)\nand the seed's mean (line)", fontsize=9)
    return save_figure(fig, c.out / "ordering.png")


def render_ordering(r: dict[str, Any], c: Campaign) -> str:
    m = c.metric
    lines = [f"# Modality order on `{c.experiment.source}` (cyclic coordinate descent)", "",
             f"Masks are shown in the experiment's order `{' '.join(c.names)}`, whatever order the bits were "
             "visited in.", "", f"| seed | visiting order | mask found | trainings | {m.label} | seed mean ± std |",
             "|---|---|---|---|---|---|"]
    for row in r["rows"]:
        sp = r["per_seed"][str(row["seed"])]
        lines.append(f"| {row['seed']} | {' '.join(row['order'])} | {row['mask']} | {row['trainings']} | "
                     f"{m.show(row['test'])} | {m.show(sp['mean'])} ± {m.show(sp['std'])} |")
    ci = r["all"].get("ci")
    interval = "" if not ci else f" (95 % CI of the mean [{m.show(ci[0])}, {m.show(ci[1])}])"
    lines.append(f"\nAll orders and seeds: {m.show(r['all']['mean'])} ± {m.show(r['all']['std'])} (sample std)"
                 f"{interval}.")
    return "\n".join(lines) + "\n"


# --- redundant ----------------------------------------------------------------------------------------
# What a variant may change: its data and how it is searched. Where the study runs and logs (resources,
# tracking, the store) and how it tests are the campaign's, shared by the base and the variant (--set).
VARIANT_SECTIONS = ("task", "data", "modalities", "kinds", "oracle_mask", "policy", "train", "validation", "search")


def _check_variant(changes: list[tuple[str, Any]]) -> None:
    if not changes:
        raise ConfigError("redundant: pass the variant with --with KEY=VALUE, a change of the task's options or data "
                          "(Reacher's: --config configs/reacher_setting1.yaml --with task.options.redundant=sincos)")
    for key, _ in changes:
        if key == "search.searcher":  # the study is MIL both ways: it was silently not read
            raise ConfigError(f"--with {key}: the redundant study runs MIL (coord_descent) with and without the "
                              "change; vary the data, the policy, the training or the search's settings")
        if key.split(".")[0] not in VARIANT_SECTIONS:
            raise ConfigError(f"--with {key}: a variant changes {', '.join(VARIANT_SECTIONS)}; set the study's "
                              f"{key.split('.')[0]} for both with --set")


def redundant(exp: Experiment, changes: list[tuple[str, Any]], output: str | None, cache: str | None,
              seeds: int, quiet: bool) -> dict[str, Any]:
    from mil_tune.config import load_experiment

    _check_variant(changes)  # both said before the search's modules (Ray, torch) are imported
    variant = _apply(exp, changes, load_experiment)
    from mil_tune.pipeline import run_search

    plan = plan_campaign(exp, cache)
    variant_plan = plan_campaign(variant, cache)
    for p in (plan, variant_plan):  # a search that does not fit is said before anything is written
        search_variant(p.experiment, "redundant", searcher=COORD_DESCENT)
    rows = []
    with open_campaign("redundant", plan, output, quiet, {"seeds": seeds, "with": str(changes)},
                       variants={VARIANT_FILE: variant_plan.experiment}) as c:
        vc = Campaign("redundant", variant_plan, c.out, c.quiet, c.parent, c.client, c.started)
        for seed in range(seeds):
            row: dict[str, Any] = {"seed": seed}
            for label, camp in (("base", c), ("variant", vc)):
                d = c.out / f"seed{seed}" / label
                e = camp.search_experiment(seed, searcher=COORD_DESCENT)
                c.say(f"seed {seed}: {label}")
                s = c.reuse_or_run(d, functools.partial(run_search, e, c.options(d), c.parent))
                row[label] = {"mask": _mask(s), "modalities": s["modalities"], "test": _metric_of(s, c.metric.key)}
            rows.append(row)
        result: dict[str, Any] = {"changes": [[k, v] for k, v in changes], "rows": rows,
                  "base": spread([r["base"]["test"] for r in rows]),
                  "variant": spread([r["variant"]["test"] for r in rows]), "paired": _paired_variant(rows)}
        c.publish("redundant", result, render_redundant(result, c), {"base.mean": result["base"]["mean"],
                                                                     "variant.mean": result["variant"]["mean"]},
                  [_plot_redundant(result, c)])
    return result


def _plot_redundant(r: dict[str, Any], c: Campaign) -> Path:
    """Each seed's test metric without and with the variant's change, joined (the seeds pair them), each point
    labelled with the mask found."""
    from mil_tune.report import pyplot

    plt, scale = pyplot(), _plot_scale(c)
    fig, ax = plt.subplots(figsize=(4.6, 3.6))
    for row in r["rows"]:
        points = [(x, row[label]) for x, label in enumerate(("base", "variant")) if row[label]["test"] is not None]
        ax.plot([x for x, _ in points], [scale * p["test"] for _, p in points], marker="o", color="tab:blue",
                alpha=0.7)
        for x, p in points:
            ax.annotate(p["mask"], (x, scale * p["test"]), fontsize=7, xytext=(4, 0), textcoords="offset points")
    changed = ", ".join(f"{k}={v}" for k, v in r["changes"])
    ax.set_xticks([0, 1], ["base", f"with {changed}"])
    ax.set_xlim(-0.4, 1.6)
    _metric_axis(ax, c)
    ax.set_title(f"{c.experiment.source}: the mask's test metric per seed", fontsize=9)
    return save_figure(fig, c.out / "redundant.png")


def _paired_variant(rows: list[dict[str, Any]]) -> dict[str, Any] | None:
    """variant - base over the seeds both have a number for: the paired t-test (the seeds are shared)."""
    from mil_tune.stats import paired_difference

    pairs = [(r["variant"]["test"], r["base"]["test"]) for r in rows
             if r["variant"]["test"] is not None and r["base"]["test"] is not None]
    if len(pairs) < 2:
        return None
    d = paired_difference([v for v, _ in pairs], [b for _, b in pairs], 0.95)
    return {**d.to_dict(), "significant": d.p < 0.05}


def _data_paths_resolved(changes: list[tuple[str, Any]], base: Path) -> list[tuple[str, Any]]:
    """A variant's relative data paths (`data.train`, `data.val.file`, `data.test.lerobot`) resolved against
    `base`, the experiment file's folder, as the file's own are."""
    def is_path(key: str) -> bool:
        parts = key.split(".")
        return parts[0] == "data" and (len(parts) == 2 or parts[-1] in ("file", "lerobot"))

    return [(k, str((base / v).resolve()) if is_path(k) and isinstance(v, str) else v) for k, v in changes]


def _apply(exp: Experiment, changes: list[tuple[str, Any]], load: Any) -> Experiment:
    """`exp` with dotted-key changes, validated like a file."""
    import tempfile

    from mil_tune.config import dump_experiment

    with tempfile.TemporaryDirectory() as d:
        path = dump_experiment(exp, Path(d) / f"{exp.source}.yaml")
        return load(path, changes, label="the variant (--with)")  # errors name it, not the scratch file


def render_redundant(r: dict[str, Any], c: Campaign) -> str:
    m = c.metric
    changed = ", ".join(f"{k}={v}" for k, v in r["changes"])
    lines = [f"# Redundant modalities on `{c.experiment.source}`: MIL with and without `{changed}`", "",
             f"| seed | mask (base) | {m.label} (base) | modalities (variant) | mask (variant) | "
             f"{m.label} (variant) |", "|---|---|---|---|---|---|"]
    for row in r["rows"]:
        b, v = row["base"], row["variant"]
        lines.append(f"| {row['seed']} | {b['mask']} | {m.show(b['test'])} | {' '.join(v['modalities'])} | "
                     f"{v['mask']} | {m.show(v['test'])} |")
    lines.append(f"\nMean ± sample std: base {m.show(r['base']['mean'])} ± {m.show(r['base']['std'])}, variant "
                 f"{m.show(r['variant']['mean'])} ± {m.show(r['variant']['std'])}.")
    d = r.get("paired")
    if d is not None:
        lo, hi = d["ci"]
        lines.append(f"Variant − base, paired by seed over {d['seeds']} seeds: {m.show(d['diff'])} (95 % CI "
                     f"[{m.show(lo)}, {m.show(hi)}]), {'sign test' if d.get('tested_by') == 'sign' else 'paired t'} "
                     f"p = {d['p']:.3g}: "
                     f"{'significant' if d['significant'] else 'not significant'} at 0.05.")
    return "\n".join(lines) + "\n"


# --- CLI ----------------------------------------------------------------------------------------------
# The flags each study reads (a flag given to another study is refused, not ignored), and their defaults.
STUDY_FLAGS = {"fidelity": ("repeats",), "ordering": ("seeds", "orders"), "redundant": ("seeds", "changes")}
FLAG_DEFAULTS = {"seeds": 2, "repeats": 2, "orders": 4}


def _study_flags(args: Any) -> None:
    """Refuse the flags that `args.study` does not read; fill in the defaults of those it does."""
    for flag in ("seeds", "repeats", "orders", "changes"):
        given = getattr(args, flag) not in (None, [])
        if given and flag not in STUDY_FLAGS[args.study]:
            name = "--with" if flag == "changes" else f"--{flag}"
            users = [s for s, flags in STUDY_FLAGS.items() if flag in flags]
            raise ConfigError(f"{name} is for the {' and '.join(users)} {'study' if len(users) == 1 else 'studies'}"
                              f"; {args.study} does not read it")
        if flag in FLAG_DEFAULTS and getattr(args, flag) is None:
            setattr(args, flag, FLAG_DEFAULTS[flag])


# study -> how it runs from the command line's arguments (and the variant's changes, for redundant)
STUDIES: dict[str, Callable[[Experiment, Any, list[tuple[str, Any]]], dict[str, Any]]] = {
    "fidelity": lambda e, a, changes: fidelity(e, a.output, a.cache, a.repeats, a.quiet),
    "ordering": lambda e, a, changes: ordering(e, a.output, a.cache, a.seeds, a.orders, a.quiet),
    "redundant": lambda e, a, changes: redundant(e, changes, a.output, a.cache, a.seeds, a.quiet),
}
STUDY_TASK = "toy"  # the experiment a study runs without --config or --task: seconds per search


def parser() -> Any:
    from mil_tune.cli import Parser, a_path
    from mil_tune.config import builtin_experiments

    p = Parser(prog="python -m mil_tune.studies", description="When MIL can be trusted: validation fidelity, "
               "modality order, redundant modalities.")
    p.add_argument("study", choices=tuple(STUDIES))
    src = p.add_mutually_exclusive_group()
    src.add_argument("--config", help="an experiment YAML file")
    src.add_argument("--task", choices=builtin_experiments(), help="a built-in experiment: configs/<name>.yaml")
    p.add_argument("--seeds", type=int, help=f"ordering, redundant: seeds 0..N-1 (default {FLAG_DEFAULTS['seeds']})")
    p.add_argument("--repeats", type=int,
                   help=f"fidelity: training seeds per mask (default {FLAG_DEFAULTS['repeats']})")
    p.add_argument("--orders", type=int,
                   help=f"ordering: random bit orders per seed (default {FLAG_DEFAULTS['orders']})")
    p.add_argument("--with", dest="changes", action="append", default=[], metavar="KEY=VALUE",
                   help="redundant: the variant's experiment changes")
    p.add_argument("--output", type=a_path, help="default runs/<study>-<name>")
    p.add_argument("--cache", type=a_path, help="dataset cache (default runs/cache)")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="SECTION.KEY=VALUE")
    p.add_argument("--quiet", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    from mil_tune.cli import guarded

    args = parser().parse_args(argv)
    return guarded(lambda: _run(args))


def _run(args: Any) -> int:
    from mil_tune.checks import ray_environment
    from mil_tune.cli import key_values
    from mil_tune.config import builtin_config, load_experiment, provenance

    _study_flags(args)
    for flag in ("seeds", "repeats", "orders"):
        if getattr(args, flag) < 1:
            raise ConfigError(f"--{flag} must be at least 1")
    if args.repeats > MAX_REPEATS:
        raise ConfigError(f"--repeats {args.repeats}: at most {MAX_REPEATS} training seeds per mask")
    if args.seeds > REPORT_SEEDS_FROM:
        raise ConfigError(f"--seeds {args.seeds}: a study runs on design seeds 0..{REPORT_SEEDS_FROM - 1}; "
                          f"seeds from {REPORT_SEEDS_FROM} are the report seeds of `mil-tune compare`")
    sets = key_values(args.sets, "--set")
    base = Path(args.config).resolve().parent if args.config else Path.cwd()
    changes = _data_paths_resolved(key_values(args.changes, "--with"), base)
    path = args.config or builtin_config(args.task or STUDY_TASK)
    exp = load_experiment(path, sets)
    ray_environment(exp.resources.address)  # before ray is imported
    with provenance(path, sets).blamed():
        STUDIES[args.study](exp, args, changes)
    return 0


if __name__ == "__main__":
    from mil_tune.cli import exit_with

    exit_with(main())
