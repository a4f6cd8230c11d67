"""Carry a long comparison or study over to another machine or sitting: the records of its finished searches,
without their policies, MLflow store or Ray logs (a few hundred kilobytes of JSON per search).

    .venv/bin/python bench/keep_finished.py runs/report/compare-can docs/runs/compare-can
    cp -r docs/runs/compare-can runs/report/      # elsewhere, later; then rerun the same command

A campaign reads back every search folder that holds a summary.json and runs the others, so the copy is a
campaign whose finished searches need nothing trained or tested again. Copied: the campaign's own files
(its state, experiment.yaml, tables, plots) and, for each finished search, what reading it back needs:
summary.json (its trial table, every epoch's losses, its test), experiment.yaml and test_by_step.json. A
search still under way is left out: resumed without its policies it could not test its mask, so it starts
again. The MLflow runs stay behind; the rerun says its parent run is not in the store and opens a new one.
In the searches' records and the campaign's tables, paths under the folder the command runs in are written
relative to it (`sqlite:///runs/...`, `runs/...`), so they name no folder of this machine. The campaign's
experiment.yaml is copied as it is: it is the experiment a rerun must match, the user's own paths included.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from mil_tune.pipeline.rundir import CAMPAIGN_STATE, EXPERIMENT_FILE, RUN_STATE  # noqa: E402

CAMPAIGN_SUFFIXES = (".json", ".md", ".png", ".yaml")
TEXT_SUFFIXES = (".json", ".md", ".yaml")
RECORDS = ("summary.json", "experiment.yaml", "test_by_step.json")


def copy_record(src: Path, dest: Path, base: Path, portable: bool = True) -> None:
    """Copy one file; in a text record, unless not `portable`, the absolute paths under `base` become
    relative to it."""
    shutil.copy2(src, dest)
    if portable and dest.suffix in TEXT_SUFFIXES:
        dest.write_text(dest.read_text().replace(f"{base}/", ""))


def keep_finished(src: Path, dest: Path, base: Path | None = None) -> list[Path]:
    """Copy the campaign in `src`'s own files and its finished searches' records into `dest`; the searches.
    Paths under `base` (default: the working directory) are written relative to it."""
    base = (base or Path.cwd()).resolve()
    if not (src / CAMPAIGN_STATE).is_file():
        raise SystemExit(f"keep_finished: {src} holds no campaign ({CAMPAIGN_STATE})")
    dest.mkdir(parents=True, exist_ok=True)
    for f in src.iterdir():
        if f.is_file() and f.suffix in CAMPAIGN_SUFFIXES:
            copy_record(f, dest / f.name, base, portable=f.name != EXPERIMENT_FILE)
    finished = sorted(s.parent for s in src.rglob("summary.json")  # a comparison's seed<N>/<method>, a study's
                      if (s.parent / RUN_STATE).is_file())  # not MLflow's copies of it (mlartifacts/)
    for unit in finished:
        into = dest / unit.relative_to(src)
        into.mkdir(parents=True, exist_ok=True)
        for name in RECORDS:
            if (unit / name).is_file():
                copy_record(unit / name, into / name, base)
    return finished


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("campaign", type=Path, help="the comparison's or study's --output")
    ap.add_argument("dest", type=Path, help="where the records go (e.g. docs/runs/<name>)")
    args = ap.parse_args()
    finished = keep_finished(args.campaign, args.dest)
    print(f"{len(finished)} finished searches kept in {args.dest}: "
          + ", ".join(str(u.relative_to(args.campaign)) for u in finished))


if __name__ == "__main__":
    main()
