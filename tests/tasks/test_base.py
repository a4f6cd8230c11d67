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


SYNTHESIS_UNDER_RAY = """
import sys, time
from pathlib import Path
from mil_tune.config import ResourcesSpec
from mil_tune.pipeline.tuner import connect_ray
from mil_tune.tasks.base import pool_map
connect_ray(ResourcesSpec(), Path(sys.argv[1]))
print(list(pool_map(time.sleep, [0.2] * 4, 2, "jobs", False)))
import ray
ray.shutdown()
"""


def test_synthesis_workers_end_quietly_under_ray(tmp_path):
    """A pool forked from a driver that runs Ray (a search's synthesis) inherits Ray's fatal-signal handler;
    without `quiet_worker` each worker printed a stack trace for the pool's closing SIGTERM."""
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-c", SYNTHESIS_UNDER_RAY, str(tmp_path / "key")], capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == "[None, None, None, None]"
    assert "SIGTERM" not in done.stderr
