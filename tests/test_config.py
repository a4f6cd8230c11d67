"""mil_tune.config: reading experiment files, `--set` overrides, the one-line errors, writing them back."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

import mil_tune.config as config
from mil_tune.config import (
    Experiment,
    builtin_config,
    builtin_experiments,
    dump_experiment,
    load_experiment,
    parse_value,
    read_yaml,
    set_key,
)
from mil_tune.errors import ConfigError
from mil_tune.train_config import TrainConfig

TOY = builtin_config("toy")


def _error(path, overrides=()) -> str:
    with pytest.raises(ConfigError) as e:
        load_experiment(path, overrides)
    msg = str(e.value)
    assert "\n" not in msg, msg
    return msg


def _write(tmp_path: Path, body: str, name: str = "exp.yaml") -> Path:
    path = tmp_path / name
    path.write_text(body)
    return path


# --- --set: set_key and parse_value ------------------------------------------------------------------
def test_set_key_sets_nested_keys_and_creates_sections():
    raw = {"train": {"lr": 0.1}}
    set_key(raw, "train.max_epochs", 3)
    set_key(raw, "task.options.n_train", 7)
    set_key(raw, "seed", 4)
    assert raw == {"train": {"lr": 0.1, "max_epochs": 3}, "task": {"options": {"n_train": 7}}, "seed": 4}


def test_set_key_fills_a_section_that_is_null():
    raw = {"train": None}
    set_key(raw, "train.lr", 0.5)
    assert raw == {"train": {"lr": 0.5}}


def test_set_key_replaces_an_existing_value():
    raw = {"train": {"lr": 0.1}}
    set_key(raw, "train.lr", 0.2)
    set_key(raw, "train", {"max_epochs": 2})
    assert raw == {"train": {"max_epochs": 2}}


def test_set_key_refuses_a_key_through_a_value():
    raw = {"train": {"lr": 0.1}}
    with pytest.raises(ConfigError, match=r"--set train\.lr\.x=\.\.\.: train\.lr is a value, not a section"):
        set_key(raw, "train.lr.x", 1)
    assert raw == {"train": {"lr": 0.1}}


@pytest.mark.parametrize("dotted", ["train..lr", ".lr", "train.", ""])
def test_set_key_refuses_an_empty_part(dotted):
    raw: dict = {}
    with pytest.raises(ConfigError, match="the key has an empty part"):
        set_key(raw, dotted, 1)
    assert raw == {}


@pytest.mark.parametrize("text, value", [
    ("3", 3), ("0.5", 0.5), ("1.0e-3", 1e-3), ("false", False), ("true", True), ("null", None),
    ("[1, 2]", [1, 2]), ("{a: 1}", {"a": 1}), ("random", "random"), ("'011'", "011"),
    ("", ""), ("   ", ""),
])
def test_parse_value_types_as_yaml_does(text, value):
    got = parse_value(text)
    assert got == value and type(got) is type(value)


def test_parse_value_keeps_text_yaml_cannot_read():
    assert parse_value("[1, 2") == "[1, 2"
    assert parse_value("a: b: c") == "a: b: c"


def test_load_experiment_applies_overrides_in_order():
    exp = load_experiment(TOY, [("train.max_epochs", 3), ("train.lr", parse_value("0.25")),
                                ("search.searcher", "random"), ("train.max_epochs", 5),
                                ("resources.max_concurrent", 2)])
    assert exp.train.max_epochs == 5 and exp.train.lr == 0.25
    assert exp.search.searcher == "random" and exp.resources.max_concurrent == 2
    assert exp.train.batch_size == 256  # the file's other keys stay
    assert exp.name == "toy"


def test_load_experiment_override_creates_a_missing_section(tmp_path):
    path = _write(tmp_path, "task: {name: toy}\n", "mine.yaml")
    exp = load_experiment(path, [("policy.encoders.low_dim.type", "mlp"), ("policy.encoders.low_dim.hidden", 16)])
    assert exp.policy.encoders.low_dim.type == "mlp" and exp.policy.encoders.low_dim.hidden == 16
    assert exp.name == "mine"  # the file's stem


def test_load_experiment_without_a_file_is_the_defaults_and_overrides():
    exp = load_experiment(None, [("task.name", "toy"), ("seed", 3)])
    assert exp.task is not None and exp.task.name == "toy" and exp.seed == 3
    assert exp.name is None and exp.train == TrainConfig()


def test_load_experiment_resolves_data_against_the_files_folder(tmp_path):
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "train.hdf5").write_bytes(b"")
    (tmp_path / "d" / "val.hdf5").write_bytes(b"")
    path = _write(tmp_path, "data: {train: d/train.hdf5, val: d/val.hdf5}\nmodalities: {a: [x]}\n")
    exp = load_experiment(path)
    assert exp.data == {"train": str((tmp_path / "d" / "train.hdf5").resolve()),
                        "val": str((tmp_path / "d" / "val.hdf5").resolve())}


def test_load_experiment_names_a_missing_data_file(tmp_path):
    path = _write(tmp_path, "data: {train: nope.hdf5}\nmodalities: {a: [x]}\n")
    msg = _error(path)
    assert msg.startswith(f"{path}: data.train: ") and msg.endswith("nope.hdf5 is missing")


# --- read_yaml -------------------------------------------------------------------------------------------
def _read_error(path: Path) -> str:
    with pytest.raises(ConfigError) as e:
        read_yaml(path)
    msg = str(e.value)
    assert "\n" not in msg and str(path) in msg, msg
    return msg


def test_read_yaml_reads_a_mapping_and_an_empty_file(tmp_path):
    assert read_yaml(_write(tmp_path, "a: 1\nb: {c: [1, 2]}\n")) == {"a": 1, "b": {"c": [1, 2]}}
    assert read_yaml(_write(tmp_path, "# only a comment\n", "empty.yaml")) == {}


def test_read_yaml_refuses_binary_bytes(tmp_path):
    path = tmp_path / "bin.yaml"
    path.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe\x00\x00")
    assert "is not a text (UTF-8) YAML file" in _read_error(path)


def test_read_yaml_refuses_invalid_yaml_in_one_line(tmp_path):
    path = _write(tmp_path, "train: {lr: 0.1\nsearch:\n  - [\n")
    assert f"config {path} is not valid YAML: " in _read_error(path)


@pytest.mark.parametrize("body, kind", [("- a\n- b\n", "list"), ("just text\n", "str"), ("3\n", "int")])
def test_read_yaml_refuses_a_top_level_that_is_not_a_mapping(tmp_path, body, kind):
    path = _write(tmp_path, body)
    assert _read_error(path) == f"config {path} must be a mapping of sections, not {kind}"


def test_read_yaml_names_a_missing_file(tmp_path):
    path = tmp_path / "missing.yaml"
    assert _read_error(path).startswith(f"cannot read config {path}: ")
    assert _read_error(tmp_path).startswith(f"cannot read config {tmp_path}: ")  # a folder


def test_load_experiment_passes_read_errors_on(tmp_path):
    path = _write(tmp_path, "- a\n")
    assert "must be a mapping of sections" in _error(path)


# --- explain: the one-line errors ---------------------------------------------------------------------------
@pytest.mark.parametrize("key, suggestion", [
    ("train.max_epoch", "train.max_epochs"),
    ("trian", "train"),
    ("resources.max_concurent", "resources.max_concurrent"),
    ("search.num_sample", "search.num_samples"),
    ("policy.hiden", "policy.hidden"),
])
def test_unknown_key_names_the_nearest_known_one(key, suggestion):
    msg = _error(TOY, [(key, 3)])
    assert msg == f"command line: unknown key {key!r}; did you mean {suggestion!r}?"


def test_unknown_key_without_a_near_one_lists_the_known_keys():
    msg = _error(TOY, [("train.zzzzqqq", 1)])
    assert msg.startswith("command line: unknown key 'train.zzzzqqq'; known keys: ")
    known = msg.split("known keys: ")[1].split(", ")
    assert known == [f.name for f in dataclasses.fields(TrainConfig)]


def test_unknown_key_in_a_file_names_the_file(tmp_path):
    path = _write(tmp_path, "task: {name: toy}\ntrain: {max_epoch: 3}\n")
    assert _error(path) == f"{path}: unknown key 'train.max_epoch'; did you mean 'train.max_epochs'?"


def test_unknown_key_inside_a_union_member_suggests_that_members_keys():
    msg = _error(TOY, [("policy.encoders.rgb", {"type": "mlp", "hiden": 3})])
    assert msg == "command line: unknown key 'policy.encoders.rgb.hiden'; did you mean 'policy.encoders.rgb.hidden'?"


@pytest.mark.parametrize("key, value, expected", [
    ("train.max_epochs", 0, "train.max_epochs: Input should be greater than 0 (got 0)"),
    ("train.lr", -1.0, "train.lr: Input should be greater than 0 (got -1.0)"),
    ("train.holdout", 0.9, "train.holdout: Input should be less than or equal to 0.5 (got 0.9)"),
    ("resources.cpus_per_trial", 0, "resources.cpus_per_trial: Input should be greater than 0 (got 0)"),
    ("resources.gpus_per_trial", -1, "resources.gpus_per_trial: Input should be greater than or equal to 0 (got -1)"),
    ("search.num_samples", 0, "search.num_samples: Input should be greater than 0 (got 0)"),
    ("seed", -1, "seed: Input should be greater than or equal to 0 (got -1)"),
])
def test_value_out_of_range_names_the_key_and_the_input(key, value, expected):
    assert _error(TOY, [(key, value)]) == f"command line: {expected}"


def test_strict_integers_refuse_booleans_and_fractions():
    assert _error(TOY, [("train.max_epochs", True)]).endswith("train.max_epochs: Input should be a valid integer "
                                                             "(got True)")
    assert "train.batch_size: " in _error(TOY, [("train.batch_size", 2.5)])


def test_bad_choice_names_the_key_and_the_value():
    msg = _error(TOY, [("search.searcher", "bayes")])
    assert msg.startswith("command line: search.searcher: ") and msg.endswith("(got 'bayes')")
    msg = _error(TOY, [("policy.head", "transformer")])
    assert msg == "command line: policy.head: Input should be 'mlp' or 'lstm' (got 'transformer')"


def test_bad_value_in_the_file_names_the_file(tmp_path):
    path = _write(tmp_path, "task: {name: toy}\ntrain: {max_epochs: 0}\n")
    assert _error(path) == f"{path}: train.max_epochs: Input should be greater than 0 (got 0)"


def test_the_command_line_is_the_source_only_for_the_key_it_set(tmp_path):
    path = _write(tmp_path, "task: {name: toy}\ntrain: {max_epochs: 0}\n")
    # an override elsewhere (even in the same section) leaves the blame with the file
    assert _error(path, [("train.lr", 0.5)]).startswith(f"{path}: train.max_epochs: ")
    assert _error(path, [("train.max_epochs", -2)]).startswith("command line: train.max_epochs: ")
    # a whole section set on the command line owns the keys under it
    assert _error(path, [("train", {"lr": 0})]) == "command line: train.lr: Input should be greater than 0 (got 0)"
    assert _error(TOY, [("train", 5)]).startswith("command line: train: ")


def test_the_command_line_is_the_source_for_a_key_under_a_list_it_set():
    msg = _error(TOY, [("compare.methods", ["MIL", "Bogus"])])
    assert msg.startswith("command line: compare.methods[1]: ") and msg.endswith("(got 'Bogus')")


def test_a_label_replaces_the_file_name(tmp_path):
    path = _write(tmp_path, "task: {name: toy}\ntrain: {max_epochs: 0}\n")
    with pytest.raises(ConfigError, match=r"^my label: train\.max_epochs: Input should be greater than 0"):
        load_experiment(path, label="my label")


def test_items_of_lists_are_shown_as_indices():
    msg = _error(TOY, [("policy.encoders.rgb", {"type": "conv", "channels": [16, 0], "strides": [1, 1]})])
    # the discriminated union's tag ('conv') is not a key of the file: it is not in the path
    assert msg == "command line: policy.encoders.rgb.channels[1]: Input should be greater than 0 (got 0)"
    msg = _error(TOY, [("compare.mask_average", ["011", 101])])
    assert msg.startswith("command line: compare.mask_average[1]: ")


def test_a_union_member_tag_is_not_shown_in_the_key_path():
    # search.mask is `str | dict[str, int] | None`: pydantic's error location ends in the member it tried ('str')
    msg = _error(TOY, [("search.mask", [1, 0])])
    assert msg.startswith("command line: search.mask: ")
    assert "str" not in msg.split(":")[1]
    msg = _error(TOY, [("compare.mask_average", ["011", {"a": "x"}])])
    assert msg.startswith("command line: compare.mask_average[1]: ")
    assert "dict[" not in msg and ".str" not in msg


def test_a_model_check_has_no_key_and_names_the_source(tmp_path):
    path = _write(tmp_path, "seed: 1\n")
    assert _error(path) == (f"{path}: an experiment needs either 'task' (a built-in task) or 'data' "
                            "(your HDF5 splits)")
    msg = _error(TOY, [("policy.encoders.rgb", {"type": "conv", "channels": [16, 8], "strides": [1]})])
    assert msg == "command line: policy.encoders.rgb: channels (2) and strides (1) need one entry per layer"


def test_a_missing_key_is_named():
    assert _error(TOY, [("task", {"options": {}})]) == "command line: task.name: missing"


def test_a_section_given_a_list_does_not_print_the_list():
    msg = _error(TOY, [("task.options", [1, 2])])
    assert msg.startswith("command line: task.options: ") and "got" not in msg


# --- writing and the built-in files ------------------------------------------------------------------------
@pytest.mark.parametrize("overrides", [
    [],
    [("search.searcher", "coord_descent"), ("search.rule", "cyclic"),
     ("search.order", ["goal", "proprio", "goal_copy", "distractor"]),
     ("policy.encoders.rgb", {"type": "conv", "channels": [8, 8], "strides": [2, 1], "feature": 16}),
     ("policy.encoders.low_dim", {"type": "mlp", "hidden": 8}), ("resources.gpus_per_trial", 0.25),
     ("compare.mask_average", ["1100", {"proprio": 1, "goal": 0, "goal_copy": 1, "distractor": 0}]),
     ("tracking.uri", "file:///tmp/x"), ("train.mask_dropout", 0.25)],
    [("search.searcher", "fixed"), ("search.mask", "1100"), ("search.repeats", 3)],
])
def test_dump_then_load_is_the_same_experiment(tmp_path, overrides):
    exp = load_experiment(TOY, overrides)
    path = dump_experiment(exp, tmp_path / "experiment.yaml")
    again = load_experiment(path)
    assert isinstance(again, Experiment)
    assert again == exp


def test_dump_then_load_own_data_keeps_paths_and_kinds(tmp_path):
    from tests.helpers import write_config

    src = write_config(tmp_path / "src", kinds={"eef_pos": "low_dim"}, oracle_mask="proprio=1,gripper=0")
    exp = load_experiment(src)
    (tmp_path / "elsewhere").mkdir()
    again = load_experiment(dump_experiment(exp, tmp_path / "elsewhere" / "experiment.yaml"))
    assert again == exp and again.kinds == exp.kinds and again.oracle_mask == exp.oracle_mask
    assert again.data == exp.data and Path(again.data["train"]).is_absolute()


def test_builtin_experiments_are_the_files_that_name_a_task():
    names = builtin_experiments()
    assert names == sorted(names)
    assert "toy" in names and "own_data" not in names
    for name in names:
        exp = load_experiment(builtin_config(name))
        assert exp.task is not None and exp.name


def test_builtin_experiments_reads_only_a_top_level_task_key(tmp_path, monkeypatch):
    _write(tmp_path, "task: {name: toy}\n", "a.yaml")
    _write(tmp_path, "# first a comment\nseed: 1\ntask:\n  name: toy\n", "b.yaml")
    _write(tmp_path, "data: {train: x.hdf5}\n# task: toy\n", "c.yaml")
    _write(tmp_path, "compare:\n  task: toy\n", "d.yaml")
    _write(tmp_path, "task: {name: toy}\n", "e.yml")
    monkeypatch.setattr(config, "CONFIGS", tmp_path)
    assert builtin_experiments() == ["a", "b"]
    assert builtin_config("a") == tmp_path / "a.yaml"
    with pytest.raises(ConfigError, match=r"no experiment file .*zz\.yaml; built-in experiments: a, b$"):
        builtin_config("zz")


def test_no_configs_folder_means_no_builtin_experiments(tmp_path, monkeypatch):
    monkeypatch.setattr(config, "CONFIGS", tmp_path / "absent")
    assert builtin_experiments() == []


@pytest.mark.parametrize("bits", ["0110", "1100", "0011"])
def test_a_mask_set_on_the_command_line_stays_a_bit_string(bits):
    """YAML reads 0110 as the octal number 72 and 1100 as an int: a mask key's value is kept as text."""
    from mil_tune.run import experiment_from_args, parser

    args = parser().parse_args(["--task", "toy", "--set", "search.searcher=fixed", "--set", f"search.mask={bits}"])
    exp, _ = experiment_from_args(args)
    assert exp.search.mask == bits
    assert parse_value("0110") == 72 and parse_value("0110", "search.mask") == "0110"  # other keys: YAML's reading


