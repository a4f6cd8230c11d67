"""The search's closing lines (`mil_tune.pipeline.search.decisions_line`, `loss_line`)."""

from __future__ import annotations

import pytest

from mil_tune.pipeline.search import decisions_line, loss_line
from searchers.registry import TIE_RULES, TIES


def _summary(decision: dict, decided: int = 2, tie: int = 1) -> dict:
    return {"evidence": {"steps": decided + tie, "decided": decided, "tie": tie}, "decision": decision}


@pytest.mark.parametrize("rule", TIES)
def test_the_line_names_the_tie_rule_the_search_ran(rule):
    settings = {"decision": "sequential", "min_repeats": 2, "max_repeats": 4, "confidence": 0.8, "tie": rule}
    line = decisions_line(_summary(settings))
    assert line == f"decisions: 2 of 3 significant at 80% confidence (1 not separated); ties keep {TIE_RULES[rule]}"
    others = [TIE_RULES[r] for r in TIES if r != rule]
    assert not any(o in line for o in others)


def test_no_tie_no_tie_clause_and_one_draw_says_untested():
    settings = {"decision": "sequential", "min_repeats": 2, "max_repeats": 4, "confidence": 0.9, "tie": "lowest"}
    assert decisions_line(_summary(settings, decided=3, tie=0)) == \
        "decisions: 3 of 3 significant at 90% confidence (0 not separated)"
    assert decisions_line(_summary({"decision": "mean", "repeats": 1})) == \
        "decisions: 3 steps, one training seed per mask (untested, as in Algorithm 1)"
    assert decisions_line(_summary({"decision": "mean", "repeats": 1}, decided=1, tie=0)) == \
        "decisions: 1 step, one training seed per mask (untested, as in Algorithm 1)"  # was "1 steps"


def test_the_loss_line_says_how_many_seeds_its_mean_covers():
    """The last step may compare the kept mask on 2 of the 3 seeds it was trained on (the test scores all 3):
    the line said only "validation loss 5.86e-05", as if that were the mean over every policy."""
    s = {"val_loss": 5.86e-05, "trials": 22, "trainings": 4, "from_store": 18, "wall_s": 18.3,
         "mask_history": [{"kept": "1101", "seeds": 3}, {"kept": "1100", "seeds": 2}]}
    assert loss_line(s) == ("validation loss 5.86e-05 (mean of its last step's 2 seeds); 22 trials, 4 trainings "
                            "(18 from the training store), 18.3 s")
    pooled = {**s, "from_store": 0, "mask_history": [{"kept": "1100", "seeds": 2}, {"kept": "1100", "seeds": 1}]}
    assert loss_line(pooled) == "validation loss 5.86e-05 (its last step's 1 seed); 22 trials, 4 trainings, 18.3 s"
    one_draw = {**s, "from_store": 0, "mask_history": [{"kept": "1100", "loss": 5.86e-05}]}
    assert loss_line(one_draw) == "validation loss 5.86e-05; 22 trials, 4 trainings, 18.3 s"
