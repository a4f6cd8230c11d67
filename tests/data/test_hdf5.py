"""Loading and validating robomimic-layout splits: every problem is one clear DataError."""

from __future__ import annotations

import os

import h5py
import numpy as np
import pytest

from mil_tune.data import Demo, Kind, load_dataset, write_split
from mil_tune.errors import ConfigError, DataError, MilTuneError
from tests.helpers import data_config_of, dataset_of, demos, empty_split, write_config


def test_round_trip_keeps_demo_boundaries(tmp_path):
    cfg = data_config_of(write_config(tmp_path, train=demos(5, t=7), val=demos(2, t=4)))
    ds = load_dataset(cfg)
    assert ds.train.num_demos == 5 and len(ds.train) == 35
    assert list(ds.train.starts) == [0, 7, 14, 21, 28]
    assert ds.features["eef_pos"].kind is Kind.LOW_DIM and ds.features["eef_pos"].shape == (3,)
    assert ds.action_dim == 2
    assert cfg.splits["train"].is_absolute()


def test_an_episode_stacks_its_steps_and_ends_done():
    rows = [{"pos": np.full(2, t, np.float32), "img": np.full((4, 4, 3), t, np.uint8)} for t in range(3)]
    demo = Demo.episode(rows, [np.ones(1)] * 3, rows[1:] + rows[-1:], [0.0, 0.0, 1.0], success=1)
    assert demo.obs["pos"].shape == (3, 2) and demo.obs["img"].shape == (3, 4, 4, 3)
    assert demo.obs["pos"][:, 0].tolist() == [0, 1, 2] and demo.next_obs["pos"][:, 0].tolist() == [1, 2, 2]
    assert demo.dones.tolist() == [0, 0, 1] and demo.rewards.dtype == np.float32
    assert demo.actions.dtype == np.float32 and demo.attrs == {"success": 1}
    assert Demo.episode(rows, [np.ones(1)] * 3).next_obs is None


def test_a_next_obs_of_another_length_than_its_demo_is_refused(tmp_path):
    from mil_tune.data import load_dataset

    path = write_config(tmp_path)
    with h5py.File(tmp_path / "demos" / "val.hdf5", "a") as f:
        f["data/demo_1/next_obs/eef_pos"] = np.zeros((3, 3), np.float32)  # the demo has 6 steps
    with pytest.raises(MilTuneError, match=r"demo_1/next_obs/eef_pos has 3 steps but actions has 6"):
        load_dataset(data_config_of(path), state_keys=["eef_pos"])


def test_a_next_obs_in_some_demos_only_is_refused(tmp_path):
    """It was ignored without a word: the next step's obs stood in for every demo's next state."""
    path = write_config(tmp_path)
    with h5py.File(tmp_path / "demos" / "val.hdf5", "a") as f:
        f["data/demo_1/next_obs/eef_pos"] = np.zeros((6, 3), np.float32)
    with pytest.raises(MilTuneError, match=r"val split: .*val.hdf5: next_obs/eef_pos is in 1 of its 3 demos; give it"):
        load_dataset(data_config_of(path), state_keys=["eef_pos"])


def test_a_val_demo_that_links_to_a_train_demo_is_not_held_out(tmp_path):
    """The held-out check compared (file, demo name): a val demo that was an HDF5 link to a train demo (an
    external link to another file, a soft link or a hard link in the same file) passed it, and the validation
    loss scored policies on a demo they were trained on."""
    import yaml

    from mil_tune.data import Hdf5Source
    from mil_tune.data.hdf5 import hdf5_demo_identities

    path = write_config(tmp_path)
    train, val = tmp_path / "demos" / "train.hdf5", tmp_path / "demos" / "val.hdf5"
    with h5py.File(val, "a") as f:
        f["data/demo_9"] = h5py.ExternalLink("train.hdf5", "/data/demo_2")
    with pytest.raises(DataError, match=r"the val split shares 1 of its 4 demos with the train split \(e.g. 'demo_9'"):
        load_dataset(data_config_of(path))
    config = yaml.safe_load(path.read_text())
    path.write_text(yaml.safe_dump({**config, "data": {"train": {"file": "demos/train.hdf5", "filter_key": "train"},
                                                       "val": {"file": "demos/train.hdf5", "filter_key": "valid"}}}))
    for link in ("soft", "hard"):
        write_split(train, demos(6, seed=1), filter_keys={"train": ["demo_0", "demo_1"], "valid": ["demo_2", "demo_9"]})
        with h5py.File(train, "a") as f:
            f["data/demo_9"] = h5py.SoftLink("/data/demo_0") if link == "soft" else f["data/demo_0"]
        train_ids = hdf5_demo_identities("train", Hdf5Source(train, "train"))
        val_ids = hdf5_demo_identities("val", Hdf5Source(train, "valid"))
        assert sorted(val_ids.values()) == ["demo_2", "demo_9"]
        assert {train_ids[k] for k in val_ids.keys() & train_ids.keys()} == {"demo_0"}, link
        with pytest.raises(DataError, match=r"val split shares 1 of its 2 demos with the train split \(e.g. 'demo_9'"):
            load_dataset(data_config_of(path))


