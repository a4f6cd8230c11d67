"""Algorithm 1's decisions against scripted tables of losses: no training involved."""

from __future__ import annotations

import itertools
import json
import math

import pytest

from searchers import CoordinateDescent, CoordinateDescentSearcher
from searchers.coord_descent import flip


def run(cd: CoordinateDescent, loss) -> list[tuple[tuple[int, ...], int]]:
    """Drive the ask/tell loop; returns every (mask, repeat) trained, in order."""
    trained = []
    while not cd.finished:
        batch = cd.ask()
        assert batch, "an unfinished search must have something to train"
        for mask, repeat in batch:
            trained.append((mask, repeat))
            cd.tell(mask, repeat, loss(mask, repeat))
    return trained


# proprio, goal, spurious, distractor: the toy's landscape (oracle 1100), with no trap.
TOY = {m: 1.0 for m in itertools.product((0, 1), repeat=4)}
TOY.update({(1, 1, 1, 1): 0.5, (1, 1, 0, 1): 0.1, (1, 1, 0, 0): 0.01, (0, 1, 1, 1): 0.8, (1, 0, 1, 1): 2.0})


def table(m, r=0):
    return TOY[m]


def test_cyclic_follows_algorithm_1():
    cd = CoordinateDescent(4)
    trained = run(cd, table)
    assert cd.mask == (1, 1, 0, 0)
    hist = cd.history("pgcd")
    # Pass 1 visits bits 0..3 in order, comparing Psi^0 against Psi^1 and keeping the lower.
    assert [h["bits"] for h in hist[:4]] == [["p"], ["g"], ["c"], ["d"]]
    assert [h["kept"] for h in hist[:4]] == ["1111", "1111", "1101", "1100"]
    assert hist[0]["tried"] == [{"mask": "0111", "loss": 0.8, "seeds": 1}, {"mask": "1111", "loss": 0.5, "seeds": 1}]
    # Pass 2 changes nothing, so |L_current - L_last| = 0 <= eps and the search stops after it.
    assert cd.pass_index == 2 and len(hist) == 8
    assert len(set(trained)) == len(trained), "with reuse no mask is trained twice"


def test_reuse_costs_at_most_m_plus_1_per_pass():
    for m_bits in (2, 3, 5):
        cd = CoordinateDescent(m_bits)
        per_pass: dict[int, int] = {}
        while not cd.finished:
            p = cd.pass_index
            for mask, r in cd.ask():
                per_pass[p] = per_pass.get(p, 0) + 1
                cd.tell(mask, r, sum(mask) + 0.1 * mask[0])
        assert all(n <= m_bits + 1 for n in per_pass.values()), per_pass


def test_no_reuse_is_the_papers_2m_per_pass():
    cd = CoordinateDescent(4, reuse=False)
    trained = run(cd, table)
    assert cd.mask == (1, 1, 0, 0)
    assert len(trained) == 2 * 4 * cd.pass_index


def test_ties_keep_the_bit_on():
    cd = CoordinateDescent(3)
    run(cd, lambda m, r: 1.0)
    assert cd.mask == (1, 1, 1)


def test_failed_training_counts_as_infinite_loss():
    cd = CoordinateDescent(2)
    losses = {(0, 1): math.inf, (1, 1): 2.0, (1, 0): 1.0, (0, 0): 3.0}
    run(cd, lambda m, r: losses[m])
    # bit 0: Psi^0 = 01 failed -> keep 11; bit 1: 10 (1.0) < 11 (2.0) -> keep 10; pass 2 keeps 10.
    assert cd.mask == (1, 0)
    assert cd.history("ab")[0]["tried"][0]["loss"] is None  # inf is reported as null


def test_pass_cap_stops_an_oscillating_search():
    calls = itertools.count()
    cd = CoordinateDescent(2, reuse=False, max_passes=3)
    run(cd, lambda m, r: float(next(calls)))  # every pass changes the loss
    assert cd.finished and cd.pass_index == 3


def test_eps_stops_when_the_pass_changes_the_loss_little():
    drift = itertools.count()
    cd = CoordinateDescent(2, reuse=False, eps=0.5, max_passes=10)
    run(cd, lambda m, r: 1.0 + 0.01 * next(drift) if m == (1, 1) else 5.0)
    assert cd.pass_index == 2


