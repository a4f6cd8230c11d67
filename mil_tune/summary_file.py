"""summary.json as the commands that read a finished search (`export`, `sync`) read it: the fields they
use, with their types, checked once when the file is read.

A summary that was edited by hand, or damaged, is then one line naming the field ("summary.json: the mask's
bit for 'goal' is 2, not 0 or 1"), before anything is written or logged, instead of a KeyError or TypeError deep in
the command. Fields a command does not read are not checked, and summaries of older searches (without
`features`, `evidence` or `trial_table`) still read.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, StrictFloat, StrictInt, StrictStr, TypeAdapter, ValidationError
from typing_extensions import NotRequired, TypedDict  # pydantic reads typing's TypedDict only from Python 3.12

from mil_tune.data.spec import KIND_NAMES, Kind
from mil_tune.errors import ConfigError
from mil_tune.report import read_json

SUMMARY_FILE = "summary.json"

Bit = Annotated[StrictInt, Field(ge=0, le=1)]  # Literal[0, 1] would take True
Number = StrictFloat  # takes an int too (strict float does), and NaN: a loss may be one
Count = Annotated[StrictInt, Field(ge=0)]
MaskBits = Annotated[StrictStr, Field(pattern=r"^[01]+$")]


class Closest(TypedDict):
    """A step's closest rival and its paired test (searchers.coord_descent)."""

    diff: Number | None
    ci: Annotated[list[Number | None], Field(min_length=2, max_length=2)]
    p: Number | None


class Step(TypedDict):
    """One outer step of `mask_history`: the mask kept, its loss and the evidence of the decision."""

    kept: MaskBits
    loss: Number | None
    evidence: NotRequired[Literal["decided", "tie", "untested"]]
    seeds: NotRequired[Count]
    closest: NotRequired[Closest | None]


class TrialRow(TypedDict):
    """One row of `trial_table`: what the chosen mask's checkpoints are found by."""

    mask: MaskBits
    repeat: Count
    variant: StrictStr
    checkpoint: StrictStr | None


class FeatureRecord(TypedDict):
    """One obs key of `features` (mil_tune.export.features_record)."""

    modality: StrictStr
    kind: StrictStr
    shape: list[Count]


class _Chosen(TypedDict):
    """What an export reads: the chosen mask, and its obs keys (or the checkpoints that hold them)."""

    mask: dict[StrictStr, Bit]
    trial_table: NotRequired[list[TrialRow] | None]
    features: NotRequired[dict[StrictStr, FeatureRecord] | None]


Modalities = Annotated[list[StrictStr], Field(min_length=1)]


class ExportSummary(_Chosen):
    modalities: NotRequired[Modalities]


class Summary(_Chosen):
    """What sync reads besides: the search's names and outcome, as its parent run logs them."""

    task: StrictStr
    searcher: StrictStr
    seed: Count
    modalities: Modalities
    val_loss: Number | None
    trials: Count
    trainings: Count
    wall_s: Number
    mask_history: list[Step]
    test: dict[StrictStr, Any] | None
    mlflow: dict[StrictStr, Any]
    from_store: NotRequired[Count]
    evidence: NotRequired[dict[StrictStr, Number | None] | None]


READERS: dict[str, TypeAdapter[Any]] = {"export": TypeAdapter(ExportSummary), "sync": TypeAdapter(Summary)}



def _problem(path: Path, error: Any) -> str:
    """pydantic's first error as a line that names the field the way the file spells it."""
    loc = tuple(error["loc"])
    where = ".".join(str(p) for p in loc)
    if error["type"] == "missing":
        return f"{path} has no {where!r}: it is not a whole mil_tune search summary (is it damaged?)"
    if len(loc) == 2 and loc[0] == "mask":
        return f"{path}: the mask's bit for {loc[1]!r} is {error['input']!r}, not 0 or 1"
    return f"{path}: {where}: {error['msg']} (got {repr(error['input'])[:40]}; is it damaged?)"


def check_summary(summary: dict[str, Any], path: Path, reader: str) -> dict[str, Any]:
    """`summary` (read from `path`) if it has every field that `reader` (a command in READERS) reads, of
    its type, and a mask naming exactly its modalities; else one ConfigError naming the first that does not."""
    if "trial_table" in summary and "mask" not in summary:  # compare's fixed-mask session: no mask of its own
        raise ConfigError(f"{path.parent} is a comparison's baselines (trainings of fixed masks, no search); "
                          f"{reader} reads a search's folder, such as {path.parent.parent / 'MIL'}")
    try:
        READERS[reader].validate_python(summary, strict=True)
    except ValidationError as e:
        raise ConfigError(_problem(path, e.errors()[0])) from None
    names, mask = summary.get("modalities", list(summary["mask"])), summary["mask"]
    if list(mask) != names:
        raise ConfigError(f"{path}: the mask names {', '.join(mask)}, but the modalities are {', '.join(names)}")
    for i, step in enumerate(summary["mask_history"] if reader == "sync" else []):  # export reads no history
        if len(step["kept"]) != len(names):
            raise ConfigError(f"{path}: mask_history.{i}.kept {step['kept']!r} has {len(step['kept'])} bits for "
                              f"{len(names)} modalities")
        if step.get("evidence", "untested") != "untested" and step.get("closest") is not None and "seeds" not in step:
            raise ConfigError(f"{path} has no 'mask_history.{i}.seeds': a tested step records its seeds "
                              "(is it damaged?)")
    for key, record in (summary.get("features") or {}).items():
        _check_feature(path, key, record)
    return summary


def _check_feature(path: Path, key: str, record: dict[str, Any]) -> None:
    """A feature's kind is one the encoders know, and its shape fits it: a vector, or an image's 2 or 3 dims."""
    if record["kind"] not in KIND_NAMES:
        raise ConfigError(f"{path}: features.{key}.kind is {record['kind']!r}, not one of {', '.join(KIND_NAMES)}")
    dims = (1,) if record["kind"] == Kind.LOW_DIM.value else (2, 3)
    if len(record["shape"]) not in dims:
        raise ConfigError(f"{path}: features.{key}.shape {record['shape']} does not fit a {record['kind']} key "
                          f"({' or '.join(map(str, dims))} dimensions)")


def read_summary_file(run_dir: Path, reader: str) -> dict[str, Any]:
    """A finished search's summary.json, checked for `reader` (`check_summary`); a ConfigError where `run_dir`
    holds none."""
    path = run_dir / SUMMARY_FILE
    if not run_dir.is_dir():
        raise ConfigError(f"{run_dir} is not a directory (a search's output directory is)")
    if not path.is_file():
        raise ConfigError(f"{run_dir} holds no {SUMMARY_FILE}: it is not a finished search")
    return check_summary(read_json(path, "a mil_tune search summary"), path, reader)


__all__ = ["READERS", "SUMMARY_FILE", "ExportSummary", "Summary", "check_summary", "read_summary_file"]