@pytest.mark.parametrize("bits", ["0110", "1100", "0011"])
def test_an_unquoted_mask_in_a_file_stays_a_bit_string(tmp_path, bits):
    path = tmp_path / "x.yaml"
    path.write_text(f"task: {{name: toy}}\nsearch: {{searcher: fixed, mask: {bits}}}\noracle_mask: {bits}\n"
                    "train: {max_epochs: 010}\n")
    raw = read_yaml(path)
    assert raw["search"]["mask"] == bits and raw["oracle_mask"] == bits
    assert raw["train"]["max_epochs"] == 8  # other keys: YAML's reading (octal)
    assert load_experiment(path).search.mask == bits


def test_a_check_across_keys_blames_the_command_line_where_it_set_one_of_them(tmp_path):
    assert _error(TOY, [("search.confidence", 1.0)]) == "command line: search.confidence 1.0 must lie in [0.5, 1)"
    path = _write(tmp_path, "task: {name: toy}\ntrain: {max_epochs: 3, min_epochs: 5}\n")
    assert _error(path) == f"{path}: train.min_epochs 5 is above train.max_epochs 3"
    assert _error(TOY, [("train.max_epochs", 3), ("train.min_epochs", 50)]) == \
        "command line: train.min_epochs 50 is above train.max_epochs 3"


