"""The comparison: the methods registry, and the command on toy (one seed) and on your own data."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from mil_tune.compare import TEST_BY_STEP, main, plot_comparison_bars
from mil_tune.methods import DEFAULT_METHODS, METHODS, baseline_trainings, check_methods, mask_average_masks
from tests.helpers import experiment

ROOT = Path(__file__).resolve().parents[1]


def resolved(exp):
    from mil_tune.pipeline.prepare import data_config, make_task, resolve

    task = make_task(exp)
    return resolve(exp, data_config(exp, task, Path("unused-cache")), task)


def test_baselines_share_trainings_and_mask_average_comes_from_the_config():
    exp = resolved(experiment("bookshelf"))
    names = ["rgb_top", "rgb_side", "proprio"]
    # The experiment varies the camera bits with proprioception on.
    assert mask_average_masks(names, exp, 0) == [(1, 1, 1), (0, 1, 1), (1, 0, 1)]
    methods = check_methods(names, exp, has_env=True)
    trainings, uses = baseline_trainings(methods, names, exp, 0)
    # BC-NoMask's and OracleMask's masks are among MaskAverage's: trained once, used twice.
    assert len(trainings) == 3 + 2 and uses["BC-NoMask"][0] in uses["MaskAverage"]
    assert uses["OracleMask"][0] in uses["MaskAverage"]
    assert {v for _, v in trainings} == {"none", "dropout", "continuous"}
    toy = experiment("toy")
    draws = mask_average_masks(["a", "b", "c", "d"], toy, 0)
    assert len(draws) == 5 and all(any(m) for m in draws)  # default: five seeded draws of non-zero masks
    assert draws == mask_average_masks(["a", "b", "c", "d"], toy, 0)


def test_methods_that_cannot_run_are_refused():
    from mil_tune.errors import ConfigError

    with pytest.raises(ConfigError, match="MIL-online rolls policies out"):
        check_methods(["a"], experiment("toy", ("compare.methods", ["MIL", "MIL-online"])), has_env=False)
    with pytest.raises(ConfigError, match="OracleMask needs the experiment's oracle_mask"):
        check_methods(["a"], experiment("toy", ("compare.methods", ["OracleMask"])), has_env=True)
    assert set(METHODS) >= set(DEFAULT_METHODS) | {"MIL-aug"}


def test_by_default_compare_runs_the_methods_the_data_can_run(tmp_path):
    """Unless compare.methods lists them: your own data has no simulator (no MIL-online) and, without an
    oracle_mask, no OracleMask; a built-in task runs all of the defaults."""
    from mil_tune.campaign import plan_campaign
    from mil_tune.config import load_experiment
    from tests.helpers import demos, write_config

    own = load_experiment(write_config(tmp_path / "d", test=demos(2, seed=3)))
    assert own.compare.methods is None and own.oracle_mask is None
    assert plan_campaign(own, str(tmp_path / "cache")).experiment.compare.methods == tuple(
        m for m in DEFAULT_METHODS if m not in ("MIL-online", "OracleMask"))
    toy = plan_campaign(experiment("toy", ("compare.methods", None)), str(tmp_path / "cache")).experiment
    assert toy.compare.methods == DEFAULT_METHODS


def test_search_methods_differ_in_their_loss_and_rule():
    toy = experiment("toy", ("task.options.val_augment", 2))
    assert {n: METHODS[n].validation(toy) for n in ("MIL", "MIL-paper", "MIL-aug", "MIL-online")} == {
        "MIL": "action", "MIL-paper": "action", "MIL-aug": "dynamics_aug", "MIL-online": "online"}
    assert dict(METHODS["MIL-paper"].search) == {"rule": "cyclic", "decision": "mean", "repeats": 1}
    assert METHODS["MIL"].search == () and METHODS["MIL-online"].needs_env


def test_time_to_best_of_a_resumed_search_counts_its_attempts_without_the_pause():
    from mil_tune.compare import _to_best

    rows = [{"mask": "11", "attempt": 1, "ended": 1000.0, "search_s": 40.0},
            {"mask": "01", "attempt": 2, "ended": 9000.0, "search_s": 75.0},  # resumed after a long pause
            {"mask": "10", "attempt": 2, "ended": 9010.0, "search_s": 85.0}]
    summary = {"trial_table": rows, "mask": {"a": 0, "b": 1}, "modalities": ["a", "b"], "started_at": 8950.0,
               "wall_s": 90.0, "trainings": 3}
    assert _to_best(summary) == (2, 75.0)
    old = [{k: v for k, v in r.items() if k != "search_s"} for r in rows]  # rows written before search_s
    assert _to_best({**summary, "trial_table": old}) == (2, None)  # the earlier attempt's clock is not known
    one = [{**r, "attempt": 1} for r in old]
    assert _to_best({**summary, "trial_table": one}) == (2, 50.0)  # one attempt: its own clock is the search's


def _shows_progress_inside_each_search(out: str) -> None:
    """A campaign's console: each search's trial and step lines, indented under the campaign's line for it."""
    lines = out.splitlines()
    start = next(i for i, line in enumerate(lines) if "seed 100: MIL (coord_descent" in line)
    inside = lines[start + 1:next(i for i in range(start + 1, len(lines)) if "seed 100: random" in lines[i])]
    assert any(line.startswith("    [") and " trial " in line for line in inside)
    assert any(line.startswith("    step 0 ") for line in inside)
    assert any("evaluating mask 1100 closed-loop" in line for line in inside)
    assert any("seed 100: baselines: testing 2 policies closed-loop" in line for line in lines[:start])
    assert any("seed 100: MIL: testing the mask kept after each step" in line for line in lines)


