"""What `pip install .` gives a user: a wheel built from the sources (setuptools' PEP 517 hook, as pip calls
it) holds every module, the experiment files under `mil_tune/configs/` and the `mil-tune` script; unpacked
outside the repository, its configs load through the package; and a missing simulator is one line naming
the command that installs it. The slow check, a fresh virtualenv running `mil-tune run --task toy`, is
bench/fresh_install.py (docs/install.md)."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from packaging.requirements import Requirement

from mil_tune import cli
from mil_tune.config import builtin_experiments
from mil_tune.errors import ConfigError
from mil_tune.tasks import TASKS, get_task, task_class
from mil_tune.tasks.simulators import GYMNASIUM, MUJOCO, PYBULLET, ROBOSUITE, Simulator, require

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("mil_tune", "searchers", "trainables")
NOT_SOURCES = ("__pycache__", "*.pyc", "*.egg-info", "build", "dist")


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """A wheel of the working tree, built in a copy of its sources (the build writes build/ and egg-info)."""
    src = tmp_path_factory.mktemp("src")
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    for name in (*PACKAGES, "configs"):
        shutil.copytree(ROOT / name, src / name, ignore=shutil.ignore_patterns(*NOT_SOURCES))
    dist = tmp_path_factory.mktemp("dist")
    code = f"from setuptools import build_meta; print(build_meta.build_wheel({str(dist)!r}))"
    proc = subprocess.run([sys.executable, "-c", code], cwd=src, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return dist / proc.stdout.strip().splitlines()[-1]


def _sources() -> set[str]:
    """The files a user's install needs: every module of the packages, and configs/ as mil_tune/configs/."""
    out = {p.relative_to(ROOT).as_posix() for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")
           if "__pycache__" not in p.parts}
    out |= {f"mil_tune/configs/{p.name}" for p in (ROOT / "configs").iterdir() if p.suffix in (".yaml", ".py")}
    return out | {"mil_tune/py.typed"}


