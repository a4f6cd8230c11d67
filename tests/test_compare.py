"""The comparison command on toy with one seed: every method appears and the table has its structure."""

from __future__ import annotations

import json

from mil_tune.compare import METHODS, SEARCHERS, baseline_points, main, mask_average_masks


def test_baseline_points_share_trainings():
    points, uses = baseline_points(["a", "b", "c"], (0, 1, 1), 0, ["BC-NoMask", "MaskAverage", "OracleMask",
                                                                   "MaskDropout", "ContinuousMask"])
    assert len(mask_average_masks(3, 0)) == 7  # every non-zero mask, as the paper's Bookshelf
    assert len(mask_average_masks(4, 0)) == 5  # else five draws
    # BC-NoMask's and OracleMask's masks are among MaskAverage's: trained once, used twice.
    assert len(points) == 7 + 2
    assert uses["BC-NoMask"][0] in uses["MaskAverage"] and uses["OracleMask"][0] in uses["MaskAverage"]
    assert {p["variant"] for p in points} == {"none", "dropout", "continuous"}


def test_compare_on_toy_one_seed(ray_session, cache_dir, tmp_path, capsys):
    out = tmp_path / "cmp"
    code = main(["--task", "toy", "--seeds", "1", "--max-epochs", "25", "--output", str(out), "--cache",
                 str(cache_dir), "--quiet"])
    assert code == 0
    result = json.loads((out / "comparison.json").read_text())
    assert result["task"] == "toy" and result["seeds"] == 1
    assert set(result["methods"]) == set(METHODS)
    for row in result["methods"].values():
        assert set(row) >= {"mean", "std", "per_seed", "masks"} and len(row["per_seed"]) == 1
        assert 0.0 <= row["mean"] <= 1.0
    assert set(result["searchers"]) == set(SEARCHERS)
    for row in result["searchers"].values():
        assert row["trainings"] >= row["trainings_to_best"] >= 1 and row["wall_s"] >= row["wall_s_to_best"]
    assert result["methods"]["MIL"]["masks"] == ["1100"]
    assert result["methods"]["OracleMask"]["mean"] > result["methods"]["BC-NoMask"]["mean"]
    table = (out / "comparison.md").read_text()
    for method in METHODS:
        assert f"| {method} |" in table
    for searcher in SEARCHERS:
        assert f"| {searcher} |" in table
    assert (out / "comparison_bars.png").exists() and (out / "mil_trajectory.png").exists()
    # Rerunning the same command reuses every finished run: nothing is trained again.
    before = sorted(p.stat().st_mtime for p in out.glob("seed0/*/summary.json"))
    assert main(["--task", "toy", "--seeds", "1", "--max-epochs", "25", "--output", str(out), "--cache",
                 str(cache_dir), "--quiet"]) == 0
    assert sorted(p.stat().st_mtime for p in out.glob("seed0/*/summary.json")) == before


def test_compare_rejects_unknown_method(capsys):
    assert main(["--task", "toy", "--methods", "MIL,Magic"]) == 2
    assert "unknown method 'Magic'" in capsys.readouterr().err


def test_compare_bad_task_option_writes_nothing(capsys, tmp_path):
    assert main(["--task", "toy", "--task-option", "n_trainx=3", "--output", str(tmp_path / "out")]) == 2
    assert "has no option 'n_trainx'" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
