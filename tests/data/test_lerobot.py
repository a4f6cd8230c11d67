"""LeRobot datasets as split sources: a dataset written by LeRobot's own writer (lerobot-dataset), read back
frame for frame, selected by episodes, its state split by names, and the same in the v2.1 layout; the
README's example searched end to end; every bad input one line and exit 2 with nothing written."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from mil_tune.data import LeRobotSource
from mil_tune.data.lerobot import lerobot_episodes, parse_obs_key, read_lerobot_split
from mil_tune.errors import ConfigError, DataError
from mil_tune.run import main
from tests.data.lerobot_writer import SHIFT_FROM, as_v21, reach_episode, write_reach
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
    with pytest.raises(DataError, match="episode_000004.parquet is not a readable LeRobot data file"):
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
    ("val_overlaps_train", "the val split shares 1 of its 4 demos with the train split (e.g. 'episode_5'"),
    ("test_overlaps_val", "the test split shares 3 of its 3 demos with the val split"),
    ("v16_dataset", "is a LeRobot v1.6 dataset; mil_tune reads v3.0 and v2.x"),
    ("no_action", "has no 'action' feature"),
    ("bad_range", "data.val: episodes '6:2': expected a list of indices or 'start:stop'"),
    ("filter_key_on_lerobot", "data.val: filter_key names demos of a robomimic HDF5 file"),
]


def _bad_case(case: str, copy_of, root: Path) -> Path:
    """The README's experiment with one thing wrong."""
    data = {"train": {"lerobot": "datasets/reach", "episodes": "0:6"},
            "val": {"lerobot": "datasets/reach", "episodes": "6:"}}
    mods = yaml.safe_load(readme_yaml(LEROBOT))["modalities"]
    dataset = copy_of() if case != "no_dataset" else None
    if case == "episode_out_of_range":
        data["val"]["episodes"] = [6, 12]
    elif case in ("unknown_feature", "unknown_name", "names_of_a_camera"):
        mods["goal"] = {"unknown_feature": ["observation.images.wrist"], "unknown_name": ["observation.state[x,z]"],
                        "names_of_a_camera": ["observation.images.top[r]"]}[case]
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

