"""The statistics against scipy's own tests and textbook values."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats as sps

from mil_tune.stats import (
    NoisePool,
    holm,
    mean_interval,
    paired_difference,
    pooled_difference,
    spearman_difference,
    spearman_interval,
    wilson_interval,
)


def test_paired_difference_is_scipys_paired_t_test():
    rng = np.random.default_rng(0)
    a, b = rng.normal(0.5, 0.1, 6), rng.normal(0.45, 0.1, 6)
    d = paired_difference(list(a), list(b), confidence=0.95)
    assert d.p == pytest.approx(sps.ttest_rel(a, b).pvalue)
    ci = sps.ttest_rel(a, b).confidence_interval(0.95)
    assert (d.low, d.high) == pytest.approx((ci.low, ci.high))
    assert d.separated == (d.p < 0.05)


def test_a_failed_side_is_worse_outright_and_one_seed_is_untestable():
    assert paired_difference([math.inf, 1.0], [0.2, 0.3]).low == math.inf
    assert paired_difference([0.1], [0.2]).separated is False


def test_no_spread_falls_back_to_the_exact_sign_test():
    three = paired_difference([1.0, 1.0, 1.0], [0.4, 0.4, 0.4], 0.95)  # +0.6 on every seed
    assert three.p == pytest.approx(sps.binomtest(3, 3).pvalue) and not three.separated
    assert (three.low, three.high) == (-math.inf, math.inf)
    six = paired_difference([1.0] * 6, [0.4] * 6, 0.95)
    assert six.p == pytest.approx(sps.binomtest(6, 6).pvalue) and six.separated and six.low == six.high
    level = paired_difference([0.5, 0.5], [0.5, 0.5])
    assert level.p == 1.0 and not level.separated


def test_pooled_difference_on_one_comparison_is_the_paired_t_test_of_the_logs():
    rng = np.random.default_rng(1)
    a, b = rng.uniform(0.4, 0.6, 5), rng.uniform(0.3, 0.5, 5)
    d = pooled_difference(list(a), list(b), NoisePool().add(list(a), list(b)), confidence=0.9)
    ref = sps.ttest_rel(np.log(a), np.log(b))
    assert d.scale == "log" and d.p == pytest.approx(ref.pvalue)
    assert (d.low, d.high) == pytest.approx(tuple(ref.confidence_interval(0.9)))


def test_pooled_noise_decides_one_seed_and_its_degrees_of_freedom_add_up():
    pool = NoisePool().add([0.30, 0.33, 0.29], [0.20, 0.21, 0.20]).add([0.5, 0.52], [0.4, 0.43])
    assert pool.df == 3 and NoisePool().add([0.3], [0.2]) == NoisePool()  # one seed: no deviations
    far, near = pooled_difference([0.40], [0.20], pool, 0.9), pooled_difference([0.205], [0.20], pool, 0.9)
    assert far.separated and far.mean == pytest.approx(math.log(2)) and far.n == 1
    assert not near.separated
    assert not pooled_difference([0.40], [0.20], NoisePool(), 0.9).separated  # nothing pooled: untestable
    plain = pooled_difference([0.1, -0.2], [0.3, 0.1], pool, 0.9)  # a loss <= 0 cannot be logged: the plain test
    assert plain.scale == "loss" and plain == paired_difference([0.1, -0.2], [0.3, 0.1], 0.9)


def test_mean_interval_uses_the_sample_std():
    m = mean_interval([0.2, 0.4, 0.6])
    assert m.std == pytest.approx(0.2) and m.mean == pytest.approx(0.4)
    assert m.high - m.mean == pytest.approx(sps.t.ppf(0.975, 2) * 0.2 / math.sqrt(3))


def test_wilson_interval_textbook_values():
    lo, hi = wilson_interval(0, 50)
    assert lo == 0.0 and hi == pytest.approx(0.0714, abs=1e-3)
    lo, hi = wilson_interval(25, 50)
    assert (lo, hi) == pytest.approx((0.3664, 0.6336), abs=1e-3)


def test_holm_adjusts_step_down_and_keeps_the_order():
    assert holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    assert holm([0.5]) == [0.5]


def test_spearman_interval_is_fisher_z_with_the_rank_variance():
    x = np.arange(10.0)
    y = x + np.array([0, 3, -2, 4, 1, -3, 2, 0, 5, -1.0])
    r = spearman_interval(x, y)
    assert r.rho == pytest.approx(sps.spearmanr(x, y).statistic) and r.p == pytest.approx(sps.spearmanr(x, y).pvalue)
    half = 1.959964 * math.sqrt(1.06 / 7)
    assert (r.low, r.high) == pytest.approx((math.tanh(math.atanh(r.rho) - half), math.tanh(math.atanh(r.rho) + half)))
    assert r.low < r.rho < r.high
    assert spearman_interval(x, -x).to_dict()["ci"] == [-1.0, -1.0]  # a perfect order: no spread to estimate
    assert spearman_interval(x, np.ones(10)).to_dict() == {"n": 10, "rho": None, "ci": [None, None], "p": None}
    few = spearman_interval(x[:3], y[:3] + np.array([0, 0, -5.0])).to_dict()
    assert few["rho"] == pytest.approx(-0.5) and few["ci"] == [None, None]  # too few pairs for an interval


def test_spearman_difference_bootstraps_the_masks_together():
    rng = np.random.default_rng(0)
    test = rng.normal(size=31)
    close, loose = -test + 0.1 * rng.normal(size=31), -test + 2.0 * rng.normal(size=31)
    d = spearman_difference(close, loose, test)
    diff, low, high = d.diff, d.low, d.high
    assert diff == pytest.approx(sps.spearmanr(close, test).statistic - sps.spearmanr(loose, test).statistic)
    assert low <= diff <= high < 0  # the close loss ranks the masks reliably better (more negative)
    assert spearman_difference(close, loose, test) == d  # seeded
    assert spearman_difference(close, close, test).to_dict() == {"diff": 0.0, "ci": [0.0, 0.0]}