def test_a_key_given_twice_is_refused_not_the_last_one_kept(tmp_path):
    path = _write(tmp_path, "task: {name: toy}\ntask: {name: trap}\n")
    assert _error(path) == f"config {path}: key 'task' is given twice"
    path = _write(tmp_path, "task: {name: toy}\nsearch:\n  eps: 1\n  rule: cyclic\n  eps: 2\n")
    assert _error(path) == f"config {path}: key 'search.eps' is given twice"


def test_an_error_quotes_a_long_value_cut_to_a_line():
    """A 3 MB value was echoed whole: a one-line error of 3 MB."""
    msg = _error(TOY, [("search.rule", "y" * 5000)])
    assert len(msg) < 250 and msg.endswith("yyy' (5002 characters))"), msg


def test_a_key_over_a_yaml_merge_is_an_override_not_a_repeat(tmp_path):
    """`<<: *defaults` then a key of its own is YAML's "defaults, then override": it was refused as a key
    given twice, because the merged pairs had been written into the tree before the check read it."""
    path = _write(tmp_path, "task: {name: toy}\nx-defaults: &d {rule: cyclic, max_passes: 2}\n"
                            "search:\n  <<: *d\n  max_passes: 3\n", "merge.yaml")
    raw = read_yaml(path)
    assert raw["search"] == {"rule": "cyclic", "max_passes": 3}
    path = _write(tmp_path, "search:\n  <<: {rule: cyclic}\n  eps: 1\n  eps: 2\n", "merge_twice.yaml")
    assert _error(path) == f"config {path}: key 'search.eps' is given twice"


