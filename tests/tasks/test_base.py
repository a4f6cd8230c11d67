"""What every task shares: options validated with their key, the cache, the lazy registry."""

from __future__ import annotations

from pathlib import Path

import pytest

from mil_tune.errors import ConfigError
from mil_tune.fields import PosInt, spec
from mil_tune.tasks import TASKS, task_class
from mil_tune.tasks.base import EvalResult, Task


@spec
class FlagOptions:
    n: PosInt = 3
    shuffle: bool = True


class FlagTask(Task):
    name = "flags"
    Options = FlagOptions

    def data_config(self, root: Path):
        raise NotImplementedError

    def synthesize(self, root: Path, seed: int, progress: bool = True) -> None:
        raise NotImplementedError

    def evaluate(self, controller, seed: int, episodes: int, env: str = "test") -> EvalResult:
        raise NotImplementedError


@pytest.mark.parametrize("value, expected", [("False", False), ("false", False), ("0", False), ("True", True),
                                             (False, False)])
def test_bool_options_read_false_as_false(value, expected):
    """`--task-option shuffle=False` once became bool("False") == True."""
    assert FlagTask(shuffle=value).options.shuffle is expected


@pytest.mark.parametrize("options, message", [
    ({"n": 0}, "option n: Input should be greater than 0"),
    ({"n": "many"}, "option n: Input should be a valid integer"),
    ({"shuffle": "perhaps"}, "option shuffle: Input should be a valid boolean"),
    ({"nn": 3}, "has no option 'nn'"),
])
def test_bad_options_name_their_key(options, message):
    with pytest.raises(ConfigError, match=message):
        FlagTask(**options)


def test_fingerprint_follows_options_and_seed():
    a, b = FlagTask(n=3), FlagTask(n=4)
    assert a.fingerprint(0) != b.fingerprint(0) != b.fingerprint(1)
    assert a.fingerprint(0) == FlagTask().fingerprint(0)


def test_registry_names_classes_by_import_path():
    assert all(":" in target for target in TASKS.values())
    assert task_class("toy").name == "toy"
    with pytest.raises(ConfigError, match="unknown task 'kitchen'"):
        task_class("kitchen")
