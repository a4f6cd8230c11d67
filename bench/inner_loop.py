"""Inner-loop throughput: samples/s of `mil_tune.bc.fit` against a bare PyTorch loop on the same network and data.

Two cases: the toy dataset with the oracle mask (an MLP on low-dim keys), and a small Bookshelf dataset
(20/5/5 demos) with both cameras and proprio (two CNNs). For each, both sides train:
- the same `MaskedPolicy` (built like the trainable builds it, same seed before construction),
- on the same rows (the fit split: `split_holdout` of the training demos, as `fit` does), same batch size,
  same learning rate, Adam, the same number of epochs;
- `fit` with `TrainConfig(max_epochs=E, patience=E)`, so it never stops early; its samples/s is
  FitResult.samples / FitResult.train_s (its epoch loop, which includes its holdout evaluation and
  best-weights copy); "fit call" is the same samples over the wall time of the whole `fit` call (tensor
  setup included);
- the bare loop: randperm, index, forward, L2 loss, backward, Adam step, per epoch; nothing else; timed
  around its epoch loop (tensors built beforehand).
The two are measured alternately (fit, bare, fit, bare, ...), `--seeds N` rounds (round r uses seed r
for both sides), after one untimed warm-up of each; medians are reported with the ratio fit/bare
(1.0 = no overhead; below 1 = fit is slower). One thread (torch.set_num_threads(1)), as in a trial.

Run from the repository root (nothing else heavy at the same time):

    .venv/bin/python bench/inner_loop.py [--seeds 5] [--output runs/bench/inner_loop]

Prints a table and writes the same numbers to <output>/inner_loop.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from mil_tune.bc import fit, split_holdout, to_tensors
from mil_tune.data import Dataset, load_dataset
from mil_tune.masks import Mask
from mil_tune.policy import MaskedPolicy, Normalizer, PolicyConfig
from mil_tune.tasks import get_task
from mil_tune.train_config import TrainConfig

NAME = "inner_loop"


@dataclass
class Case:
    """One dataset + mask + network + inner-loop settings."""

    name: str
    dataset: Dataset
    mask: Mask
    policy: PolicyConfig
    train: TrainConfig
    normalizer: Normalizer

    def build(self, seed: int) -> MaskedPolicy:
        torch.manual_seed(seed)
        ds = self.dataset
        return MaskedPolicy(ds.config.modalities, ds.features, ds.action_dim, self.mask, self.policy,
                            self.normalizer)


def make_case(name: str, task_name: str, options: dict[str, Any], mask: Mask | None, epochs: int,
              cache: Path) -> Case:
    """The task's experiment (configs/<task>.yaml: its policy and training settings) on its data."""
    from mil_tune.config import builtin_config, load_experiment

    exp = load_experiment(builtin_config(task_name))
    base_options = exp.task.options if exp.task is not None else {}
    task = get_task(task_name, **{**base_options, **options})
    cfg = task.prepare(cache, seed=0, progress=False)
    dataset = load_dataset(cfg)
    mask = mask if mask is not None else cfg.oracle()
    assert mask is not None
    train = dataclasses.replace(exp.train, max_epochs=epochs, patience=epochs)
    return Case(name, dataset, mask, exp.policy, train, Normalizer.fit(dataset))


def time_fit(case: Case, seed: int, epochs: int) -> dict[str, float]:
    policy = case.build(seed)
    cfg = dataclasses.replace(case.train, max_epochs=epochs, patience=epochs)
    start = time.perf_counter()
    res = fit(policy, case.dataset.train, cfg, seed)
    call_s = time.perf_counter() - start
    assert res.epochs == epochs, f"fit stopped after {res.epochs} of {epochs} epochs"
    return {"samples": res.samples, "loop_s": res.train_s, "call_s": call_s,
            "samples_per_s": res.samples / res.train_s, "call_samples_per_s": res.samples / call_s}