def test_a_huge_list_is_not_blamed_on_aliases(tmp_path):
    path = _write(tmp_path, "task: {name: toy}\nlots: [" + ", ".join(["1"] * 100_001) + "]\n")
    assert _error(path) == f"config {path} expands to more than 100000 values; an experiment has hundreds"


def test_an_error_checked_against_the_data_names_where_its_key_was_set():
    """A mask or a state key is checked once the modalities are known, after the file was read: its error
    said "search.mask: ..." and named neither the file nor the command line."""
    prov = config.provenance("mine.yaml", [("search.mask", "101"), ("validation", {"loss": "action"})])
    for key, where in (("search.mask", "command line"), ("validation.state_keys", "command line"),
                       ("oracle_mask", "mine.yaml")):
        with pytest.raises(ConfigError) as err, prov.blamed():
            raise ConfigError(f"{key}: wrong", key=key)
        assert str(err.value) == f"{where}: {key}: wrong"
    with pytest.raises(ConfigError) as err, prov.blamed():
        raise ConfigError("mine.yaml: already placed")  # no key: left as it is
    assert str(err.value) == "mine.yaml: already placed"


def test_test_episodes_on_your_own_data_are_refused_not_ignored():
    """Your own data is tested offline on every test demo: --test-episodes 3 ran all of them, exit 0."""
    own = [("task", None), ("data", {"train": "a.hdf5", "val": "b.hdf5"}), ("modalities", {"p": ["x"]})]
    assert "evaluation.episodes (--test-episodes) sets a built-in task's closed-loop test" in _error(
        TOY, [*own, ("evaluation.episodes", 3)])


