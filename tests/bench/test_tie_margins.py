"""bench/tie_margins.py: the margin at which a tie would keep another mask, from a replayed search's steps."""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import pytest

from searchers import CoordinateDescent
from searchers.plan import Evidence
from tests.searchers.test_coord_descent import run

BENCH = Path(__file__).resolve().parents[2] / "bench"


@pytest.fixture(scope="module")
def tie_margins():
    sys.path.insert(0, str(BENCH))
    spec = importlib.util.spec_from_file_location("tie_margins", BENCH / "tie_margins.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def wobbling(fewer_offset: float):
    """Current 11 at 0.30; flip 10 (one modality fewer) at 0.30 + fewer_offset, +-0.05 by seed: never separated;
    flip 01 clearly worse."""
    wobble = [0.05, -0.05, 0.04, -0.06, 0.05]
    return lambda mask, r: {(1, 1): 0.30, (0, 1): 0.90, (1, 0): 0.30 + fewer_offset + wobble[r],
                            (0, 0): 0.95}[mask]


def test_a_tie_flips_at_the_gap_of_the_contender_reading_fewer_modalities(tie_margins):
    cd = CoordinateDescent(2, rule="gauss_southwell", evidence=Evidence(sequential=True, min_repeats=2,
                                                                        max_repeats=5, tie="lowest"))
    run(cd, wobbling(0.006))
    first = tie_margins.tie_rows(cd.steps)[0]
    assert first["kept"] == (1, 1) and set(first["gaps"]) == {(1, 1), (1, 0)}  # 01 was separated: not a contender
    mean_10 = sum(0.306 + w for w in [0.05, -0.05, 0.04, -0.06, 0.05]) / 5
    assert first["flips_at"] == pytest.approx(mean_10 / 0.30 - 1)


def test_a_tie_among_masks_reading_as_many_modalities_never_flips(tie_margins):
    cd = CoordinateDescent(2, rule="gauss_southwell", evidence=Evidence(sequential=True, min_repeats=2,
                                                                        max_repeats=5, tie="lowest"))
    run(cd, wobbling(-0.05))  # now 10, which reads fewer, is the lowest: nothing reads fewer than it
    ties = tie_margins.tie_rows(cd.steps)
    assert ties and ties[0]["kept"] == (1, 0) and math.isinf(ties[0]["flips_at"])


@pytest.mark.parametrize("bad", [["--seeds", "150"], ["--seeds", "x"], ["--configs", "nope"],
                                 ["--variant", "single"]])
def test_bad_input_is_refused_in_one_line(tie_margins, tmp_path, capsys, bad):
    assert tie_margins.main(["--tables", str(tmp_path), *bad]) == 2
    err = capsys.readouterr().err
    assert err.startswith("bench/tie_margins.py: error: ") and err.count("\n") == 1


def test_tables_that_are_not_a_folder_are_refused(tie_margins, tmp_path, capsys):
    assert tie_margins.main(["--tables", str(tmp_path / "missing")]) == 2
    assert "is not a folder" in capsys.readouterr().err
