"""The chosen mask as a user's own training reads it: `python -m mil_tune.export RUN_DIR`.

A search's answer is a mask over modalities; a training pipeline wants the observation keys to feed its
policy. From the run directory's `summary.json` (the mask, each obs key's modality, kind and shape) this
writes, into `RUN_DIR/export/` (or `--output DIR`):

    obs_keys.yaml, obs_keys.json   the mask, the obs keys to keep and to drop, each modality's keys
    robomimic.json                 a robomimic config fragment: observation.modalities.obs.low_dim / rgb / depth
    lerobot.json                   a LeRobot `input_features` fragment: feature -> {type: STATE | VISUAL, shape}

LeRobot names: a key that already is a LeRobot feature (`observation.…`) keeps its name, and keys that
take components of one (`observation.state[x,y]`) make that feature, of the kept components (`names`);
other images become `observation.images.<key>` (shape C, H, W, as LeRobot's policies take them), and other
low-dim keys are concatenated, in modality order, into `observation.state` (the one state LeRobot's
policies read). `obs_keys` in the same file says which keys make each feature. A search writes these files too and
logs them to MLflow (artifacts under `export/` of its parent run). Bad input is one line and exit 2, and
nothing is written.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from mil_tune.cli import Parser, a_path_of, guarded
from mil_tune.data.spec import KIND_NAMES
from mil_tune.errors import ConfigError
from mil_tune.summary_file import read_summary_file

EXPORT_DIR = "export"
LEROBOT_STATE = "observation.state"
COMPONENTS = re.compile(r"^(observation\.[^\[\]]+)\[([^\[\]]+)\]$")  # a LeRobot feature's named components


@dataclass(frozen=True)
class ObsKey:
    """One obs key of the search's data: the modality it belongs to, its kind and its per-step shape."""

    key: str
    modality: str
    kind: str
    shape: tuple[int, ...]


