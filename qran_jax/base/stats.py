"""Interval estimates and tests over seeds (pure NumPy / SciPy, no domain knowledge).

The seed is the independent unit of every experiment here: evaluation poses are shared by all seeds,
so episodes of one seed are not independent draws. Intervals therefore resample seeds (a
percentile bootstrap over the seed axis, as rliable does for aggregate scores), and where the
design is crossed, seeds x shared evaluation poses, seeds *and* poses (``two_way_bootstrap``).
The pieces:

- intervals: Wilson, Clopper-Pearson, the one-way bootstrap of summary.json
  (``bootstrap_ratio_ci``, ``bootstrap_mean_ci``) and the two-way bootstrap of the report's rates,
  step means and paired differences (``rate_stats``, ``steps_stats``, ``diff_stats``, ...), the t
  interval of a mean from summary statistics (``t_interval``);
- the tests, all from ``scipy.stats`` (Fisher's exact, Welch's t from summary statistics,
  Mann-Whitney, Wilcoxon, log-rank);
- episodes to the first goal with censoring at the episode limit (``first_goal``; Kaplan-Meier
  quantiles by ``scipy.stats.ecdf``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

LEVEL = 0.95
N_BOOT = 2000  # bootstrap resamples
BOOT_SEED = 12345  # fixed: the same runs give the same tables


def finite(*xs: Any) -> bool:
    """Whether every ``x`` is a real number (Python or NumPy, not a bool) and finite."""
    return all(isinstance(x, int | float | np.floating | np.integer) and not isinstance(x, bool)
               and math.isfinite(float(x)) for x in xs)


def wilson_interval(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion k / n (95% by default)."""
    if n == 0:
        return (float("nan"), float("nan"))
    p = k / n
    denom = 1 + z**2 / n
    centre = (p + z**2 / (2 * n)) / denom
    half = z * np.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / denom
    return (float(centre - half), float(centre + half))


def bootstrap_ratio_ci(
    num: np.ndarray, den: np.ndarray, level: float = 0.95, n_boot: int = N_BOOT
) -> tuple[float, float, float]:
    """Estimate and percentile-bootstrap CI of sum(num) / sum(den), resampling seeds.

    Args:
      num, den: [S] per-seed numerators and denominators (e.g. successes and episodes, or total
        steps of successful episodes and their count).

    Returns:
      (estimate, low, high); NaNs where the denominator is zero.
    """
    num, den = np.asarray(num, float), np.asarray(den, float)
    if den.sum() == 0:
        return (float("nan"),) * 3
    est = num.sum() / den.sum()
    rng = np.random.default_rng(BOOT_SEED)
    idx = rng.integers(0, num.shape[0], (n_boot, num.shape[0]))
    with np.errstate(invalid="ignore", divide="ignore"):
        boots = num[idx].sum(1) / den[idx].sum(1)
    boots = boots[np.isfinite(boots)]
    alpha = (1 - level) / 2
    lo, hi = np.quantile(boots, [alpha, 1 - alpha])
    return float(est), float(lo), float(hi)


def bootstrap_mean_ci(values: np.ndarray, level: float = 0.95) -> tuple[float, float, float]:
    """Mean over seeds of a per-seed value, with its percentile-bootstrap CI."""
    values = np.asarray(values, float)
    return bootstrap_ratio_ci(values, np.ones_like(values), level)


