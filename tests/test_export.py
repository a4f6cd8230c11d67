"""`python -m mil_tune.export RUN_DIR`: the chosen mask as obs keys, a robomimic fragment and LeRobot's
input features; bad input is one line, exit 2, and nothing written."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
import yaml

from mil_tune.data import Feature, Kind, Modality
from mil_tune.export import ObsKey, lerobot_fragment, main
from mil_tune.policy import MaskedPolicy
from mil_tune.policy.checkpoint import save_policy

FEATURES = {"eef_pos": {"modality": "proprio", "kind": "low_dim", "shape": [3]},
            "gripper": {"modality": "proprio", "kind": "low_dim", "shape": [2]},
            "top_image": {"modality": "rgb_top", "kind": "rgb", "shape": [24, 32, 3]},
            "side_image": {"modality": "rgb_side", "kind": "rgb", "shape": [16, 16, 3]},
            "side_depth": {"modality": "rgb_side", "kind": "depth", "shape": [16, 16]},
            "observation.velocity": {"modality": "robot", "kind": "low_dim", "shape": [4]}}
MASK = {"rgb_top": 0, "rgb_side": 1, "proprio": 1, "robot": 1}


def _run_dir(root: Path, **summary) -> Path:
    root.mkdir(parents=True)
    body = {"mask": MASK, "modalities": list(MASK), "features": FEATURES, **summary}
    (root / "summary.json").write_text(json.dumps({k: v for k, v in body.items() if v is not None}))
    return root


def test_export_writes_the_kept_keys_for_robomimic_and_lerobot(tmp_path, capsys):
    run = _run_dir(tmp_path / "run")
    assert main([str(run)]) == 0
    out = run / "export"
    assert sorted(p.name for p in out.iterdir()) == ["lerobot.json", "obs_keys.json", "obs_keys.yaml", "robomimic.json"]
    keys = yaml.safe_load((out / "obs_keys.yaml").read_text())
    assert keys == json.loads((out / "obs_keys.json").read_text())
    assert keys["mask"] == MASK and keys["drop"] == ["top_image"]
    assert keys["keep"] == ["side_image", "side_depth", "eef_pos", "gripper", "observation.velocity"]
    assert keys["modalities"]["rgb_top"] == {"keep": False, "keys": ["top_image"]}
    obs = json.loads((out / "robomimic.json").read_text())["observation"]["modalities"]["obs"]
    assert obs == {"low_dim": ["eef_pos", "gripper", "observation.velocity"], "rgb": ["side_image"],
                   "depth": ["side_depth"]}
    lerobot = json.loads((out / "lerobot.json").read_text())
    assert lerobot["input_features"] == {
        "observation.images.side_image": {"type": "VISUAL", "shape": [3, 16, 16]},
        "observation.images.side_depth": {"type": "VISUAL", "shape": [1, 16, 16]},
        "observation.state": {"type": "STATE", "shape": [5]},
        "observation.velocity": {"type": "STATE", "shape": [4]}}
    assert lerobot["obs_keys"]["observation.state"] == ["eef_pos", "gripper"]
    printed = capsys.readouterr().out
    assert printed.startswith("mask 0111: keep side_image, side_depth, eef_pos, gripper, observation.velocity")


def test_an_export_that_cannot_be_written_is_one_line(tmp_path, capsys):
    """A read-only run folder ended in an OSError traceback. (Root writes anywhere, so a folder where a file
    goes stands in for it: the write fails the same way.)"""
    run = _run_dir(tmp_path / "run")
    (run / "export" / "obs_keys.yaml").mkdir(parents=True)
    assert main([str(run)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"mil_tune: error: cannot write {run / 'export' / 'obs_keys.yaml'}: Is a directory; pass "
                   "--output DIR"]
    # a folder of the user's choosing is not told to choose one; a file there is said to be one
    assert main([str(run), "--output", str(run / "export")]) == 2
    assert capsys.readouterr().err.strip() == f"mil_tune: error: cannot write {run / 'export' / 'obs_keys.yaml'}: " \
        "Is a directory"
    (tmp_path / "a_file").write_text("x")
    assert main([str(run), "--output", str(tmp_path / "a_file")]) == 2
    assert capsys.readouterr().err.strip() == f"mil_tune: error: {tmp_path / 'a_file'} is a file, not a folder " \
        "for the export"


def test_own_low_dim_keys_become_lerobots_one_state_vector(tmp_path):
    kept = [ObsKey("eef_pos", "proprio", "low_dim", (3,)), ObsKey("gripper", "proprio", "low_dim", (2,)),
            ObsKey("observation.images.top", "cam", "rgb", (24, 32, 3))]
    frag = lerobot_fragment(kept)
    assert frag["input_features"] == {"observation.state": {"type": "STATE", "shape": [5]},
                                      "observation.images.top": {"type": "VISUAL", "shape": [3, 24, 32]}}
    assert frag["obs_keys"] == {"observation.state": ["eef_pos", "gripper"],
                                "observation.images.top": ["observation.images.top"]}
    assert "names" not in frag


def test_components_of_a_lerobot_state_make_that_state_of_the_kept_components():
    """A LeRobot dataset's modalities name components (`observation.state[x,y]`): the kept ones, in order."""
    kept = [ObsKey("observation.state[x,y]", "position", "low_dim", (2,)),
            ObsKey("observation.state[goal_x,goal_y]", "goal", "low_dim", (2,)),
            ObsKey("observation.images.top", "top_camera", "rgb", (24, 32, 3))]
    frag = lerobot_fragment(kept)
    assert frag["input_features"]["observation.state"] == {"type": "STATE", "shape": [4]}
    assert frag["names"] == {"observation.state": ["x", "y", "goal_x", "goal_y"]}
    assert frag["obs_keys"]["observation.state"] == ["observation.state[x,y]", "observation.state[goal_x,goal_y]"]