def test_a_config_past_a_mib_is_refused_before_it_is_parsed(tmp_path):
    """3 MB of list took PyYAML 15 s and 440 MB to compose before any check could run; now it is not read."""
    path = _write(tmp_path, "task: {name: toy}\nlots:\n" + "  - 1\n" * 500_000)
    assert _error(path) == f"config {path} is over 1 MiB, where an experiment file is a few kB: is it a data file?"


def test_an_unknown_split_and_a_repeated_method_are_refused():
    assert "data: unknown split 'holdout'; a split is one of train, val, test" in _error(
        TOY, [("task", None), ("data", {"train": "a.hdf5", "holdout": "b.hdf5"}), ("modalities", {"p": ["x"]})])
    assert _error(TOY, [("compare.methods", ["MIL", "MIL"])]) == \
        "command line: compare.methods lists MIL more than once"
    assert _error(TOY, [("compare.methods", []), ("compare.searchers", [])]).endswith("nothing to compare")


def test_a_union_member_without_its_tag_says_the_tag_is_missing():
    assert _error(TOY, [("policy.encoders.rgb", {"channels": [8, 16]})]) == \
        "command line: policy.encoders.rgb: needs a 'type' key naming its kind"


@pytest.mark.parametrize("written, read", [("local", None), ("", None), ("10.0.0.2:6379", "10.0.0.2:6379")])
def test_a_local_ray_has_one_meaning_in_the_address(written, read):
    """The checks and connect_ray read None as a local Ray: "local" and "" must not pass for a cluster."""
    assert load_experiment(TOY, [("resources.address", written)]).resources.address == read