def test_compare_on_toy_one_seed(ray_session, cache_dir, tmp_path, capsys):
    out = tmp_path / "cmp"
    # One seed per mask (decision mean): this tests the comparison, not the decisions (tests/searchers, test_run).
    # The mask-free baselines run in the own-data test below, Optuna in tests/searchers, the online loss in
    # test_studies, and MIL-paper's cyclic single draws in test_run (MIL-online and MIL-paper are searches like
    # MIL under another loss or rule: test_search_methods_differ_in_their_loss_and_rule).
    methods = ["BC-NoMask", "OracleMask", "MIL"]
    args = ["--task", "toy", "--seeds", "1", "--max-epochs", "25", "--output", str(out), "--cache", str(cache_dir),
            "--set", f"store.path={tmp_path / 'store'}", "--set", "search.decision=mean", "--test-episodes", "20",
            "--set", "validation.episodes=5", "--methods", ",".join(methods), "--searchers", "random"]
    assert main(args) == 0
    _shows_progress_inside_each_search(capsys.readouterr().out)
    result = json.loads((out / "comparison.json").read_text())
    assert result["task"] == "toy" and result["seeds"] == 1 and result["metric"]["key"] == "success_rate"
    assert set(result["methods"]) == set(methods)
    assert result["first_seed"] == 100  # report seeds by default
    for row in result["methods"].values():
        assert set(row) >= {"mean", "std", "ci", "per_seed", "per_seed_ci", "masks"} and len(row["per_seed"]) == 1
        assert 0.0 <= row["mean"] <= 1.0
    assert set(result["searchers"]) == {"random"}
    for row in result["searchers"].values():
        assert row["trainings"] >= row["trainings_to_best"] >= 1 and row["wall_s"] >= row["wall_s_to_best"]
    assert result["methods"]["MIL"]["masks"] == ["1100"]
    assert result["methods"]["OracleMask"]["mean"] > result["methods"]["BC-NoMask"]["mean"]
    table = (out / "comparison.md").read_text()
    for name in [*methods, "random"]:
        assert f"| {name} |" in table
    assert (out / "comparison_bars.png").exists() and (out / "mil_trajectory.png").exists()
    _each_search_is_named_in_mlflow(out)
    # Rerunning the same command reuses every finished run: nothing is trained again.
    before = sorted(p.stat().st_mtime for p in out.glob("seed100/*/summary.json"))
    assert len(before) == 3  # baselines, MIL, random
    first_sitting = json.loads((out / "campaign.json").read_text())["wall_before_s"]
    assert first_sitting >= result["wall_s"] > 0
    assert main(args) == 0
    assert sorted(p.stat().st_mtime for p in out.glob("seed100/*/summary.json")) == before
    assert json.loads((out / "comparison.json").read_text())["wall_s"] >= first_sitting  # over every sitting
    again = capsys.readouterr().out
    assert again.count("finished before: read back") == 3 and " trial " not in again
    # The same folder with another experiment would mix its runs into this one's: refused before Ray starts.
    assert main([*args, "--set", "search.rule=random"]) == 2
    assert "holds a campaign of another experiment (search.rule: 'gauss_southwell' there, 'random' now); choose " \
           "another --output, or --set the keys as they were there to continue it" in capsys.readouterr().err
    # Every key that differs is named at once: a folder of an earlier default differs in each key it set.
    assert main([*args, "--set", "search.rule=random", "--set", "search.decision=sequential"]) == 2
    assert "(search.decision: 'mean' there, 'sequential' now; search.rule: 'gauss_southwell' there, 'random' " \
           "now)" in capsys.readouterr().err
    # So would other averaged masks (MaskAverage's finished search averaged these), and another seed range.
    assert main([*args, "--set", 'compare.mask_average=["0000"]']) == 2
    assert "(compare.mask_average: None there, ['0000'] now)" in capsys.readouterr().err
    assert main([*args, "--first-seed", "1"]) == 2
    assert "holds a campaign on report seeds; this one is on design seeds" in capsys.readouterr().err
    _carried_as_records_renders_again(out, args, result, tmp_path)