def test_the_wheel_holds_every_module_and_the_experiment_files(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    files = {n for n in names if ".dist-info/" not in n}
    assert sorted(_sources() - files) == []
    assert {n.split("/")[0] for n in files} == set(PACKAGES)  # configs/ is not a top-level package of its own
    yamls = {n for n in files if n.endswith(".yaml")}
    assert {Path(n).stem for n in yamls} >= set(builtin_experiments()) | {"own_data"}
    assert all(n.startswith("mil_tune/configs/") for n in yamls)


def test_the_wheel_declares_the_mil_tune_script(wheel):
    with zipfile.ZipFile(wheel) as z:
        entry = next(n for n in z.namelist() if n.endswith(".dist-info/entry_points.txt"))
        text = z.read(entry).decode()
    assert re.search(r"^\[console_scripts\]\nmil-tune = mil_tune\.cli:console$", text, re.M), text


CHECK = """
import json, sys
import mil_tune, mil_tune.config as c
from mil_tune.cli import main
out = {"mil_tune": mil_tune.__file__, "configs": str(c.CONFIGS), "experiments": c.builtin_experiments()}
out["toy"] = c.load_experiment(c.builtin_config("toy")).name
print(json.dumps(out))
sys.exit(main(["run", "--help"]))
"""


def test_the_unpacked_wheel_reads_its_own_configs_outside_the_repository(wheel, tmp_path):
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {**os.environ, "PYTHONPATH": str(site), "PYTHONWARNINGS": "ignore"}
    proc = subprocess.run([sys.executable, "-c", CHECK], cwd=elsewhere, env=env, capture_output=True, text=True,
                          timeout=180)
    assert proc.returncode == 0, proc.stderr[-3000:]
    first, help_text = proc.stdout.split("\n", 1)
    found = json.loads(first)
    assert Path(found["mil_tune"]).is_relative_to(site) and Path(found["configs"]) == site / "mil_tune" / "configs"
    assert found["experiments"] == builtin_experiments() and found["toy"] == "toy"
    assert f"--task {{{','.join(builtin_experiments())}}}" in help_text


# --- simulators --------------------------------------------------------------------------------------------
SIMULATED = {"bookshelf": (PYBULLET,), "reacher": (GYMNASIUM, MUJOCO), "square": (MUJOCO, ROBOSUITE),
             "can": (MUJOCO, ROBOSUITE)}


def test_each_task_declares_the_simulators_it_imports():
    assert {name: task_class(name).simulators for name in TASKS if task_class(name).simulators} == SIMULATED
    for name in sorted(SIMULATED):
        module = (ROOT / "mil_tune" / "tasks" / f"{name}.py").read_text()
        module += (ROOT / "mil_tune" / "tasks" / "robosuite_common.py").read_text() if ROBOSUITE in SIMULATED[name] \
            else ""
        imported = set(re.findall(r"^\s*(?:import|from) (pybullet|mujoco|gymnasium|robosuite)\b", module, re.M))
        assert imported and imported <= {s.module for s in SIMULATED[name]}, name  # robosuite's mujoco: declared


@pytest.mark.parametrize("task, sim", [(t, s) for t, sims in SIMULATED.items() for s in sims])
def test_a_missing_simulator_is_one_line_naming_its_install(task, sim, monkeypatch):
    monkeypatch.setitem(sys.modules, sim.module, None)  # find_spec reports a None entry as not installed
    with pytest.raises(ConfigError) as e:
        get_task(task)
    assert str(e.value) == f"task {task!r} needs {sim.module}, which is not installed; install it with: {sim.install}"
    assert "\n" not in str(e.value)


def test_robosuites_install_command_keeps_numpy_2():
    assert ROBOSUITE.install.startswith("pip install --no-deps 'robosuite==1.5.2' (--no-deps: its mink==0.0.5 pin")
    assert PYBULLET.install == "pip install 'pybullet>=3.2.6'"


def test_require_checks_every_simulator_in_order():
    require("x", [MUJOCO, PYBULLET])  # installed: no error
    with pytest.raises(ConfigError, match=r"^task 'x' needs no_such_sim_b, .* pip install 'b>=1'$"):
        require("x", [MUJOCO, Simulator("no_such_sim_b", "b>=1"), Simulator("no_such_sim_c", "c")])


def test_the_cli_refuses_a_task_whose_simulator_is_missing_before_anything_starts(tmp_path, monkeypatch, capsys):
    from mil_tune.pipeline import tuner

    def no_ray(*args, **kwargs):
        raise AssertionError("Ray was started")

    monkeypatch.setattr(tuner, "connect_ray", no_ray)
    monkeypatch.setitem(sys.modules, "robosuite", None)
    argv = ["run", "--task", "square", "--output", str(tmp_path / "out"), "--cache", str(tmp_path / "cache")]
    assert cli.main(argv) == 2
    captured = capsys.readouterr()
    assert captured.err == f"mil_tune: error: task 'square' needs robosuite, which is not installed; install it " \
                           f"with: {ROBOSUITE.install}\n"
    assert not any(tmp_path.iterdir())


def _requirements(wheel: Path) -> list[Requirement]:
    """The wheel's Requires-Dist, as pip reads them (extras' requirements included)."""
    with zipfile.ZipFile(wheel) as z:
        meta = z.read(next(n for n in z.namelist() if n.endswith(".dist-info/METADATA"))).decode()
    return [Requirement(line.split(":", 1)[1]) for line in meta.splitlines() if line.startswith("Requires-Dist:")]


def test_each_simulator_requirement_is_the_one_the_install_uses(wheel):
    deps = [(r.name, r.extras, r.specifier) for r in _requirements(wheel) if r.marker is None]
    for sim in (PYBULLET, MUJOCO, GYMNASIUM):
        want = Requirement(sim.requirement)
        assert (want.name, want.extras, want.specifier) in deps, sim
    assert not any(r.name == "robosuite" for r in _requirements(wheel))  # its pins force numpy<2: a 2nd command
    assert f"--no-deps {ROBOSUITE.requirement}" in (ROOT / "Makefile").read_text()
    assert f"pip install --no-deps {ROBOSUITE.requirement}" in (ROOT / "docs" / "install.md").read_text()


def test_git_ignores_the_runs_a_checkout_writes_but_not_the_records_kept_in_docs():
    """`runs/` (datasets, policies, MLflow stores) stays out of git; docs/runs/ holds a long comparison's
    finished searches (bench/keep_finished.py), which the next sitting's checkout must have."""
    def ignored(path: str) -> bool:
        return subprocess.run(["git", "-C", str(ROOT), "check-ignore", "-q", path]).returncode == 0

    assert ignored("runs/cache/policies/x.pt") and ignored("runs/report/compare-square/mlflow.db")
    assert not ignored("docs/runs/compare-square/seed100/MIL/summary.json")
