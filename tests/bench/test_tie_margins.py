"""bench/tie_margins.py: the margin at which a tie would keep another mask, from a replayed search's steps."""

from __future__ import annotations

import math

import pytest

from searchers import CoordinateDescent
from searchers.plan import Evidence
from tests.bench import load_bench
from tests.searchers.test_coord_descent import run
from tests.searchers.test_sequential import SEED_EFFECT, WOBBLE, wobbling


@pytest.fixture(scope="module")
def tie_margins():
    return load_bench("tie_margins")


def test_a_tie_flips_at_the_gap_of_the_contender_reading_fewer_modalities(tie_margins):
    cd = CoordinateDescent(2, rule="gauss_southwell", evidence=Evidence(sequential=True, min_repeats=2,
                                                                        max_repeats=5, tie="lowest"))
    run(cd, wobbling(0.294))  # 10, reading one modality fewer, 0.006 above 11 in the mean, never separated
    first = tie_margins.tie_rows(cd.steps)[0]
    assert first["kept"] == (1, 1) and set(first["gaps"]) == {(1, 1), (1, 0)}  # 01 was separated: not a contender
    mean_10 = sum(0.30 + w + e for w, e in zip(WOBBLE, SEED_EFFECT)) / 5
    mean_11 = sum(0.294 + e for e in SEED_EFFECT[:5]) / 5
    assert first["flips_at"] == pytest.approx(mean_10 / mean_11 - 1)


def test_a_tie_among_masks_reading_as_many_modalities_never_flips(tie_margins):
    cd = CoordinateDescent(2, rule="gauss_southwell", evidence=Evidence(sequential=True, min_repeats=2,
                                                                        max_repeats=5, tie="lowest"))
    run(cd, wobbling(0.35))  # now 10, which reads fewer, is the lowest: nothing reads fewer than it
    ties = tie_margins.tie_rows(cd.steps)
    assert ties and ties[0]["kept"] == (1, 0) and math.isinf(ties[0]["flips_at"])


def test_a_rule_that_keeps_another_mask_than_the_lowest_says_both(tie_margins):
    cd = CoordinateDescent(2, rule="gauss_southwell", evidence=Evidence(sequential=True, min_repeats=2,
                                                                        max_repeats=5, tie="fewer"))
    run(cd, wobbling(0.29))  # `fewer` moves to 10; 11 has the lower mean
    first = tie_margins.tie_rows(cd.steps)[0]
    assert (first["kept"], first["lowest"]) == ((1, 0), (1, 1)) and first["kept"] == cd.steps[0].kept


def test_gaps_are_relative_to_the_lowest_loss_whatever_its_sign(tie_margins):
    assert tie_margins.relative_gap(0.3, 0.2) == pytest.approx(0.5)
    assert tie_margins.relative_gap(-0.1, -0.2) == pytest.approx(0.5)  # MIL-aug's losses may be negative
    assert tie_margins.relative_gap(0.0, 0.0) == 0.0 and math.isinf(tie_margins.relative_gap(0.1, 0.0))


@pytest.mark.parametrize("bad", [["--seeds", "150"], ["--seeds", "x"], ["--seeds", "\u00b2"],
                                 ["--seeds", "99999999999"], ["--configs", "nope"], ["--configs", ""],
                                 ["--configs", ","], ["--variant", "single"]])
def test_bad_input_is_refused_in_one_line(tie_margins, tmp_path, capsys, bad):
    assert tie_margins.main(["--tables", str(tmp_path), *bad]) == 2
    err = capsys.readouterr().err
    assert err.startswith("bench/tie_margins.py: error: ") and err.count("\n") == 1


@pytest.mark.parametrize("table, said", [(None, "no loss table there"), ("", "not a readable loss table"),
                                         ('{"10/0": [0.1,', "not a readable loss table"),
                                         ("[1, 2, 3]", "not a list"), ('{"10/0": [NaN, 1.0]}', "entry '10/0'"),
                                         ('{"10/0": 0.1}', "entry '10/0'"), ("{}", "no loss table there")])
def test_a_missing_or_corrupt_table_is_refused_before_any_data_is_prepared(tie_margins, tmp_path, capsys, table,
                                                                           said):
    if table is not None:
        (tmp_path / "toy-seed0.json").write_text(table)
    argv = ["--tables", str(tmp_path), "--configs", "toy", "--seeds", "0", "--cache", str(tmp_path / "cache")]
    assert tie_margins.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("bench/tie_margins.py: error: ") and err.count("\n") == 1 and said in err, err
    assert not (tmp_path / "cache").exists()


def test_tables_that_are_not_a_folder_are_refused(tie_margins, tmp_path, capsys):
    assert tie_margins.main(["--tables", str(tmp_path / "missing")]) == 2
    assert "is not a folder" in capsys.readouterr().err