def _each_search_is_named_in_mlflow(out: Path) -> None:
    """The seed's searches are told apart in MLflow's run list by their folder, not only by an `output` tag."""
    from mlflow.tracking import MlflowClient

    from mil_tune.tracking import default_tracking_uri

    client = MlflowClient(default_tracking_uri(out))
    (top,) = client.search_runs([e.experiment_id for e in client.search_experiments()],
                                "tags.mlflow.runName = 'compare-toy'")
    nested = client.search_runs([top.info.experiment_id], f"tags.mlflow.parentRunId = '{top.info.run_id}'")
    assert sorted(r.info.run_name for r in nested) == [f"{label}: {searcher}-toy-seed100" for label, searcher in
                                                       [("MIL", "coord_descent"), ("baselines", "coord_descent"),
                                                        ("random", "random")]]


def _carried_as_records_renders_again(out: Path, args: list[str], result: dict, tmp_path: Path) -> None:
    """Carried to another machine as its finished searches' records only (bench/keep_finished.py: no policies,
    no MLflow store), the comparison renders again, Fig. 5's test results included, and trains or tests
    nothing."""
    mil = json.loads((out / "seed100" / "MIL" / "summary.json").read_text())
    by_step = json.loads((out / "seed100" / "MIL" / TEST_BY_STEP).read_text())["test_by_step"]
    assert len(by_step) == len(mil["mask_history"]) and all(v is not None for v in by_step)
    # Run where the comparison's folder is, the searches' records name it relatively: no path of this machine.
    carried = tmp_path / "carried"
    subprocess.run([sys.executable, str(ROOT / "bench" / "keep_finished.py"), str(out.relative_to(tmp_path)),
                    "carried"], check=True, capture_output=True, cwd=tmp_path)
    records = [p for p in carried.rglob("*") if p.suffix in (".json", ".yaml", ".md")]
    records.remove(carried / "experiment.yaml")  # the campaign's identity, the user's own paths included
    assert records and not [p for p in records if str(tmp_path) in p.read_text()]
    searches = sorted(p.parent.relative_to(out) for p in out.glob("seed100/*/summary.json"))
    assert sorted(p.parent.relative_to(carried) for p in carried.rglob("summary.json")) == searches
    assert (out / "mlartifacts").is_dir() and not (carried / "mlartifacts").exists()  # MLflow's copies stay
    shutil.rmtree(out)
    shutil.rmtree(tmp_path / "store")
    again = [a if a != str(out) else str(carried) for a in args]
    assert main(again) == 0 and (carried / "mil_trajectory.png").exists()
    assert not list(carried.glob("seed100/*/tune"))  # nothing trained again
    assert json.loads((carried / "comparison.json").read_text())["methods"] == result["methods"]


