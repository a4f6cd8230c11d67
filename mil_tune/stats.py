"""The statistics a decision or a table rests on: paired differences over shared seeds, means with their
confidence intervals, Wilson intervals for success rates, Holm's correction for several tests, and rank
correlations (how well a validation loss orders masks as the test does) with their intervals.

Every method and every mask runs on the same seeds (training seed r, test episodes of seed s), so
comparisons are paired: the paired t-test on per-seed differences. (Wilcoxon's signed-rank test cannot
reach p < 0.0625 on five pairs, so it could never call a five-seed difference significant at 0.05.) Where
every seed gives the same difference the t statistic is undefined (its limit, p = 0, would call three
seeds certain), and the exact sign test stands in: p = 2 * 0.5**n.

A search makes many such comparisons on the same task, and a training seed's noise is much alike from one
to the next on the log scale (it is multiplicative: a loss twice as large wobbles twice as much).
`pooled_difference` tests log a - log b against the variance pooled over earlier comparisons (`NoisePool`),
so a comparison can be decided on fewer seeds of its own, even one, where the pooled noise allows it.

    >>> d = paired_difference([0.31, 0.28, 0.30], [0.20, 0.22, 0.19], confidence=0.9)
    >>> d.separated, round(d.mean, 3)
    (True, 0.093)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from scipy import stats as sps


@dataclass(frozen=True)
class PairedDifference:
    """mean(a - b) over n shared seeds, its two-sided confidence interval and the paired t-test's p."""

    n: int
    mean: float
    low: float
    high: float
    p: float
    scale: str = "loss"  # "log": the difference of log losses (`pooled_difference`)
    tested_by: str = "t"  # "sign": every seed gave the same difference, so the t statistic is undefined

    @property
    def separated(self) -> bool:
        """The interval excludes 0: a and b differ at the chosen confidence."""
        return self.low > 0 or self.high < 0

    def to_dict(self) -> dict[str, Any]:
        return {"seeds": self.n, "diff": _finite(self.mean), "ci": [_finite(self.low), _finite(self.high)],
                "p": _finite(self.p), "scale": self.scale, "tested_by": self.tested_by}


def paired_difference(a: Sequence[float], b: Sequence[float], confidence: float = 0.95) -> PairedDifference:
    """a and b measured on the same seeds, in the same order. A non-finite value (a failed training)
    makes its side the worse one outright: infinitely far, p = 0."""
    x, y = _paired(a, b)
    bad_x, bad_y = ~np.isfinite(x), ~np.isfinite(y)
    if bad_x.any() or bad_y.any():
        if bad_x.any() and bad_y.any():
            return PairedDifference(len(x), math.nan, -math.inf, math.inf, 1.0)
        sign = math.inf if bad_x.any() else -math.inf
        return PairedDifference(len(x), sign, sign, sign, 0.0)
    d = x - y
    n, mean = len(d), float(d.mean())
    if n < 2:
        return PairedDifference(n, mean, -math.inf, math.inf, 1.0)
    return _t_difference(n, mean, float(d.std(ddof=1)) / math.sqrt(n), n - 1, confidence, "loss")


@dataclass(frozen=True)
class NoisePool:
    """Squared deviations of paired log-loss differences from their means, summed over comparisons, and
    their degrees of freedom (n - 1 per comparison): the pooled variance is `ss / df`."""

    ss: float = 0.0
    df: int = 0

    def add(self, a: Sequence[float], b: Sequence[float]) -> NoisePool:
        """This pool and the comparison of a with b (shared seeds); one that cannot be logged adds nothing."""
        d = _log_ratio(a, b)
        if d is None or len(d) < 2:
            return self
        return NoisePool(self.ss + float(((d - d.mean()) ** 2).sum()), self.df + len(d) - 1)


