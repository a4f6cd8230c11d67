"""LeRobot datasets as split sources: a dataset written by LeRobot's own writer (lerobot-dataset), read back
frame for frame, selected by episodes, its state split by names, and the same in the v2.1 layout; the
README's example searched end to end; every bad input one line and exit 2 with nothing written."""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import yaml

from mil_tune.data import LeRobotSource
from mil_tune.data.lerobot import lerobot_episodes, parse_obs_key, read_lerobot_split
from mil_tune.errors import ConfigError, DataError
from mil_tune.run import main
from tests.data.lerobot_writer import FPS, SHIFT_FROM, as_v21, reach_episode, reencode, write_reach
from tests.data.readme import LEROBOT, readme_yaml
from tests.helpers import dataset_of, search

KEYS = ["observation.state[goal_y,x]", "observation.images.top", "observation.images.side"]


@pytest.fixture(scope="module")
def reach(tmp_path_factory) -> Path:
    """9 episodes of 8 frames, written once by LeRobot's writer."""
    return write_reach(tmp_path_factory.mktemp("lerobot") / "reach")


@pytest.fixture(scope="module")
def reach_v21(reach, tmp_path_factory) -> Path:
    """The same dataset in LeRobot's v2.1 layout (one data file and one video per episode)."""
    return as_v21(reach, tmp_path_factory.mktemp("lerobot_v21") / "reach")


@pytest.fixture
def copy_of(reach, tmp_path):
    """A fresh copy of the dataset under tmp_path/datasets/reach, for a test that edits or points at it."""
    def make() -> Path:
        dest = tmp_path / "datasets" / "reach"
        shutil.copytree(reach, dest)
        return dest
    return make


