"""The simulators the tasks import, and how a user installs each one that is missing.

A task declares its simulators (`Task.simulators`); building the task checks that each is importable, so a
missing one is one line that names the pip command, and exit 2, before any data is synthesized or Ray starts,
not an ImportError in a synthesis worker or a trial. pybullet, MuJoCo and gymnasium are dependencies of
mil_tune (pyproject), so theirs is missing only from a broken install. robosuite is not one: robosuite 1.5.2
pins mink==0.0.5, which pins numpy<2, so no requirement mil_tune could declare installs it beside numpy 2;
it is the second command `ROBOSUITE.install` names (the Makefile runs it), and mil_tune declares the
packages robosuite runs on (numba, termcolor, opencv). tests/test_packaging.py checks each requirement here
against pyproject and the Makefile.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Iterable
from dataclasses import dataclass

from mil_tune.errors import ConfigError


@dataclass(frozen=True)
class Simulator:
    """A package a task imports, and the pip requirement that installs it."""

    module: str  # what the task imports
    requirement: str  # what pip installs
    no_deps: bool = False  # installed without its own dependencies (`why` says why)
    why: str = ""

    @property
    def install(self) -> str:
        """The pip command that installs it, as the error message prints it."""
        command = f"pip install {'--no-deps ' if self.no_deps else ''}'{self.requirement}'"
        return f"{command} ({self.why})" if self.why else command


PYBULLET = Simulator("pybullet", "pybullet>=3.2.6")
MUJOCO = Simulator("mujoco", "mujoco>=3.3.7,<3.10")
GYMNASIUM = Simulator("gymnasium", "gymnasium[mujoco]>=1.0")
ROBOSUITE = Simulator("robosuite", "robosuite==1.5.2", no_deps=True,
                      why="--no-deps: its mink==0.0.5 pin would force numpy<2; mil_tune already installs "
                          "what robosuite runs on")


def require(task: str, simulators: Iterable[Simulator]) -> None:
    """Raise a one-line ConfigError naming the install command of the first of `simulators` that is not
    installed. Looks the modules up without importing them (a simulator's import costs seconds)."""
    for sim in simulators:
        if importlib.util.find_spec(sim.module) is None:
            raise ConfigError(f"task {task!r} needs {sim.module}, which is not installed; install it with: "
                              f"{sim.install}")


__all__ = ["GYMNASIUM", "MUJOCO", "PYBULLET", "ROBOSUITE", "Simulator", "require"]
