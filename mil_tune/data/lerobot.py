"""LeRobot datasets (codebase v3.0, and v2.0/v2.1) as split sources, read with pyarrow and PyAV.

A LeRobot v3.0 dataset is a folder: ``meta/info.json`` (fps, the features with their dtype, shape and
`names`, the path templates), ``meta/episodes/*/*.parquet`` (one row per episode: its length, the data file
holding its frames, the video files and time spans of its camera streams), ``data/*/*.parquet`` (one row per
frame) and ``videos/<feature>/*/*.mp4``. A v2.x dataset, as most of the Hub's older ones are, has the same
info.json and frames, but one row per episode in ``meta/episodes.jsonl`` and one data file and one video per
episode (``data/chunk-000/episode_000000.parquet``, ``videos/chunk-000/<feature>/episode_000000.mp4``), named
by info.json's templates from the episode's index and chunk. An experiment names a split as
``{lerobot: ROOT, episodes: ...}`` and the modalities name features::

    data:
      train: {lerobot: datasets/pick_cube, episodes: "0:40"}
      val:   {lerobot: datasets/pick_cube_other_table}
    modalities:
      arm: ["observation.state[shoulder,elbow,wrist]"]   # named components of a vector feature
      gripper: ["observation.state[gripper]"]
      wrist_cam: [observation.images.wrist]               # image or video features are rgb

The actions are the ``action`` feature. Why not the `lerobot-dataset` package: its pins (opencv < 4.13,
hence numpy < 2.3; packaging < 26; setuptools < 81; cmake) would downgrade this project's environment, and
it imports torchvision, which has no CPU build here for the pinned torch. pyarrow (already a dependency)
reads the parquet files and PyAV decodes the videos (see docs/own_data.md).
"""

from __future__ import annotations

import io
import json
import math
import re
import string
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mil_tune.checks import NAME_MAX, file_problem, overlong_name
from mil_tune.data.spec import LeRobotSource
from mil_tune.data.split import Split, beyond_float32
from mil_tune.errors import DataError
from mil_tune.fields import is_json

ACTION = "action"
VISUAL = ("image", "video")  # feature dtypes read as uint8 HxWx3 frames (rgb)
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"  # v3.0's defaults
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
V2_DATA_PATH = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"  # v2.x's defaults
V2_VIDEO_PATH = "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"
V2_CHUNK = 1000  # episodes per chunk folder, where info.json gives no chunks_size
KEY = re.compile(r"^(?P<feature>[^\[\]]+?)(?:\[(?P<names>[^\[\]]*)\])?$")


@dataclass(frozen=True)
class ObsKey:
    """A modality's obs key in a LeRobot dataset: a whole feature (``observation.images.top``) or named
    components of a vector feature (``observation.state[x,y]``, in the order written)."""

    key: str
    feature: str
    names: tuple[str, ...] | None = None


def parse_obs_key(key: str) -> ObsKey:
    """``feature`` or ``feature[name, name, ...]`` as an ObsKey; anything else is a DataError."""
    m = KEY.match(key.strip())
    if m is None:
        raise DataError(f"obs key {key!r}: expected a LeRobot feature, or a feature's named components as "
                        "feature[name,name,...]")
    raw = m.group("names")
    names = None if raw is None else tuple(n.strip() for n in raw.split(","))
    if names is not None and (not all(names) or len(set(names)) != len(names)):
        raise DataError(f"obs key {key!r}: list each component name once, separated by commas")
    return ObsKey(key, m.group("feature").strip(), names)


