"""The studies on toy: every mask scored by every loss; bit orders; a variant against the base."""

from __future__ import annotations

import itertools
import json

import pytest

from mil_tune.studies import fidelity_table, main


def test_fidelity_table_ranks_and_best_masks():
    trials = [{"mask": m, "action": a, "dynamics": d, "online": None, "test": t}
              for m, a, d, t in [("10", 0.1, 5.0, 0.9), ("10", 0.3, 5.0, 0.7), ("01", 0.5, 1.0, 0.2),
                                 ("11", 0.4, 3.0, 0.5)]]
    r = fidelity_table(trials, higher_is_better=True)
    assert r["best_test_mask"] == "10" and r["per_mask"]["10"]["test"] == 0.8
    assert r["losses"]["action"]["spearman"] == -1.0 and r["losses"]["action"]["agrees"]
    assert r["losses"]["dynamics"]["spearman"] == 1.0 and not r["losses"]["dynamics"]["agrees"]
    assert "online" not in r["losses"]  # no value for it: left out, not guessed
    assert r["losses"]["action"]["ci"] == [-1.0, -1.0] and "vs_reference" not in r["losses"]["action"]
    r = fidelity_table(trials, higher_is_better=True, reference="action")
    assert "vs_reference" not in r["losses"]["action"]
    assert r["losses"]["dynamics"]["vs_reference"]["loss"] == "action"
    assert r["losses"]["dynamics"]["vs_reference"]["diff"] == 2.0  # +1 against -1


def test_fidelity_on_toy(ray_session, cache_dir, tmp_path, capsys):
    out = tmp_path / "fid"
    args = ["fidelity", "--task", "toy", "--repeats", "1", "--set", "train.max_epochs=15", "--set",
            "evaluation.episodes=20", "--set", "validation.episodes=5", "--output", str(out), "--cache",
            str(cache_dir), "--set", f"store.path={tmp_path / 'store'}", "--quiet"]
    assert main(args) == 0
    r = json.loads((out / "fidelity.json").read_text())
    assert len(r["masks"]) == 15 and set(r["losses"]) == {"action", "dynamics", "online"}
    # On toy the shortcut breaks in val: every loss's best mask is the test's (the oracle, the only mask
    # that succeeds: success is 0 for the other 14, so rho is bounded by the ties).
    assert r["best_test_mask"] == "1100"
    assert all(row["agrees"] and row["spearman"] < 0 for row in r["losses"].values())
    assert (out / "fidelity.png").exists() and "| action |" in (out / "fidelity.md").read_text()
    # Stopped part-way (no summary, run.json interrupted, trials missing), the rerun goes on training masks
    # (the store has them), not as an exhaustive search whose summary lacks the losses.
    parent = json.loads((out / "campaign.json").read_text())["parent_run_id"]
    masks = out / "masks"
    (masks / "summary.json").unlink()
    (out / "fidelity.json").unlink()
    run = json.loads((masks / "run.json").read_text())
    (masks / "run.json").write_text(json.dumps({**run, "status": "interrupted"}))
    (masks / "trials.jsonl").write_text("\n".join((masks / "trials.jsonl").read_text().splitlines()[:3]) + "\n")
    assert main(args) == 0
    again = json.loads((out / "fidelity.json").read_text())
    assert again["masks"] == r["masks"] and set(again["losses"]) == set(r["losses"])
    # The rerun reopens the study's MLflow run: its id is kept apart from the table the study publishes.
    assert json.loads((out / "campaign.json").read_text())["parent_run_id"] == parent
    # More repeats train the second seed of every mask (they were read back as one: exit 0, repeats: 1).
    more = args.index("--repeats") + 1
    assert main([*args[:more], "2", *args[more + 1:]]) == 0
    trials = json.loads((masks / "summary.json").read_text())["trial_table"]
    assert sorted((t["mask"], t["repeat"]) for t in trials) == sorted((m, seed) for m in r["masks"] for seed in (0, 1))
    assert "repeats: 2" in (masks / "experiment.yaml").read_text()
    # Fewer repeats again read the first seed of every mask only: the table mixed 2-seed and 1-seed means.
    two = json.loads((out / "fidelity.json").read_text())["per_mask"]
    assert main(args) == 0
    assert json.loads((out / "fidelity.json").read_text())["per_mask"] == r["per_mask"] != two


