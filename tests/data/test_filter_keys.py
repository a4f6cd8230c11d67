"""robomimic filter keys as splits: the demos of ``mask/<key>``, robomimic's other fields loaded, splits
that are not held out refused, the README's example; every bad input one line and exit 2, nothing written."""

from __future__ import annotations

import json
import re
from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml

from mil_tune.data import Demo, Hdf5Source, write_split
from mil_tune.data.hdf5 import read_hdf5_split
from mil_tune.errors import DataError
from mil_tune.run import main
from mil_tune.store import file_digest
from tests.data.readme import ROBOMIMIC, readme_yaml
from tests.helpers import dataset_of

OPERATORS = {"better": ["demo_0", "demo_1", "demo_2"], "okay": ["demo_3", "demo_4"], "worse": ["demo_5", "demo_6"]}
MASKS = {**OPERATORS, "train": ["demo_0", "demo_1", "demo_3", "demo_5"], "valid": ["demo_2", "demo_4", "demo_6"]}
ENV_ARGS = {"env_name": "Lift", "type": 1, "env_kwargs": {"control_freq": 20}}


def _demos(n: int = 7, t: int = 5) -> list[Demo]:
    """Demos with robomimic's obs keys and every per-step field; demo i's actions are all i."""
    rng = np.random.default_rng(0)
    out = []
    for i in range(n):
        obs = {"robot0_eef_pos": rng.normal(size=(t, 3)).astype(np.float32),
               "robot0_gripper_qpos": rng.normal(size=(t, 2)).astype(np.float32),
               "object": rng.normal(size=(t, 10)).astype(np.float32)}
        dones = np.zeros(t, np.int64)
        dones[-1] = 1
        out.append(Demo(obs, np.full((t, 7), i, np.float32), rewards=np.arange(t, dtype=np.float32), dones=dones,
                        states=np.full((t, 4), i, np.float64)))
    return out


def multi_operator(root: Path, masks: dict[str, list[str]] = MASKS) -> Path:
    """The README's demos/multi_operator.hdf5: 7 demos, operator-quality and train/valid filter keys."""
    return write_split(root / "demos" / "multi_operator.hdf5", _demos(), {"env_args": json.dumps(ENV_ARGS)}, masks)


def _config(root: Path, **data: object) -> Path:
    """The README's robomimic example with its `data` section changed by `data` (None drops a split)."""
    cfg = yaml.safe_load(readme_yaml(ROBOMIMIC))
    for split, value in data.items():
        if value is None:
            cfg["data"].pop(split)
        else:
            cfg["data"][split] = value
    path = root / "robomimic.yaml"
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return path


def test_the_readme_example_reads_each_filter_keys_demos(tmp_path):
    multi_operator(tmp_path)
    path = tmp_path / "robomimic.yaml"
    path.write_text(readme_yaml(ROBOMIMIC))
    ds = dataset_of(path, ("train", "val", "test"))
    for split, key in (("train", "better"), ("val", "worse"), ("test", "okay")):
        s = ds.splits[split]
        assert s.demos == tuple(OPERATORS[key]) and s.selection == tuple(OPERATORS[key])
        assert s.actions[s.starts, 0].tolist() == [int(d.split("_")[1]) for d in OPERATORS[key]]
    train = ds.splits["train"]
    assert train.num_demos == 3 and len(train) == 15 and train.source == Hdf5Source(
        (tmp_path / "demos" / "multi_operator.hdf5").resolve(), "better")
    from mil_tune.config import dump_experiment, load_experiment

    exp = load_experiment(path)  # a run's experiment.yaml keeps the forms: --config on it reads the same demos
    assert load_experiment(dump_experiment(exp, tmp_path / "experiment.yaml")).data == exp.data


def test_robomimics_other_fields_load(tmp_path):
    split = read_hdf5_split("train", Hdf5Source(multi_operator(tmp_path), "valid"), ["object"], ())
    assert split.rewards.tolist() == list(range(5)) * 3 and split.dones.tolist() == [0, 0, 0, 0, 1] * 3
    assert split.states.shape == (15, 4) and split.states[::5, 0].tolist() == [2, 4, 6]
    assert split.num_samples.tolist() == [5, 5, 5] and split.env_args == ENV_ARGS
    held = split.select_demos(np.array([2]))
    assert held.demos == ("demo_6",) and held.states[:, 0].tolist() == [6] * 5 and held.num_samples.tolist() == [5]


def test_fields_a_file_lacks_are_none(tmp_path):
    demos = _demos(2)
    demos[1].states = None
    path = write_split(tmp_path / "x.hdf5", demos)
    split = read_hdf5_split("train", Hdf5Source(path), ["object"], ())
    assert split.states is None and split.rewards is not None and split.env_args is None and split.selection is None
    with h5py.File(path) as f:
        assert "mask" not in f and "states" not in f["data/demo_1"]  # nothing written that a demo did not have