def clopper_pearson(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Exact (Clopper-Pearson) confidence interval of a binomial proportion k / n.

    Args:
      k: successes.
      n: trials (n >= 1).
      level: confidence level (0.95 for a 95% interval).

    Returns:
      (low, high) bounds of the proportion.
    """
    from scipy.stats import binomtest

    ci = binomtest(int(k), int(n)).proportion_ci(confidence_level=level, method="exact")
    return float(ci.low), float(ci.high)


def percentile_interval(samples: np.ndarray, level: float = LEVEL) -> tuple[float, float]:
    """The central ``level`` interval of bootstrap replicates (NaNs dropped; NaNs if none left)."""
    samples = np.asarray(samples, float)
    samples = samples[np.isfinite(samples)]
    if samples.size == 0:
        return (math.nan, math.nan)
    alpha = (1 - level) / 2
    lo, hi = np.quantile(samples, [alpha, 1 - alpha])
    return float(lo), float(hi)


def _as_2d(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x)
    return x[:, None] if x.ndim == 1 else x.reshape(x.shape[0], -1)


def two_way_bootstrap(pairs: Sequence[tuple[np.ndarray, np.ndarray]], n_boot: int = N_BOOT,
                      seed: int = BOOT_SEED) -> tuple[np.ndarray, np.ndarray]:
    """Ratios sum(num) / sum(den) and their bootstrap replicates, resampling rows and columns.

    Rows are seeds and columns the shared evaluation poses (a crossed design): each replicate
    draws seeds and poses with replacement, independently, and the same draw for every pair, so
    differences between pairs are paired by seed and pose. 1-D arrays are one column.

    Args:
      pairs: (num, den) arrays of one shape [S, P] (or [S]) per estimate.

    Returns:
      (estimates [K], replicates [n_boot, K]); NaN where a denominator is zero.
    """
    nums = [_as_2d(n).astype(float) for n, _ in pairs]
    dens = [_as_2d(d).astype(float) for _, d in pairs]
    n_rows, n_cols = nums[0].shape
    rng = np.random.default_rng(seed)
    w = rng.multinomial(n_rows, np.full(n_rows, 1.0 / n_rows), size=n_boot).astype(float)
    v = rng.multinomial(n_cols, np.full(n_cols, 1.0 / n_cols), size=n_boot).astype(float)
    est, reps = [], []
    with np.errstate(invalid="ignore", divide="ignore"):
        for num, den in zip(nums, dens, strict=True):
            est.append(num.sum() / den.sum() if den.sum() else math.nan)
            reps.append(np.einsum("bp,bp->b", w @ num, v) / np.einsum("bp,bp->b", w @ den, v))
    return np.asarray(est), np.stack(reps, axis=1)


def rate_stats(success: np.ndarray) -> dict[str, Any]:
    """Success rate of [S, P] episodes: k, n, rate, Clopper-Pearson, bootstrap and their union."""
    success = _as_2d(np.asarray(success, bool))
    k, n = int(success.sum()), int(success.size)
    if n == 0:
        return {"k": 0, "n": 0, "rate": math.nan, "cp": [math.nan] * 2, "boot": [math.nan] * 2,
                "ci": [math.nan] * 2}
    est, reps = two_way_bootstrap([(success, np.ones_like(success, float))])
    cp = list(clopper_pearson(k, n))
    boot = list(percentile_interval(reps[:, 0]))
    ci = [min(cp[0], boot[0]), max(cp[1], boot[1])]
    return {"k": k, "n": n, "rate": float(est[0]), "cp": cp, "boot": boot, "ci": ci}


def steps_stats(success: np.ndarray, steps: np.ndarray) -> dict[str, Any]:
    """Steps of the successful episodes of [S, P]: count, mean, std and bootstrap interval."""
    success = _as_2d(np.asarray(success, bool))
    steps = _as_2d(steps)
    ok = steps[success]
    if ok.size == 0:
        return {"n": 0, "mean": math.nan, "std": math.nan, "ci": [math.nan] * 2}
    est, reps = two_way_bootstrap([(np.where(success, steps, 0.0), success.astype(float))])
    return {"n": int(ok.size), "mean": float(est[0]), "std": float(ok.std()),
            "ci": list(percentile_interval(reps[:, 0]))}


def diff_stats(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray]
               ) -> dict[str, float]:
    """Difference of two ratio estimates (num, den) of the same [S, P] design: A - B, paired."""
    est, reps = two_way_bootstrap([a, b])
    lo, hi = percentile_interval(reps[:, 0] - reps[:, 1])
    return {"diff": float(est[0] - est[1]), "ci": [lo, hi]}


def rate_diff(success_a: np.ndarray, success_b: np.ndarray) -> dict[str, float]:
    """Success rate of A minus that of B (same seeds and poses), with its paired interval."""
    sa, sb = _as_2d(success_a), _as_2d(success_b)
    return diff_stats((sa, np.ones_like(sa)), (sb, np.ones_like(sb)))


def steps_diff(success_a, steps_a, success_b, steps_b) -> dict[str, float]:
    """Mean steps of A's successful episodes minus B's, with its paired interval."""
    sa, sb = _as_2d(np.asarray(success_a, bool)), _as_2d(np.asarray(success_b, bool))
    return diff_stats((np.where(sa, _as_2d(steps_a), 0.0), sa.astype(float)),
                      (np.where(sb, _as_2d(steps_b), 0.0), sb.astype(float)))


def mean_stats(values: np.ndarray) -> dict[str, Any]:
    """Mean of per-seed (or per-episode) values with a two-way bootstrap interval."""
    values = np.asarray(values, float)
    if values.size == 0:
        return {"mean": math.nan, "ci": [math.nan] * 2}
    est, reps = two_way_bootstrap([(values, np.ones_like(values))])
    return {"mean": float(est[0]), "ci": list(percentile_interval(reps[:, 0]))}


def quantiles(values: np.ndarray, qs: Sequence[float] = (0.025, 0.5, 0.975)) -> list[float]:
    """Plain quantiles of the values (NaN if none)."""
    values = np.asarray(values, float).ravel()
    values = values[np.isfinite(values)]
    if values.size == 0:
        return [math.nan] * len(qs)
    return [float(q) for q in np.quantile(values, qs)]


def fisher_p(k1: int, n1: int, k2: int, n2: int) -> float:
    """Two-sided Fisher's exact test of k1/n1 against k2/n2 (scipy.stats.fisher_exact)."""
    from scipy.stats import fisher_exact

    if min(n1, n2) <= 0:
        return math.nan
    return float(fisher_exact([[k1, n1 - k1], [k2, n2 - k2]]).pvalue)


def welch_p(mean_a: float, sd_a: float, n_a: int, mean_b: float, sd_b: float, n_b: int
            ) -> float:
    """Welch's t test of one mean against another (our step mean against the paper's), from
    summary statistics: each sample's mean, std and count; NaN with fewer than 2 in either."""
    from scipy.stats import ttest_ind_from_stats

    if n_a < 2 or not finite(mean_a, sd_a) or n_b < 2:
        return math.nan
    return float(ttest_ind_from_stats(mean_a, sd_a, n_a, mean_b, sd_b, n_b,
                                      equal_var=False).pvalue)


def mannwhitney_p(a: np.ndarray, b: np.ndarray) -> float:
    """Two-sided Mann-Whitney U test (scipy.stats.mannwhitneyu); NaN with an empty sample."""
    from scipy.stats import mannwhitneyu

    a, b = np.asarray(a, float).ravel(), np.asarray(b, float).ravel()
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    if a.size == 0 or b.size == 0:
        return math.nan
    return float(mannwhitneyu(a, b, alternative="two-sided").pvalue)


def wilcoxon_p(diff: np.ndarray) -> float:
    """Wilcoxon signed-rank test of paired differences against 0; NaN if all are 0."""
    from scipy.stats import wilcoxon

    diff = np.asarray(diff, float).ravel()
    if diff.size == 0 or not np.any(diff != 0):
        return math.nan
    nonzero = diff[diff != 0]
    # exact for small samples without ties or zeros; else the normal approximation (scipy's
    # "auto" would fall back to a slow permutation test there)
    exact = nonzero.size == diff.size and nonzero.size <= 50 and np.unique(
        np.abs(nonzero)).size == nonzero.size
    return float(wilcoxon(diff, method="exact" if exact else "asymptotic").pvalue)


def t_interval(mean: float, sd: float, n: int, level: float = LEVEL) -> tuple[float, float]:
    """The t interval of a mean over n values of spread ``sd`` (e.g. the paper's mean steps over
    its successful trials), from summary statistics."""
    from scipy.stats import t

    half = t.ppf(0.5 + level / 2, n - 1) * sd / math.sqrt(n)
    return mean - half, mean + half


def per_seed_mean_steps(success: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """[S] mean steps of each seed's successful episodes (NaN for a seed without any)."""
    success, steps = _as_2d(np.asarray(success, bool)), _as_2d(steps)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(success, steps, 0.0).sum(1) / success.sum(1)


def first_goal(success: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Episodes to the first goal of [S, E] training outcomes.

    Returns:
      (times [S], reached [S]): the 1-based episode of the first goal where ``reached``, else
      E (right-censored: the goal was not reached in the E episodes).
    """
    success = np.asarray(success, bool)
    reached = success.any(1)
    times = np.where(reached, success.argmax(1) + 1, success.shape[1]).astype(float)
    return times, reached


def _censored(times: np.ndarray, reached: np.ndarray):
    from scipy.stats import CensoredData

    times, reached = np.asarray(times, float), np.asarray(reached, bool)
    return CensoredData(uncensored=times[reached], right=times[~reached])


def km_quantile(times: np.ndarray, reached: np.ndarray, q: float) -> float | None:
    """The q quantile of the time to the first goal (Kaplan-Meier, ``scipy.stats.ecdf``).

    Returns:
      The smallest observed time whose estimated CDF reaches q, or None where the estimate
      stays below q up to the censoring (the quantile lies beyond the episode limit).
    """
    from scipy.stats import ecdf

    if not np.asarray(reached).any():
        return None
    cdf = ecdf(_censored(times, reached)).cdf
    hit = np.nonzero(cdf.probabilities >= q - 1e-12)[0]
    return float(cdf.quantiles[hit[0]]) if hit.size else None


def logrank_p(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray]) -> float:
    """Log-rank test of two (times, reached) samples (scipy.stats.logrank); NaN if undefined."""
    from scipy.stats import logrank

    if not (np.asarray(a[1]).any() or np.asarray(b[1]).any()):
        return math.nan
    with np.errstate(invalid="ignore", divide="ignore"):
        p = float(logrank(_censored(*a), _censored(*b)).pvalue)
    return p if math.isfinite(p) else math.nan
