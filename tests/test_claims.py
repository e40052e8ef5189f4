"""The claims of Section V analysed on synthetic run directories with known answers (no engine,
seconds): each claim's verdict and rows (study/claim_analyses.py)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.stats
from fake_runs import claim_runs, make_run

from qran_jax.base import stats
from qran_jax.run import results
from qran_jax.study import claim_analyses, claims
from qran_jax.study.verdicts import FAILS, HOLDS, INCONCLUSIVE


@pytest.fixture(scope="module")
def fixture_runs(tmp_path_factory):
    return claim_runs(tmp_path_factory.mktemp("runs"))


def _runs(fixture_runs):
    return {k: results.load_run(v) for k, v in fixture_runs.items()}


def test_claim_verdicts_on_synthetic_runs_with_known_answers(fixture_runs, tmp_path):
    runs = _runs(fixture_runs)
    online = claim_analyses.analyze("online-2m", runs, "kinematic")
    assert online.verdict == HOLDS  # Q-RAN 1.0 at 405 against linear 0.8 at 458: the paper
    (rate_row, steps_row) = [r for r in online.rows if r.primary]
    assert rate_row.verdict == HOLDS and steps_row.verdict == HOLDS
    assert "Fisher" in rate_row.test and "Mann-Whitney" in steps_row.test
    layered = claim_analyses.analyze("layered-4m", runs, "kinematic")
    assert layered.verdict == HOLDS
    # the reverse: Q-RAN worse than linear
    worse = results.load_run(make_run(tmp_path / "worse", "worse",
                                     rates=[{"linear": 1.0, "qran": 0.1}],
                                     steps=[{"linear": 495.0, "qran": 500.0}]))
    bad = claim_analyses.analyze("online-2m", {"online-2m": worse})
    assert bad.verdict == FAILS
    assert any(r.what == "Q-RAN: success rate" and r.verdict == FAILS for r in bad.rows)
    # no bootstrapping: few seeds reach the goal in 23 episodes, the paper's 30 lies beyond
    nob = claim_analyses.analyze("no-bootstrap", runs, "kinematic")
    first, versus = [r for r in nob.rows if r.primary]
    assert first.verdict in (INCONCLUSIVE, FAILS) and "Kaplan-Meier" in first.ours
    assert versus.verdict == HOLDS and "log-rank" in versus.test
    assert claim_analyses.analyze("no-bootstrap", {"no-bootstrap": runs["no-bootstrap"]}).rows[
        1].verdict == INCONCLUSIVE  # without the online run
    acts = claim_analyses.analyze("action-set", runs, "kinematic")
    assert any("cannot happen with A = {-8, 8}" in n for n in acts.notes)
    basis = claim_analyses.analyze("basis", runs, "kinematic")
    speed = basis.rows[0]
    assert speed.primary and speed.verdict == HOLDS and "+50.0%" in speed.ours


def test_p_to_the_tenth_in_the_match_row():
    r = stats.rate_stats(np.r_[np.ones(90, bool), np.zeros(10, bool)][:, None])
    row = claim_analyses._match_rate_row("Q-RAN", r, claims.PAPER_QRAN_2M)
    assert f"p^10 = {0.9 ** 10:.3g}" in row.test and "Fisher" in row.test
    assert row.verdict == HOLDS  # CP of 90/100 is [0.824, 0.951], inside 10/10's [0.692, 1]
    low = stats.rate_stats(np.r_[np.ones(10, bool), np.zeros(90, bool)][:, None])
    assert claim_analyses._match_rate_row("Q-RAN", low, claims.PAPER_QRAN_2M).verdict == FAILS


def test_the_steps_match_row_tests_against_the_papers_summary_statistics():
    success = np.ones((20, 4), bool)
    steps = np.random.default_rng(0).normal(404.0, 12.0, (20, 4))
    s = stats.steps_stats(success, steps)
    paper = claims.PAPER_QRAN_2M
    row = claim_analyses._match_steps_row("Q-RAN: steps to the goal", s, paper)
    p = scipy.stats.ttest_ind_from_stats(s["mean"], s["std"], s["n"], 405.0, 12.0, 10,
                                         equal_var=False).pvalue
    assert row.test == f"Welch t p = {p:.3g}"
    lo, hi = paper.steps_ci95()
    half = scipy.stats.t.ppf(0.975, 9) * 12 / np.sqrt(10)
    assert (lo, hi) == (pytest.approx(405 - half), pytest.approx(405 + half))
    assert f"[{lo:.1f}, {hi:.1f}]" in row.paper
    assert lo <= s["ci"][0] and s["ci"][1] <= hi  # ours inside the paper's t interval
    assert row.verdict == HOLDS
