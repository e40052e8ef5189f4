"""The verdict rule: a claim of Section V against our 95% intervals (pure functions of numbers).

A row of a claim's table compares our interval with the paper's claim by one of four rules
(``RULE``, stated once in REPORT.md): a claimed effect (``verdict_effect``), a claimed absence of
gain (``verdict_no_gain``), a reported value with an interval (``verdict_match``) and a value of
the paper's single run (``verdict_within``); a claim's verdict ``combine``s its primary rows. The
margins (``MARGIN_*``) are the smallest differences that count, in each estimate's own unit.
``METHODS`` says how the intervals and tests behind the rows are computed (``base.stats``).
"""

from __future__ import annotations

from collections.abc import Sequence

from qran_jax.base import stats

# The smallest difference that counts ("magnitude class"), in the estimate's own unit.
MARGIN_RATE = 0.05  # success-rate difference (5 percentage points)
MARGIN_STEPS = 10.0  # steps to the goal (the paper's +- are 12 to 30 steps)
MARGIN_EPISODES = 1.0  # episodes before the first goal
MARGIN_NEURONS = 1.0  # neurons gained
MARGIN_SIGN_CHANGES = 1.0  # sign changes over the last CHATTER_WINDOW steps
MARGIN_PATH_MM = 20.0  # path length, mm (1% of a 2 m approach)
MARGIN_SPEED = 0.05  # relative saving of wall time per training step

HOLDS, FAILS, INCONCLUSIVE, NO_VERDICT = "holds", "does not hold", "inconclusive", "-"

RULE = (
    "Each row compares our 95% interval with the paper's claim. "
    "(a) A claimed *effect* (a difference in a stated direction, e.g. fewer steps): holds if our "
    "interval of the difference lies entirely on the claimed side of zero and reaches the margin; "
    "does not hold if the whole interval lies below the margin on the claimed side (the effect is "
    "absent, negligible or reversed); inconclusive otherwise. "
    "(b) A claimed *absence of gain* (e.g. the larger action set does not outperform): holds if "
    "the whole interval of the gain lies below the margin; does not hold if the whole interval "
    "lies at or above it; inconclusive otherwise. "
    "(c) A reported *value* with an interval (a rate of k/10 with its Clopper-Pearson interval, a "
    "step mean with its t interval): holds if our interval lies inside the paper's; does not hold "
    "if the two are disjoint; inconclusive if they overlap only in part. "
    "(d) A value from the paper's *single run* (neurons, first goal): holds if it lies inside the "
    "central 95% of our seeds (2.5% to 97.5% quantiles); does not hold if it lies outside; "
    "inconclusive where censoring at the episode limit leaves the quantile unknown. "
    "Margins: 0.05 in a success rate, 10 steps, 1 episode, 1 neuron, 1 sign change, 20 mm of "
    "path, 5% of wall time per step. A claim holds if all its primary rows (marked *) hold, does "
    "not hold if any of them does not hold, and is inconclusive otherwise."
)

METHODS = (
    "Rates: successes over seeds x shared evaluation poses, with the Clopper-Pearson interval "
    "(episodes as trials) and a two-way percentile bootstrap that resamples seeds and poses "
    "independently (2000 resamples, fixed seed); the verdict uses the union of the two. Steps: "
    "mean and std over successful episodes, two-way bootstrap interval of the mean. Differences "
    "between controllers or conditions: the same two-way bootstrap, paired by seed and pose. "
    "Tests (scipy.stats): our success counts against the paper's 10 trials, and between our "
    "conditions, by Fisher's exact test on episodes; our step means against the paper's by "
    "Welch's t from the summary statistics; steps between our conditions by Mann-Whitney on the "
    "per-seed mean steps of successful episodes (seeds are the independent unit); P(10/10) = "
    "p^10 at our rate p and its interval's ends; episodes to the first goal by Kaplan-Meier with "
    "censoring at the episode limit and the log-rank test; chattering and path lengths over the "
    "recorded episodes (trajectory seeds x poses) by Mann-Whitney. Episodes of one seed share "
    "its network and the poses are shared, so the episode-level tests are optimistic; the "
    "verdicts use the bootstrap intervals."
)


def verdict_effect(lo: float, hi: float, margin: float, direction: int = 1) -> str:
    """Rule (a): a claimed difference of at least ``margin`` in ``direction`` (+1 or -1).

    Args:
      lo, hi: our 95% interval of the difference (ours A - B, in the estimate's unit).
      margin: the smallest difference that counts (> 0).
      direction: +1 if the paper claims A > B, -1 if A < B.
    """
    if not stats.finite(lo, hi):
        return INCONCLUSIVE
    a, b = sorted((direction * lo, direction * hi))
    if b < margin:
        return FAILS
    return HOLDS if a > 0 else INCONCLUSIVE


def verdict_no_gain(lo: float, hi: float, margin: float, direction: int = 1) -> str:
    """Rule (b): a claimed absence of a gain of ``margin`` or more in ``direction``."""
    if not stats.finite(lo, hi):
        return INCONCLUSIVE
    a, b = sorted((direction * lo, direction * hi))
    if b < margin:
        return HOLDS
    return FAILS if a >= margin else INCONCLUSIVE


def verdict_match(ours: Sequence[float], paper: Sequence[float]) -> str:
    """Rule (c): our interval ``ours`` against the paper's interval ``paper`` (both (lo, hi))."""
    lo, hi = ours
    plo, phi = paper
    if not stats.finite(lo, hi, plo, phi):
        return INCONCLUSIVE
    if hi < plo or lo > phi:
        return FAILS
    return HOLDS if plo <= lo and hi <= phi else INCONCLUSIVE


def verdict_within(x: float, q_lo: float | None, q_hi: float | None,
                   limit: float | None = None) -> str:
    """Rule (d): the paper's single-run value ``x`` against our 2.5% and 97.5% quantiles.

    Args:
      x: the paper's value.
      q_lo, q_hi: our quantiles; None where censoring leaves one unknown (it lies beyond
        ``limit``, the censoring point, e.g. the episode limit).
      limit: the censoring point (None: nothing is censored).
    """
    known = lambda q: q is not None and stats.finite(q)  # noqa: E731
    below = (x < q_lo) if known(q_lo) else (limit is not None and x <= limit)
    above = known(q_hi) and x > q_hi
    if below or above:
        return FAILS
    lo_ok = known(q_lo) and x >= q_lo
    hi_ok = (x <= q_hi) if known(q_hi) else (limit is not None and x <= limit)
    return HOLDS if lo_ok and hi_ok else INCONCLUSIVE


def combine(verdicts: Sequence[str]) -> str:
    """A claim's verdict from its primary rows: any fails -> fails; all hold -> holds."""
    verdicts = list(verdicts)
    if FAILS in verdicts:
        return FAILS
    if verdicts and all(v == HOLDS for v in verdicts):
        return HOLDS
    return INCONCLUSIVE