def test_compare_on_your_own_data_reports_the_offline_test_loss(ray_session, toy_config, tmp_path):
    from tests.helpers import toy_as_own_data

    cfg = {**toy_as_own_data(toy_config, tmp_path / "mine"),
           "train": {"max_epochs": 25}, "search": {"decision": "mean"},
           "compare": {"seeds": 1, "methods": ["BC-NoMask", "MaskDropout", "MaskAverage", "ContinuousMask", "MIL"],
                       "searchers": []}}
    path = tmp_path / "mine" / "own.yaml"
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    assert main(["--config", str(path), "--output", str(tmp_path / "cmp"), "--quiet"]) == 0
    result = json.loads((tmp_path / "cmp" / "comparison.json").read_text())
    assert result["metric"]["key"] == "offline_action_loss" and result["metric"]["higher_is_better"] is False
    assert set(result["methods"]) == set(cfg["compare"]["methods"])
    assert all(row["mean"] is not None and row["mean"] >= 0 for row in result["methods"].values())
    assert result["methods"]["MIL"]["masks"] == ["110"]  # the marker is the shortcut in your data too
    assert "offline test action loss" in (tmp_path / "cmp" / "comparison.md").read_text()


def test_compare_rejects_unknown_method(capsys, tmp_path):
    assert main(["--task", "toy", "--methods", "MIL,Magic", "--output", str(tmp_path / "o")]) == 2
    assert "compare.methods[1]: Input should be" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_an_empty_name_in_a_comma_list_is_refused(capsys, tmp_path):
    assert main(["--task", "toy", "--methods", "BC-NoMask,,OracleMask", "--output", str(tmp_path / "o")]) == 2
    assert "--methods 'BC-NoMask,,OracleMask': an empty name between commas" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_compare_bad_task_option_writes_nothing(capsys, tmp_path):
    assert main(["--task", "toy", "--task-option", "n_trainx=3", "--output", str(tmp_path / "out")]) == 2
    assert "has no option 'n_trainx'" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_compare_own_data_refuses_online_methods(capsys, tmp_path):
    from tests.helpers import demos, write_config

    path = write_config(tmp_path / "d", test=demos(2, seed=3), compare={"methods": ["MIL-online"]})
    assert main(["--config", str(path), "--output", str(tmp_path / "out")]) == 2
    assert "MIL-online rolls policies out in a validation environment" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(("module", "argv", "problem"), [
    ("compare", ["--task", "toy", "--methods", "MIL-aug"],
     "MIL-aug: validation.loss 'dynamics_aug' compares each rollout with a successful and a failed val trajectory "
     "from its start, and task 'toy' makes failed val trajectories only with task.options.val_augment > 0 (it is 0; "
     "--set task.options.val_augment=N)"),
    ("run", ["--task", "trap", "--validation", "dynamics_aug"],
     "command line: validation.loss 'dynamics_aug' compares each rollout with a successful and a failed val "
     "trajectory from its start, and task 'trap' makes no failed val trajectories"),
], ids=["compare-toy", "run-trap"])
def test_mil_aug_on_a_task_without_failed_val_demos_is_refused_before_synthesis(module, argv, problem, capsys,
                                                                               tmp_path):
    import importlib

    argv += ["--output", str(tmp_path / "out"), "--cache", str(tmp_path / "c")]
    assert importlib.import_module(f"mil_tune.{module}").main(argv) == 2
    assert capsys.readouterr().err.strip() == f"mil_tune: error: {problem}"
    assert not (tmp_path / "out").exists() and not (tmp_path / "c").exists()


