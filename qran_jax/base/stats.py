"""Interval estimates over seeds.

The seed is the independent unit of every experiment here: evaluation poses are shared by all seeds,
so episodes of one seed are not independent draws. Intervals therefore resample seeds (a
percentile bootstrap over the seed axis, as rliable does for aggregate scores).
"""

from __future__ import annotations

import numpy as np

N_BOOT = 2000
_BOOT_SEED = 12345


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
    rng = np.random.default_rng(_BOOT_SEED)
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