def test_a_demo_that_links_to_nothing_is_one_line(tmp_path):
    path = write_config(tmp_path)
    with h5py.File(tmp_path / "demos" / "val.hdf5", "a") as f:
        f["data/demo_9"] = h5py.SoftLink("/data/gone")
    with pytest.raises(DataError, match=r"val split: .*val.hdf5: demo 'demo_9' cannot be opened \(a link to nothing"):
        load_dataset(data_config_of(path))


def test_kinds_are_inferred_from_shape_and_dtype(tmp_path):
    cfg = data_config_of(write_config(tmp_path, train=demos(3, image=True), val=demos(2, image=True),
                                      modalities={"proprio": ["eef_pos"], "rgb": ["side_image"]}))
    assert load_dataset(cfg).features["side_image"].kind is Kind.RGB


def test_a_scalar_per_step_is_a_vector_of_one(tmp_path):
    """An obs of shape (T,) was "cannot infer the kind ... declare it under 'kinds:'", and declared low_dim it
    was "has per-step shape ()": a dead end. It is a one-component vector, as LeRobot's shape [1] is."""
    def with_scalar(n: int, seed: int) -> list[Demo]:
        out = demos(n, seed=seed)
        for d in out:
            d.obs["force"] = np.linspace(0.0, 1.0, len(d.actions), dtype=np.float32)
        return out

    cfg = data_config_of(write_config(tmp_path, train=with_scalar(3, 1), val=with_scalar(2, 2),
                                      modalities={"proprio": ["eef_pos"], "touch": ["force"]}))
    ds = load_dataset(cfg)
    assert ds.features["force"].kind is Kind.LOW_DIM and ds.features["force"].shape == (1,)
    assert ds.train.obs["force"].shape == (len(ds.train), 1)
    assert ds.train.obs["force"][:6, 0].tolist() == np.linspace(0.0, 1.0, 6, dtype=np.float32).tolist()


def test_write_is_atomic_no_temp_left(tmp_path):
    write_split(tmp_path / "x.hdf5", demos(2))
    assert [p.name for p in tmp_path.iterdir()] == ["x.hdf5"]


