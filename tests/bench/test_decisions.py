"""bench/decisions.py: its loss tables are read whole or refused, and bad input is one line before any work."""

from __future__ import annotations

import json
import math

import pytest

from tests.bench import load_bench


@pytest.fixture(scope="module")
def decisions():
    return load_bench("decisions")


def test_a_table_round_trips_and_a_missing_one_is_empty(decisions, tmp_path):
    path = tmp_path / "toy-seed0.json"
    assert decisions.read_table(path) == {}
    path.write_text(json.dumps({"1111/0": [0.25, 3.5], "0111/2": [math.inf, 1]}))  # inf: a failed training
    assert decisions.read_table(path) == {"1111/0": [0.25, 3.5], "0111/2": [math.inf, 1]}


@pytest.mark.parametrize("text", ["", '{"1111/0": [0.2', "null", '"hello"', '{"1111/0": [NaN, 1.0]}',
                                  '{"1111/0": [0.2]}', '{"1111/0": 0.2}', '{"1111/0": ["0.2", 1.0]}',
                                  '{"1111/0": [true, 1.0]}', '{"1111/0": [0.2, -1]}', '{"11x1/0": [0.2, 1.0]}',
                                  '{"1111": [0.2, 1.0]}'])
def test_a_corrupt_table_is_refused_whole(decisions, tmp_path, text):
    path = tmp_path / "toy-seed0.json"
    path.write_text(text)
    with pytest.raises(decisions.TableError) as e:
        decisions.read_table(path)
    assert str(path) in str(e.value) and "\n" not in str(e.value)


def test_a_folder_in_place_of_a_table_is_refused(decisions, tmp_path):
    (tmp_path / "toy-seed0.json").mkdir()
    with pytest.raises(decisions.TableError):
        decisions.read_table(tmp_path / "toy-seed0.json")


@pytest.mark.parametrize("bad, said", [
    (["--seeds", "abc"], "not a comma-separated list"), (["--seeds", ""], "not a comma-separated list"),
    (["--seeds", "1.5"], "not a comma-separated list"), (["--seeds", "-1"], "not a comma-separated list"),
    (["--seeds", "0,150"], "report seeds"), (["--seeds", "99999999999"], "below 2^32"),
    (["--configs", "foo"], "--configs 'foo'"), (["--configs", ""], "--configs ''"),
    (["--workers", "0"], "--workers 0"), (["--variants", "single"], "fixed3"),
    (["--variants", "single,fixed3,seq9"], "seq9"), (["--tables-only"], "holds no tables"),
])
def test_bad_input_is_one_line_and_makes_no_folder(decisions, tmp_path, capsys, bad, said):
    out = tmp_path / "out"
    assert decisions.main(["--configs", "toy", "--seeds", "0", "--output", str(out), *bad]) == 2
    err = capsys.readouterr().err
    assert err.startswith("bench/decisions.py: error: ") and err.count("\n") == 1 and said in err, err
    assert not out.exists()


def test_an_output_that_is_a_file_or_holds_a_corrupt_table_is_refused(decisions, tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    assert decisions.main(["--configs", "toy", "--seeds", "0", "--output", str(tmp_path / "file")]) == 2
    assert "is a file, not a folder" in capsys.readouterr().err
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "toy-seed0.json").write_text('{"1111/0": [NaN, 1.0]}')
    argv = ["--configs", "toy", "--seeds", "0", "--output", str(tmp_path / "out"), "--cache", str(tmp_path / "c")]
    assert decisions.main(argv) == 2
    assert "entry '1111/0'" in capsys.readouterr().err and not (tmp_path / "c").exists()


def test_the_pick_keeps_fixed3s_oracle_count_at_a_confidence_a_reader_calls_significant(decisions):
    """Fewest trainings among the variants that find the oracle as often as fixed3, at 0.8 or above: a lower
    level that costs less at the same count is shown, not picked."""
    def row(oracle, ratio):
        return {"oracle": oracle, "vs_fixed3": ratio, "agree": 1.0}

    summary = {"fixed3": row(3, 1.0), "single": row(3, 0.33), "pool1-3@0.5/lowest": row(3, 0.5),
               "pool1-2@0.8/lowest": row(2, 0.55), "pool1-3@0.8/lowest": row(3, 0.68),
               "pool1-4@0.8/lowest": row(3, 0.8)}
    assert decisions.choose(summary) == "pool1-3@0.8/lowest"
    assert decisions.choose({"fixed3": row(3, 1.0), "pool1-3@0.8/lowest": row(2, 0.6)}) is None