def test_mean_decisions_label_their_steps_at_the_searchs_confidence():
    exp = load_experiment(TOY, [("search.decision", "mean"), ("search.repeats", 3), ("search.confidence", 0.6)])
    evidence = exp.search.evidence()
    assert (evidence.sequential, evidence.min_repeats, evidence.max_repeats, evidence.confidence) == (False, 3, 3, 0.6)


@pytest.mark.parametrize("overrides, start", [
    ([], 1),  # the default, pooled: a later step may be decided on one seed each
    ([("search.decision", "sequential")], 2),  # its own paired test needs two; not refused for the pooled default's 1
    ([("search.decision", "sequential"), ("search.min_repeats", 3)], 3),
    ([("search.min_repeats", 2)], 2),
])
def test_tested_decisions_start_on_their_own_number_of_seeds_unless_told(overrides, start):
    evidence = load_experiment(TOY, overrides).search.evidence()
    assert evidence.sequential and evidence.min_repeats == start
    assert evidence.pooled == (("search.decision", "sequential") not in overrides)


@pytest.mark.parametrize("overrides, cap", [
    ([], 3),  # the default, pooled
    ([("search.decision", "sequential")], 4),
    ([("search.max_repeats", 5)], 5),
    ([("search.decision", "sequential"), ("search.max_repeats", 2)], 2),
])
def test_tested_decisions_stop_at_their_own_number_of_seeds_unless_told(overrides, cap):
    evidence = load_experiment(TOY, overrides).search.evidence()
    assert evidence.max_repeats == cap


def test_a_method_that_compares_means_drops_the_numbers_of_seeds_it_does_not_read():
    """MIL-paper (decision mean, one draw) from an experiment that sets min_repeats and max_repeats: refused
    otherwise."""
    overrides = [("search.min_repeats", 2), ("search.max_repeats", 4)]
    search = load_experiment(TOY, overrides).search.for_searcher(decision="mean", repeats=1)
    assert search.min_repeats is None and search.max_repeats is None
    assert (search.evidence().min_repeats, search.evidence().max_repeats) == (1, 1)