def test_random_rule_draws_a_new_order_each_pass_and_is_seeded():
    def orders(seed):
        cd = CoordinateDescent(6, rule="random", reuse=False, eps=-1, max_passes=4, seed=seed)
        run(cd, lambda m, r: float(sum(m)))
        return [h["bits"][0] for h in cd.history("abcdef")]

    a, b = orders(0), orders(0)
    assert a == b
    passes = [a[i:i + 6] for i in range(0, 24, 6)]
    assert all(sorted(p) == list("abcdef") for p in passes)
    assert len({tuple(p) for p in passes}) > 1
    assert orders(1) != a


# A trap for cyclic order: dropping bit 0 first looks better (the spurious bit 2 then carries it),
# but the optimum 101 needs bit 0 and not bit 2.
TRAP = {(1, 1, 1): 1.0, (0, 1, 1): 0.9, (0, 0, 1): 1.5, (0, 1, 0): 0.95, (0, 0, 0): 2.0, (1, 0, 1): 1.2,
        (1, 1, 0): 0.5, (1, 0, 0): 0.3}


def test_cyclic_can_be_trapped_where_gauss_southwell_is_not():
    cyc = CoordinateDescent(3)
    run(cyc, lambda m, r: TRAP[m])
    assert cyc.mask == (0, 1, 1)  # a local optimum: each single flip of 011 is worse
    assert all(TRAP[flip(cyc.mask, j, 1 - cyc.mask[j])] > TRAP[cyc.mask] for j in range(3))
    gs = CoordinateDescent(3, rule="gauss_southwell")
    trained = run(gs, lambda m, r: TRAP[m])
    assert gs.mask == (1, 0, 0)
    first = gs.history("abc")[0]
    assert first["bits"] == ["a", "b", "c"] and len(first["tried"]) == 4  # current + every flip, concurrently
    assert len(set(trained)) == len(trained)


def test_gauss_southwell_stops_when_no_flip_improves_by_eps():
    gs = CoordinateDescent(3, rule="gauss_southwell", eps=0.25)
    run(gs, lambda m, r: TRAP[m])
    assert gs.mask == (1, 1, 0)  # 110 -> 100 improves by 0.2 < eps


def test_repeats_compare_means():
    # Seed 0 says 0 is better for bit 0; seeds 1 and 2 disagree strongly: the mean decides.
    def loss(m, r):
        if m[0] == 0:
            return [0.1, 5.0, 5.0][r]
        return 1.0

    cd = CoordinateDescent(1, repeats=3)
    batch = cd.ask()
    assert len(batch) == 6  # both masks x 3 seeds, all concurrent
    for m, r in batch:
        cd.tell(m, r, loss(m, r))
    assert cd.mask == (1,)


def test_unknown_rule_is_rejected():
    with pytest.raises(ValueError, match="unknown rule"):
        CoordinateDescent(2, rule="greedy")


def _drive_searcher(s: CoordinateDescentSearcher, loss, start: int = 0, stop_after: int | None = None) -> int:
    """Play Tune: ask for trials until the searcher waits, complete them, repeat."""
    n = start
    done = 0
    while True:
        live = []
        while True:
            cfg = s.suggest(f"t{n:05d}")
            if cfg is None or cfg == CoordinateDescentSearcher.FINISHED:
                break
            live.append((f"t{n:05d}", cfg))
            n += 1
        if not live:
            return n if cfg == CoordinateDescentSearcher.FINISHED else -1
        for tid, cfg in live:
            if stop_after is not None and done >= stop_after:
                return n
            mask = tuple(cfg["mask"][k] for k in "pgcd")
            s.on_trial_complete(tid, {"val_loss": loss(mask)})
            done += 1


def test_searcher_proposes_the_pair_concurrently_and_finishes(tmp_path):
    s = CoordinateDescentSearcher(list("pgcd"), metric="val_loss", mode="min", state_file=tmp_path / "s.json")
    first, second = s.suggest("a"), s.suggest("b")
    assert first == {"mask": {"p": 0, "g": 1, "c": 1, "d": 1}, "repeat": 0}
    assert second["mask"] == {"p": 1, "g": 1, "c": 1, "d": 1}
    assert s.suggest("c") is None  # waiting for the pair
    s.on_trial_complete("a", {"val_loss": 0.8})
    s.on_trial_complete("b", {"val_loss": 0.5})
    assert s.suggest("d")["mask"] == {"p": 1, "g": 0, "c": 1, "d": 1}


def test_searcher_error_trial_is_an_infinite_loss():
    s = CoordinateDescentSearcher(["a"], metric="val_loss", mode="min")
    s.suggest("x"), s.suggest("y")
    s.on_trial_complete("x", None, error=True)
    s.on_trial_complete("y", {"val_loss": 3.0})
    assert s.suggest("z") is None or s.algo.finished
    assert s.algo.mask == (1,)


