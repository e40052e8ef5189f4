"""base/stats.py against scipy or hand-computed values: the two-way bootstrap over seeds and shared
poses, rates, steps and their paired differences, the tests, Kaplan-Meier with censoring."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.stats

from qran_jax.base import stats
from qran_jax.study import calibration


def test_rate_stats_clopper_pearson_and_bootstrap():
    success = np.zeros((10, 4), bool)
    success[:8] = True  # 32 / 40
    r = stats.rate_stats(success)
    assert (r["k"], r["n"], r["rate"]) == (32, 40, 0.8)
    ci = scipy.stats.binomtest(32, 40).proportion_ci(0.95, method="exact")
    np.testing.assert_allclose(r["cp"], [ci.low, ci.high])
    assert r["ci"][0] <= min(r["cp"][0], r["boot"][0]) and r["ci"][1] >= max(r["cp"][1],
                                                                           r["boot"][1])
    assert stats.rate_stats(success) == r  # fixed bootstrap seed: the same table twice


def test_two_way_bootstrap_counts_pose_variation():
    """Success that depends on the pose only: resampling seeds alone sees no spread."""
    success = np.tile(np.array([True, True, False, True, False, True]), (20, 1))
    est, reps = stats.two_way_bootstrap([(success, np.ones_like(success, float))])
    assert est[0] == pytest.approx(4 / 6)
    lo, hi = np.quantile(reps[:, 0], [0.025, 0.975])
    seed_only = stats.bootstrap_ratio_ci(success.sum(1), np.full(20, 6))
    assert seed_only[1] == seed_only[2] == pytest.approx(4 / 6)
    assert hi - lo > 0.2
    const = np.full((5, 3), 7.0)
    m = stats.mean_stats(const)
    assert m["mean"] == 7.0 and m["ci"] == [7.0, 7.0]


def test_steps_and_differences_hand_computed():
    success = np.array([[True, False], [True, True]])
    steps = np.array([[400, 999], [410, 420]])
    s = stats.steps_stats(success, steps)
    assert s["n"] == 3 and s["mean"] == pytest.approx(410.0)
    assert s["std"] == pytest.approx(np.std([400, 410, 420]))
    d = stats.steps_diff(success, steps, success, steps + 50)
    assert d["diff"] == pytest.approx(-50.0) and d["ci"] == [pytest.approx(-50.0)] * 2
    r = stats.rate_diff(np.ones((4, 3), bool), np.zeros((4, 3), bool))
    assert r["diff"] == 1.0 and r["ci"] == [1.0, 1.0]
    np.testing.assert_allclose(stats.per_seed_mean_steps(success, steps), [400.0, 415.0])


def test_tests_match_scipy_and_hand_values():
    assert stats.fisher_p(10, 10, 8, 10) == pytest.approx(0.4736842, rel=1e-6)  # 9/19
    assert stats.fisher_p(3, 7, 8, 10) == pytest.approx(
        scipy.stats.fisher_exact([[3, 4], [8, 2]]).pvalue)
    assert stats.mannwhitney_p([1, 2, 3], [4, 5, 6]) == pytest.approx(0.1)  # 2 / C(6, 3)
    assert math.isnan(stats.mannwhitney_p([], [1.0]))
    # Welch's t from summary statistics, by hand
    paper = calibration.PAPER_LINEAR[2.0]  # the paper's linear controller, 2 m: 8/10, 458 +- 14
    m, sd, n = 495.0, 9.0, 500
    se = math.sqrt(sd**2 / n + paper.steps_sd**2 / paper.successes)
    t = (m - paper.steps_mean) / se
    df = se**4 / ((sd**2 / n) ** 2 / (n - 1) + (paper.steps_sd**2 / 8) ** 2 / 7)
    assert stats.welch_p(m, sd, n, paper.steps_mean, paper.steps_sd,
                         paper.successes) == pytest.approx(2 * scipy.stats.t.sf(abs(t), df))
    lo, hi = stats.t_interval(paper.steps_mean, paper.steps_sd, paper.successes)
    assert paper.steps_ci95() == (lo, hi)
    half = scipy.stats.t.ppf(0.975, 7) * 14 / math.sqrt(8)
    assert (lo, hi) == (pytest.approx(458 - half), pytest.approx(458 + half))
    assert half == pytest.approx(11.70, abs=0.01)
    assert math.isnan(stats.wilcoxon_p(np.zeros(5)))


def test_first_goal_kaplan_meier_hand_computed():
    success = np.zeros((7, 10), bool)
    for s, e in enumerate([3, 5, 5, 7]):
        success[s, e - 1] = True
    times, reached = stats.first_goal(success)
    np.testing.assert_array_equal(times, [3, 5, 5, 7, 10, 10, 10])
    np.testing.assert_array_equal(reached, [1, 1, 1, 1, 0, 0, 0])
    # F(3) = 1/7, F(5) = 3/7, F(7) = 4/7, then censored at 10
    assert stats.km_quantile(times, reached, 0.1) == 3
    assert stats.km_quantile(times, reached, 0.4) == 5
    assert stats.km_quantile(times, reached, 0.5) == 7
    assert stats.km_quantile(times, reached, 0.6) is None
    assert stats.km_quantile(times, np.zeros(7, bool), 0.5) is None
    p = stats.logrank_p((times, reached), (np.ones(7), np.ones(7, bool)))
    assert 0 < p < 0.05


@pytest.mark.parametrize("k, n, want", [(8, 10, (0.4439, 0.9748)), (7, 10, (0.3475, 0.9333))])
def test_clopper_pearson_known_values(k, n, want):
    lo, hi = stats.clopper_pearson(k, n)
    assert (round(lo, 4), round(hi, 4)) == want
