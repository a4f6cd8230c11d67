"""searchers.comparisons: random, exhaustive, fixed and Optuna plans, as plain Python (no Ray, no Tuner)."""

from __future__ import annotations

import itertools
import math

import pytest
from ray.tune.search import Searcher

from searchers import CoordinateDescentSearcher, ListSearcher, SearchPlan, build_searcher, list_plan, trial_config
from searchers.comparisons import PERMUTED_BITS, default_budget, random_masks

NAMES = ["proprio", "goal", "goal_copy", "distractor"]


def _planned(plan: SearchPlan) -> list[tuple[tuple[int, ...], int, str]]:
    """The (mask, repeat, variant) of every config a list plan will suggest, in order."""
    assert isinstance(plan.search_alg, ListSearcher)
    return [(tuple(c["mask"].values()), c["repeat"], c["variant"]) for c in plan.search_alg.configs]


def _drain(searcher: Searcher, limit: int = 1000) -> list[dict]:
    out = []
    for i in range(limit):
        config = searcher.suggest(f"t{i}")
        if config == Searcher.FINISHED:
            return out
        out.append(config)
    raise AssertionError("the searcher never finished")


# --- random_masks, default_budget, trial_config ---------------------------------------------------------
@pytest.mark.parametrize("bits, budget", [(4, 9), (3, 8), (1, 2), (5, 1)])
def test_random_masks_are_distinct_binary_masks(bits, budget):
    masks = random_masks(bits, budget, seed=0)
    assert len(masks) == budget and len(set(masks)) == budget
    assert all(len(m) == bits and set(m) <= {0, 1} and all(type(b) is int for b in m) for m in masks)


def test_random_masks_are_seeded():
    assert random_masks(6, 13, seed=4) == random_masks(6, 13, seed=4)
    assert random_masks(6, 13, seed=4) != random_masks(6, 13, seed=5)


def test_random_masks_of_many_modalities_are_drawn_without_listing_every_mask():
    """2^64 masks: a permutation of all of them could not be held; the draws are distinct, seeded, nested."""
    bits = PERMUTED_BITS + 44
    masks = random_masks(bits, 9, seed=2)
    assert len(set(masks)) == 9 and all(len(m) == bits and set(m) <= {0, 1} for m in masks)
    assert all(type(b) is int for m in masks for b in m)
    assert masks == random_masks(bits, 9, seed=2) != random_masks(bits, 9, seed=3)
    assert random_masks(bits, 4, seed=2) == masks[:4]


def test_a_budget_above_the_number_of_masks_gives_every_mask_once():
    assert sorted(random_masks(2, 10, seed=0)) == [(0, 0), (0, 1), (1, 0), (1, 1)]


@pytest.mark.parametrize("seed", [0, 1, 7])
def test_a_larger_budget_tries_a_superset_of_a_smaller_one(seed):
    small = random_masks(5, 6, seed)
    large = random_masks(5, 20, seed)
    assert large[:6] == small and set(small) <= set(large)


def test_a_budget_of_every_mask_draws_each_once():
    assert sorted(random_masks(3, 8, seed=2)) == sorted(itertools.product((0, 1), repeat=3))
    assert sorted(random_masks(3, 100, seed=2)) == sorted(itertools.product((0, 1), repeat=3))  # capped


@pytest.mark.parametrize("bits, budget", [(1, 2), (2, 4), (3, 7), (4, 9), (6, 13), (10, 21)])
def test_default_budget_is_two_passes_of_coord_descent_capped_by_the_masks(bits, budget):
    assert default_budget(bits) == budget


def test_trial_config_is_the_shape_every_searcher_emits():
    assert trial_config(["a", "b"], (1, 0)) == {"mask": {"a": 1, "b": 0}, "repeat": 0, "variant": "none"}
    c = trial_config(["a", "b"], [True, 0.0], repeat=2, variant="dropout")
    assert c == {"mask": {"a": 1, "b": 0}, "repeat": 2, "variant": "dropout"}
    assert all(type(b) is int for b in c["mask"].values())


# --- list_plan ---------------------------------------------------------------------------------------------
def test_list_plan_without_done_keeps_every_wanted_training_in_order():
    wanted = [((1, 0), 0, "none"), ((0, 1), 0, "none"), ((1, 0), 1, "dropout")]
    plan = list_plan(["a", "b"], wanted, metric="score")
    assert _planned(plan) == wanted and plan.num_samples == 3 and plan.param_space == {}
    assert plan.search_alg.metric == "score" and plan.search_alg.mode == "min"