def test_save_and_restore_mid_search(tmp_path):
    loss = lambda m: TOY[m]  # noqa: E731
    full = CoordinateDescentSearcher(list("pgcd"), metric="val_loss", mode="min")
    _drive_searcher(full, loss)

    a = CoordinateDescentSearcher(list("pgcd"), metric="val_loss", mode="min")
    # Three trials finished, one suggested but not finished when the "crash" happens.
    n = _drive_searcher(a, loss, stop_after=3)
    a.save(str(tmp_path / "searcher.json"))
    saved = json.loads((tmp_path / "searcher.json").read_text())  # plain JSON: nothing executable
    assert len(saved["told"]) == 3 and saved["live"]
    b = CoordinateDescentSearcher(["z"], metric="val_loss", mode="min")
    b.restore(str(tmp_path / "searcher.json"))
    assert b.names == list("pgcd")
    # Tune re-runs the unfinished trial under its old id, then the search goes on.
    for tid, (mask, _repeat) in list(b.live.items()):
        b.on_trial_complete(tid, {"val_loss": loss(mask)})
    assert _drive_searcher(b, loss, start=n) >= 0
    assert b.summary()["mask_history"] == full.summary()["mask_history"]
    assert b.algo.trainings == full.algo.trainings


def test_restore_refuses_another_metric(tmp_path):
    a = CoordinateDescentSearcher(list("ab"), metric="val_loss", mode="min")
    a.save(str(tmp_path / "s.json"))
    with pytest.raises(ValueError, match="minimised 'val_loss'"):
        CoordinateDescentSearcher(list("ab"), metric="other", mode="min").restore(str(tmp_path / "s.json"))


def test_replaying_told_losses_rebuilds_every_decision():
    loss = lambda m: TOY[m]  # noqa: E731
    full = CoordinateDescentSearcher(list("pgcd"), metric="val_loss", mode="min")
    _drive_searcher(full, loss)
    for k in (0, 3, len(full.told)):
        again = CoordinateDescentSearcher(list("pgcd"), metric="val_loss", mode="min", told=full.told[:k])
        assert again.told == full.told[:k]
        _drive_searcher(again, loss)
        assert again.summary()["mask_history"] == full.summary()["mask_history"]
        assert again.algo.trainings == full.algo.trainings


def test_a_replay_with_a_trial_missing_asks_for_that_one_alone():
    """A failed trial trains again on resume (it is not replayed): the told losses after it answer the
    search's asks once it is told, so only it trains, and every decision is the one first made."""
    loss = lambda m: TOY[m]  # noqa: E731
    full = CoordinateDescentSearcher(list("pgcd"), metric="val_loss", mode="min")
    _drive_searcher(full, loss)
    gap = 1
    again = CoordinateDescentSearcher(list("pgcd"), metric="val_loss", mode="min",
                                      told=full.told[:gap] + full.told[gap + 1:])
    asked = again.suggest("retry")
    assert asked["mask"] == dict(zip("pgcd", full.told[gap][0])) and again.suggest("more") is None
    again.on_trial_complete("retry", {"val_loss": full.told[gap][2]})
    assert again.suggest("after") == CoordinateDescentSearcher.FINISHED
    assert again.summary()["mask_history"] == full.summary()["mask_history"]


def test_replay_without_reuse_consumes_repeated_trainings_in_order():
    calls = itertools.count()
    full = CoordinateDescent(2, reuse=False, max_passes=3)
    told = []
    while not full.finished:
        for m, r in full.ask():
            x = float(next(calls) % 5)
            told.append((m, r, x))
            full.tell(m, r, x)
    again = CoordinateDescentSearcher(list("ab"), metric="val_loss", mode="min", reuse=False, max_passes=3,
                                      told=told)
    assert again.algo.finished and again.algo.history("ab") == full.history("ab")


def test_a_fixed_order_visits_the_bits_in_that_order():
    cd = CoordinateDescent(4, order=[2, 0, 3, 1])
    run(cd, table)
    assert [h["bits"][0] for h in cd.history("pgcd")[:4]] == ["c", "p", "d", "g"]
    assert cd.mask == (1, 1, 0, 0)
    with pytest.raises(ValueError, match="not a permutation"):
        CoordinateDescent(3, order=[0, 0, 1])
    s = CoordinateDescentSearcher(list("pgcd"), order=list("cpdg"))
    assert s.suggest("a")["mask"] == {"p": 1, "g": 1, "c": 0, "d": 1}
