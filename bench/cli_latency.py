"""How long the CLI takes to answer what needs no search: `run --help`, and a bad experiment refused with
exit 2 (a value out of range, a resource the machine lacks). Each command runs `--rounds` times in a fresh
interpreter, for this checkout and for `--baseline` (another checkout of the repository, e.g. a
`git worktree add ../base COMMIT`), alternately, so both see the same machine, after a round that is not
counted (it writes both checkouts' bytecode).

    .venv/bin/python bench/cli_latency.py --baseline ../base [--rounds 5]

It prints the median wall time of each command for both and their ratio (this / baseline).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

COMMANDS: dict[str, list[str]] = {
    "run --help": ["run", "--help"],
    "train.lr=-1 (config)": ["run", "--task", "toy", "--set", "train.lr=-1"],
    "--gpus-per-trial 1 (resources)": ["run", "--task", "toy", "--gpus-per-trial", "1"],
}


def _time(checkout: Path, argv: list[str]) -> float:
    """Seconds to the exit of `python -m mil_tune ARGV` with `checkout` first on the path."""
    env = {**os.environ, "PYTHONPATH": str(checkout)}
    env.pop("PYTHONDONTWRITEBYTECODE", None)  # both checkouts keep their bytecode: a compile is not the CLI's cost
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "mil_tune", *argv], cwd=checkout, env=env,
                          capture_output=True, text=True, timeout=120)
    took = time.perf_counter() - start
    expected = 0 if "--help" in argv else 2
    if done.returncode != expected:
        raise SystemExit(f"{checkout}: {' '.join(argv)} exited {done.returncode}: {done.stderr.strip()[-300:]}")
    return took


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--baseline", type=Path, required=True, help="another checkout of this repository")
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args(argv)
    here = Path(__file__).resolve().parents[1]
    times: dict[tuple[str, str], list[float]] = {}
    for round_ in range(args.rounds + 1):  # round 0 warms the disk cache and writes the bytecode: not counted
        for name, cmd in COMMANDS.items():
            for label, checkout in (("baseline", args.baseline.resolve()), ("this", here)):
                took = _time(checkout, cmd)
                if round_:
                    times.setdefault((name, label), []).append(took)
    print(f"{'command':34s} {'baseline':>9s} {'this':>9s} {'ratio':>7s}   (median of {args.rounds}, seconds)")
    for name in COMMANDS:
        base, this = (statistics.median(times[(name, k)]) for k in ("baseline", "this"))
        print(f"{name:34s} {base:9.2f} {this:9.2f} {this / base:6.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