def test_mil_aug_on_your_own_data_without_success_labels_is_refused_before_anything_starts(capsys, tmp_path):
    from tests.helpers import demos, write_config

    path = write_config(tmp_path / "d", test=demos(2, seed=3), compare={"methods": ["MIL", "MIL-aug"]},
                        validation={"state_keys": ["eef_pos"]})
    assert main(["--config", str(path), "--output", str(tmp_path / "out"), "--cache", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("mil_tune: error: MIL-aug: ") and "'success'" in err, err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("module", ["run", "compare"])
def test_a_task_option_on_your_own_data_is_one_clear_line(module, capsys, tmp_path):
    import importlib

    from tests.helpers import demos, write_config

    path = write_config(tmp_path / "d", test=demos(2, seed=3))
    argv = ["--config", str(path), "--task-option", "n_train=3", "--output", str(tmp_path / "out")]
    assert importlib.import_module(f"mil_tune.{module}").main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err == "mil_tune: error: --task-option applies to built-in tasks, not to your own data (use --set)"
    assert not (tmp_path / "out").exists()


def test_compare_own_data_without_a_test_split_is_refused_before_anything_starts(capsys, tmp_path):
    from tests.helpers import write_config

    path = write_config(tmp_path / "d")
    assert main(["--config", str(path), "--output", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == ("mil_tune: error: data.test: a comparison or study scores every policy on your test split; the "
                   "experiment names none")
    assert not (tmp_path / "out").exists()


def test_compare_own_data_with_a_bad_test_split_is_refused_before_ray_starts(capsys, tmp_path):
    import numpy as np

    from tests.helpers import demos, write_config

    bad = demos(2, seed=3)
    bad[1].obs["eef_pos"][2, 0] = np.nan
    path = write_config(tmp_path / "d", test=bad)
    assert main(["--config", str(path), "--output", str(tmp_path / "out"), "--cache", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "NaN" in err and "test" in err, err
    assert not (tmp_path / "out").exists() and not (tmp_path / "c").exists()


def test_compare_refuses_a_missing_gpu_before_ray_starts(capsys, tmp_path):
    argv = ["--task", "toy", "--set", "resources.gpus_per_trial=1", "--output", str(tmp_path / "o"),
            "--cache", str(tmp_path / "c")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "resources.gpus_per_trial 1: Ray sees 0 GPUs" in err, err
    assert not (tmp_path / "o").exists()


def test_compare_seeds_past_the_largest_seed_are_refused(capsys, tmp_path):
    argv = ["--task", "toy", "--first-seed", "4294967295", "--seeds", "2", "--output", str(tmp_path / "o")]
    assert main(argv) == 2
    assert ("mil_tune: error: command line: compare.first_seed 4294967295 and compare.seeds 2: seeds "
            "4294967295..4294967296 go past the largest seed, 2^32 - 1") in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_method_rows_pair_by_seed_and_correct_for_the_methods():
    from mil_tune.compare import Tally, method_rows
    from mil_tune.stats import holm
    from mil_tune.tasks import Metric

    t = Tally.empty(["MIL", "BC-NoMask", "OracleMask"], [])
    t.methods["MIL"].update(per_seed=[0.8, 0.6, 0.9, 0.7], episodes=[50] * 4)
    t.methods["BC-NoMask"].update(per_seed=[0.6, 0.45, 0.7, 0.5], episodes=[50] * 4)  # MIL +0.15..0.2 on every seed
    t.methods["OracleMask"].update(per_seed=[0.85, 0.55, 0.9, None], episodes=[50, 50, 50, 0])
    rows = method_rows(t, Metric())
    bc, oracle = rows["BC-NoMask"]["vs_MIL"], rows["OracleMask"]["vs_MIL"]
    assert bc["seeds"] == 4 and bc["diff"] == pytest.approx(0.1875) and oracle["seeds"] == 3  # seeds both ran
    assert [bc["p_holm"], oracle["p_holm"]] == pytest.approx(holm([bc["p"], oracle["p"]]))
    assert bc["significant"] and not oracle["significant"]
    assert rows["MIL"]["std"] == pytest.approx(0.1290994, rel=1e-6)  # sample std, ddof 1
    low, high = rows["MIL"]["per_seed_ci"][0]
    assert low < 0.8 < high and high - low > 0.2  # 50 episodes: about +-11 points at 80 %
    assert "vs_MIL" not in rows["MIL"] and rows["OracleMask"]["per_seed_ci"][3] is None


def test_a_success_rates_interval_stays_within_0_and_100_percent():
    """Two seeds at 0 % and 100 % gave MIL "51.7 ± 68.4 | [-562.5, 665.8]": a rate's t-interval is cut."""
    from mil_tune.compare import Tally, method_rows
    from mil_tune.tasks import Metric

    t = Tally.empty(["MIL"], [])
    t.methods["MIL"].update(per_seed=[0.0, 1.0], episodes=[10, 10])
    assert method_rows(t, Metric())["MIL"]["ci"] == [0.0, 1.0]
    reward = Metric(key="reward", label="test reward", higher_is_better=True)
    assert method_rows(t, reward)["MIL"]["ci"][0] < -1  # an unbounded metric keeps its interval


def test_the_same_difference_on_every_seed_is_not_called_certain():
    """MIL 100 % and BC-NoMask 40 % on each of three seeds: no spread, so no t-test; p was shown as 0."""
    from mil_tune.compare import Tally, method_rows
    from mil_tune.tasks import Metric

    t = Tally.empty(["MIL", "BC-NoMask"], [])
    t.methods["MIL"].update(per_seed=[1.0] * 3, episodes=[50] * 3)
    t.methods["BC-NoMask"].update(per_seed=[0.4] * 3, episodes=[50] * 3)
    bc = method_rows(t, Metric())["BC-NoMask"]["vs_MIL"]
    assert bc["p"] == pytest.approx(0.25) and not bc["significant"] and bc["ci"] == [None, None]
    assert bc["tested_by"] == "sign"
    json.dumps(bc, allow_nan=False)  # strict JSON: no Infinity


def test_a_comparison_of_searchers_only_has_no_empty_methods_table():
    import dataclasses

    from mil_tune.compare import render_markdown
    from mil_tune.tasks import Metric

    search = {"found_oracle": 1, "trainings": 9.0, "trainings_to_best": 3.0, "wall_s": 30.0, "wall_s_to_best": 12.0,
              "test_mean": 0.9, "masks": ["1100"]}
    r = {"task": "toy", "seeds": 1, "first_seed": 100, "metric": dataclasses.asdict(Metric()),
         "modalities": ["proprio", "goal", "goal_copy", "distractor"], "oracle_mask": "1100", "methods": {},
         "searchers": {"random": search}}
    table = render_markdown(r)
    assert "| method |" not in table and "No methods were compared" in table
    assert "| random | 1/1 | 9.0 | 3.0 | 30 | 12 | 90.0 | 1100 |" in table


def test_an_interrupted_baselines_run_goes_on_as_baselines(ray_session, cache_dir, tmp_path):
    """A seed's baselines stopped part-way resume with the trainings they lack, not as a mask search. The
    seeds are a fresh range (a setting chosen on seeds 0..N-1 is checked on others): --first-seed 2."""
    out = tmp_path / "cmp"
    args = ["--task", "toy", "--seeds", "1", "--first-seed", "2", "--methods", "BC-NoMask,OracleMask", "--searchers",
            "", "--max-epochs", "5", "--test-episodes", "5", "--output", str(out), "--cache", str(cache_dir),
            "--set", f"store.path={tmp_path / 'store'}", "--quiet"]
    assert main(args) == 0
    assert [p.name for p in out.glob("seed*")] == ["seed2"]
    base = out / "seed2" / "baselines"
    first = json.loads((base / "summary.json").read_text())
    assert first["seed"] == 2
    result = json.loads((out / "comparison.json").read_text())
    assert result["first_seed"] == 2 and len(result["methods"]["BC-NoMask"]["per_seed"]) == 1
    assert (out / "comparison.md").read_text().startswith("# Masked Imitation Learning on `toy`: 1 seed(s) (seed 2)")
    # As a kill leaves it: no summary, the run marked interrupted, the last trial's record not written.
    (base / "summary.json").unlink()
    (out / "comparison.json").unlink()
    run = json.loads((base / "run.json").read_text())
    (base / "run.json").write_text(json.dumps({**run, "status": "interrupted"}))
    lines = (base / "trials.jsonl").read_text().splitlines()
    (base / "trials.jsonl").write_text("\n".join(lines[:1]) + "\n")
    assert main(args) == 0
    again = json.loads((base / "summary.json").read_text())
    key = lambda t: (t["mask"], t["repeat"], t["variant"])  # noqa: E731
    assert sorted(map(key, again["trial_table"])) == sorted(map(key, first["trial_table"]))
    assert all(t["test"] is not None for t in again["trial_table"])
    assert len(json.loads((out / "comparison.json").read_text())["methods"]["BC-NoMask"]["per_seed"]) == 1
    # A method added to the finished comparison trains its baseline and joins the table (it was read back
    # without it: no row, exit 0); the trainings it had are not trained again.
    methods = args.index("--methods") + 1
    assert main([*args[:methods], "BC-NoMask,OracleMask,MaskDropout", *args[methods + 1:]]) == 0
    extended = json.loads((base / "summary.json").read_text())
    added = ("1111", 0, "dropout")
    assert sorted(map(key, extended["trial_table"])) == sorted([*map(key, again["trial_table"]), added])
    assert {t["trial_id"] for t in again["trial_table"]} < {t["trial_id"] for t in extended["trial_table"]}
    dropout = json.loads((out / "comparison.json").read_text())["methods"]["MaskDropout"]
    assert dropout["n"] == 1 and dropout["per_seed"][0] is not None


def test_fig5_results_with_a_policy_gone_are_not_kept(tmp_path):
    """A search carried over without its policies can't test its kept masks: the gaps are reported, not saved,
    so a sitting that has the policies still fills them."""
    from mil_tune.compare import test_by_step
    from mil_tune.tasks import get_task
    from mil_tune.tasks.base import SUCCESS

    trial = {"mask": "11", "repeat": 0, "variant": "none", "checkpoint": str(tmp_path / "gone" / "policy.pt")}
    summary = {"seed": 100, "mask_history": [{"kept": "11"}, {"kept": "11"}], "trial_table": [trial]}
    assert test_by_step(tmp_path, summary, get_task("toy"), SUCCESS) == [None, None]
    assert not (tmp_path / TEST_BY_STEP).exists()
    (tmp_path / TEST_BY_STEP).write_text(json.dumps({"metric": "success_rate", "test_by_step": [0.5, 0.75]}))
    assert test_by_step(tmp_path, summary, get_task("toy"), SUCCESS) == [0.5, 0.75]


@pytest.mark.parametrize("recorded", ["compare-square-lowest", "compare-reacher2-lowest"])
def test_a_recorded_comparison_redraws_from_its_json_alone(tmp_path, recorded):
    """docs/img's plots are redrawn from comparison.json: rates and rewards, seeds with no result, one seed."""
    result = json.loads((Path(__file__).parents[1] / "docs" / "runs" / recorded / "comparison.json").read_text())
    assert plot_comparison_bars(result, tmp_path / "all.png") == tmp_path / "all.png"
    first = next(iter(result["methods"]))
    one = {**result, "seeds": 1, "methods": {first: {"mean": 0.5, "ci": None, "per_seed": [0.5, None]},
                                             "none": {"mean": None, "ci": None, "per_seed": [None]}}}
    assert plot_comparison_bars(one, tmp_path / "one.png") == tmp_path / "one.png"
    assert plot_comparison_bars({**one, "methods": {"none": one["methods"]["none"]}}, tmp_path / "no.png") is None
    for png in ("all.png", "one.png"):
        assert (tmp_path / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not (tmp_path / "no.png").exists()