def test_ordering_and_redundant_on_toy(ray_session, cache_dir, tmp_path, capsys):
    common = ["--task", "toy", "--seeds", "1", "--set", "train.max_epochs=15", "--set", "evaluation.episodes=20",
              "--cache", str(cache_dir), "--set", f"store.path={tmp_path / 'store'}", "--quiet",
              "--set", "search.decision=mean", "--set", "search.max_passes=1"]  # the studies' plumbing, not the
    # searches: one seed per mask, one pass (cyclic) or one step (Gauss-Southwell)
    assert main(["ordering", *common, "--orders", "2", "--output", str(tmp_path / "ord")]) == 0
    r = json.loads((tmp_path / "ord" / "ordering.json").read_text())
    assert len(r["rows"]) == 2 and all(sorted(row["order"]) == sorted(["proprio", "goal", "goal_copy",
                                                                       "distractor"]) for row in r["rows"])
    assert r["rows"][0]["order"] != r["rows"][1]["order"]
    assert main(["redundant", *common, "--with", "task.options.n_train=60", "--output", str(tmp_path / "red")]) == 0
    r = json.loads((tmp_path / "red" / "redundant.json").read_text())
    assert r["rows"][0]["base"]["test"] is not None and r["rows"][0]["variant"]["mask"]
    for png in (tmp_path / "ord" / "ordering.png", tmp_path / "red" / "redundant.png"):
        assert png.read_bytes()[:4] == b"\x89PNG"
    # Another variant in the same folder read the finished one back and labelled it with the new change
    before = {p: p.read_bytes() for p in (tmp_path / "red").rglob("*") if p.is_file()}
    assert main(["redundant", *common, "--with", "task.options.n_train=70", "--output", str(tmp_path / "red")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"mil_tune: error: {tmp_path / 'red'} holds a campaign of another experiment in variant.yaml "
                   "(task.options.n_train: 60 there, 70 now); choose another --output"), err
    assert {p: p.read_bytes() for p in (tmp_path / "red").rglob("*") if p.is_file()} == before


def test_studies_refuse_bad_input_and_write_nothing(tmp_path, capsys):
    assert main(["ordering", "--task", "toy", "--orders", "0", "--output", str(tmp_path / "o")]) == 2
    assert main(["redundant", "--task", "toy", "--output", str(tmp_path / "o")]) == 2
    assert "pass the variant with --with" in capsys.readouterr().err
    assert main(["redundant", "--task", "toy", "--with", "search.rule=xx", "--output", str(tmp_path / "o")]) == 2
    assert "search.rule: Input should be 'cyclic', 'random' or 'gauss_southwell'" in capsys.readouterr().err
    argv = ["redundant", "--task", "toy", "--with", "resources.gpus_per_trial=1", "--output", str(tmp_path / "o")]
    assert main(argv) == 2
    assert "--with resources.gpus_per_trial: a variant changes task, data" in capsys.readouterr().err
    assert main(["ordering", "--task", "toy", "--seeds", "101", "--output", str(tmp_path / "o")]) == 2
    assert "--seeds 101: a study runs on design seeds 0..99" in capsys.readouterr().err
    assert main(["fidelity", "--task", "toy", "--repeats", "101", "--output", str(tmp_path / "o")]) == 2
    assert "--repeats 101: at most 100 training seeds per mask" in capsys.readouterr().err
    assert main(["redundant", "--task", "toy", "--with", "search.tie=x", "--output", str(tmp_path / "o")]) == 2
    assert capsys.readouterr().err.startswith("mil_tune: error: the variant (--with): search.tie: ")
    argv = ["redundant", "--task", "toy", "--with", "search.searcher=random", "--output", str(tmp_path / "o")]
    assert main(argv) == 2  # ran coord_descent both ways, labelled as the change
    assert "--with search.searcher: the redundant study runs MIL (coord_descent) with and without" in \
        capsys.readouterr().err
    for study, flag in (("fidelity", ["--orders", "3"]), ("ordering", ["--with", "task.options.n_train=60"]),
                        ("fidelity", ["--seeds", "3"]), ("redundant", ["--repeats", "3"])):
        assert main([study, "--task", "toy", *flag, "--output", str(tmp_path / "o")]) == 2  # read by another study
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and f"{flag[0]} is for the " in err and f"; {study} does not read it" in err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("study", ["ordering", "redundant"])
def test_a_study_refuses_a_search_that_fits_only_the_base_searcher_before_writing(tmp_path, capsys, study):
    """One seed per mask is valid for the random searcher, not for the coordinate descent a study runs."""
    variant = ["--with", "task.options.n_train=50"] if study == "redundant" else []
    argv = [study, "--task", "toy", "--seeds", "1", "--set", "search.searcher=random", "--set",
            "search.decision=sequential", "--set", "search.min_repeats=1", *variant, "--output", str(tmp_path / "o"),
            "--cache", str(tmp_path / "c")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"{study}'s search" in err and "sequential decisions need 2" in err
    assert not (tmp_path / "o").exists() and not (tmp_path / "c").exists()


def test_fidelity_refuses_more_modalities_than_it_could_train(tmp_path, capsys):
    from tests.helpers import demos, write_config

    train, val, test = demos(4), demos(2), demos(2, seed=3)
    for d in train + val + test:
        d.obs.update({f"k{i}": d.obs["eef_pos"].copy() for i in range(17)})
    path = write_config(tmp_path / "data", train=train, val=val, test=test,
                        modalities={f"m{i}": [f"k{i}"] for i in range(17)})
    argv = ["fidelity", "--config", str(path), "--output", str(tmp_path / "o"), "--cache", str(tmp_path / "c")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "fidelity: the exhaustive searcher would train every one of the 131," in err
    assert not (tmp_path / "o").exists()


def test_redundant_compares_the_variant_with_the_base_paired_by_seed():
    from mil_tune.studies import _paired_variant

    rows = [{"base": {"test": b}, "variant": {"test": v}} for b, v in [(0.5, 0.4), (0.9, 0.82), (0.7, 0.61),
                                                                       (0.6, None)]]
    d = _paired_variant(rows)
    assert d["seeds"] == 3 and d["diff"] == pytest.approx(-0.09) and d["significant"]  # the same drop on each seed
    assert _paired_variant(rows[:1]) is None


def test_a_variants_data_paths_are_relative_to_the_experiment_file(tmp_path):
    from mil_tune.studies import _data_paths_resolved

    changes = [("data.train", "demos/b.hdf5"), ("data.val.file", "v.hdf5"), ("data.val.filter_key", "good"),
               ("data.test", "/abs/t.hdf5"), ("train.lr", 0.1)]
    assert _data_paths_resolved(changes, tmp_path) == [
        ("data.train", str(tmp_path / "demos" / "b.hdf5")), ("data.val.file", str(tmp_path / "v.hdf5")),
        ("data.val.filter_key", "good"), ("data.test", "/abs/t.hdf5"), ("train.lr", 0.1)]


def test_ordering_draws_different_orders_and_no_more_than_there_are(tmp_path, capsys):
    """Seed 3 drew toy's order (3, 2, 0, 1) twice among its 4, so one search ran twice and counted twice in
    the spread; and --orders 100000 started 100,000 searches per seed for 24 orders."""
    import numpy as np

    from mil_tune.studies import distinct_orders

    names = ["a", "b", "c", "d"]
    rng = np.random.default_rng([3, 1234])
    draws = [tuple(names[j] for j in rng.permutation(4)) for _ in range(4)]
    assert len(set(draws)) < 4  # the independent draws repeat one
    orders = distinct_orders(names, 3, 4)
    assert len(set(orders)) == 4 and orders[:2] == draws[:2]  # the same draws up to the repeat
    assert sorted(distinct_orders(names, 0, 24)) == sorted(itertools.permutations(names))
    out = tmp_path / "o"
    argv = ["ordering", "--task", "toy", "--orders", "25", "--output", str(out), "--cache", str(tmp_path / "c")]
    assert main(argv) == 2
    assert capsys.readouterr().err.strip() == "mil_tune: error: --orders 25: 4 modalities have only 24 bit orders"
    assert not out.exists()