def test_reads_back_what_lerobots_writer_wrote(reach):
    split = read_lerobot_split("train", LeRobotSource(reach), KEYS)
    frames = [reach_episode(e) for e in range(9)]
    state = np.concatenate([f["observation.state"] for f in frames])
    assert split.num_demos == 9 and split.lengths.tolist() == [8] * 9 and split.starts[:3].tolist() == [0, 8, 16]
    assert np.array_equal(split.obs["observation.state[goal_y,x]"], state[:, [3, 0]])  # by name, in the key's order
    assert np.array_equal(split.actions, np.concatenate([f["action"] for f in frames]))
    side = split.obs["observation.images.side"]
    assert side.dtype == np.uint8  # PNG frames: lossless
    assert np.array_equal(side, np.concatenate([f["observation.images.side"] for f in frames]))
    top = np.concatenate([f["observation.images.top"] for f in frames]).astype(float)
    decoded = split.obs["observation.images.top"].astype(float)
    assert decoded.shape == (72, 16, 16, 3) and np.abs(decoded - top).mean() < 8  # AV1 video: lossy, close
    distance = np.abs(decoded[:, None] - top[None]).mean(axis=(2, 3, 4))
    assert np.array_equal(distance.argmin(axis=1) // 8, np.arange(72) // 8)  # each frame from its own episode
    assert split.demos[0] == "episode_0" and split.attrs["fps"] == 10 and split.selection is None


def test_reads_a_v21_dataset_as_the_v30_one_it_converts_to(reach, reach_v21):
    new, old = (read_lerobot_split("train", LeRobotSource(root), KEYS) for root in (reach, reach_v21))
    assert old.lengths.tolist() == new.lengths.tolist() and old.starts.tolist() == new.starts.tolist()
    assert old.demos == new.demos and np.array_equal(old.actions, new.actions)
    for key in (KEYS[0], KEYS[2]):  # the state and the PNG frames, bit for bit
        assert np.array_equal(old.obs[key], new.obs[key]), key
    top = old.obs["observation.images.top"].astype(float)  # encoded twice: close, each frame its own episode's
    assert np.abs(top - new.obs["observation.images.top"].astype(float)).mean() < 4
    distance = np.abs(top[:, None] - new.obs["observation.images.top"][None].astype(float)).mean(axis=(2, 3, 4))
    assert np.array_equal(distance.argmin(axis=1) // 8, np.arange(72) // 8)
    part = read_lerobot_split("val", LeRobotSource(reach_v21, None, SHIFT_FROM), ["observation.state[x,y]"])
    assert part.demos == ("episode_6", "episode_7", "episode_8")
    assert np.array_equal(part.obs["observation.state[x,y]"][:8], reach_episode(6)["observation.state"][:, :2])
    assert {f.name for f in part.files} >= {"episode_000006.parquet", "episode_000008.parquet"}  # what it read


def test_a_v21_dataset_with_a_broken_episode_list_or_file_says_which(reach_v21, tmp_path):
    root = tmp_path / "reach"
    shutil.copytree(reach_v21, root)
    episodes = root / "meta" / "episodes.jsonl"
    lines = episodes.read_text().splitlines()
    episodes.write_text("\n".join([*lines[:2], '{"episode_index": 2}', *lines[3:]]) + "\n")
    with pytest.raises(DataError, match="episodes.jsonl line 3 is not an episode's row"):
        read_lerobot_split("train", LeRobotSource(root), KEYS)
    episodes.write_text("\n".join(lines) + "\n")
    (root / "data" / "chunk-000" / "episode_000004.parquet").unlink()
    with pytest.raises(DataError, match="LeRobot data file .*episode_000004.parquet is missing"):
        read_lerobot_split("train", LeRobotSource(root), KEYS)
    assert read_lerobot_split("train", LeRobotSource(root, (0, 1)), KEYS).num_demos == 2  # the others still read


def test_episodes_by_list_or_range(reach):
    assert lerobot_episodes("val", LeRobotSource(reach, (4, 1))) == [1, 4]
    assert lerobot_episodes("val", LeRobotSource(reach, None, SHIFT_FROM)) == [6, 7, 8]
    assert lerobot_episodes("val", LeRobotSource(reach, None, 0, 3)) == [0, 1, 2]
    part = read_lerobot_split("val", LeRobotSource(reach, None, SHIFT_FROM), ["observation.state[x,y]"])
    assert part.demos == ("episode_6", "episode_7", "episode_8") and len(part) == 24
    assert np.array_equal(part.obs["observation.state[x,y]"][:8], reach_episode(6)["observation.state"][:, :2])
    whole = read_lerobot_split("val", LeRobotSource(reach), ["observation.state[x,y]"])
    other = read_lerobot_split("val", LeRobotSource(reach, None, 0, 3), ["observation.state[x,y]"])
    assert len({part.content_digest(), whole.content_digest(), other.content_digest()}) == 3  # the store's keys


def test_obs_keys_name_features_or_their_components():
    assert parse_obs_key("observation.images.top").names is None
    key = parse_obs_key("observation.state[ x, goal_x ]")
    assert key.feature == "observation.state" and key.names == ("x", "goal_x")
    for bad in ("observation.state[x,x]", "observation.state[x,]", "a[b]c"):
        with pytest.raises(DataError):
            parse_obs_key(bad)


def _readme_config(root: Path, **changes) -> Path:
    """The README's LeRobot example, with `changes` to its top-level sections, beside datasets/reach."""
    cfg = yaml.safe_load(readme_yaml(LEROBOT))
    for section, value in changes.items():
        cfg[section] = value
    path = root / "lerobot.yaml"
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return path


def test_the_readme_example_searches_a_lerobot_dataset(ray_session, copy_of, tmp_path):
    copy_of()
    path = tmp_path / "lerobot.yaml"
    path.write_text(readme_yaml(LEROBOT))
    ds = dataset_of(path)
    assert ds.train.num_demos == SHIFT_FROM and ds.val.demos == ("episode_6", "episode_7", "episode_8")
    assert ds.features["observation.images.top"].kind.value == "rgb"
    assert ds.features["observation.state[goal_x,goal_y]"].shape == (2,)
    s = search(path, tmp_path / "out", None, ("policy.encoders.rgb", {"type": "conv", "channels": [4], "strides": [2],
                                                                       "feature": 8}),
               train__max_epochs=1, search__searcher="random", search__num_samples=2)
    assert s["modalities"] == ["position", "goal", "top_camera"]
    assert s["trials"] == 2 and np.isfinite(s["val_loss"]) and set(s["mask"]) == set(s["modalities"])
    assert all(t["error"] is None for t in s["trial_table"])


def _edit_info(root: Path, **changes) -> None:
    info = json.loads((root / "meta" / "info.json").read_text())
    info.update(changes)
    (root / "meta" / "info.json").write_text(json.dumps(info))


BAD = [  # (what is wrong, what the one line says)
    ("no_dataset", "data.train.lerobot: not a LeRobot dataset (no meta/info.json)"),
    ("episode_out_of_range", "has no episode 12 (its episodes: 0-8)"),
    ("unknown_feature", "has no feature 'observation.images.wrist' (features: observation.state,"),
    ("unknown_name", "'z' is not a name of 'observation.state' (its names: x, y, goal_x, goal_y)"),
    ("names_of_a_camera", "feature 'observation.images.top' has no component names"),
    ("action_as_obs", "obs key 'action[0]': 'action' is what the policy predicts or what follows the frame"),
    ("val_overlaps_train", "the val split shares 1 of its 4 demos with the train split (e.g. 'episode_5'"),
    ("test_overlaps_val", "the test split shares 3 of its 3 demos with the val split"),
    ("v16_dataset", "is a LeRobot v1.6 dataset; mil_tune reads v3.0 and v2.x"),
    ("no_action", "has no 'action' feature"),
    ("bad_range", "data.val: episodes '6:2': expected a list of indices or 'start:stop'"),
    ("filter_key_on_lerobot", "data.val: filter_key names demos of a robomimic HDF5 file"),
    # masking one of two keys that share a component did not hide it, and the export counted it twice
    ("whole_and_components", "obs keys 'observation.state[x,y]' and 'observation.state' both read components of "
                             "'observation.state': masking one would not hide them"),
    ("shared_component", "obs keys 'observation.state[x,y]' and 'observation.state[y,goal_x]' both read"),
    # read as [6, 7] and '6:' without a word
    ("repeated_episode", "val split: episodes lists episode 7 more than once; list each once"),
    ("range_past_end", "val split: episodes '6:100' runs past"),
]


def _bad_case(case: str, copy_of, root: Path) -> Path:
    """The README's experiment with one thing wrong."""
    data = {"train": {"lerobot": "datasets/reach", "episodes": "0:6"},
            "val": {"lerobot": "datasets/reach", "episodes": "6:"}}
    mods = yaml.safe_load(readme_yaml(LEROBOT))["modalities"]
    dataset = copy_of() if case != "no_dataset" else None
    if case == "episode_out_of_range":
        data["val"]["episodes"] = [6, 12]
    elif case in ("unknown_feature", "unknown_name", "names_of_a_camera", "action_as_obs"):
        mods["goal"] = {"unknown_feature": ["observation.images.wrist"], "unknown_name": ["observation.state[x,z]"],
                        "names_of_a_camera": ["observation.images.top[r]"], "action_as_obs": ["action[0]"]}[case]
    elif case == "val_overlaps_train":
        data["val"]["episodes"] = "5:"
    elif case == "test_overlaps_val":
        data["test"] = {"lerobot": "datasets/reach", "episodes": [6, 7, 8]}
    elif case in ("v16_dataset", "no_action"):
        assert dataset is not None
        if case == "v16_dataset":
            _edit_info(dataset, codebase_version="v1.6")
        else:
            info = json.loads((dataset / "meta" / "info.json").read_text())
            _edit_info(dataset, features={k: v for k, v in info["features"].items() if k != "action"})
    elif case in ("whole_and_components", "shared_component"):
        mods["goal"] = ["observation.state" if case == "whole_and_components" else "observation.state[y,goal_x]"]
    elif case in ("repeated_episode", "range_past_end"):
        data["val"]["episodes"] = [6, 7, 7] if case == "repeated_episode" else "6:100"
    elif case == "bad_range":
        data["val"]["episodes"] = "6:2"
    elif case == "filter_key_on_lerobot":
        data["val"]["filter_key"] = "valid"
    return _readme_config(root, data=data, modalities=mods)


@pytest.mark.parametrize("case, message", BAD, ids=[b[0] for b in BAD])
def test_bad_lerobot_input_is_one_line_exit_2_and_writes_nothing(case, message, copy_of, tmp_path, capsys):
    config = _bad_case(case, copy_of, tmp_path)
    out = tmp_path / "out"
    code = main(["--config", str(config), "--output", str(out), "--cache", str(tmp_path / "cache")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and message in err, err
    assert not out.exists() and not (tmp_path / "cache").exists()


def test_errors_are_data_or_config_errors(copy_of, tmp_path):
    with pytest.raises(DataError, match="has no episode 12"):
        dataset_of(_bad_case("episode_out_of_range", copy_of, tmp_path))
    shutil.rmtree(tmp_path / "datasets")
    with pytest.raises(ConfigError, match="not a LeRobot dataset"):
        dataset_of(_bad_case("no_dataset", copy_of, tmp_path))



def _edit_table(path: Path, edit: Callable[[pa.Table], pa.Table]) -> None:
    """Rewrite a parquet file with `edit` (a pyarrow Table -> Table) applied."""
    pq.write_table(edit(pq.read_table(path)), path)


def _set_column(name: str, values: list[Any] | Callable[[list[Any]], list[Any]],
                type_: pa.DataType | None = None) -> Callable[[pa.Table], pa.Table]:
    """An edit replacing column `name` with `values` (a list, or a function of the old list)."""
    def edit(table: pa.Table) -> pa.Table:
        new = values(table[name].to_pylist()) if callable(values) else values
        return table.set_column(table.schema.get_field_index(name), name, pa.array(new, type_))
    return edit


def _edit_jsonl_line(root: Path, number: int, line: str) -> None:
    path = root / "meta" / "episodes.jsonl"
    lines = path.read_text().splitlines()
    lines[number - 1] = line
    path.write_text("\n".join(lines) + "\n")


def _fifo_in_place_of(path: Path) -> None:
    path.unlink(missing_ok=True)
    os.mkfifo(path)


def _corrupt_v30(case: str, root: Path, files: dict[str, Path]) -> None:
    """One thing wrong in a copy of the v3.0 dataset."""
    info = json.loads(files["info"].read_text())
    column = {"ep_no_episode_index": "episode_index", "ep_no_length": "length", "ep_no_chunk": "data/chunk_index",
              "ep_no_video_start": "videos/observation.images.top/from_timestamp"}
    edits = {
        "info_fps_string": lambda: _edit_info(root, fps="fast"),
        "info_fps_infinite": lambda: _edit_info(root, fps=float("inf")),
        "info_feature_not_dict": lambda: _edit_info(root, features={**info["features"], "observation.state": 5}),
        "no_version": lambda: _edit_info(root, codebase_version=None),
        "info_template_not_text": lambda: _edit_info(root, data_path=5),
        **{f"info_shape_{feature}": (lambda feature=feature, shape=shape: _edit_info(root, features={
            **info["features"], feature: {**info["features"][feature], "shape": shape}}))
           for feature, shape in (("observation.state", [5]), ("action", [3]),
                                  ("observation.images.side", [8, 16, 3]), ("observation.images.top", [3, 16, 8]))},
        "info_template_wide": lambda: _edit_info(root, data_path="data/{chunk_index:>1999999999}.parquet"),
        "info_template_lookup": lambda: _edit_info(root, data_path="data/{chunk_index.real}.parquet"),
        "info_template_long_name": lambda: _edit_info(root, data_path="data/" + "a" * 300 + "{chunk_index}.parquet"),
        "info_nested": lambda: files["info"].write_text("[" * 200_000 + "]" * 200_000),
        "ep_index_null": lambda: _edit_table(files["episodes"], _set_column("episode_index", lambda v: [None, *v[1:]],
                                                                            pa.int64())),
        "ep_index_float": lambda: _edit_table(files["episodes"], _set_column("episode_index",
                                                                             lambda v: [float(i) for i in v])),
        "ep_index_twice": lambda: _edit_table(files["episodes"], _set_column("episode_index",
                                                                             lambda v: [v[0], v[0], *v[2:]])),
        "ep_length_zero": lambda: _edit_table(files["episodes"], _set_column("length", lambda v: [v[0], 0, *v[2:]])),
        "ep_not_parquet": lambda: files["episodes"].write_bytes(b"PAR1 not really"),
        "data_action_strings": lambda: _edit_table(files["data"], _set_column("action", lambda v: [str(a) for a in v])),
        "data_action_huge": lambda: _edit_table(files["data"], _set_column("action", lambda v: [
            [1e300] * len(v[0]), *v[1:]])),
        "data_timestamp_nan": lambda: _edit_table(files["data"], _set_column("timestamp", lambda v: [
            *v[:3], float("nan"), *v[4:]])),
        "data_action_null": lambda: _edit_table(files["data"], _set_column("action", lambda v: [None, *v[1:]])),
        "data_no_timestamp": lambda: _edit_table(files["data"], lambda t: t.drop_columns(["timestamp"])),
        "data_no_action": lambda: _edit_table(files["data"], lambda t: t.drop_columns(["action"])),
        "data_image_not_image": lambda: _edit_table(files["data"], _set_column("observation.images.side",
                                                                               lambda v: ["a picture"] * len(v))),
        "missing_data_file": lambda: files["data"].unlink(),
        "missing_video": lambda: files["video"].unlink(),
        "data_file_fifo": lambda: _fifo_in_place_of(files["data"]),
        "video_fifo": lambda: _fifo_in_place_of(files["video"]),
        "video_faster": lambda: reencode(files["video"], 2 * FPS),
        "video_slower": lambda: reencode(files["video"], FPS // 2),
        "image_path_fifo": lambda: (_fifo_in_place_of(root / "side.png"), _edit_table(files["data"], _set_column(
            "observation.images.side", lambda v: [{"bytes": None, "path": "side.png"}] * len(v)))),
    }
    if case in column:
        _edit_table(files["episodes"], lambda t: t.drop_columns([column[case]]))
    else:
        edits[case]()


def _corrupt_v21(case: str, root: Path, files: dict[str, Path]) -> None:
    """One thing wrong in a copy of the v2.1 dataset (line 3 of episodes.jsonl is episode 2's)."""
    if case == "v21_row_not_json":
        _edit_jsonl_line(root, 3, "{episode_index: 2")
    elif case == "v21_row_not_object":
        _edit_jsonl_line(root, 3, "[2, 8]")
    elif case in ("v21_length_null", "v21_length_text"):
        length = None if case == "v21_length_null" else "8"
        _edit_jsonl_line(root, 3, json.dumps({"episode_index": 2, "length": length}))
    elif case == "v21_index_twice":
        _edit_jsonl_line(root, 3, json.dumps({"episode_index": 1, "length": 8}))
    elif case == "v21_not_text":
        files["jsonl"].write_bytes(b"\x80\x81\x82\n")
    elif case == "v21_chunks_size_text":
        _edit_info(root, chunks_size="big")
    elif case == "v21_missing_video":
        files["video"].unlink()


CORRUPT = [  # (what is wrong, what the one line says: {info}, {episodes}, {data}, {video}, {jsonl} name the files)
    ("info_fps_string", "{info}: 'fps' must be a positive number (frames per second), not 'fast'"),
    ("info_fps_infinite", "{info}: 'fps' must be a positive number (frames per second), not inf"),
    ("info_feature_not_dict", "{info}: feature 'observation.state' is 5, not a mapping (its dtype, shape and names)"),
    ("no_version", "{info} gives no 'codebase_version'"),
    # a declared shape the data do not have: a damaged info.json, or data written by another recipe
    ("info_shape_observation.state", "train split: feature 'observation.state' has rows of 4 values, but {info} "
                                     "declares its shape [5]"),
    ("info_shape_action", "train split: feature 'action' has rows of 2 values, but {info} declares its shape [3]"),
    ("info_shape_observation.images.side", "feature 'observation.images.side' has 16x16 frames, but {info} "
                                           "declares its shape [8, 16, 3]"),
    ("info_shape_observation.images.top", "feature 'observation.images.top' has 16x16 frames, but {info} declares "
                                          "its shape [3, 16, 8]"),
    ("info_template_not_text", "{info}: 'data_path' must be a path template (a string), not 5"),
    ("info_template_wide", "{info}: 'data_path' 'data/{{chunk_index:>1999999999}}.parquet': each field must be a "
                           "plain name with an integer format"),
    ("info_template_lookup", "'data_path' 'data/{{chunk_index.real}}.parquet': each field must be a plain name"),
    ("info_template_long_name", "(309 bytes), longer than a file name may be (255 bytes)"),
    ("info_nested", "{info} is not valid JSON (nested too deeply to read)"),
    ("ep_no_episode_index", "LeRobot episodes file {episodes} has no column 'episode_index'"),
    ("ep_no_length", "LeRobot episodes file {episodes} has no column 'length'"),
    ("ep_no_chunk", "LeRobot episodes file {episodes} has no column 'data/chunk_index'"),
    ("ep_no_video_start", "{episodes} has no column 'videos/observation.images.top/from_timestamp'"),
    ("ep_index_null", "{episodes}: column 'episode_index' is empty (null) in 1 of its 9 rows"),
    ("ep_index_float", "{episodes}: column 'episode_index' must hold integers; it holds double"),
    ("ep_index_twice", "{episodes} lists episode 0 a second time"),
    ("ep_length_zero", "{episodes} gives episode 1 a length of 0; an episode's index must be 0 or more and its "
                       "length 1 or more"),
    ("ep_not_parquet", "LeRobot episodes file {episodes} is not a readable parquet file ("),
    ("data_action_strings", "LeRobot data file {data}: column 'action' must be numeric (numbers, or lists of "
                            "numbers); it holds string"),
    ("data_action_huge", "train split: feature 'action' has values up to 1e+300; beyond 1e+18 their squares"),
    ("data_timestamp_nan", "train split: column 'timestamp' holds nan (episode 0, frame 3): each frame needs a "
                           "finite time"),
    ("data_action_null", "{data}: column 'action' is empty (null) in 1 of its 72 rows"),
    ("data_no_timestamp", "LeRobot data file {data} has no column 'timestamp'"),
    ("data_no_action", "LeRobot data file {data} has no column 'action'"),
    ("data_image_not_image", "feature 'observation.images.side' holds a value that is no image (expected PNG/JPEG "
                             "bytes or a path): 'a picture'"),
    ("missing_data_file", "LeRobot data file {data} is missing"),
    ("missing_video", "video {video} is missing"),
    # a FIFO passes exists(), and opening one blocks until a writer comes: it must be refused, not read
    ("data_file_fifo", "LeRobot data file {data} is not a regular file (a FIFO, socket or device)"),
    ("video_fifo", "video {video} is not a regular file (a FIFO, socket or device)"),
    # a faster video would match rows to frames half a frame off without a word; a slower one lacks frames
    ("video_faster", f"video {{video}} runs at {2 * FPS} fps, but info.json's fps is {FPS}: its frames would not "
                     "be the rows'"),
    ("video_slower", f"video {{video}} runs at {FPS // 2} fps, but info.json's fps is {FPS}"),
    ("image_path_fifo", "feature 'observation.images.side': image {root}/side.png is not a regular file"),
    ("v21_row_not_json", "{jsonl} line 3 is not an episode's row (not JSON: "),
    ("v21_row_not_object", "{jsonl} line 3 is not an episode's row (a JSON object with its episode_index and length)"),
    ("v21_length_null", "{jsonl} line 3 is not an episode's row ('length' is None, not a whole number)"),
    ("v21_length_text", "{jsonl} line 3 is not an episode's row ('length' is '8', not a whole number)"),
    ("v21_index_twice", "{jsonl} line 3 lists episode 1 a second time"),
    ("v21_not_text", "{jsonl} is not a text file of JSON lines ("),
    ("v21_chunks_size_text", "{info}: 'chunks_size' must be a positive whole number (episodes per chunk folder), "
                             "not 'big'"),
    ("v21_missing_video", "video {video} is missing"),
]


@pytest.mark.parametrize("case, message", CORRUPT, ids=[c[0] for c in CORRUPT])
def test_a_malformed_dataset_is_one_data_error_naming_the_file_and_the_problem(
        case: str, message: str, reach: Path, reach_v21: Path, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    root = tmp_path / "datasets" / "reach"
    shutil.copytree(reach_v21 if case.startswith("v21_") else reach, root)
    first = "chunk-000/episode_000000" if case.startswith("v21_") else "chunk-000/file-000"
    files = {"root": root, "info": root / "meta" / "info.json", "jsonl": root / "meta" / "episodes.jsonl",
             "episodes": root / "meta" / "episodes" / f"{first}.parquet", "data": root / "data" / f"{first}.parquet",
             "video": (root / "videos" / "chunk-000" / "observation.images.top" / "episode_000000.mp4"
                       if case.startswith("v21_") else root / "videos" / "observation.images.top" / f"{first}.mp4")}
    assert all(files[k].is_file() for k in (("info", "jsonl", "data", "video") if case.startswith("v21_")
                                             else ("info", "episodes", "data", "video")))
    (_corrupt_v21 if case.startswith("v21_") else _corrupt_v30)(case, root, files)
    expected = message.format(**{k: str(v) for k, v in files.items()})
    with pytest.raises(DataError) as caught:
        read_lerobot_split("train", LeRobotSource(root), KEYS)
    assert expected in str(caught.value) and len(str(caught.value).splitlines()) == 1, str(caught.value)
    mods = {**yaml.safe_load(readme_yaml(LEROBOT))["modalities"], "side_camera": ["observation.images.side"]}
    config = _readme_config(tmp_path, modalities=mods)
    out = tmp_path / "out"
    code = main(["--config", str(config), "--output", str(out), "--cache", str(tmp_path / "cache")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and expected in err, err
    assert not out.exists() and not (tmp_path / "cache").exists()


def test_rows_of_different_lengths_are_refused_even_where_their_total_divides_evenly():
    """[3, 1, 2] values over 3 rows would reshape into (3, 2) frames whose components shift from row to row."""
    from mil_tune.data.lerobot import _numeric

    ragged = pa.chunked_array([pa.array([[1.0, 2.0, 3.0], [4.0], [5.0, 6.0]])])
    with pytest.raises(DataError, match="feature 'observation.state' has rows of different lengths"):
        _numeric("train", ragged, "observation.state", 3)
    even = pa.chunked_array([pa.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])])
    assert _numeric("train", even, "observation.state", 3).tolist() == [[1, 2], [3, 4], [5, 6]]


def test_a_json_number_too_large_for_a_float_is_no_number():
    from mil_tune.data.lerobot import _is_finite

    assert _is_finite(10) and _is_finite(2.5) and not _is_finite(10 ** 400) and not _is_finite(True)


def test_a_frame_shape_may_be_declared_channels_first_or_last(reach: Path, tmp_path: Path) -> None:
    """LeRobot's own datasets write (H, W, C); older conversions wrote (C, H, W): both are the same frames."""
    root = tmp_path / "reach"
    shutil.copytree(reach, root)
    info = json.loads((root / "meta" / "info.json").read_text())
    side = {**info["features"]["observation.images.side"], "shape": [3, 16, 16],
            "names": ["channels", "height", "width"]}
    _edit_info(root, features={**info["features"], "observation.images.side": side})
    split = read_lerobot_split("train", LeRobotSource(root), ["observation.images.side"])
    assert split.obs["observation.images.side"].shape[1:] == (16, 16, 3)