@dataclass
class _Meta:
    """A dataset's info.json and its episodes' rows, by episode index."""

    root: Path
    info: dict[str, Any]
    episodes: dict[int, dict[str, Any]]

    @property
    def features(self) -> dict[str, dict[str, Any]]:
        return dict(self.info.get("features") or {})

    @property
    def fps(self) -> float:
        return float(self.info.get("fps") or 0)

    @property
    def per_episode_files(self) -> bool:
        """v2.x: one data file and one video per episode (v3.0 packs many episodes into each)."""
        return _is_v2(self.info)

    def data_file(self, row: dict[str, Any]) -> Path:
        """The parquet file holding an episode's frames, from info.json's `data_path` template."""
        if self.per_episode_files:
            return self._path(self.info.get("data_path") or V2_DATA_PATH, **self._episode_place(row))
        return self._path(self.info.get("data_path") or DATA_PATH, chunk_index=row["data/chunk_index"],
                          file_index=row["data/file_index"])

    def video_file(self, feature: str, row: dict[str, Any]) -> Path:
        """The mp4 file holding an episode's frames of a video feature, from info.json's `video_path`."""
        if self.per_episode_files:
            return self._path(self.info.get("video_path") or V2_VIDEO_PATH, video_key=feature,
                              **self._episode_place(row))
        return self._path(self.info.get("video_path") or VIDEO_PATH, video_key=feature,
                          chunk_index=row[f"videos/{feature}/chunk_index"],
                          file_index=row[f"videos/{feature}/file_index"])

    def video_start(self, feature: str, row: dict[str, Any]) -> float:
        """Where an episode's frames begin in its video file, in seconds (v2.x: each video is one episode)."""
        return 0.0 if self.per_episode_files else float(row[f"videos/{feature}/from_timestamp"])

    def _path(self, template: Any, **fields: Any) -> Path:
        info = self.root / "meta" / "info.json"
        try:
            path = self.root / str(template).format(**fields)
        except (KeyError, IndexError, ValueError) as e:
            raise DataError(f"{info}: path template {template!r} does not fill from {', '.join(fields)} "
                            f"({type(e).__name__}: {e})") from None
        if (name := overlong_name(path)) is not None:
            raise DataError(f"{info}: path template {str(template)[:40]!r}... makes the name {name}, longer than "
                            f"a file name may be ({NAME_MAX} bytes)")
        return path

    def _episode_place(self, row: dict[str, Any]) -> dict[str, int]:
        index = int(row["episode_index"])
        return {"episode_index": index, "episode_chunk": index // int(self.info.get("chunks_size") or V2_CHUNK)}


def _is_v2(info: dict[str, Any]) -> bool:
    return str(info.get("codebase_version", "")).startswith("v2")


def _read_info(name: str, root: Path) -> dict[str, Any]:
    """meta/info.json, checked to be a LeRobot v3.0 or v2.x dataset's."""
    path = root / "meta" / "info.json"
    if not root.is_dir():
        raise DataError(f"{name} split: LeRobot dataset not found: {root}")
    try:
        info = json.loads(path.read_text())
    except OSError:
        raise DataError(f"{name} split: {root} is not a LeRobot dataset (no meta/info.json)") from None
    except (ValueError, RecursionError) as e:  # RecursionError: nested deeper than the parser goes
        raise DataError(f"{name} split: {path} is not valid JSON ({_json_error(e)})") from None
    if not isinstance(info, dict) or not isinstance(info.get("features"), dict):
        raise DataError(f"{name} split: {path} has no 'features' mapping")
    for feature, spec in info["features"].items():
        if not isinstance(spec, dict):
            raise DataError(f"{name} split: {path}: feature {feature!r} is {spec!r}, not a mapping (its dtype, "
                            "shape and names)")
    version = info.get("codebase_version")
    if not version:
        raise DataError(f"{name} split: {path} gives no 'codebase_version' (mil_tune reads LeRobot v3.0 and v2.x "
                        'datasets, whose info.json names their version, e.g. "v3.0")')
    if not str(version).startswith(("v3", "v2")):
        raise DataError(f"{name} split: {root} is a LeRobot {version} dataset; mil_tune reads v3.0 and v2.x "
                        "(convert it with lerobot's conversion scripts)")
    _check_info_fields(name, path, info)
    return info


def _is_finite(value: Any) -> bool:
    """A finite JSON number (not a boolean) that a float holds: JSON's integers have no bound."""
    if not is_json(value, float):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


def _check_info_fields(name: str, path: Path, info: dict[str, Any]) -> None:
    """info.json's fps, chunk size and path templates, each what the reader takes it as."""
    fps = info.get("fps")
    if fps is None:
        raise DataError(f"{name} split: {path} gives no positive 'fps'")
    if not _is_finite(fps) or fps <= 0:
        raise DataError(f"{name} split: {path}: 'fps' must be a positive number (frames per second), not {fps!r}")
    size = info.get("chunks_size")
    if _is_v2(info) and size is not None and not (_is_finite(size) and float(size).is_integer() and size > 0):
        raise DataError(f"{name} split: {path}: 'chunks_size' must be a positive whole number (episodes per chunk "
                        f"folder), not {size!r}")
    for key in ("data_path", "video_path"):
        template = info.get(key)
        if template is not None and not isinstance(template, str):
            raise DataError(f"{name} split: {path}: {key!r} must be a path template (a string), not {template!r}")
        if template is not None:
            _check_template(path, key, template)


INTEGER, NUMBER, NUMERIC = "integer", "number", "numeric"  # what a parquet column holds (see _parquet)
MUST = {INTEGER: "must hold integers", NUMBER: "must hold numbers",
        NUMERIC: "must be numeric (numbers, or lists of numbers)"}


def _first_line(e: BaseException) -> str:
    """An exception's message, cut to its first line (pyarrow's messages may paste a whole schema)."""
    lines = str(e).strip().splitlines()
    return f"{type(e).__name__}: {lines[0]}" if lines else type(e).__name__


def _json_error(e: BaseException) -> str:
    return "nested too deeply to read" if isinstance(e, RecursionError) else str(e)


def _check_template(path: Path, key: str, template: str) -> None:
    """A path template fills plain named fields (`{episode_index:06d}`): no attribute or item lookups, and no
    width that would build a gigabyte of padding."""
    try:
        fields = [(f, spec, conv) for _, f, spec, conv in string.Formatter().parse(template) if f is not None]
    except ValueError as e:
        raise DataError(f"{path}: {key!r} {template!r} is not a path template ({e})") from None
    for field, spec, conversion in fields:
        if not field.isidentifier() or conversion or any(int(n) > 64 for n in re.findall(r"\d+", spec or "")):
            raise DataError(f"{path}: {key!r} {template!r}: each field must be a plain name with an integer "
                            "format, such as {episode_index:06d}")


def _present(what: str, path: Path) -> None:
    """A file the dataset names must be there: one DataError naming it, otherwise."""
    if (problem := file_problem(path)) is not None:
        raise DataError(f"{what} {path} {problem}")


def _is_list(arrow_type: Any) -> bool:
    import pyarrow as pa

    return bool(pa.types.is_list(arrow_type) or pa.types.is_large_list(arrow_type)
                or pa.types.is_fixed_size_list(arrow_type))


def _leaf_type(arrow_type: Any) -> Any:
    """The value type under any nesting of lists (a vector feature's, or a matrix's, numbers)."""
    while _is_list(arrow_type):
        arrow_type = arrow_type.value_type
    return arrow_type


def _holds(arrow_type: Any, kind: str | None) -> bool:
    """Whether a column of `arrow_type` holds `kind` (INTEGER, NUMBER, NUMERIC; None: anything)."""
    import pyarrow as pa

    if kind is None:
        return True
    if kind == INTEGER:
        return bool(pa.types.is_integer(arrow_type))
    leaf = arrow_type if kind == NUMBER else _leaf_type(arrow_type)
    return bool(pa.types.is_integer(leaf) or pa.types.is_floating(leaf) or pa.types.is_boolean(leaf))


def _parquet(name: str, what: str, path: Path, columns: dict[str, str | None]) -> Any:
    """The named columns of a parquet file of the dataset (`what` it is), each checked to be there, with no
    nulls and holding its kind (see _holds). A missing or unreadable file, or a column that is missing or
    wrong, is one DataError naming the file and the column."""
    import pyarrow.parquet as pq

    where = f"{name} split: {what} {path}"
    _present(f"{name} split: {what}", path)
    try:
        names = pq.read_schema(path).names
        table = pq.read_table(path, columns=[c for c in columns if c in names])
    except (OSError, ValueError) as e:  # pyarrow's ArrowIOError is an OSError, its ArrowInvalid a ValueError
        raise DataError(f"{where} is not a readable parquet file ({_first_line(e)})") from None
    for column, kind in columns.items():
        if column not in names:
            raise DataError(f"{where} has no column {column!r}")
        values = table[column]
        if values.null_count:
            raise DataError(f"{where}: column {column!r} is empty (null) in {values.null_count} of its "
                            f"{len(values)} rows")
        if not _holds(values.type, kind):
            raise DataError(f"{where}: column {column!r} {MUST[str(kind)]}; it holds {values.type}")
    return table


def _by_index(name: str, rows: Iterable[tuple[str, dict[str, Any]]]) -> dict[int, dict[str, Any]]:
    """Episode rows (each with where it was read) by their episode index, which each row has once, with a
    length of 1 frame or more."""
    out: dict[int, dict[str, Any]] = {}
    for where, row in rows:
        index, length = row["episode_index"], row["length"]
        if index < 0 or length < 1:
            raise DataError(f"{name} split: {where} gives episode {index} a length of {length}; an episode's index "
                            "must be 0 or more and its length 1 or more")
        if index in out:
            raise DataError(f"{name} split: {where} lists episode {index} a second time")
        out[index] = row
    return out


def _whole(name: str, where: str, row: dict[str, Any], key: str) -> int:
    """An episode row's whole-number field (v2.x's episodes.jsonl)."""
    if key not in row:
        raise DataError(f"{name} split: {where} is not an episode's row (no {key!r})")
    value = row[key]
    if not (_is_finite(value) and float(value).is_integer()):
        raise DataError(f"{name} split: {where} is not an episode's row ({key!r} is {value!r}, not a whole number)")
    return int(value)


def _read_episodes_jsonl(name: str, root: Path) -> dict[int, dict[str, Any]]:
    """v2.x: the rows of meta/episodes.jsonl (each episode's index and length), by episode index."""
    path = root / "meta" / "episodes.jsonl"
    try:
        lines = path.read_text().splitlines()
    except OSError:
        raise DataError(f"{name} split: {root} has no episodes (meta/episodes.jsonl)") from None
    except ValueError as e:  # not UTF-8 text
        raise DataError(f"{name} split: {path} is not a text file of JSON lines ({e})") from None
    rows: list[tuple[str, dict[str, Any]]] = []
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        where = f"{path} line {number}"
        try:
            row = json.loads(line)
        except (ValueError, RecursionError) as e:
            raise DataError(f"{name} split: {where} is not an episode's row (not JSON: {_json_error(e)})") from None
        if not isinstance(row, dict):
            raise DataError(f"{name} split: {where} is not an episode's row (a JSON object with its episode_index "
                            "and length)")
        rows.append((where, {key: _whole(name, where, row, key) for key in ("episode_index", "length")}))
    if not rows:
        raise DataError(f"{name} split: {path} lists no episodes")
    return _by_index(name, rows)


def _read_episodes(name: str, root: Path, features: dict[str, dict[str, Any]]) -> dict[int, dict[str, Any]]:
    """v3.0: the rows of meta/episodes/*/*.parquet that locate each episode's frames (and each video
    feature's), by episode index."""
    files = sorted((root / "meta" / "episodes").glob("*/*.parquet"))
    if not files:
        raise DataError(f"{name} split: {root} has no episodes (meta/episodes/*/*.parquet)")
    columns: dict[str, str | None] = {c: INTEGER for c in ("episode_index", "length", "data/chunk_index",
                                                           "data/file_index")}
    for feature, spec in features.items():
        if spec.get("dtype") == "video":
            columns |= {f"videos/{feature}/chunk_index": INTEGER, f"videos/{feature}/file_index": INTEGER,
                        f"videos/{feature}/from_timestamp": NUMBER}
    return _by_index(name, ((str(f), row) for f in files
                            for row in _parquet(name, "LeRobot episodes file", f, columns).to_pylist()))


def _meta(name: str, source: LeRobotSource) -> _Meta:
    """The dataset's info.json and episode rows, each checked (one DataError naming the split)."""
    info = _read_info(name, source.root)
    if _is_v2(info):
        return _Meta(source.root, info, _read_episodes_jsonl(name, source.root))
    return _Meta(source.root, info, _read_episodes(name, source.root, info["features"]))


def _select(name: str, source: LeRobotSource, meta: _Meta) -> list[int]:
    """The split's episode indices, sorted; each must be one of the dataset's."""
    have = sorted(meta.episodes)
    span = f"{have[0]}-{have[-1]}" if have and have == list(range(have[0], have[-1] + 1)) else ", ".join(map(str, have))
    if source.episodes is not None:
        chosen = sorted(set(source.episodes))
        twice = sorted({e for e in source.episodes if source.episodes.count(e) > 1})
        if twice:  # read once each, the list would silently weigh nothing twice: a typo, most likely
            raise DataError(f"{name} split: episodes lists episode {twice[0]} more than once; list each once")
    else:
        chosen = [e for e in have if e >= source.first and (source.stop is None or e < source.stop)]
        if source.stop is not None and have and source.stop - 1 > have[-1]:  # a range past the end: clipped
            raise DataError(f"{name} split: episodes '{source.first}:{source.stop}' runs past {source.root}'s "
                            f"last episode (its episodes: {span}); write '{source.first}:' for the rest")
    missing = [e for e in chosen if e not in meta.episodes]
    if missing:
        raise DataError(f"{name} split: {source.root} has no episode {missing[0]} (its episodes: {span})")
    if not chosen:
        raise DataError(f"{name} split: no episodes selected from {source.root} (empty split)")
    return chosen


def lerobot_episodes(name: str, source: LeRobotSource) -> list[int]:
    """The episode indices a split takes, checked against the dataset's metadata (no frame is read)."""
    return _select(name, source, _meta(name, source))


def _component_names(feature: dict[str, Any]) -> list[str] | None:
    """A vector feature's component names: a list, or a mapping with one list (e.g. {"motors": [...]})."""
    names = feature.get("names")
    if isinstance(names, dict) and len(names) == 1:
        names = next(iter(names.values()))
    return [str(n) for n in names] if isinstance(names, list) and all(isinstance(n, str) for n in names) else None


def _resolve_keys(name: str, meta: _Meta, keys: Sequence[str]) -> list[tuple[ObsKey, list[int] | None]]:
    """Each obs key with the component indices it takes (None: the whole feature), checked against
    info.json's features and their names."""
    features = meta.features
    out: list[tuple[ObsKey, list[int] | None]] = []
    for key in keys:
        ok = parse_obs_key(key)
        if ok.feature not in features:
            raise DataError(f"{name} split: obs key {key!r}: {meta.root} has no feature {ok.feature!r} "
                            f"(features: {', '.join(features)})")
        if ok.feature == ACTION or ok.feature.startswith("next."):
            raise DataError(f"{name} split: obs key {key!r}: {ok.feature!r} is what the policy predicts or what "
                            "follows the frame (LeRobot's action and next.* features), not an observation")
        if ok.names is None:
            out.append((ok, None))
            continue
        feature = features[ok.feature]
        components = _component_names(feature)
        if feature.get("dtype") in VISUAL or components is None:
            raise DataError(f"{name} split: obs key {key!r}: feature {ok.feature!r} has no component names; "
                            f"name it whole ({ok.feature!r})")
        unknown = [n for n in ok.names if n not in components]
        if unknown:
            raise DataError(f"{name} split: obs key {key!r}: {unknown[0]!r} is not a name of {ok.feature!r} "
                            f"(its names: {', '.join(components)})")
        out.append((ok, [components.index(n) for n in ok.names]))
    _check_apart(name, out)
    return out


def _check_apart(name: str, keys: Sequence[tuple[ObsKey, list[int] | None]]) -> None:
    """No two obs keys read the same component of a feature (a feature whole reads all of them): masking one
    of the two would not hide it, and the export would count it twice."""
    taken: dict[str, dict[int | None, str]] = {}  # feature -> component index (None: whole) -> the key
    for ok, index in keys:
        held = taken.setdefault(ok.feature, {})
        if index is None:
            clash = next(iter(held.values()), None)
        else:
            clash = held.get(None) or next((held[i] for i in index if i in held), None)
        if clash is not None:
            raise DataError(f"{name} split: obs keys {clash!r} and {ok.key!r} both read components of "
                            f"{ok.feature!r}: masking one would not hide them; give each component to one key")
        held.update((i, ok.key) for i in ([None] if index is None else index))


def _frames_table(name: str, meta: _Meta, episodes: list[int], columns: dict[str, str | None]) -> tuple[
        Any, list[Path]]:
    """The frames of `episodes` from their data files (`columns` of them, each checked: see _parquet),
    ordered by episode and frame index."""
    import pyarrow as pa
    import pyarrow.compute as pc

    files = sorted({meta.data_file(meta.episodes[e]) for e in episodes})
    tables = []
    for f in files:
        table = _parquet(name, "LeRobot data file", f, columns)
        tables.append(table.filter(pc.is_in(table["episode_index"], value_set=pa.array(episodes, pa.int64()))))
    try:
        table = pa.concat_tables(tables, promote_options="permissive")
    except pa.ArrowException as e:
        raise DataError(f"{name} split: the LeRobot data files {files[0]} ... {files[-1]} disagree on their columns' "
                        f"types ({_first_line(e)})") from None
    return table.sort_by([("episode_index", "ascending"), ("frame_index", "ascending")]), files


def _numeric(name: str, column: Any, feature: str, rows: int) -> np.ndarray:
    """A numeric feature's column (numbers, or lists of them, nested for a matrix) as float32 (rows, D)."""
    import pyarrow.compute as pc

    flat = column.combine_chunks()
    while _is_list(flat.type):
        lengths = pc.drop_null(pc.list_value_length(flat)).to_numpy(zero_copy_only=False)
        if lengths.size and (lengths != lengths[0]).any():  # a total that divides evenly would hide it
            raise DataError(f"{name} split: feature {feature!r} has rows of different lengths")
        flat = flat.flatten()
    raw = np.asarray(flat.to_numpy(zero_copy_only=False))
    if (problem := beyond_float32(raw, f"feature {feature!r}")) is not None:
        raise DataError(f"{name} split: {problem}")
    values = raw.astype(np.float32)
    if rows == 0 or values.size % rows:
        raise DataError(f"{name} split: feature {feature!r} has rows of different lengths")
    return values.reshape(rows, -1)


def _image_source(name: str, feature: str, root: Path, cell: Any) -> Any:
    """An image cell's PNG/JPEG bytes (as a file object) or the file it names under the root; None where it
    holds neither."""
    if isinstance(cell, bytes):
        return io.BytesIO(cell)
    if not isinstance(cell, dict):
        return None
    if isinstance(cell.get("bytes"), bytes) and cell["bytes"]:
        return io.BytesIO(cell["bytes"])
    if not (isinstance(cell.get("path"), str) and cell["path"]):
        return None
    _present(f"{name} split: feature {feature!r}: image", root / cell["path"])
    return root / cell["path"]


def _images(name: str, root: Path, column: Any, feature: str) -> np.ndarray:
    """An image feature's column (PNG/JPEG bytes, or a path under the root) as uint8 (rows, H, W, 3)."""
    from PIL import Image, UnidentifiedImageError

    frames = []
    for cell in column.to_pylist():
        source = _image_source(name, feature, root, cell)
        if source is None:
            raise DataError(f"{name} split: feature {feature!r} holds a value that is no image (expected PNG/JPEG "
                            f"bytes or a path): {repr(cell)[:80]}")
        try:
            with Image.open(source) as img:
                frames.append(np.asarray(img.convert("RGB")))
        except (OSError, UnidentifiedImageError, Image.DecompressionBombError) as e:
            raise DataError(f"{name} split: feature {feature!r} holds an unreadable image ({e})") from None
    if len({f.shape for f in frames}) > 1:
        raise DataError(f"{name} split: feature {feature!r} has images of different sizes")
    return np.stack(frames)


def _check_rate(name: str, path: Path, rate: Any, fps: float) -> None:
    """A video at another rate than info.json's fps: a slower one lacks frames, and a faster one would match
    each row to a frame up to half a frame off, without a word."""
    if rate is not None and abs(float(rate) - fps) > 0.01 * fps:
        raise DataError(f"{name} split: video {path} runs at {float(rate):g} fps, but info.json's fps is {fps:g}: "
                        "its frames would not be the rows' (re-encode it, or correct info.json)")


def _decode(name: str, path: Path, wanted: set[int], fps: float) -> dict[int, np.ndarray]:
    """The frames of a video whose numbers (time x fps, rounded) are in `wanted`, as uint8 HxWx3."""
    import av

    _present(f"{name} split: video", path)
    frames: dict[int, np.ndarray] = {}
    last = max(wanted)
    try:
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            _check_rate(name, path, stream.average_rate, fps)
            for frame in container.decode(stream):
                if frame.pts is None or stream.time_base is None:
                    continue
                number = round(float(frame.pts * stream.time_base) * fps)
                if number in wanted:
                    frames[number] = frame.to_ndarray(format="rgb24")
                if number >= last:
                    break
    except (OSError, av.FFmpegError, IndexError, ValueError) as e:
        raise DataError(f"{name} split: video {path} is unreadable ({type(e).__name__}: {e})") from None
    return frames


def _videos(name: str, meta: _Meta, feature: str, episode_of: np.ndarray, timestamps: np.ndarray) -> tuple[
        np.ndarray, list[Path]]:
    """A video feature's frame for each row (its episode's span in a video file, plus the row's timestamp),
    each video file decoded once; and the files read."""
    fps = meta.fps
    file_of_episode = {int(e): meta.video_file(feature, meta.episodes[int(e)]) for e in np.unique(episode_of)}
    start_of_episode = {e: meta.video_start(feature, meta.episodes[e]) for e in file_of_episode}
    numbers = np.rint((np.array([start_of_episode[int(e)] for e in episode_of]) + timestamps) * fps).astype(np.int64)
    files = sorted(set(file_of_episode.values()))
    out = np.empty(len(episode_of), dtype=object)
    for path in files:
        rows = [i for i, e in enumerate(episode_of) if file_of_episode[int(e)] == path]
        decoded = _decode(name, path, {int(numbers[i]) for i in rows}, fps)
        for i in rows:
            if int(numbers[i]) not in decoded:
                raise DataError(f"{name} split: video {path} lacks the frame at {numbers[i] / fps:.3f} s "
                                f"(episode {int(episode_of[i])} of feature {feature!r})")
            out[i] = decoded[int(numbers[i])]
    if len({f.shape for f in out}) > 1:
        raise DataError(f"{name} split: feature {feature!r} has frames of different sizes")
    return np.stack(list(out)), files


def _declared_shape(feature: dict[str, Any]) -> tuple[int, ...] | None:
    """A feature's `shape` in info.json; None where it gives none a reader can use."""
    shape = feature.get("shape")
    if not isinstance(shape, list) or not all(is_json(d, int) for d in shape):
        return None
    return tuple(shape)


def _check_declared(name: str, meta: _Meta, feature: str, values: np.ndarray) -> None:
    """The data agree with the shape info.json declares for `feature`: a numeric row holds prod(shape)
    values; a frame is height x width, whichever of (H, W, C) and (C, H, W) the shape is written in."""
    declared = _declared_shape(meta.features[feature])
    if declared is None:
        return
    if values.ndim == 2:
        agree = values.shape[1] == math.prod(declared)
        found = f"rows of {values.shape[1]} values"
    else:
        agree = len(declared) == 3 and values.shape[1:3] in (declared[:2], declared[1:])
        found = f"{values.shape[1]}x{values.shape[2]} frames"
    if not agree:
        raise DataError(f"{name} split: feature {feature!r} has {found}, but {meta.root / 'meta' / 'info.json'} "
                        f"declares its shape {list(declared)}")


def _obs(name: str, meta: _Meta, keys: list[tuple[ObsKey, list[int] | None]], table: Any) -> tuple[
        dict[str, np.ndarray], list[Path]]:
    """Each obs key's array over the table's rows, and the video files read for them."""
    episode_of = table["episode_index"].to_numpy()
    timestamps = np.asarray(table["timestamp"].to_numpy(), dtype=np.float64)
    if not np.isfinite(timestamps).all():  # a video frame is found by its time
        row = int(np.argmax(~np.isfinite(timestamps)))
        raise DataError(f"{name} split: column 'timestamp' holds {timestamps[row]} (episode {int(episode_of[row])}, "
                        f"frame {int(table['frame_index'][row].as_py())}): each frame needs a finite time")
    obs: dict[str, np.ndarray] = {}
    videos: list[Path] = []
    for ok, index in keys:
        dtype = meta.features[ok.feature].get("dtype")
        if dtype == "video":
            values, files = _videos(name, meta, ok.feature, episode_of, timestamps)
            videos += files
        elif dtype == "image":
            values = _images(name, meta.root, table[ok.feature], ok.feature)
        else:
            values = _numeric(name, table[ok.feature], ok.feature, len(table))
        _check_declared(name, meta, ok.feature, values)
        if index is not None:  # components of a vector (_resolve_keys refuses them for images)
            if max(index) >= values.shape[1]:
                raise DataError(f"{name} split: {ok.key!r} names component {max(index)} of feature {ok.feature!r}, "
                                f"whose rows have {values.shape[1]} (its names in meta/info.json list more)")
            values = values[:, index]
        obs[ok.key] = values
    return obs, videos


def _data_columns(features: dict[str, dict[str, Any]], keys: list[tuple[ObsKey, list[int] | None]]) -> dict[
        str, str | None]:
    """The data files' columns a split reads, with what each must hold: the obs keys' features (not the
    videos, which are files of their own), the actions, and each frame's episode, number and time."""
    columns: dict[str, str | None] = {ok.feature: None if features[ok.feature].get("dtype") == "image" else NUMERIC
                                      for ok, _ in keys if features[ok.feature].get("dtype") != "video"}
    return {**columns, ACTION: NUMERIC, "episode_index": INTEGER, "frame_index": INTEGER, "timestamp": NUMBER}


def read_lerobot_split(name: str, source: LeRobotSource, keys: Sequence[str]) -> Split:
    """One split: the chosen episodes' frames, the obs keys (features or named components) and the
    ``action`` feature, with the episode boundaries."""
    meta = _meta(name, source)
    episodes = _select(name, source, meta)
    resolved = _resolve_keys(name, meta, keys)
    features = meta.features
    if ACTION not in features:
        raise DataError(f"{name} split: {source.root} has no {ACTION!r} feature (features: {', '.join(features)})")
    table, data_files = _frames_table(name, meta, episodes, _data_columns(features, resolved))
    lengths = np.asarray([int(np.sum(table["episode_index"].to_numpy() == e)) for e in episodes], np.int64)
    for e, n in zip(episodes, lengths):
        if n != int(meta.episodes[e]["length"]) or n == 0:
            raise DataError(f"{name} split: episode {e} of {source.root} has {n} frames in its data file but "
                            f"{meta.episodes[e]['length']} in meta/episodes")
    obs, videos = _obs(name, meta, resolved, table)
    rows = len(table)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    names = tuple(f"episode_{e}" for e in episodes)
    attrs = {k: meta.info[k] for k in ("codebase_version", "fps", "robot_type") if meta.info.get(k) is not None}
    actions = _numeric(name, table[ACTION], ACTION, rows)
    _check_declared(name, meta, ACTION, actions)
    return Split(name, source.root, obs, {}, actions, starts, lengths, attrs,
                 demos=names, source=source, files=(source.root / "meta" / "info.json", *data_files, *videos),
                 selection=None if len(episodes) == len(meta.episodes) else names)


__all__ = ["ObsKey", "lerobot_episodes", "parse_obs_key", "read_lerobot_split"]