def test_list_plan_skips_trainings_already_done():
    wanted = [((1, 0), 0, "none"), ((0, 1), 0, "none"), ((1, 1), 0, "none")]
    done = [((0, 1), 0, "none", 0.3)]
    plan = list_plan(["a", "b"], wanted, done)
    assert _planned(plan) == [((1, 0), 0, "none"), ((1, 1), 0, "none")] and plan.num_samples == 2


def test_each_done_training_crosses_off_one_wanted_copy():
    wanted = [((1, 0), 0, "none")] * 3 + [((0, 1), 0, "none")]
    done = [((1, 0), 0, "none", 0.1), ([1, 0], 0, "none", 0.2)]  # a mask read back from JSON is a list
    assert _planned(list_plan(["a", "b"], wanted, done)) == [((1, 0), 0, "none"), ((0, 1), 0, "none")]


def test_done_trainings_match_on_mask_repeat_and_variant():
    wanted = [((1, 0), 0, "none")]
    for other in [((1, 0), 1, "none", 0.1), ((1, 0), 0, "dropout", 0.1), ((0, 1), 0, "none", 0.1)]:
        assert _planned(list_plan(["a", "b"], wanted, [other])) == wanted
    assert list_plan(["a", "b"], wanted, [((1, 0), 0, "none", math.inf)]).num_samples == 0  # a failed one too


def test_more_done_than_wanted_leaves_nothing():
    wanted = [((1, 0), 0, "none")]
    done = [((1, 0), 0, "none", 0.1)] * 3
    plan = list_plan(["a", "b"], wanted, done)
    assert plan.num_samples == 0 and _drain(plan.search_alg) == []


# --- ListSearcher --------------------------------------------------------------------------------------------
CONFIGS = [trial_config(["a", "b"], m) for m in [(1, 1), (0, 1), (1, 0)]]


def test_list_searcher_suggests_in_order_then_finishes():
    s = ListSearcher(CONFIGS)
    assert [s.suggest(f"t{i}") for i in range(3)] == CONFIGS
    assert s.suggest("t3") == Searcher.FINISHED
    assert s.suggest("t4") == Searcher.FINISHED


def test_list_searcher_tracks_the_live_trials():
    s = ListSearcher(CONFIGS)
    s.suggest("x")
    s.suggest("y")
    assert s.live == {"x", "y"}
    s.on_trial_complete("x", {"val_loss": 1.0})
    s.on_trial_complete("y", error=True)
    s.on_trial_complete("never-suggested")
    assert s.live == set()


def test_list_searcher_state_round_trips_mid_list():
    s = ListSearcher(CONFIGS)
    assert s.suggest("t0") == CONFIGS[0]
    state = s.get_state()
    assert state == {"configs": CONFIGS, "next": 1}
    fresh = ListSearcher([])
    fresh.set_state(state)
    assert fresh.suggest("t1") == CONFIGS[1] and fresh.suggest("t2") == CONFIGS[2]
    assert fresh.suggest("t3") == Searcher.FINISHED
    # the original goes on independently of the copy
    assert s.suggest("t1") == CONFIGS[1]


def test_list_searcher_copies_its_configs():
    configs = list(CONFIGS)
    s = ListSearcher(configs)
    configs.clear()
    assert len(_drain(s)) == 3


# --- build_searcher ------------------------------------------------------------------------------------------
def test_random_plan_is_the_seeded_draw_of_the_budget():
    plan = build_searcher("random", NAMES, seed=3, num_samples=6)
    assert _planned(plan) == [(m, 0, "none") for m in random_masks(4, 6, seed=3)]
    assert plan.num_samples == 6
    assert [c["mask"] for c in _drain(plan.search_alg)] == [dict(zip(NAMES, m)) for m in random_masks(4, 6, 3)]


def test_random_plan_defaults_to_the_default_budget():
    plan = build_searcher("random", NAMES, seed=0)
    assert plan.num_samples == default_budget(4) == 9 and len(set(_planned(plan))) == 9


def test_random_plan_resumed_skips_the_masks_done():
    full = _planned(build_searcher("random", NAMES, seed=1, num_samples=5))
    done = [(full[1][0], 0, "none", 0.4), (full[3][0], 0, "none", 0.9)]
    plan = build_searcher("random", NAMES, seed=1, num_samples=5, done=done)
    assert _planned(plan) == [full[0], full[2], full[4]] and plan.num_samples == 3