def test_the_store_tells_filter_keys_apart_and_keeps_whole_files_keys(tmp_path):
    path = multi_operator(tmp_path)
    digests = {k: read_hdf5_split("train", Hdf5Source(path, k), ["object"], ()).content_digest() for k in MASKS}
    assert len(set(digests.values())) == len(MASKS)
    whole = read_hdf5_split("train", Hdf5Source(path), ["object"], ())
    assert whole.content_digest() == file_digest(path)  # the key stored trainings of whole files were made with


BAD = [  # (the data section's change, what the one line says)
    ({"val": {"file": "demos/multi_operator.hdf5", "filter_key": "valid_operators"}},
     "has no filter key 'valid_operators'; its filter keys: better, okay, train, valid, worse"),
    ({"val": "demos/multi_operator.hdf5"}, "the val split shares 3 of its 7 demos with the train split"),
    ({"val": {"file": "demos/multi_operator.hdf5", "filter_key": "train"}},
     "the val split shares 2 of its 4 demos with the train split (e.g. 'demo_0' of "),
    ({"test": {"file": "demos/multi_operator.hdf5", "filter_key": "worse"}},
     "the test split shares 2 of its 2 demos with the val split (e.g. 'demo_5'"),
    ({"test": {"file": "demos/multi_operator.hdf5", "filter_key": "better"}},
     "the test split shares 3 of its 3 demos with the train split"),
    ({"test": {"file": "demos/missing.hdf5", "filter_key": "okay"}}, "missing.hdf5 is missing"),
    ({"val": {"filter_key": "worse"}}, "data.val: a split names either 'file'"),
    ({"val": {"file": "demos/multi_operator.hdf5", "filter_kye": "worse"}},
     "unknown key 'data.val.filter_kye'; did you mean 'data.val.filter_key'?"),
]


@pytest.mark.parametrize("data, message", BAD, ids=[m.split(";")[0][:40] for _, m in BAD])
def test_bad_filter_key_input_is_one_line_exit_2_and_writes_nothing(data, message, tmp_path, capsys):
    multi_operator(tmp_path)
    out = tmp_path / "out"
    code = main(["--config", str(_config(tmp_path, **data)), "--output", str(out), "--cache", str(tmp_path / "cache")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and message in err, err
    assert not out.exists() and not (tmp_path / "cache").exists()


def test_a_file_without_filter_keys_says_so(tmp_path):
    write_split(tmp_path / "demos" / "multi_operator.hdf5", _demos())
    with pytest.raises(DataError, match=r"has no filter key 'better'; it has no filter keys \(no 'mask' group\)"):
        dataset_of(_config(tmp_path))


def test_a_filter_key_naming_a_missing_demo_or_none(tmp_path):
    multi_operator(tmp_path, {**MASKS, "better": ["demo_0", "demo_9"], "worse": []})
    with pytest.raises(DataError, match="filter key 'better' of .* names demo 'demo_9', which is not a demo of"):
        dataset_of(_config(tmp_path))
    with pytest.raises(DataError, match="filter key 'worse' of .* names no demonstrations"):
        dataset_of(_config(tmp_path, train={"file": "demos/multi_operator.hdf5", "filter_key": "okay"}, test=None))


def test_the_templates_commented_forms_are_valid_splits():
    """configs/own_data.yaml shows the filter-key and LeRobot forms as comments: each parses as a split."""
    from pydantic import TypeAdapter

    from mil_tune.config import CONFIGS, SplitSpec

    lines = [ln.split(":", 1)[1] for ln in (CONFIGS / "own_data.yaml").read_text().splitlines()
             if ln.lstrip().startswith(("#   train: {", "#   val: {", "#   test: {"))]
    specs = [TypeAdapter(SplitSpec).validate_python(yaml.safe_load(ln)) for ln in lines]
    assert len(specs) == 5 and {s.filter_key for s in specs if s.file} == {"better", "worse", "okay"}
    assert [s.episodes for s in specs if s.lerobot] == ["0:40", None]


@pytest.mark.parametrize("alias", ["./demo_0", "demo_0/", "/data/demo_0", "demo_0//", "demo_0/."])
def test_a_demo_named_as_a_path_is_refused_so_held_out_splits_stay_held_out(tmp_path, alias):
    """h5py resolves each of these to demo_0; the held-out check compares names, so a val key spelt so would
    hold a train demo unseen. A filter key names demos as the 'data' group does, or is refused."""
    multi_operator(tmp_path, {**MASKS, "better": ["demo_1", alias]})
    with pytest.raises(DataError, match=f"names demo '{re.escape(alias)}', which is not a demo of its 'data' group"):
        dataset_of(_config(tmp_path))