@pytest.mark.parametrize("case, message", [
    ("missing_key", "lacks obs key 'gripper'"),
    ("shapes_disagree", "shapes/dtypes that disagree across demos"),
    ("nan", "obs/eef_pos contains NaN or inf (first in demo_0, step 2)"),
    ("empty", "holds no demonstrations"),
    ("corrupt", "is not a readable HDF5 file"),
    ("missing_file", "is missing"),
    ("huge_actions", "val split: {val}: demo_0/actions has values up to 1e+300; beyond 1e+18 their squares "
                     "overflow float32"),  # not "NaN or inf", which is what a float32 cast would have made of them
    ("huge_obs", "val split: {val}: obs/eef_pos has values up to 1e+300; beyond 1e+18"),
    ("fifo_file", "{val} is not a regular file (a FIFO, socket or device)"),  # opening one would block
    ("split_shapes", "has shape (4,) in the val split but (3,) in the train split"),
    ("length", "has 5 steps but actions has 6"),
    ("string_actions", "val split: {val}: demo_0/actions holds |S3 values, not numbers"),
    ("string_obs", "val split: {val}: demo_1/obs/gripper holds |S3 values, not numbers"),
    ("obs_group", "val split: {val}: demo_0/obs/eef_pos is a group, not an array"),
])
def test_bad_data_is_one_clear_error(tmp_path, case, message):
    path = write_config(tmp_path)
    val = tmp_path / "demos" / "val.hdf5"
    if case == "missing_key":
        with h5py.File(val, "a") as f:
            del f["data/demo_1/obs/gripper"]
    elif case == "shapes_disagree":
        with h5py.File(val, "a") as f:
            del f["data/demo_1/obs/gripper"]
            f["data/demo_1/obs/gripper"] = np.zeros((6, 5), np.float32)
    elif case == "nan":
        with h5py.File(val, "a") as f:
            f["data/demo_0/obs/eef_pos"][2, 1] = np.nan
    elif case == "empty":
        empty_split(val)
    elif case == "corrupt":
        val.write_bytes(b"not an hdf5 file at all" * 10)
    elif case == "missing_file":
        val.unlink()
    elif case in ("huge_actions", "huge_obs"):
        with h5py.File(val, "a") as f:  # every demo's key made float64, as their dtypes must agree
            for demo in f["data"]:
                node = f"data/{demo}/" + ("actions" if case == "huge_actions" else "obs/eef_pos")
                values = np.asarray(f[node], np.float64)
                values[1, 0] = 1e300 if demo == "demo_0" else values[1, 0]
                del f[node]
                f[node] = values
    elif case == "fifo_file":
        val.unlink()
        os.mkfifo(val)
    elif case == "split_shapes":
        bad = demos(2)
        for d in bad:
            d.obs["eef_pos"] = np.zeros((6, 4), np.float32)
        write_split(val, bad)
    elif case == "length":
        with h5py.File(val, "a") as f:
            del f["data/demo_0/obs/eef_pos"]
            f["data/demo_0/obs/eef_pos"] = np.zeros((5, 3), np.float32)
    elif case in ("string_actions", "string_obs", "obs_group"):
        with h5py.File(val, "a") as f:
            node = {"string_actions": "data/demo_0/actions", "string_obs": "data/demo_1/obs/gripper",
                    "obs_group": "data/demo_0/obs/eef_pos"}[case]
            length = len(f[node])
            del f[node]
            if case == "obs_group":
                f.create_group(node)
            else:
                f[node] = np.array([[b"abc"]] * length)
    with pytest.raises(MilTuneError) as err:
        dataset_of(path)
    assert message.format(val=val) in str(err.value)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("modalities, extra, message", [
    ({"proprio": ["eef_pos"], "again": ["eef_pos"]}, {}, "is in both"),
    ({"proprio": []}, {}, "lists no obs keys"),
    ({"proprio": ["eef_pos"]}, {"validation": {"loss": "dynamics"}}, "needs validation.state_keys"),
    ({"proprio": ["eef_pos"]}, {"validation": {"loss": "reward"}}, "validation.loss: Input should be 'action'"),
    ({"proprio": ["eef_pos"]}, {"oracle_mask": {"proprio": 1, "rgb": 0}}, "oracle_mask: mask names unknown "
                                                                          "modality 'rgb'"),
    ({"proprio": ["eef_pos"]}, {"kinds": {"eef_pos": "lidar"}}, "kinds.eef_pos: Input should be 'low_dim'"),
    ({"proprio": ["eef_pos"]}, {"extra_field": 1}, "unknown key 'extra_field'"),
    ({"proprio": ["eef_pos"]}, {"validation": {"loss": "dynamics", "state_keys": ["gripper"]}},
     "validation.state_keys: 'gripper' is in no modality"),
])
def test_bad_config_is_one_clear_error(tmp_path, modalities, extra, message):
    with pytest.raises(ConfigError, match=message):
        data_config_of(write_config(tmp_path, modalities=modalities, **extra))


def test_unknown_obs_key_in_config(tmp_path):
    path = write_config(tmp_path, modalities={"proprio": ["eef_pos"], "cam": ["wrist_image"]})
    with pytest.raises(DataError, match="lacks obs key 'wrist_image'"):
        dataset_of(path)


@pytest.mark.parametrize("case, message", [
    ("float_rgb", "declared rgb but holds float64, not uint8"),
    ("dtype_across_splits", "is int16 in the val split but uint8 in the train split"),
])
def test_image_dtypes_are_checked(tmp_path, case, message):
    train, val = demos(3, image=True), demos(2, image=True)
    kinds = {}
    if case == "float_rgb":
        for d in train + val:
            d.obs["side_image"] = d.obs["side_image"].astype(np.float64)
        kinds = {"side_image": "rgb"}
    else:
        for d in val:
            d.obs["side_image"] = d.obs["side_image"].astype(np.int16)
    path = write_config(tmp_path, train=train, val=val, modalities={"p": ["eef_pos"], "cam": ["side_image"]},
                        kinds=kinds)
    with pytest.raises(DataError, match=message):
        dataset_of(path)