def time_bare(case: Case, seed: int, epochs: int) -> dict[str, float]:
    policy = case.build(seed)
    cfg = case.train
    assert not policy.is_recurrent and cfg.frame_stride == 1 and cfg.mask_dropout == 0
    fit_split, _ = split_holdout(case.dataset.train, cfg.holdout, seed)
    keys = policy.active_keys()
    data = to_tensors(fit_split, keys, torch.device("cpu"))
    actions = data["actions"]
    n = len(fit_split)
    gen = torch.Generator().manual_seed(seed)
    opt = torch.optim.Adam(policy.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    policy.train()
    samples, start = 0, time.perf_counter()
    for _ in range(epochs):
        perm = torch.randperm(n, generator=gen)
        for i in range(0, n, cfg.batch_size):
            idx = perm[i:i + cfg.batch_size]
            pred = policy({k: data[k][idx] for k in keys})
            loss = ((pred - actions[idx]) ** 2).sum(-1).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            samples += len(idx)
    loop_s = time.perf_counter() - start
    return {"samples": samples, "loop_s": loop_s, "samples_per_s": samples / loop_s}


def measure(case: Case, rounds: int, epochs: int) -> dict[str, Any]:
    time_fit(case, 0, 1)  # warm-up (allocator, first-call dispatch)
    time_bare(case, 0, 1)
    fits, bares = [], []
    for r in range(rounds):
        fits.append(time_fit(case, r, epochs))
        bares.append(time_bare(case, r, epochs))
        print(f"  {case.name:34s} round {r}: fit {fits[-1]['samples_per_s']:9.0f}  bare "
              f"{bares[-1]['samples_per_s']:9.0f} samples/s", flush=True)
    fit_med = statistics.median(f["samples_per_s"] for f in fits)
    call_med = statistics.median(f["call_samples_per_s"] for f in fits)
    bare_med = statistics.median(b["samples_per_s"] for b in bares)
    ratios = [f["samples_per_s"] / b["samples_per_s"] for f, b in zip(fits, bares)]
    return {"case": case.name, "epochs": epochs, "rows": fits[0]["samples"] // epochs,
            "batch_size": case.train.batch_size, "mask": "".join(map(str, case.mask)),
            "fit_samples_per_s": fit_med, "fit_call_samples_per_s": call_med, "bare_samples_per_s": bare_med,
            "ratio_fit_over_bare": fit_med / bare_med, "ratio_call_over_bare": call_med / bare_med,
            "median_paired_ratio": statistics.median(ratios), "fit_runs": fits, "bare_runs": bares}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5, help="alternating fit/bare rounds, round r with seed r")
    ap.add_argument("--output", type=Path, default=Path(f"runs/bench/{NAME}"))
    ap.add_argument("--cache", type=Path, default=Path("runs/cache"), help="task data cache")
    ap.add_argument("--toy-epochs", type=int, default=100)
    ap.add_argument("--bookshelf-epochs", type=int, default=10)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    args.output.mkdir(parents=True, exist_ok=True)

    cases = [
        (make_case("toy (oracle mask 1100)", "toy", {}, None, args.toy_epochs, args.cache), args.toy_epochs),
        (make_case("bookshelf 20 demos (mask 111)", "bookshelf", {"n_train": 20, "n_val": 5, "n_test": 5},
                   (1, 1, 1), args.bookshelf_epochs, args.cache), args.bookshelf_epochs),
    ]
    results = [measure(c, args.seeds, e) for c, e in cases]

    print(f"\ninner loop: samples/s, median of {args.seeds} alternating rounds, 1 thread")
    print(f"{'case':34s} {'rows':>5s} {'ep':>3s} {'fit':>9s} {'bare':>9s} {'fit/bare':>8s} "
          f"{'fit call':>9s} {'call/bare':>9s}")
    for r in results:
        print(f"{r['case']:34s} {r['rows']:>5d} {r['epochs']:>3d} {r['fit_samples_per_s']:9.0f} "
              f"{r['bare_samples_per_s']:9.0f} {r['ratio_fit_over_bare']:8.3f} {r['fit_call_samples_per_s']:9.0f} "
              f"{r['ratio_call_over_bare']:9.3f}")
    path = args.output / f"{NAME}.json"
    path.write_text(json.dumps({"rounds": args.seeds, "results": results}, indent=1))
    print(f"\nwritten: {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