@pytest.mark.parametrize("repeats", [1, 2, 3])
def test_exhaustive_plan_is_every_mask_times_the_repeats(repeats):
    plan = build_searcher("exhaustive", ["a", "b", "c"], repeats=repeats)
    planned = _planned(plan)
    assert plan.num_samples == len(planned) == 8 * repeats
    assert sorted(planned) == sorted((m, r, "none") for m in itertools.product((0, 1), repeat=3)
                                     for r in range(repeats))


def test_exhaustive_plan_resumed_skips_what_is_done():
    done = [((1, 0), 0, "none", 0.5), ((1, 1), 1, "none", 0.2)]
    plan = build_searcher("exhaustive", ["a", "b"], repeats=2, done=done)
    left = _planned(plan)
    assert plan.num_samples == 6 and ((1, 0), 0, "none") not in left and ((1, 1), 1, "none") not in left
    assert ((1, 0), 1, "none") in left and ((1, 1), 0, "none") in left


def test_fixed_plan_is_the_mask_times_the_repeats():
    plan = build_searcher("fixed", NAMES, fixed_mask=[1, 1, 0, 0], repeats=3)
    assert _planned(plan) == [((1, 1, 0, 0), r, "none") for r in range(3)]
    assert build_searcher("fixed", NAMES, fixed_mask=(1, 1, 0, 0), repeats=3,
                          done=[((1, 1, 0, 0), 1, "none", 0.1)]).num_samples == 2


def test_fixed_plan_needs_a_mask():
    with pytest.raises(ValueError, match="needs a mask"):
        build_searcher("fixed", NAMES)


def test_coord_descent_plan_stops_itself():
    plan = build_searcher("coord_descent", ["a", "b", "c"], seed=0, rule="gauss_southwell",
                          done=[((1, 1, 1), 0, "none", 0.5)])
    assert isinstance(plan.search_alg, CoordinateDescentSearcher)
    assert plan.num_samples == -1 and plan.param_space == {}


def test_unknown_searcher_is_a_value_error():
    with pytest.raises(ValueError, match="unknown searcher 'bayes'"):
        build_searcher("bayes", NAMES)


@pytest.mark.parametrize("name", ["random", "exhaustive"])
def test_list_plans_report_the_metric(name):
    assert build_searcher(name, ["a", "b"], metric="score").search_alg.metric == "score"


# --- optuna ------------------------------------------------------------------------------------------------
def _optuna_suggestions(plan: SearchPlan, n: int) -> list[dict]:
    alg = plan.search_alg
    assert alg.set_search_properties(None, None, plan.param_space)  # what the Tuner does first
    out = []
    for i in range(n):
        config = alg.suggest(f"t{i}")
        out.append(config)
        alg.on_trial_complete(f"t{i}", {"val_loss": 1.0 + i})
    return out


def test_optuna_plan_defaults_to_the_default_budget():
    plan = build_searcher("optuna", NAMES, seed=0)
    assert plan.num_samples == default_budget(4)
    assert plan.param_space["repeat"] == 0 and plan.param_space["variant"] == "none"
    assert set(plan.param_space["mask"]) == set(NAMES)


def test_optuna_resumed_has_the_budget_less_the_trainings_done():
    done = [((1, 0, 1), 0, "none", 0.5), ((0, 1, 1), 0, "none", math.inf)]
    plan = build_searcher("optuna", ["a", "b", "c"], seed=0, num_samples=5, done=done)
    assert plan.num_samples == 3
    for config in _optuna_suggestions(plan, 3):
        assert set(config["mask"]) == {"a", "b", "c"} and set(config["mask"].values()) <= {0, 1}


def test_optuna_with_more_done_than_the_budget_has_nothing_left():
    done = [(m, 0, "none", 1.0) for m in itertools.product((0, 1), repeat=2)]
    assert build_searcher("optuna", ["a", "b"], seed=0, num_samples=3, done=done).num_samples == 0


def test_optuna_suggestions_are_seeded():
    done = [((1, 0, 1, 1), 0, "none", 0.5)]
    a = _optuna_suggestions(build_searcher("optuna", NAMES, seed=2, done=done), 6)
    b = _optuna_suggestions(build_searcher("optuna", NAMES, seed=2, done=done), 6)
    assert a == b
    assert all(set(c["mask"]) == set(NAMES) and set(c["mask"].values()) <= {0, 1} for c in a)


def test_searchers_need_no_ray():
    import ray

    started = ray.is_initialized()  # another test file may have started it; these plans neither need nor start it
    for name in ("random", "exhaustive", "optuna", "coord_descent"):
        build_searcher(name, ["a", "b"], seed=0)
    build_searcher("fixed", ["a", "b"], fixed_mask=(1, 0))
    assert ray.is_initialized() == started