@pytest.mark.parametrize("overrides, expected", [
    ([("search.max_repeats", 10 ** 26)], "search.max_repeats: Input should be less than or equal to 100"),
    ([("search.decision", "mean"), ("search.repeats", 101)], "search.repeats: Input should be less than or equal"),
    ([("search.repeats", 3)], "search.repeats is for search.decision mean; pooled decisions train"),
    ([("search.decision", "mean"), ("search.min_repeats", 7), ("search.max_repeats", 3)],
     "search.min_repeats 7 is above search.max_repeats 3"),
    ([("search.decision", "mean"), ("search.tie", "fewer")], "search.tie is for sequential and pooled decisions"),
    ([("search.decision", "mean"), ("search.min_repeats", 3)],
     "search.min_repeats is for sequential and pooled decisions"),
    ([("search.decision", "mean"), ("search.max_repeats", 3)],
     "search.max_repeats is for sequential and pooled decisions"),
    ([("search.min_repeats", 4)], "search.min_repeats 4 is above search.max_repeats 3 (pooled decisions' default)"),
    ([("search.decision", "sequential"), ("search.max_repeats", 1)],
     "search.min_repeats 2 (sequential decisions' default) is above search.max_repeats 1"),
    ([("search.searcher", "random"), ("search.confidence", float("nan"))], "search.confidence nan must lie in"),
    ([("search.searcher", "exhaustive"), ("search.confidence", 5.0)], "search.confidence 5.0 must lie in"),
    ([("search.confidence", "0.9")], "search.confidence: Input should be a valid number (got '0.9')"),
])
def test_search_settings_that_cannot_apply_are_refused_whatever_the_searcher(overrides, expected):
    """A bound keeps a mistyped seed count from planning an endless search; a value the search would ignore
    or misread is refused rather than written to experiment.yaml."""
    msg = _error(TOY, overrides)
    assert msg.startswith("command line: ") and expected in msg


@pytest.mark.parametrize("first, seeds, ranges", [(98, 5, "design and report"), (199, 2, "report and fresh")])
def test_a_comparison_reports_one_range_of_seeds(first, seeds, ranges):
    msg = _error(TOY, [("compare.first_seed", first), ("compare.seeds", seeds)])
    assert f"mix {ranges} seeds; one table reports one range (design 0-99, report 100-199, fresh 200+)" in msg
    for first, seeds in ((0, 100), (100, 100), (200, 3)):
        exp = load_experiment(TOY, [("compare.first_seed", first), ("compare.seeds", seeds)])
        assert (exp.compare.first_seed, exp.compare.seeds) == (first, seeds)


@pytest.mark.parametrize("name", ["a=b", "c,d", "", "two words", "é"])
def test_a_modality_name_that_a_mask_string_or_mlflow_cannot_carry_is_refused(name):
    own = [("task", None), ("evaluation", {}), ("data", {"train": "a.hdf5", "val": "b.hdf5"}),
           ("modalities", {name: ["x"], "ok": ["y"]})]
    assert _error(TOY, own) == (f"command line: modalities: {name!r}: a modality name is ASCII letters, digits, '_', "
                                "'.', '-', ':' and '/'")


def test_a_modality_name_too_long_for_mlflow_s_keys_is_refused():
    """A 300-character modality name made `final_mask.<name>` too long a key: MLflow refused the batch, every
    param of the search was dropped without a word, and `sync` then ended in a traceback."""
    own = [("task", None), ("evaluation", {}), ("data", {"train": "a.hdf5", "val": "b.hdf5"}),
           ("modalities", {"m" * 300: ["x"]})]
    assert _error(TOY, own) == (f"command line: modalities: {'m' * 40!r}... has 300 characters; at most 200 "
                                "(MLflow's keys hold 250)")
    assert _error(TOY, [*own[:3], ("modalities", {"m" * 200: ["x"]})]).endswith("a.hdf5 is missing")  # read on


def test_a_data_path_that_is_a_symlink_loop_is_one_line(tmp_path):
    (tmp_path / "loop.hdf5").symlink_to(tmp_path / "loop.hdf5")
    path = _write(tmp_path, "data: {train: loop.hdf5, val: loop.hdf5}\nmodalities: {p: [x]}\n")
    assert _error(path).endswith("loop.hdf5 is a symlink loop")


def test_a_relative_sqlite_tracking_file_is_recorded_as_the_working_directory_s(tmp_path, monkeypatch):
    """Left relative in experiment.yaml, a later `sync` or `ui` run from another folder made an empty store
    there and logged into it."""
    monkeypatch.chdir(tmp_path)
    exp = load_experiment(TOY, [("tracking.uri", "sqlite:///stores/mil.db")])
    assert exp.tracking.uri == f"sqlite:///{tmp_path.resolve() / 'stores' / 'mil.db'}"
    assert load_experiment(TOY, [("tracking.uri", "http://127.0.0.1:5000")]).tracking.uri == "http://127.0.0.1:5000"