@pytest.mark.parametrize("case, message", [
    ("channels_first", "per-step shape (3, 16, 16) looks channels-first (C x H x W); store images H x W x C, e.g. "
                       "np.moveaxis(x, 1, -1) on the (T, C, H, W) array, to get per-step shape (16, 16, 3)"),
    ("channels_first_declared", "per-step shape (3, 16, 16) looks channels-first"),
    ("rgb_declared_depth", "obs key 'side_image' is declared depth but has per-step shape (16, 16, 3): depth is "
                           "H x W or H x W x 1"),
    ("uint16_depth", "is depth stored as uint16: depth reaches its convolutions as stored, so give it as float32 "
                     "metres"),
    ("uint8_gray", "is depth stored as uint8"),
])
def test_an_image_layout_that_its_encoder_would_misread_is_refused(tmp_path, case, message):
    """A (T, 3, H, W) camera was "cannot infer the kind" naming no key, and declared rgb it was told to set
    policy.encoders.rgb; an RGB image declared depth, or depth in sensor units (uint16 millimetres), ran the
    whole search on unscaled pixels, exit 0."""
    train, val = demos(3, image=True), demos(2, image=True)
    for d in train + val:
        image = d.obs["side_image"]
        if case.startswith("channels_first"):
            d.obs["side_image"] = np.ascontiguousarray(np.moveaxis(image, -1, 1))
        elif case == "uint16_depth":
            d.obs["side_image"] = (image[..., :1].astype(np.uint16) * 8)
        elif case == "uint8_gray":
            d.obs["side_image"] = np.ascontiguousarray(image[..., :1])
    kinds = {"channels_first": {}, "channels_first_declared": {"side_image": "rgb"},
             "rgb_declared_depth": {"side_image": "depth"}, "uint16_depth": {}, "uint8_gray": {}}[case]
    path = write_config(tmp_path, train=train, val=val, modalities={"p": ["eef_pos"], "cam": ["side_image"]},
                        kinds=kinds)
    with pytest.raises(DataError) as err:
        dataset_of(path)
    assert message in str(err.value) and "'side_image'" in str(err.value)


def _replace(f: h5py.File, node: str, value: object) -> None:
    del f[node]
    f[node] = value


# Malformed content a hostile pass found raising a traceback; each is an edit of the val file.
MALFORMED = {
    "scalar_obs": (lambda f: _replace(f, "data/demo_1/obs/eef_pos", np.float32(1)),
                   "demo_1/obs/eef_pos is a single value, not one row per step"),
    "scalar_rewards": (lambda f: f.create_dataset("data/demo_1/rewards", data=np.float32(1)),
                       "demo_1/rewards is a single value"),
    "rewards_ndim": (lambda f: [f.create_dataset(f"data/{d}/rewards", data=np.zeros((6, 1) if d == "demo_0" else 6))
                                for d in f["data"]], "'rewards' has shapes that disagree across demos"),
    "success_str": (lambda f: f["data/demo_0"].attrs.create("success", "yes"),
                    "demo_0: attribute 'success' is 'yes', not an integer"),
    "success_nan": (lambda f: f["data/demo_0"].attrs.create("success", np.nan), "attribute 'success' is nan"),
    "num_samples_array": (lambda f: f["data/demo_0"].attrs.create("num_samples", [6, 6]),
                          "attribute 'num_samples' is [6, 6], not an integer"),
    "demo_is_a_dataset": (lambda f: _replace(f, "data/demo_0", np.float32(1)),
                          "demo_0 is not a group of a demo's arrays"),
    "obs_is_a_dataset": (lambda f: _replace(f, "data/demo_0/obs", np.zeros((6, 3), np.float32)),
                         "demo_0/obs is not a group of obs keys"),
    "next_obs_shapes": (lambda f: [f.create_dataset(f"data/{d}/next_obs/eef_pos", data=np.zeros(
        (len(f[f"data/{d}/actions"]), 4 if d == "demo_1" else 3), np.float32)) for d in f["data"]],
        "obs key 'eef_pos' has shapes/dtypes that disagree across demos"),
    "next_obs_not_obs": (lambda f: [f.create_dataset(f"data/{d}/next_obs/eef_pos", data=np.zeros(
        (len(f[f"data/{d}/actions"]), 4), np.float32)) for d in f["data"]],
        "next_obs key 'eef_pos' has shape (4,), its obs (3,)"),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_content_is_one_clear_error(tmp_path, case):
    edit, message = MALFORMED[case]
    path = write_config(tmp_path)
    with h5py.File(tmp_path / "demos" / "val.hdf5", "a") as f:
        edit(f)
    with pytest.raises(MilTuneError) as err:
        load_dataset(data_config_of(path), state_keys=["eef_pos"])
    assert message in str(err.value) and "\n" not in str(err.value), str(err.value)


def test_a_grayscale_camera_declared_rgb_loads_as_rgb(tmp_path):
    """The refusal of uint8 depth names this way out; it must load, scaled as pixels."""
    train, val = demos(3, image=True), demos(2, image=True)
    for d in train + val:
        d.obs["side_image"] = np.ascontiguousarray(d.obs["side_image"][..., :1])
    path = write_config(tmp_path, train=train, val=val, modalities={"p": ["eef_pos"], "cam": ["side_image"]},
                        kinds={"side_image": "rgb"})
    feature = dataset_of(path).features["side_image"]
    assert (feature.kind, feature.shape) == (Kind.RGB, (16, 16, 1))
