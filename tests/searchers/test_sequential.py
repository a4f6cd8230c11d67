"""Sequential, paired decisions (`Evidence(sequential=True)`) against scripted per-seed losses."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from searchers import CoordinateDescent, CoordinateDescentSearcher
from searchers.plan import Evidence
from tests.searchers.test_coord_descent import run

SEQ = Evidence(sequential=True, min_repeats=2, max_repeats=5, confidence=0.9)
POOLED = Evidence(sequential=True, pooled=True, min_repeats=1, max_repeats=4, confidence=0.9)
SEED_EFFECT = [0.0, 0.3, -0.2, 0.5, 0.1, -0.4]  # what one training seed does to every mask alike


def noisy(means: dict, sd: float = 0.0, seed: int = 0):
    """loss(mask, r) = mean(mask) + a per-seed effect shared by all masks + independent noise of sd."""
    rng = np.random.default_rng(seed)
    table: dict = {}

    def loss(mask, r):
        if (mask, r) not in table:
            table[(mask, r)] = means.get(mask, 1.0) + SEED_EFFECT[r] + sd * float(rng.normal())
        return table[(mask, r)]
    return loss


WOBBLE = [0.05, -0.05, 0.04, -0.06, 0.05]  # flip 10 against the current 11: +-0.05 alternately, never separated


def wobbling(current: float):
    """Two bits, current 11 at `current`; flip 01 clearly worse; flip 10 at 0.30 + WOBBLE[r]."""
    def loss(mask, r):
        base = {(1, 1): current, (0, 1): 0.90, (1, 0): 0.30 + WOBBLE[r], (0, 0): 0.95}[mask]
        return base + SEED_EFFECT[r]
    return loss


def test_a_clear_difference_is_decided_on_the_first_seeds():
    cd = CoordinateDescent(1, rule="cyclic", evidence=SEQ)
    trained = run(cd, noisy({(0,): 0.2, (1,): 0.5}, sd=0.001))
    assert sorted(trained) == [((0,), 0), ((0,), 1), ((1,), 0), ((1,), 1)]  # min_repeats each, no more
    step = cd.history("a")[0]
    assert step["kept"] == "0" and step["evidence"] == "decided" and step["seeds"] == 2
    assert step["closest"]["mask"] == "1" and step["closest"]["diff"] == pytest.approx(0.3, abs=0.01)
    assert step["closest"]["p"] < 0.1 and step["closest"]["ci"][0] > 0


def test_pairing_removes_the_seed_effect_shared_by_both_masks():
    """Seed effects of +-0.5 dwarf the 0.05 gap, yet the gap is the same on every seed: paired, it is clear."""
    cd = CoordinateDescent(1, rule="cyclic", evidence=SEQ)
    run(cd, noisy({(0,): 0.30, (1,): 0.35}, sd=0.002))
    step = cd.history("a")[0]
    assert step["kept"] == "0" and step["evidence"] == "decided" and step["seeds"] <= 3


def test_no_difference_trains_to_the_cap_and_the_fewer_tie_rule_keeps_fewer_modalities():
    cd = CoordinateDescent(1, rule="cyclic", evidence=dataclasses.replace(SEQ, tie="fewer"))
    trained = run(cd, noisy({(0,): 0.3, (1,): 0.3}, sd=0.05, seed=1))
    step = cd.history("a")[0]
    assert len(trained) == 2 * SEQ.max_repeats and step["seeds"] == SEQ.max_repeats
    assert step["evidence"] == "tie" and step["kept"] == "0"
    stay = CoordinateDescent(1, rule="cyclic", evidence=Evidence(sequential=True, min_repeats=2, max_repeats=5,
                                                                     tie="current"))
    run(stay, noisy({(0,): 0.3, (1,): 0.3}, sd=0.05, seed=1))
    assert stay.history("a")[0]["kept"] == "1"  # the current mask, 1^M


def test_the_lowest_tie_rule_keeps_the_contender_with_the_lowest_mean_loss():
    lowest = Evidence(sequential=True, min_repeats=2, max_repeats=5, tie="lowest")
    cyclic = CoordinateDescent(1, rule="cyclic", evidence=lowest)
    run(cyclic, noisy({(0,): 0.3, (1,): 0.3}, sd=0.05, seed=1))
    step = cyclic.history("a")[0]
    means = {t["mask"]: t["loss"] for t in step["tried"]}
    assert step["evidence"] == "tie" and step["kept"] == min(means, key=means.__getitem__)
    # Gauss-Southwell: the current 11 has the lowest mean, the flip 10 ties it; `fewer` would move to 10
    for tie, kept in (("lowest", "11"), ("fewer", "10")):
        cd = CoordinateDescent(2, rule="gauss_southwell", evidence=Evidence(sequential=True, min_repeats=2,
                                                                            max_repeats=5, tie=tie))
        run(cd, wobbling(0.29))
        first = cd.history("ab")[0]
        assert first["evidence"] == "tie" and first["kept"] == kept, tie


def test_gauss_southwell_trains_more_seeds_only_for_masks_in_contention():
    cd = CoordinateDescent(2, rule="gauss_southwell", evidence=SEQ)
    trained = run(cd, wobbling(0.30))
    first = cd.history("ab")[0]
    seeds = {t["mask"]: t["seeds"] for t in first["tried"]}
    assert seeds["01"] == SEQ.min_repeats and seeds["11"] == seeds["10"] == SEQ.max_repeats
    assert first["evidence"] == "tie" and first["kept"] == "11"  # the default tie rule: the lowest mean (0.300 < 0.306)
    assert len(trained) == len(set(trained))  # every (mask, seed) once, across steps


def test_a_failed_training_loses_outright():
    cd = CoordinateDescent(1, rule="cyclic", evidence=SEQ)
    run(cd, lambda m, r: math.inf if m == (0,) else 0.4 + SEED_EFFECT[r])
    step = cd.history("a")[0]
    assert step["kept"] == "1" and step["evidence"] == "decided" and step["seeds"] == SEQ.min_repeats


def test_single_draw_is_untested_and_decides_as_algorithm_1():
    cd = CoordinateDescent(1, rule="cyclic")
    assert run(cd, noisy({(0,): 0.31, (1,): 0.30})) == [((0,), 0), ((1,), 0)]
    assert cd.history("a")[0]["evidence"] == "untested" and cd.history("a")[0]["kept"] == "1"


def relative(means: dict, sd: float, seed: int = 0):
    """loss(mask, r) = mean(mask) * exp(shared seed effect + independent noise of sd): multiplicative noise."""
    rng = np.random.default_rng(seed)
    table: dict = {}

    def loss(mask, r):
        if (mask, r) not in table:
            table[(mask, r)] = means.get(mask, 1.0) * math.exp(0.5 * SEED_EFFECT[r] + sd * float(rng.normal()))
        return table[(mask, r)]
    return loss


def test_pooled_noise_lets_a_clear_later_step_decide_on_one_seed():
    # cyclic over 2 bits: step 0 (bit a) has no pooled noise yet and tests 2 seeds of its own; step 1 (bit b)
    # differs by 3x against a noise of 2 %, and is decided on seed 0 alone
    means = {(1, 1): 0.30, (0, 1): 0.60, (1, 0): 0.10, (0, 0): 0.9}
    cd = CoordinateDescent(2, rule="cyclic", max_passes=1, evidence=POOLED)
    trained = run(cd, relative(means, sd=0.02))
    first, second = cd.history("ab")
    assert first["seeds"] == 2 and first["evidence"] == "decided" and first["kept"] == "11"
    assert second["seeds"] == 1 and second["evidence"] == "decided" and second["kept"] == "10"
    assert second["closest"]["scale"] == "log" and second["closest"]["diff"] == pytest.approx(math.log(3), abs=0.1)
    assert sorted(set(trained)) == [((0, 1), 0), ((0, 1), 1), ((1, 0), 0), ((1, 1), 0), ((1, 1), 1)]


def test_pooled_noise_still_trains_more_seeds_for_a_gap_within_it():
    # step 1's gap (2 %) is within the noise (5 %) that step 0 measured: it trains seeds until the cap
    means = {(1, 1): 0.30, (0, 1): 0.90, (1, 0): 0.306, (0, 0): 0.9}
    cd = CoordinateDescent(2, rule="cyclic", max_passes=1, evidence=POOLED)
    run(cd, relative(means, sd=0.05, seed=2))
    second = cd.history("ab")[1]
    assert second["seeds"] > 1 and second["evidence"] in ("tie", "decided")
    assert second["seeds"] == POOLED.max_repeats or second["evidence"] == "decided"


def test_losses_that_cannot_be_logged_are_decided_by_the_plain_paired_test():
    cd = CoordinateDescent(1, rule="cyclic", evidence=POOLED)
    run(cd, lambda m, r: (-0.5 if m == (0,) else 0.5) + 0.01 * SEED_EFFECT[r] * (1 + m[0]))
    step = cd.history("a")[0]
    assert step["kept"] == "0" and step["seeds"] == 2 and step["closest"]["scale"] == "loss"


@pytest.mark.parametrize("bad", [dict(min_repeats=1), dict(min_repeats=3, max_repeats=2), dict(confidence=1.0),
                                 dict(tie="coin"), dict(pooled=True, min_repeats=1, max_repeats=1),
                                 dict(max_repeats=10 ** 26)])
def test_bad_evidence_settings_are_refused(bad):
    with pytest.raises(ValueError):
        Evidence(**{"sequential": True, "min_repeats": 2, "max_repeats": 4, **bad})


def test_searcher_restores_a_sequential_search_from_its_told_losses(tmp_path):
    means = {(1, 1): 0.30, (0, 1): 0.90, (1, 0): 0.31, (0, 0): 0.8}
    loss = noisy(means, sd=0.03, seed=3)
    whole = CoordinateDescent(2, rule="gauss_southwell", evidence=SEQ)
    run(whole, loss)
    s = CoordinateDescentSearcher(["a", "b"], rule="gauss_southwell", evidence=SEQ)
    for i in range(5):  # five trials finish, then the driver dies
        cfg = s.suggest(f"t{i}")
        s.on_trial_complete(f"t{i}", {"val_loss": loss(tuple(cfg["mask"].values()), cfg["repeat"])})
    path = tmp_path / "state.json"
    s.save(str(path))
    assert "evidence" in json.loads(path.read_text())["settings"]
    back = CoordinateDescentSearcher(["x", "y"])
    back.restore(str(path))
    i = 5
    while (cfg := back.suggest(f"t{i}")) not in (None, "FINISHED"):
        back.on_trial_complete(f"t{i}", {"val_loss": loss(tuple(cfg["mask"].values()), cfg["repeat"])})
        i += 1
    assert back.summary()["mask_history"] == whole.history(["a", "b"])
    assert back.summary()["evidence"]["sequential"] is True


def test_searcher_restores_a_pooled_search_with_its_pool():
    """The pool is rebuilt from the told losses, so a restored search makes the same one-seed decisions."""
    means = {(1, 1, 1): 0.30, (0, 1, 1): 0.60, (1, 0, 1): 0.10, (1, 0, 0): 0.05}
    loss = relative(means, sd=0.02, seed=4)
    whole = CoordinateDescent(3, rule="cyclic", max_passes=1, evidence=POOLED)
    run(whole, loss)
    s = CoordinateDescentSearcher(["a", "b", "c"], rule="cyclic", max_passes=1, evidence=POOLED)
    for i in range(4):
        cfg = s.suggest(f"t{i}")
        s.on_trial_complete(f"t{i}", {"val_loss": loss(tuple(cfg["mask"].values()), cfg["repeat"])})
    back = CoordinateDescentSearcher(["a", "b", "c"])
    back.set_state(json.loads(json.dumps(s.get_state())))
    i = 4
    while (cfg := back.suggest(f"t{i}")) not in (None, "FINISHED"):
        back.on_trial_complete(f"t{i}", {"val_loss": loss(tuple(cfg["mask"].values()), cfg["repeat"])})
        i += 1
    assert back.summary()["mask_history"] == whole.history(["a", "b", "c"])
    assert [h["seeds"] for h in whole.history("abc")][1:] == [1, 1]