def pooled_difference(a: Sequence[float], b: Sequence[float], pool: NoisePool,
                      confidence: float = 0.95) -> PairedDifference:
    """mean(log a - log b) over shared seeds, with a t-interval from the pooled variance of `pool`, which
    holds this comparison's own deviations where the caller counts them (`pool.add(a, b)`). Losses that
    cannot be logged (<= 0) are compared by `paired_difference`; a non-finite one loses outright, as there.

    >>> pool = NoisePool().add([0.30, 0.33, 0.29], [0.20, 0.21, 0.20])
    >>> pooled_difference([0.31], [0.20], pool, 0.9).separated
    True
    """
    d = _log_ratio(a, b)
    if d is None:
        return paired_difference(a, b, confidence)
    n, mean = len(d), float(d.mean())
    if pool.df == 0:
        return PairedDifference(n, mean, -math.inf, math.inf, 1.0, "log")
    return _t_difference(n, mean, math.sqrt(pool.ss / pool.df / n), pool.df, confidence, "log")


def _t_difference(n: int, mean: float, se: float, df: int, confidence: float, scale: str) -> PairedDifference:
    """The t-interval and two-sided p of a mean difference with standard error `se` on `df` degrees."""
    if se == 0.0:
        return _no_spread(n, mean, confidence, scale)
    half = float(sps.t.ppf(0.5 + confidence / 2, df)) * se
    p = float(2 * sps.t.sf(abs(mean) / se, df))
    return PairedDifference(n, mean, mean - half, mean + half, p, scale)


def _no_spread(n: int, mean: float, confidence: float, scale: str) -> PairedDifference:
    """Every seed gave the same difference (success rates of 100 % and 40 % on each of three seeds), so the
    t statistic is undefined. The exact two-sided sign test needs no spread: p = 2 * 0.5**n, 0.25 at three
    seeds, never 0. The interval is that one value where the sign test rejects, and unbounded where not."""
    if mean == 0.0:
        return PairedDifference(n, 0.0, 0.0, 0.0, 1.0, scale)
    p = min(1.0, 2 * 0.5 ** n)
    if p < 1 - confidence:
        return PairedDifference(n, mean, mean, mean, p, scale, "sign")
    return PairedDifference(n, mean, -math.inf, math.inf, p, scale, "sign")


def _paired(a: Sequence[float], b: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """a and b as float arrays, refused unless they have the same, non-zero length."""
    if len(a) != len(b) or not a:
        raise ValueError(f"paired samples need the same, non-zero length (got {len(a)} and {len(b)})")
    return np.asarray(a, dtype=float), np.asarray(b, dtype=float)


def _log_ratio(a: Sequence[float], b: Sequence[float]) -> np.ndarray | None:
    """log a - log b per seed, or None where a value is <= 0 or not finite (the plain test handles those)."""
    x, y = _paired(a, b)
    if not (np.isfinite(x).all() and np.isfinite(y).all() and (x > 0).all() and (y > 0).all()):
        return None
    return np.log(x) - np.log(y)


@dataclass(frozen=True)
class MeanInterval:
    """A mean over seeds with its sample std (ddof = 1) and a t confidence interval."""

    n: int
    mean: float
    std: float
    low: float
    high: float


def mean_interval(values: Sequence[float], confidence: float = 0.95) -> MeanInterval:
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        raise ValueError("a mean over no values")
    mean = float(v.mean())
    if v.size < 2:
        return MeanInterval(1, mean, math.nan, math.nan, math.nan)
    std = float(v.std(ddof=1))
    half = float(sps.t.ppf(0.5 + confidence / 2, v.size - 1)) * std / math.sqrt(v.size)
    return MeanInterval(int(v.size), mean, std, mean - half, mean + half)


def wilson_interval(successes: int, trials: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson's score interval of a success rate (sensible at 0 % and 100 %, unlike the normal one)."""
    if trials <= 0:
        raise ValueError("a success rate over no episodes")
    z = float(sps.norm.ppf(0.5 + confidence / 2))
    p = successes / trials
    centre = (p + z * z / (2 * trials)) / (1 + z * z / trials)
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / (1 + z * z / trials)
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == trials else min(1.0, centre + half)
    return low, high


def holm(pvalues: Sequence[float]) -> list[float]:
    """Holm-Bonferroni adjusted p-values (step-down, monotone), in the input's order."""
    m = len(pvalues)
    order = sorted(range(m), key=lambda i: pvalues[i])
    adjusted = [1.0] * m
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * pvalues[i]))
        adjusted[i] = running
    return adjusted


