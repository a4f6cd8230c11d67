"""What a search leaves behind: summary.json, and plots of the mask at each outer step with its loss."""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np


def pyplot() -> Any:
    """matplotlib's pyplot on the Agg backend (files, no display), imported where a plot is drawn: its import
    takes about a second, which a search that stops on bad input should not wait for."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, path: Path) -> Path:
    """A finished figure laid out, written as the PNG `path` at the plots' one resolution, and closed."""
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    pyplot().close(fig)
    return path


def jitter(n: int, width: float) -> np.ndarray:
    """x offsets that spread `n` dots of one column over `width` (one dot stays centred)."""
    return np.linspace(-width / 2, width / 2, n) if n > 1 else np.zeros(n)


def read_json(path: Path, what: str) -> dict[str, Any]:
    """A JSON object that mil_tune wrote (`what` names it); a ConfigError, one line, where it is missing, not
    JSON or not an object: a damaged file of a run directory stops a command before it changes anything."""
    from mil_tune.errors import ConfigError

    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path.parent} holds no {path.name}: it is not {what}'s directory") from None
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as e:
        raise ConfigError(f"{path} is not valid JSON ({' '.join(str(e).split())[:120]})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path} is not {what}")
    return data


def counted(n: int, noun: str) -> str:
    """'1 step', '3 steps': a count and its noun, for the console."""
    return f"{n} {noun}" if n == 1 else f"{n} {noun}s"


def write_json(path: Path, obj: Any) -> Path:
    """Atomically: a crash leaves the old file or the new one, never half of one."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        tmp.write_text(json.dumps(obj, indent=2, default=_default))
        os.replace(tmp, path)
    finally:  # a failed write (a full disk) leaves no half file behind
        tmp.unlink(missing_ok=True)
    return path


def _default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def plot_mask_history(history: Sequence[dict[str, Any]], names: Sequence[str], path: Path, title: str = "",
                      test_success: Sequence[float | None] | None = None,
                      test_label: str = "test success %") -> Path | None:
    """The mask kept after each outer step (cells) with its validation loss (line), like the paper's Fig. 5;
    with `test_success` (rates, 0-1, by step), the kept mask's test too, on a % axis."""
    plt = pyplot()
    if not history:
        return None
    kept = np.array([[int(c) for c in step["kept"]] for step in history])
    losses = [step["loss"] if step["loss"] is not None else math.nan for step in history]
    fig, (ax_mask, ax_loss) = plt.subplots(2, 1, figsize=(max(5.0, 0.6 * len(history) + 2), 1.2 + 0.45 * len(names)
                                           + 2.2), sharex=True, gridspec_kw={"height_ratios": [len(names), 3]})
    ax_mask.imshow(kept.T, cmap="Greens", vmin=-0.3, vmax=1.2, aspect="auto", interpolation="nearest")
    for s, step in enumerate(history):
        for j in range(len(names)):
            ax_mask.text(s, j, str(kept[s, j]), ha="center", va="center", fontsize=8,
                         color="white" if kept[s, j] else "black")
        for b in step.get("bits", []):
            if b in names:
                ax_mask.add_patch(plt.Rectangle((s - 0.5, names.index(b) - 0.5), 1, 1, fill=False, lw=1.5,
                                                ec="tab:orange"))
    ax_mask.set_yticks(range(len(names)), [n if len(n) <= 40 else f"{n[:37]}..." for n in names])  # fits the figure
    ax_mask.set_title(title or "mask kept after each outer step (orange: bit considered)")
    for s, step in enumerate(history):  # the masks tried and not kept
        others = [t["loss"] for t in step.get("tried", []) if t["mask"] != step["kept"] and t["loss"] is not None]
        ax_loss.scatter([s] * len(others), others, marker="x", color="tab:gray", zorder=3,
                        label="tried, not kept" if s == 0 else None)
    ax_loss.plot(range(len(history)), losses, "o-", color="tab:blue", label="kept (validation loss)")
    tried = [t["loss"] for step in history for t in step.get("tried", []) if t["loss"] is not None]
    ax_loss.set_yscale("log" if all(v > 0 for v in tried + [x for x in losses if not math.isnan(x)]) else "linear")
    ax_loss.set_ylabel("val loss")
    ax_loss.set_xlabel("outer step")
    handles, labels = ax_loss.get_legend_handles_labels()
    if test_success is not None and any(t is not None for t in test_success):
        ax2 = ax_loss.twinx()
        ax2.plot(range(len(history)), [np.nan if t is None else 100 * t for t in test_success], "s--",
                 color="tab:red", label=f"kept ({test_label})")
        ax2.set_ylim(-4, 104)
        ax2.set_ylabel(test_label)
        more = ax2.get_legend_handles_labels()
        handles, labels = handles + more[0], labels + more[1]
    ax_loss.legend(handles, labels, fontsize=7, loc="best")
    ax_loss.set_xticks(range(len(history)))
    return save_figure(fig, path)


def plot_trial_losses(trials: Sequence[dict[str, Any]], path: Path) -> Path | None:
    """Validation loss of every trained mask, sorted, so the ranking is visible at a glance."""
    plt = pyplot()
    done = [t for t in trials if t.get("val_loss") is not None]
    if not done:
        return None
    by_mask: dict[str, list[float]] = {}
    for t in done:
        by_mask.setdefault(t["mask"], []).append(t["val_loss"])
    items = sorted(by_mask.items(), key=lambda kv: np.mean(kv[1]))
    fig, ax = plt.subplots(figsize=(6, 0.35 * len(items) + 1.2))
    ax.barh(range(len(items)), [np.mean(v) for _, v in items], color="tab:blue",
            xerr=[np.std(v, ddof=1) if len(v) > 1 else 0 for _, v in items])  # sample std, as every table
    ax.set_yticks(range(len(items)), [m for m, _ in items])
    ax.invert_yaxis()
    ax.set_xscale("log" if all(np.mean(v) > 0 for _, v in items) else "linear")
    ax.set_xlabel("validation loss (mean over repeats, ± sample std)")
    ax.set_title("masks trained")
    return save_figure(fig, path)