def test_a_run_without_features_in_its_summary_reads_the_chosen_checkpoint(tmp_path):
    """Runs made before summaries kept the obs keys: the chosen policy's spec has them."""
    mods = (Modality("p", ("pos",)), Modality("cam", ("image",)))
    feats = {"pos": Feature("pos", Kind.LOW_DIM, (3,)), "image": Feature("image", Kind.RGB, (8, 8, 3))}
    torch.manual_seed(0)
    ckpt = tmp_path / "ckpt"
    ckpt.mkdir()
    save_policy(MaskedPolicy(mods, feats, 2, (1, 0)), ckpt)
    run = tmp_path / "run"
    run.mkdir()
    (run / "summary.json").write_text(json.dumps({
        "mask": {"p": 1, "cam": 0}, "modalities": ["p", "cam"],
        "trial_table": [{"mask": "11", "repeat": 0, "variant": "none", "checkpoint": None},
                        {"mask": "10", "repeat": 0, "variant": "none", "checkpoint": str(ckpt)}]}))
    assert main([str(run), "--output", str(tmp_path / "out")]) == 0
    keys = json.loads((tmp_path / "out" / "obs_keys.json").read_text())
    assert keys["keep"] == ["pos"] and keys["drop"] == ["image"]


BAD = [("missing", "is not a directory"), ("empty", "holds no summary.json"), ("corrupt", "is not valid JSON"),
       ("no_mask", "has no 'mask'"), ("no_features", "records no obs keys"),
       ("foreign_modality", "name modalities its mask lacks: robot"), ("bit_7", "bit for 'rgb_top' is 7, not 0 or 1")]


@pytest.mark.parametrize("case, message", BAD, ids=[b[0] for b in BAD])
def test_a_bad_run_dir_is_one_line_exit_2_and_nothing_written(case, message, tmp_path, capsys):
    run = tmp_path / "run"
    if case == "empty":
        run.mkdir()
    elif case == "corrupt":
        run.mkdir()
        (run / "summary.json").write_text('{"mask": {')
    elif case == "no_mask":
        _run_dir(run, mask=None)
    elif case == "no_features":
        _run_dir(run, features=None)
    elif case == "foreign_modality":
        _run_dir(run, mask={"rgb_top": 0, "rgb_side": 1, "proprio": 1}, modalities=["rgb_top", "rgb_side", "proprio"])
    elif case == "bit_7":
        _run_dir(run, mask={"rgb_top": 7, "rgb_side": 1, "proprio": 1})
    assert main([str(run)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("mil_tune: error: ") and message in err, err
    assert not (run / "export").exists()