@dataclass(frozen=True)
class RankCorrelation:
    """Spearman's rho over n pairs, its confidence interval (Fisher's z with the Fieller-Hartley-Pearson
    variance 1.06 / (n - 3)) and the p of rho = 0."""

    n: int
    rho: float
    low: float
    high: float
    p: float

    def to_dict(self) -> dict[str, Any]:
        return {"n": self.n, "rho": _finite(self.rho), "ci": [_finite(self.low), _finite(self.high)],
                "p": _finite(self.p)}


def spearman_interval(x: ArrayLike, y: ArrayLike, confidence: float = 0.95) -> RankCorrelation:
    """rho(x, y) with its interval; nan where undefined (rho: a constant side or one pair; the interval:
    fewer than 4 pairs)."""
    a, b = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    n = int(a.size)
    if n < 2 or np.ptp(a) == 0 or np.ptp(b) == 0:
        return RankCorrelation(n, math.nan, math.nan, math.nan, math.nan)
    r = sps.spearmanr(a, b)
    rho, p = float(r.statistic), float(r.pvalue)
    if math.isclose(abs(rho), 1.0):  # a perfect order: no spread to estimate
        return RankCorrelation(n, float(np.sign(rho)), float(np.sign(rho)), float(np.sign(rho)), p)
    if n < 4:
        return RankCorrelation(n, rho, math.nan, math.nan, p)
    half = float(sps.norm.ppf(0.5 + confidence / 2)) * math.sqrt(1.06 / (n - 3))
    z = math.atanh(rho)
    return RankCorrelation(n, rho, math.tanh(z - half), math.tanh(z + half), p)


@dataclass(frozen=True)
class RankDifference:
    """rho(x1, y) - rho(x2, y) and its percentile bootstrap interval (`spearman_difference`)."""

    diff: float
    low: float
    high: float

    def to_dict(self) -> dict[str, Any]:
        return {"diff": _finite(self.diff), "ci": [_finite(self.low), _finite(self.high)]}


def spearman_difference(x1: ArrayLike, x2: ArrayLike, y: ArrayLike, confidence: float = 0.95,
                        resamples: int = 2000, seed: int = 0) -> RankDifference:
    """rho(x1, y) - rho(x2, y) and its percentile bootstrap interval over the pairs, resampled together (the
    two correlations share y, so they are not independent). Seeded: the same inputs give the same interval."""
    a, b, t = (np.asarray(v, dtype=float) for v in (x1, x2, y))
    point = _rho(a, t) - _rho(b, t)
    rng = np.random.default_rng(seed)
    draws = []
    for _ in range(resamples):
        i = rng.integers(0, t.size, t.size)
        d = _rho(a[i], t[i]) - _rho(b[i], t[i])
        if math.isfinite(d):
            draws.append(d)
    if not draws or not math.isfinite(point):
        return RankDifference(point, math.nan, math.nan)
    tail = 100 * (1 - confidence) / 2
    low, high = np.percentile(draws, [tail, 100 - tail])
    return RankDifference(point, float(low), float(high))


def _rho(a: np.ndarray, b: np.ndarray) -> float:
    if np.ptp(a) == 0 or np.ptp(b) == 0:
        return math.nan
    return float(sps.spearmanr(a, b).statistic)


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


__all__ = ["MeanInterval", "NoisePool", "PairedDifference", "RankCorrelation", "RankDifference", "holm",
           "mean_interval", "paired_difference", "pooled_difference", "spearman_difference", "spearman_interval",
           "wilson_interval"]
