"""The comparison searchers' decision from recorded trials, and Ray's error reports as one line."""

from __future__ import annotations

from mil_tune.pipeline.records import best_by_mean, error_line


def t(mask, loss):
    return {"mask": mask, "val_loss": loss}


def test_best_by_mean_history_ends_at_the_final_mask_when_a_mask_repeats():
    # 10 looks best, then its second repeat drags its mean above 01: the history must follow.
    trials = [t("10", 0.1), t("01", 0.3), t("10", 0.9), t("11", 0.4)]
    final, loss, history = best_by_mean(trials)
    assert [h["kept"] for h in history] == ["10", "10", "01", "01"]
    assert final == history[-1]["kept"] == "01" and loss == 0.3


def test_best_by_mean_counts_a_failed_repeat_as_infinite_and_keeps_the_first_of_ties():
    final, loss, history = best_by_mean([t("10", 0.2), t("01", 0.2), t("10", None)])
    assert final == "01" and loss == 0.2
    assert history[1]["kept"] == "10"  # a tie keeps the mask tried first
    assert best_by_mean([t("10", None)])[1] is None


def test_error_line_is_the_exception_not_rays_banner():
    text = ("Failure # 1 (occurred at 2026-12-15_00-00-00)\n\x1b[36mray::ImplicitFunc.train()\x1b[39m "
            "(pid=1, ip=10.0.0.1)\n  File \"x.py\", line 3, in f\n    raise ValueError('bad shape (3, 4)')\n"
            "ValueError: bad shape (3, 4)\n")
    assert error_line(text) == "ValueError: bad shape (3, 4)"
    assert error_line(None) is None