def features_record(modalities: Sequence[Any], features: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """What `summary.json` keeps of the data (`features`), so that an export needs no dataset:
    `mil_tune.data` modalities and features in, {key: {modality, kind, shape}} out."""
    return {k: {"modality": m.name, "kind": features[k].kind.value, "shape": list(features[k].shape)}
            for m in modalities for k in m.keys}


def obs_keys_of(summary: dict[str, Any], read_checkpoint: bool = True) -> list[ObsKey]:
    """Every obs key of the search, in modality order: from the summary's `features`, or, for a run made
    before summaries kept them, from the spec of the chosen policy's checkpoint (read weights-only)."""
    record = summary.get("features") or (_features_from_checkpoint(summary) if read_checkpoint else None)
    if not isinstance(record, dict) or not record:
        raise ConfigError("the summary records no obs keys (features), and no checkpoint of the chosen mask is "
                          "on this machine")
    try:
        keys = [ObsKey(k, str(v["modality"]), str(v["kind"]), tuple(int(d) for d in v["shape"]))
                for k, v in record.items()]
    except (KeyError, TypeError, ValueError):
        raise ConfigError("the summary's features are not {key: {modality, kind, shape}}") from None
    order = list(summary["mask"])
    unknown = {k.modality for k in keys} - set(order)
    if unknown:
        raise ConfigError(f"the summary's features name modalities its mask lacks: {', '.join(sorted(unknown))}")
    return sorted(keys, key=lambda k: order.index(k.modality))


def _features_from_checkpoint(summary: dict[str, Any]) -> dict[str, Any] | None:
    """`features_record` of the chosen mask's checkpoint, where one is a local directory; else None."""
    from mil_tune.policy.checkpoint import POLICY_FILE, load_policy

    bits = "".join(str(summary["mask"][n]) for n in summary.get("modalities", summary["mask"]))
    for row in summary.get("trial_table") or []:
        ckpt = row.get("checkpoint")
        if row.get("mask") == bits and ckpt and (Path(ckpt) / POLICY_FILE).is_file():
            policy = load_policy(ckpt)
            return features_record(policy.modalities, policy.features)
    return None


def keys_document(summary: dict[str, Any], keys: Sequence[ObsKey]) -> dict[str, Any]:
    """The mask and the obs keys to keep (those of modalities whose bit is 1) and to drop."""
    mask = {n: int(b) for n, b in summary["mask"].items()}
    modalities = {n: {"keep": bool(b), "keys": [k.key for k in keys if k.modality == n]} for n, b in mask.items()}
    return {"mask": mask, "keep": [k.key for k in keys if mask[k.modality]],
            "drop": [k.key for k in keys if not mask[k.modality]], "modalities": modalities}


def robomimic_fragment(kept: Sequence[ObsKey]) -> dict[str, Any]:
    """robomimic's `observation.modalities.obs`: the kept keys by kind (merge it into a robomimic config)."""
    by_kind = {kind: [k.key for k in kept if k.kind == kind] for kind in KIND_NAMES}
    return {"observation": {"modalities": {"obs": by_kind}}}


def _lerobot_state(key: str) -> tuple[str, list[str] | None]:
    """The LeRobot feature a low-dim key comes from, and the components it takes (by name) where it says:
    `observation.state[x,y]` -> ('observation.state', ['x', 'y']); a key of your own -> observation.state."""
    m = COMPONENTS.match(key)
    if m:
        return m.group(1), [c.strip() for c in m.group(2).split(",")]
    return (key if key.startswith("observation.") else LEROBOT_STATE), None


def lerobot_fragment(kept: Sequence[ObsKey]) -> dict[str, Any]:
    """LeRobot's `input_features` for the kept keys; which obs keys make each feature (`obs_keys`), and the
    components kept of a state feature, where the keys name them (`names`)."""
    features: dict[str, dict[str, Any]] = {}
    sources: dict[str, list[str]] = {}
    names: dict[str, list[str] | None] = {}
    for k in kept:
        if k.kind == "low_dim":
            name, parts = _lerobot_state(k.key)
            state = features.setdefault(name, {"type": "STATE", "shape": [0]})
            state["shape"] = [state["shape"][0] + math.prod(k.shape)]
            known = names.get(name, [])  # None once a key of this feature took it whole
            names[name] = None if parts is None or known is None else [*known, *parts]
        else:
            name = k.key if k.key.startswith("observation.") else f"observation.images.{k.key}"
            h, w, c = (*k.shape, 1) if len(k.shape) == 2 else k.shape
            features[name] = {"type": "VISUAL", "shape": [c, h, w]}
        sources.setdefault(name, []).append(k.key)
    out: dict[str, Any] = {"input_features": features, "obs_keys": sources}
    if any(v is not None for v in names.values()):
        out["names"] = {n: v for n, v in names.items() if v is not None}
    return out


def export_documents(summary: dict[str, Any], read_checkpoint: bool = True) -> dict[str, Any]:
    """Each export file's name and content."""
    keys = obs_keys_of(summary, read_checkpoint)
    doc = keys_document(summary, keys)
    kept = [k for k in keys if doc["mask"][k.modality]]
    return {"obs_keys.yaml": doc, "obs_keys.json": doc, "robomimic.json": robomimic_fragment(kept),
            "lerobot.json": lerobot_fragment(kept)}


def write_export(summary: dict[str, Any], out: Path) -> list[Path]:
    """Write the export files into `out` (made if needed) only once all of them could be made; their paths."""
    return write_documents(export_documents(summary), out)


ELSEWHERE = "; pass --output DIR"  # how a failed write into the run folder is told to go elsewhere


def write_documents(docs: dict[str, Any], out: Path, elsewhere: str = ELSEWHERE) -> list[Path]:
    """Each document as YAML or JSON, by its name's suffix, into `out`; `elsewhere`, how a failed write is
    told to go elsewhere (nothing where the folder was the user's choice)."""
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{out} is a file, not a folder for the export{elsewhere}")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"cannot create {out}: {e.strerror}{elsewhere}") from None
    texts = {name: yaml.safe_dump(doc, sort_keys=False) if name.endswith(".yaml") else json.dumps(doc, indent=2) + "\n"
             for name, doc in docs.items()}
    for name, text in texts.items():
        try:
            (out / name).write_text(text)
        except OSError as e:  # a read-only run folder: the export goes elsewhere
            raise ConfigError(f"cannot write {out / name}: {e.strerror}{elsewhere}") from None
    return [out / name for name in texts]


def main(argv: list[str] | None = None) -> int:
    """`python -m mil_tune.export RUN_DIR [--output DIR]`: the files, and the keys kept, on the console."""
    parser = Parser(prog="python -m mil_tune.export", description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dir", type=a_path_of, help="a finished search's output directory (it holds summary.json)")
    parser.add_argument("--output", type=a_path_of, help=f"where the files go (default RUN_DIR/{EXPORT_DIR})")
    args = parser.parse_args(argv)

    def body() -> int:
        run_dir = args.run_dir.resolve()
        summary = read_summary_file(run_dir, "export")  # checked for what an export reads
        docs = export_documents(summary)
        chosen = args.output.resolve() if args.output else None
        paths = write_documents(docs, chosen or run_dir / EXPORT_DIR, "" if chosen else ELSEWHERE)
        keep = docs["obs_keys.json"]["keep"]
        print(f"mask {''.join(str(b) for b in summary['mask'].values())}: keep {', '.join(keep) or 'no obs key'}")
        for p in paths:
            print(f"  {p}")
        return 0

    return guarded(body)


if __name__ == "__main__":
    from mil_tune.cli import exit_with

    exit_with(main())
