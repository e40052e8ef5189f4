"""Section V's claims tested over seeds: statistics, verdicts, REPORT.md and its provenance.

Pure NumPy / SciPy over the files that ``qran run`` and ``qran reproduce`` write (docs/outputs.md);
nothing here runs the engine or draws a figure. The pieces:

- the paper's numbers (``PAPER_*``, reusing ``calibration.PAPER_LINEAR`` / ``PAPER_RAN``) and the
  claims (``CLAIMS``, one per ``configs/paper/<id>.toml``);
- measures of saved runs: rates and step means with intervals that resample seeds *and* the
  shared evaluation poses (``two_way_bootstrap``), episodes to the first goal with censoring at
  the episode limit (Kaplan-Meier, ``scipy.stats.ecdf``), chattering (sign changes over the last
  ``CHATTER_WINDOW`` steps) and path lengths from the recorded trajectories;
- the tests, all from ``scipy.stats`` (Fisher's exact, Welch's t from summary statistics,
  Mann-Whitney, Wilcoxon, log-rank);
- the verdict rule (``RULE``; ``verdict_effect``, ``verdict_no_gain``, ``verdict_match``,
  ``verdict_within``, ``combine``): pure functions of intervals;
- the claim analyses (``analyze``), the markdown (``render``) and the provenance (git, versions,
  device, XLA flags, config hashes, seeds).
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.metadata
import itertools
import json
import math
import os
import subprocess
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from qran_jax.base import stats
from qran_jax.run import cpu_target
from qran_jax.study.calibration import PAPER_LINEAR, PAPER_RAN, PaperResult, clopper_pearson

LEVEL = 0.95
N_BOOT = stats.N_BOOT  # bootstrap resamples (2000)
BOOT_SEED = 12345  # fixed: the same runs give the same tables
CHATTER_WINDOW = 35  # steps; Fig. 5(a)'s chattering runs over steps 415-450
GROWTH_WINDOW = 5  # episodes; "Q-RAN did not stop growing": neurons gained over the last 5

# The smallest difference that counts ("magnitude class"), in the estimate's own unit.
MARGIN_RATE = 0.05  # success-rate difference (5 percentage points)
MARGIN_STEPS = 10.0  # steps to the goal (the paper's +- are 12 to 30 steps)
MARGIN_EPISODES = 1.0  # episodes before the first goal
MARGIN_NEURONS = 1.0  # neurons gained
MARGIN_SIGN_CHANGES = 1.0  # sign changes over the last CHATTER_WINDOW steps
MARGIN_PATH_MM = 20.0  # path length, mm (1% of a 2 m approach)
MARGIN_SPEED = 0.05  # relative saving of wall time per training step

HOLDS, FAILS, INCONCLUSIVE, NO_VERDICT = "holds", "does not hold", "inconclusive", "-"
FAILURE_NAMES = {0: "time-out", 1: "table collision", 2: "can lost", 3: "|alpha| > limit",
                 4: "|beta| > limit"}
NAMES = {"linear": "linear", "ran": "RAN", "qran": "Q-RAN"}
BANG_BANG, FIVE_ACTIONS = (-8.0, 8.0), (-8.0, -4.0, 0.0, 4.0, 8.0)

# The paper's numbers (10 trials per controller; "+-" read as the spread of the trials, as in
# docs/calibration.md).
PAPER_LINEAR_2M = PAPER_LINEAR[2.0]
PAPER_QRAN_2M = PaperResult(10, 10, 405.0, 12.0, "Section V-A")
PAPER_LINEAR_4M = PAPER_LINEAR[4.0]
PAPER_RAN_4M = PAPER_RAN[4.0]
PAPER_QRAN_4M = PaperResult(10, 10, 518.0, 19.0, "Section V-B")
PAPER_EPISODES = 23  # training episodes of the online run (Section V-A)
PAPER_NEURONS = 263  # neurons after them, one run (Fig. 4b)
PAPER_EXAMPLES = 10000  # "some 10000 training examples" (Fig. 4b)
PAPER_FIRST_GOAL = 30  # episodes to the first goal without bootstrapping, one run (Section V-A)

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


class ReportError(ValueError):
    """A problem with a run directory or a report input, reported as one line."""


@dataclasses.dataclass(frozen=True)
class ClaimSpec:
    """One claim of Section V and its experiment (``configs/paper/<id>.toml``)."""

    id: str
    section: str
    title: str
    statement: str


CLAIMS: tuple[ClaimSpec, ...] = (
    ClaimSpec("online-2m", "V-A", "Online Q-RAN bootstrapped by the linear controller, 2 m",
              "After 23 training episodes Q-RAN docks 10/10 in 405 +- 12 steps against the "
              "linear controller's 8/10 in 458 +- 14, on a straighter path (Fig. 4a) and without "
              "the linear controller's terminal chattering (Fig. 5); 263 neurons from some "
              "10000 examples, still growing (Fig. 4b)."),
    ClaimSpec("no-bootstrap", "V-A", "Without bootstrapping (prior none)",
              "Without the prior controller the robot first reached the goal after 30 episodes; "
              "bootstrapping is what makes online learning feasible."),
    ClaimSpec("layered-4m", "V-B", "Layered learning, 4 m",
              "The supervised RAN controller improves on the linear controller (9/10, 618 +- 28 "
              "against 7/10, 685 +- 30) and Q-RAN bootstrapped by it improves further (10/10, "
              "518 +- 19), with less overshoot (Figs. 7, 8)."),
    ClaimSpec("action-set", "V-A", "Action sets {-8, 8} vs {-8, -4, 0, 4, 8}",
              "The larger action set did not outperform the bang-bang set."),
    ClaimSpec("basis", "III", "Gaussian (eq. 7) vs quadratic (eq. 13) basis",
              "The quadratic basis is used to speed up the computation (implied: at no cost in "
              "the result)."),
)
CLAIM_IDS = tuple(c.id for c in CLAIMS)
CLAIM_BY_ID = {c.id: c for c in CLAIMS}


# ---------------------------------------------------------------------------------------------
# Verdicts (pure functions of intervals).


def _finite(*xs: Any) -> bool:
    return all(isinstance(x, int | float | np.floating | np.integer) and not isinstance(x, bool)
               and math.isfinite(float(x)) for x in xs)


def verdict_effect(lo: float, hi: float, margin: float, direction: int = 1) -> str:
    """Rule (a): a claimed difference of at least ``margin`` in ``direction`` (+1 or -1).

    Args:
      lo, hi: our 95% interval of the difference (ours A - B, in the estimate's unit).
      margin: the smallest difference that counts (> 0).
      direction: +1 if the paper claims A > B, -1 if A < B.
    """
    if not _finite(lo, hi):
        return INCONCLUSIVE
    a, b = sorted((direction * lo, direction * hi))
    if b < margin:
        return FAILS
    return HOLDS if a > 0 else INCONCLUSIVE


def verdict_no_gain(lo: float, hi: float, margin: float, direction: int = 1) -> str:
    """Rule (b): a claimed absence of a gain of ``margin`` or more in ``direction``."""
    if not _finite(lo, hi):
        return INCONCLUSIVE
    a, b = sorted((direction * lo, direction * hi))
    if b < margin:
        return HOLDS
    return FAILS if a >= margin else INCONCLUSIVE


def verdict_match(ours: Sequence[float], paper: Sequence[float]) -> str:
    """Rule (c): our interval ``ours`` against the paper's interval ``paper`` (both (lo, hi))."""
    lo, hi = ours
    plo, phi = paper
    if not _finite(lo, hi, plo, phi):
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
    known = lambda q: q is not None and _finite(q)  # noqa: E731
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


# ---------------------------------------------------------------------------------------------
# Statistics.


def _interval(samples: np.ndarray, level: float = LEVEL) -> tuple[float, float]:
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
    boot = list(_interval(reps[:, 0]))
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
            "ci": list(_interval(reps[:, 0]))}


def diff_stats(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray]
               ) -> dict[str, float]:
    """Difference of two ratio estimates (num, den) of the same [S, P] design: A - B, paired."""
    est, reps = two_way_bootstrap([a, b])
    lo, hi = _interval(reps[:, 0] - reps[:, 1])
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
    return {"mean": float(est[0]), "ci": list(_interval(reps[:, 0]))}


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


def welch_p(mean: float, sd: float, n: int, paper: PaperResult) -> float:
    """Welch's t test of our step mean against the paper's, from summary statistics."""
    from scipy.stats import ttest_ind_from_stats

    if n < 2 or not _finite(mean, sd) or paper.successes < 2:
        return math.nan
    return float(ttest_ind_from_stats(mean, sd, n, paper.steps_mean, paper.steps_sd,
                                      paper.successes, equal_var=False).pvalue)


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


def paper_steps_ci(paper: PaperResult, level: float = LEVEL) -> tuple[float, float]:
    """The t interval of the paper's mean steps over its successful trials."""
    from scipy.stats import t

    n = paper.successes
    half = t.ppf(0.5 + level / 2, n - 1) * paper.steps_sd / math.sqrt(n)
    return paper.steps_mean - half, paper.steps_mean + half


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


def sign_changes(values: np.ndarray, mask: np.ndarray, window: int = CHATTER_WINDOW
                 ) -> np.ndarray:
    """Sign changes of a signal over the last ``window`` steps of each recorded episode.

    A change is a step from a strictly positive to a strictly negative value or back, zeros
    skipped (so +4, 0, -4 is one change). An episode shorter than the window counts all of it.

    Args:
      values: [..., L] the signal per step (e.g. v_rot deg/s or beta deg).
      mask: [..., L] the steps before the episode ended.

    Returns:
      [...] int counts.
    """
    values, mask = np.asarray(values, float), np.asarray(mask, bool)
    flat_v = values.reshape(-1, values.shape[-1])
    flat_m = mask.reshape(-1, mask.shape[-1])
    out = np.zeros(flat_v.shape[0], np.int64)
    for i, (v, m) in enumerate(zip(flat_v, flat_m, strict=True)):
        s = np.sign(v[m][-window:])
        s = s[s != 0]
        out[i] = np.count_nonzero(s[1:] != s[:-1])
    return out.reshape(values.shape[:-1])


def window_values(values: np.ndarray, mask: np.ndarray, window: int = CHATTER_WINDOW
                  ) -> list[np.ndarray]:
    """The last ``window`` recorded values of each episode, flattened episode order."""
    flat_v = np.asarray(values, float).reshape(-1, np.shape(values)[-1])
    flat_m = np.asarray(mask, bool).reshape(-1, np.shape(mask)[-1])
    return [v[m][-window:] for v, m in zip(flat_v, flat_m, strict=True)]


def path_length_mm(traj: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """[...] length of each recorded path in the (x, y) plane, mm (traj [..., L, F] of
    ``agent.TRAJ_FIELDS``, x and y in mm in the first two columns)."""
    xy = np.asarray(traj, float)[..., :2]
    mask = np.asarray(mask, bool)
    step = np.hypot(*np.moveaxis(np.diff(xy, axis=-2), -1, 0))
    return np.where(mask[..., 1:] & mask[..., :-1], step, 0.0).sum(-1)


# ---------------------------------------------------------------------------------------------
# Run directories.


def condition_labels(config_dict: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Each condition's sweep values, in the order of metrics.npz (``config.conditions``)."""
    sweep = config_dict.get("sweep") or {}
    keys = list(sweep)
    return [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*sweep.values())]


def section(config_dict: Mapping[str, Any], name: str, condition: int = 0) -> dict[str, Any]:
    """A config.json section with the condition's swept values of that section applied."""
    out = dict(config_dict.get(name) or {})
    labels = condition_labels(config_dict)
    if condition < len(labels):
        out.update({k.partition(".")[2]: v for k, v in labels[condition].items()
                    if k.startswith(name + ".")})
    return out


@dataclasses.dataclass
class RunData:
    """A run directory's files: config.json, metrics.npz arrays and summary.json."""

    name: str
    path: Path
    config: dict[str, Any]
    arrays: dict[str, np.ndarray]
    summary: list[dict[str, Any]]

    @property
    def labels(self) -> list[dict[str, Any]]:
        return condition_labels(self.config) or [{}]

    @property
    def experiment(self) -> dict[str, Any]:
        return dict(self.config.get("experiment") or {})

    @property
    def meta(self) -> dict[str, Any]:
        """What ``qran reproduce`` recorded about the run (empty for a plain ``qran run``)."""
        return dict(self.config.get("reproduce") or {})

    @property
    def seeds(self) -> int:
        return int(self.experiment.get("seeds", self.arrays["train_success"].shape[1]))

    @property
    def controllers(self) -> list[str]:
        return [k[len("eval_"):-len("_success")] for k in self.arrays
                if k.startswith("eval_") and k.endswith("_success")]

    def eval(self, controller: str, c: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(success, steps, failure) [S, P] of a controller in condition ``c``."""
        a = self.arrays
        return (np.asarray(a[f"eval_{controller}_success"][c], bool),
                np.asarray(a[f"eval_{controller}_steps"][c], float),
                np.asarray(a[f"eval_{controller}_failure"][c]))

    def train(self, field: str, c: int = 0) -> np.ndarray:
        """[S, E] training records (``train_<field>``) of condition ``c``."""
        return np.asarray(self.arrays[f"train_{field}"][c])

    def traj(self, controller: str, c: int = 0) -> tuple[np.ndarray, np.ndarray] | None:
        """([T, P, L, F], [T, P, L]) recorded trajectories, or None if none were saved."""
        key = f"traj_{controller}"
        if key not in self.arrays or self.arrays[key].shape[1] == 0:
            return None
        return np.asarray(self.arrays[key][c]), np.asarray(self.arrays[f"{key}_mask"][c], bool)

    def condition(self, key: str, value: Any) -> int | None:
        """Index of the condition whose sweep label ``key`` equals ``value`` (None if none)."""
        for i, labels in enumerate(self.labels):
            got = labels.get(key)
            if got is not None and json.dumps(_plain(got)) == json.dumps(_plain(value)):
                return i
        return None


def _plain(value: Any) -> Any:
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return float(value) if isinstance(value, int | float) and not isinstance(value, bool) \
        else value


def load_run(path: str | os.PathLike, name: str | None = None) -> RunData:
    """Reads a run directory (``qran run`` or ``qran reproduce`` output).

    Raises:
      ReportError: the directory, its metrics.npz or config.json is missing.
    """
    path = Path(path)
    if not path.is_dir():
        raise ReportError(f"run directory {path} not found")
    for file in ("metrics.npz", "config.json"):
        if not (path / file).is_file():
            raise ReportError(f"{path / file} not found (written by `qran run`)")
    with np.load(path / "metrics.npz") as npz:
        arrays = {k: npz[k] for k in npz.files}
    config = json.loads((path / "config.json").read_text())
    summary = (json.loads((path / "summary.json").read_text())
               if (path / "summary.json").is_file() else [])
    return RunData(name or path.name, path, config, arrays, summary)


# ---------------------------------------------------------------------------------------------
# Formatting.


def fmt(x: Any, spec: str = ".3f") -> str:
    """``x`` by ``spec``, or "-" where it is None or not finite."""
    return format(float(x), spec) if _finite(x) else "-"


def fmt_ci(ci: Sequence[float], spec: str = ".3f") -> str:
    return f"[{fmt(ci[0], spec)}, {fmt(ci[1], spec)}]"


def fmt_p(p: float) -> str:
    """A p-value: 3 significant digits, "< 1e-300" at the floor, "-" if undefined."""
    if not _finite(p):
        return "-"
    return "p < 1e-300" if p < 1e-300 else f"p = {p:.3g}"


def fmt_rate(r: Mapping[str, Any]) -> str:
    return (f"{fmt(r['rate'])} ({r['k']}/{r['n']}), CP {fmt_ci(r['cp'])}, "
            f"boot {fmt_ci(r['boot'])}")


def fmt_steps(s: Mapping[str, Any]) -> str:
    if not s["n"]:
        return "- (no successful episode)"
    return f"{fmt(s['mean'], '.1f')} ± {fmt(s['std'], '.1f')} {fmt_ci(s['ci'], '.1f')} (n = {s['n']})"


def fmt_paper_rate(p: PaperResult) -> str:
    lo, hi = p.ci95()
    return f"{p.successes}/{p.trials} [{lo:.3f}, {hi:.3f}]"


def fmt_paper_steps(p: PaperResult) -> str:
    lo, hi = paper_steps_ci(p)
    return f"{p.steps_mean:.0f} ± {p.steps_sd:.0f} (mean's t interval [{lo:.1f}, {hi:.1f}])"


def fmt_diff(d: Mapping[str, Any], spec: str = "+.3f") -> str:
    return f"{fmt(d['diff'], spec)} {fmt_ci(d['ci'], spec)}"


# ---------------------------------------------------------------------------------------------
# Claims.


@dataclasses.dataclass
class Row:
    """One line of a claim's table."""

    what: str
    paper: str
    ours: str
    test: str
    verdict: str
    primary: bool = False


@dataclasses.dataclass
class Strip:
    """One episode strip of a claim's section: an evaluation episode of a trajectory seed drawn
    frame by frame (``strip_episodes`` picks it, ``reproduce.make_strips`` draws it).

    Attributes:
      controller: the controller evaluated.
      outcome: "success" (at the goal) or "failure" (not at the goal: a failure or the time-out).
      episode: (condition, seed, pose) of the first such episode, or None: there is none.
      path: the PNG, relative to REPORT.md ("": not drawn).
      text: what the strip shows, or why there is none.
    """

    controller: str
    outcome: str
    episode: tuple[int, int, int] | None
    path: str = ""
    text: str = ""


def strip_episodes(run: RunData) -> list[Strip]:
    """For each evaluated controller, the first successful and the first failed evaluation
    episode among the trajectory seeds (by condition, then seed, then pose), not drawn yet;
    where there is none the strip says so."""
    out = []
    for ctrl in run.controllers:
        traj = run.arrays.get(f"traj_{ctrl}")
        n_traj = 0 if traj is None else traj.shape[1]
        success = np.asarray(run.arrays[f"eval_{ctrl}_success"][:, :n_traj], bool)
        for outcome, hits, none in (("success", success, "none succeeded"),
                                    ("failure", ~success, "none failed")):
            found = np.argwhere(hits)
            if len(found):
                out.append(Strip(ctrl, outcome, (int(found[0, 0]), int(found[0, 1]),
                                                 int(found[0, 2]))))
            else:
                why = (f"{none} ({hits.size} episodes of the trajectory seeds)" if n_traj
                       else "no trajectory seed was saved")
                out.append(Strip(ctrl, outcome, None, text=why))
    return out


@dataclasses.dataclass
class ClaimResult:
    """A claim analysed on one dynamics' run (``run`` None: not run); ``strips`` and
    ``strip_note`` are its episode strips and why some were not drawn (``reproduce``)."""

    claim: ClaimSpec
    dynamics: str
    run: str | None
    rows: list[Row] = dataclasses.field(default_factory=list)
    notes: list[str] = dataclasses.field(default_factory=list)
    paper: str = ""
    ours: str = ""
    figures: list[str] = dataclasses.field(default_factory=list)
    strips: list[Strip] = dataclasses.field(default_factory=list)
    strip_note: str = ""

    @property
    def verdict(self) -> str:
        if self.run is None:
            return "not run"
        return combine([r.verdict for r in self.rows if r.primary])

    def to_dict(self) -> dict[str, Any]:
        return {"claim": self.claim.id, "section": self.claim.section, "dynamics": self.dynamics,
                "run": self.run, "verdict": self.verdict, "paper": self.paper, "ours": self.ours,
                "rows": [dataclasses.asdict(r) for r in self.rows], "notes": self.notes,
                "figures": self.figures, "strips": [dataclasses.asdict(s) for s in self.strips],
                "strip_note": self.strip_note}


def _match_rate_row(what: str, r: Mapping[str, Any], paper: PaperResult) -> Row:
    test = f"Fisher {fmt_p(fisher_p(r['k'], r['n'], paper.successes, paper.trials))}"
    if paper.successes == paper.trials:
        p10 = [x ** paper.trials if _finite(x) else math.nan
               for x in (r["rate"], *r["ci"])]
        test += f"; P({paper.trials}/{paper.trials}) = p^{paper.trials} = {fmt(p10[0], '.3g')} " \
                f"[{fmt(p10[1], '.3g')}, {fmt(p10[2], '.3g')}]"
    return Row(what, fmt_paper_rate(paper), fmt_rate(r), test,
               verdict_match(r["ci"], paper.ci95()))


def _match_steps_row(what: str, s: Mapping[str, Any], paper: PaperResult) -> Row:
    return Row(what, fmt_paper_steps(paper), fmt_steps(s),
               f"Welch t {fmt_p(welch_p(s['mean'], s['std'], s['n'], paper))}",
               verdict_match(s["ci"], paper_steps_ci(paper)))


def _controller_rows(run: RunData, c: int, a: str, b: str, paper_a: PaperResult | None,
                     paper_b: PaperResult | None, primary: bool) -> list[Row]:
    """Success and steps of controller ``a`` against ``b``: A should beat B (more successes,
    fewer steps)."""
    sa, ta, _ = run.eval(a, c)
    sb, tb, _ = run.eval(b, c)
    ra, rb = rate_stats(sa), rate_stats(sb)
    d_rate, d_steps = rate_diff(sa, sb), steps_diff(sa, ta, sb, tb)
    paper_rate = paper_steps = "(not reported)"
    if paper_a and paper_b:
        paper_rate = (f"{paper_a.rate - paper_b.rate:+.2f} ({paper_a.successes}/10 vs "
                      f"{paper_b.successes}/10)")
        paper_steps = (f"{paper_a.steps_mean - paper_b.steps_mean:+.0f} "
                       f"({paper_a.steps_mean:.0f} vs {paper_b.steps_mean:.0f})")
    na, nb = NAMES.get(a, a), NAMES.get(b, b)
    return [
        Row(f"{na} − {nb}: success rate", paper_rate, fmt_diff(d_rate),
            f"Fisher {fmt_p(fisher_p(ra['k'], ra['n'], rb['k'], rb['n']))}",
            verdict_effect(*d_rate["ci"], MARGIN_RATE, +1), primary),
        Row(f"{na} − {nb}: steps to the goal", paper_steps, fmt_diff(d_steps, "+.1f"),
            f"Mann-Whitney (per-seed means) "
            f"{fmt_p(mannwhitney_p(per_seed_mean_steps(sa, ta), per_seed_mean_steps(sb, tb)))}",
            verdict_effect(*d_steps["ci"], MARGIN_STEPS, -1), primary),
    ]


def _chatter_rows(run: RunData, c: int, a: str, b: str) -> list[Row]:
    """Chattering of ``a`` minus that of ``b`` (the paper: a chatters, b does not)."""
    ta, tb = run.traj(a, c), run.traj(b, c)
    if ta is None or tb is None:
        return [Row(f"chattering, {NAMES[a]} − {NAMES[b]}", "linear chatters (Fig. 5)",
                    "- (no trajectories saved)", "-", INCONCLUSIVE)]
    rows = []
    for col, name in ((5, "v_rot"), (4, "beta")):
        ca = sign_changes(ta[0][..., col], ta[1])
        cb = sign_changes(tb[0][..., col], tb[1])
        d = diff_stats((ca.astype(float), np.ones(ca.shape)), (cb.astype(float), np.ones(cb.shape)))
        amp = [np.mean([np.abs(w).mean() for w in window_values(t[0][..., col], t[1]) if w.size]
                       or [math.nan]) for t in (ta, tb)]
        unit = "deg/s" if name == "v_rot" else "deg"
        rows.append(Row(
            f"chattering: sign changes of {name} over the last {CHATTER_WINDOW} steps, "
            f"{NAMES[a]} − {NAMES[b]}",
            "linear: " + ("beta and v_rot oscillate over steps 415-450 (Fig. 5a); Q-RAN: they "
                          "approach zero (Fig. 5b)"),
            f"{fmt(ca.mean(), '.2f')} vs {fmt(cb.mean(), '.2f')}: {fmt_diff(d, '+.2f')} "
            f"({ca.size} episodes each; mean |{name}| there {fmt(amp[0], '.2f')} vs "
            f"{fmt(amp[1], '.2f')} {unit})",
            f"Mann-Whitney {fmt_p(mannwhitney_p(ca, cb))}",
            verdict_effect(*d["ci"], MARGIN_SIGN_CHANGES, +1)))
    return rows


def _path_row(run: RunData, c: int, a: str, b: str, paper_text: str) -> Row:
    """Path length of ``a`` minus ``b`` over successful recorded episodes (paper: b shorter)."""
    ta, tb = run.traj(a, c), run.traj(b, c)
    what = f"path length of successful episodes, {NAMES[a]} − {NAMES[b]} (mm)"
    if ta is None or tb is None:
        return Row(what, paper_text, "- (no trajectories saved)", "-", INCONCLUSIVE)
    k = ta[0].shape[0]
    sa, sb = run.eval(a, c)[0][:k], run.eval(b, c)[0][:k]
    la, lb = path_length_mm(*ta), path_length_mm(*tb)
    d = diff_stats((np.where(sa, la, 0.0), sa.astype(float)), (np.where(sb, lb, 0.0),
                                                                  sb.astype(float)))
    return Row(what, paper_text,
               f"{fmt(la[sa].mean() if sa.any() else math.nan, '.0f')} vs "
               f"{fmt(lb[sb].mean() if sb.any() else math.nan, '.0f')}: {fmt_diff(d, '+.0f')}",
               f"Mann-Whitney {fmt_p(mannwhitney_p(la[sa], lb[sb]))}",
               verdict_effect(*d["ci"], MARGIN_PATH_MM, +1))


def _failure_note(run: RunData, c: int, controllers: Sequence[str]) -> str:
    parts = []
    for name in controllers:
        success, _, failure = run.eval(name, c)
        fails = failure[~success]
        if fails.size == 0:
            parts.append(f"{NAMES.get(name, name)}: no failure")
            continue
        codes, counts = np.unique(fails, return_counts=True)
        what = ", ".join(f"{FAILURE_NAMES.get(int(k), k)} {n}" for k, n in zip(
            codes, counts, strict=True))
        parts.append(f"{NAMES.get(name, name)}: {fails.size} failed ({what})")
    return "Evaluation failures by cause (code of the ending step): " + "; ".join(parts) + "."


def _probe_note(run: RunData, c: int) -> str | None:
    if not run.summary or c >= len(run.summary):
        return None
    t = run.summary[c].get("train") or {}
    bits = []
    if t.get("policy_agreement_mean") is not None:
        bits.append(f"greedy Q-RAN action equals the prior's at {t['policy_agreement_mean']:.2f} "
                    "of the visited states")
    if t.get("centres_outside_box_mean") is not None:
        bits.append(f"{t['centres_outside_box_mean']:.2f} of the neurons are centred outside "
                    "the input box")
    if t.get("saturated_fraction"):
        bits.append(f"{t['saturated_fraction']:.2f} of the seeds hit the network's capacity")
    if t.get("diverged_fraction"):
        bits.append(f"{t['diverged_fraction']:.2f} of the seeds diverged")
    return ("Policy probe (docs/probes.md): " + "; ".join(bits) + ".") if bits else None


def _episodes_note(run: RunData, c: int = 0) -> str | None:
    e = run.train("success", c).shape[1]
    if e != PAPER_EPISODES:
        return (f"This run trained {e} episodes per seed, the paper's online run "
                f"{PAPER_EPISODES}.")
    return None


def _neuron_rows(run: RunData, c: int) -> list[Row]:
    neurons = run.train("neurons", c).astype(float)
    examples = run.train("examples", c).astype(float)
    if neurons.shape[1] == 0:
        return []
    rows = []
    for what, values, paper, text in (
            ("Q-RAN neurons at the end of training", neurons[:, -1], PAPER_NEURONS,
             f"{PAPER_NEURONS} (one run, Fig. 4b)"),
            ("training examples at the end of training", examples[:, -1], PAPER_EXAMPLES,
             f"about {PAPER_EXAMPLES} (one run, Fig. 4b)")):
        q = quantiles(values)
        m = mean_stats(values)
        rows.append(Row(what, text, f"median {fmt(q[1], '.0f')}, central 95% of seeds "
                        f"[{fmt(q[0], '.0f')}, {fmt(q[2], '.0f')}]; mean {fmt(m['mean'], '.1f')} "
                        f"{fmt_ci(m['ci'], '.1f')}", "-", verdict_within(paper, q[0], q[2])))
    w = min(GROWTH_WINDOW, neurons.shape[1] - 1)
    if w >= 1:
        gain = neurons[:, -1] - neurons[:, -1 - w]
        m = mean_stats(gain)
        rows.append(Row(f"neurons gained over the last {w} episodes", "still growing (Fig. 4b)",
                        f"{fmt(m['mean'], '.2f')} {fmt_ci(m['ci'], '.2f')}",
                        f"Wilcoxon {fmt_p(wilcoxon_p(gain))}",
                        verdict_effect(*m["ci"], MARGIN_NEURONS, +1)))
    return rows


def analyze_online(run: RunData) -> ClaimResult:
    """Claim 1 (Section V-A, 2 m): Q-RAN bootstrapped by the linear controller vs linear."""
    res = ClaimResult(CLAIM_BY_ID["online-2m"], "", run.name)
    sl, tl, _ = run.eval("linear")
    sq, tq, _ = run.eval("qran")
    rl, rq = rate_stats(sl), rate_stats(sq)
    stl, stq = steps_stats(sl, tl), steps_stats(sq, tq)
    res.rows += _controller_rows(run, 0, "qran", "linear", PAPER_QRAN_2M, PAPER_LINEAR_2M, True)
    res.rows += [
        _match_rate_row("linear: success rate", rl, PAPER_LINEAR_2M),
        _match_steps_row("linear: steps to the goal", stl, PAPER_LINEAR_2M),
        _match_rate_row("Q-RAN: success rate", rq, PAPER_QRAN_2M),
        _match_steps_row("Q-RAN: steps to the goal", stq, PAPER_QRAN_2M),
    ]
    res.rows += _neuron_rows(run, 0)
    res.rows += _chatter_rows(run, 0, "linear", "qran")
    res.rows.append(_path_row(run, 0, "linear", "qran", "Q-RAN's path is straighter (Fig. 4a)"))
    res.paper = "Q-RAN 10/10, 405 ± 12 steps; linear 8/10, 458 ± 14"
    res.ours = (f"Q-RAN {fmt(rq['rate'])}, {fmt(stq['mean'], '.0f')} steps; linear "
                f"{fmt(rl['rate'])}, {fmt(stl['mean'], '.0f')} steps")
    res.notes += [n for n in (_episodes_note(run), _failure_note(run, 0, ["linear", "qran"]),
                              _probe_note(run, 0)) if n]
    return res


def first_goal_stats(success: np.ndarray) -> dict[str, Any]:
    """Episodes to the first goal of [S, E] training outcomes, censored at E."""
    times, reached = first_goal(success)
    e = success.shape[1]
    before = np.where(reached, times - 1, e)  # episodes without a goal before the first, <= E
    return {"times": times, "reached": reached, "episodes": e,
            "k": int(reached.sum()), "n": int(reached.size),
            "median": km_quantile(times, reached, 0.5), "q025": km_quantile(times, reached, 0.025),
            "q975": km_quantile(times, reached, 0.975), "before": before,
            "before_mean": mean_stats(before)}


def _fmt_q(q: float | None, e: int) -> str:
    return f"> {e}" if q is None else f"{q:.0f}"


def analyze_no_bootstrap(run: RunData, online: RunData | None) -> ClaimResult:
    """Claim 2: episodes to the first goal without bootstrapping, beside the bootstrapped run."""
    res = ClaimResult(CLAIM_BY_ID["no-bootstrap"], "", run.name)
    success = run.train("success")
    if success.shape[1] == 0:
        res.rows.append(Row("episodes to the first goal", f"{PAPER_FIRST_GOAL}",
                            "- (no training episodes)", "-", INCONCLUSIVE, True))
        return res
    fg = first_goal_stats(success)
    e = fg["episodes"]
    reached = list(clopper_pearson(fg["k"], fg["n"]))
    res.rows.append(Row(
        "episodes to the first goal without a prior", f"{PAPER_FIRST_GOAL} (one run on the robot)",
        f"median {_fmt_q(fg['median'], e)}, central 95% of seeds [{_fmt_q(fg['q025'], e)}, "
        f"{_fmt_q(fg['q975'], e)}] (Kaplan-Meier, censored at {e}); reached within {e}: "
        f"{fg['k']}/{fg['n']} {fmt_ci(reached)}", "-",
        verdict_within(PAPER_FIRST_GOAL, fg["q025"], fg["q975"], limit=e), True))
    paper = "bootstrapped: docking learned in 23 episodes; unbootstrapped: 30 to the first goal"
    if online is None or online.train("success").shape[1] == 0:
        res.rows.append(Row("episodes before the first goal, none − linear prior", paper,
                            "- (the online-2m run is not available)", "-", INCONCLUSIVE, True))
    else:
        fb = first_goal_stats(online.train("success"))
        n = min(len(fg["before"]), len(fb["before"]))
        d = diff_stats((fg["before"][:n], np.ones(n)), (fb["before"][:n], np.ones(n)))
        res.rows.append(Row(
            "episodes before the first goal (censored at the limit), none − linear prior", paper,
            f"{fmt(fg['before_mean']['mean'], '.2f')} vs {fmt(fb['before_mean']['mean'], '.2f')}:"
            f" {fmt_diff(d, '+.2f')}",
            f"log-rank {fmt_p(logrank_p((fg['times'], fg['reached']), (fb['times'], fb['reached'])))}",
            verdict_effect(*d["ci"], MARGIN_EPISODES, +1), True))
    if "qran" in run.controllers:
        r = rate_stats(run.eval("qran")[0])
        res.rows.append(Row("greedy Q-RAN after training: success rate", "(not reported)",
                            fmt_rate(r), "-", NO_VERDICT))
    res.paper = f"first goal after {PAPER_FIRST_GOAL} episodes"
    res.ours = (f"first goal: median {_fmt_q(fg['median'], e)} episodes; {fg['k']}/{fg['n']} "
                f"seeds within {e}")
    if e < PAPER_FIRST_GOAL:
        res.notes.append(f"The episode budget ({e}) is below the paper's {PAPER_FIRST_GOAL}: a "
                         "seed that has not reached the goal is censored there, so the first row "
                         "can hold or fail only if the first goals come earlier than that.")
    res.notes += [n for n in (_failure_note(run, 0, run.controllers), _probe_note(run, 0)) if n]
    return res


def analyze_layered(run: RunData) -> ClaimResult:
    """Claim 3 (Section V-B, 4 m): linear -> supervised RAN -> Q-RAN with the RAN as prior."""
    res = ClaimResult(CLAIM_BY_ID["layered-4m"], "", run.name)
    res.rows += _controller_rows(run, 0, "ran", "linear", PAPER_RAN_4M, PAPER_LINEAR_4M, True)
    res.rows += _controller_rows(run, 0, "qran", "ran", PAPER_QRAN_4M, PAPER_RAN_4M, True)
    res.rows += _controller_rows(run, 0, "qran", "linear", PAPER_QRAN_4M, PAPER_LINEAR_4M, False)
    rates, steps = {}, {}
    for name, paper in (("linear", PAPER_LINEAR_4M), ("ran", PAPER_RAN_4M),
                        ("qran", PAPER_QRAN_4M)):
        s, t, _ = run.eval(name)
        rates[name], steps[name] = rate_stats(s), steps_stats(s, t)
        res.rows += [_match_rate_row(f"{NAMES[name]}: success rate", rates[name], paper),
                     _match_steps_row(f"{NAMES[name]}: steps to the goal", steps[name], paper)]
    res.rows += [_path_row(run, 0, "linear", "ran", "the RAN controller improves the trajectory"
                           " (Fig. 7)"),
                 _path_row(run, 0, "ran", "qran", "Q-RAN improves it further, less overshoot "
                           "(Fig. 7)")]
    res.paper = "Q-RAN 10/10, 518 ± 19; RAN 9/10, 618 ± 28; linear 7/10, 685 ± 30"
    res.ours = ", ".join(f"{NAMES[n]} {fmt(rates[n]['rate'])}, {fmt(steps[n]['mean'], '.0f')}"
                         for n in ("qran", "ran", "linear"))
    res.notes += [n for n in (_failure_note(run, 0, ["linear", "ran", "qran"]),
                              _probe_note(run, 0)) if n]
    return res


def _zero_share(run: RunData, c: int) -> tuple[float, float]:
    """(share of the last-window steps with v_rot = 0, mean |v_rot| there) of Q-RAN, or NaNs."""
    t = run.traj("qran", c)
    if t is None:
        return math.nan, math.nan
    vals = [v for v in window_values(t[0][..., 5], t[1]) if v.size]
    if not vals:
        return math.nan, math.nan
    allv = np.concatenate(vals)
    return float(np.mean(allv == 0.0)), float(np.mean(np.abs(allv)))


def no_gain_rows(name_a: str, name_b: str, a: tuple, b: tuple, paper: str,
                 primary: bool) -> list[Row]:
    """Rows for a claimed "no gain" of condition a over b: success gain, steps saved.

    Args:
      name_a, name_b: how the report names the two conditions.
      a, b: (success [S, P], steps [S, P]) of each condition's greedy Q-RAN.
      paper: the paper's side of the comparison.
      primary: the rows decide the claim's verdict.
    """
    (sa, ta), (sb, tb) = a, b
    ra, rb, ma, mb = rate_stats(sa), rate_stats(sb), steps_stats(sa, ta), steps_stats(sb, tb)
    d_rate, d_steps = rate_diff(sa, sb), steps_diff(sb, tb, sa, ta)
    mw = mannwhitney_p(per_seed_mean_steps(sa, ta), per_seed_mean_steps(sb, tb))
    return [
        Row(f"success gain of {name_a} over {name_b}", paper,
            f"{fmt(ra['rate'])} vs {fmt(rb['rate'])}: {fmt_diff(d_rate)}",
            f"Fisher {fmt_p(fisher_p(ra['k'], ra['n'], rb['k'], rb['n']))}",
            verdict_no_gain(*d_rate["ci"], MARGIN_RATE, +1), primary),
        Row(f"steps saved by {name_a} against {name_b}", paper,
            f"{fmt(ma['mean'], '.1f')} vs {fmt(mb['mean'], '.1f')}: saved "
            f"{fmt_diff(d_steps, '+.1f')}",
            f"Mann-Whitney (per-seed means) {fmt_p(mw)}",
            verdict_no_gain(*d_steps["ci"], MARGIN_STEPS, +1), primary),
    ]


def analyze_action_set(run: RunData) -> ClaimResult:
    """Claim 4: the five-action set gains nothing over the bang-bang set."""
    res = ClaimResult(CLAIM_BY_ID["action-set"], "", run.name)
    c2, c5 = run.condition("qlearning.actions", BANG_BANG), run.condition("qlearning.actions",
                                                                         FIVE_ACTIONS)
    if c2 is None or c5 is None:
        res.rows.append(Row("the two action sets", "no gain", "- (the run does not sweep "
                            "qlearning.actions over both sets)", "-", INCONCLUSIVE, True))
        return res
    s2, t2, _ = run.eval("qran", c2)
    s5, t5, _ = run.eval("qran", c5)
    r2, r5, st2, st5 = rate_stats(s2), rate_stats(s5), steps_stats(s2, t2), steps_stats(s5, t5)
    res.rows += no_gain_rows("{-8, -4, 0, 4, 8}", "{-8, 8}", (s5, t5), (s2, t2),
                             "none (did not outperform)", primary=True)
    res.rows += [
        Row("Q-RAN {-8, 8}: success rate; steps", "best results (Section V-A)",
            f"{fmt_rate(r2)}; {fmt_steps(st2)}", "-", NO_VERDICT),
        Row("Q-RAN {-8, -4, 0, 4, 8}: success rate; steps", "(not reported)",
            f"{fmt_rate(r5)}; {fmt_steps(st5)}", "-", NO_VERDICT),
    ]
    chatter = {}
    for c in (c2, c5):
        t = run.traj("qran", c)
        chatter[c] = None if t is None else sign_changes(t[0][..., 5], t[1])
    z5, mean_abs5 = _zero_share(run, c5)
    if chatter[c2] is not None:
        m2 = mean_stats(chatter[c2])
        m5 = mean_stats(chatter[c5])
        res.rows.append(Row(f"Q-RAN sign changes of v_rot over the last {CHATTER_WINDOW} steps",
                            "Q-RAN: v_rot approaches zero at the goal (Fig. 5b)",
                            f"{{-8, 8}}: {fmt(m2['mean'], '.2f')} {fmt_ci(m2['ci'], '.2f')}; "
                            f"{{-8, -4, 0, 4, 8}}: {fmt(m5['mean'], '.2f')} "
                            f"{fmt_ci(m5['ci'], '.2f')}",
                            f"Mann-Whitney {fmt_p(mannwhitney_p(chatter[c2], chatter[c5]))}",
                            NO_VERDICT))
        res.notes.append(
            f"Fig. 5b's \"v_rot approaches zero\" cannot happen with A = {{-8, 8}}: |v_rot| is 8 "
            f"deg/s at every step. What the simulation shows instead: over the last "
            f"{CHATTER_WINDOW} steps of each recorded episode the bang-bang Q-RAN changed the sign "
            f"of v_rot {fmt(m2['mean'], '.1f')} times on average; with the five actions it chose "
            f"v_rot = 0 at {fmt(100 * z5, '.0f')}% of those steps (mean |v_rot| "
            f"{fmt(mean_abs5, '.1f')} deg/s) and changed sign {fmt(m5['mean'], '.1f')} times.")
    res.paper = "no gain from the larger set"
    res.ours = (f"{{-8, 8}} {fmt(r2['rate'])}, {fmt(st2['mean'], '.0f')} steps; {{-8..8}} "
                f"{fmt(r5['rate'])}, {fmt(st5['mean'], '.0f')} steps")
    res.notes += [n for n in (_failure_note(run, c2, ["qran"]).replace(
        "Evaluation failures", "{-8, 8}: evaluation failures"),
        _failure_note(run, c5, ["qran"]).replace("Evaluation failures",
                                                 "{-8, -4, 0, 4, 8}: evaluation failures")) if n]
    return res


def group_timing(run: RunData, c: int) -> dict[str, Any] | None:
    """The timing ``qran reproduce`` recorded for the compile group holding condition ``c``."""
    for g in run.meta.get("groups", []):
        if c in g.get("conditions", []):
            return g
    return None


def analyze_basis(run: RunData) -> ClaimResult:
    """Claim 5: the quadratic basis (eq. 13) is faster per step, at no cost in the result."""
    res = ClaimResult(CLAIM_BY_ID["basis"], "", run.name)
    cg, cq = run.condition("ran.basis", "gaussian"), run.condition("ran.basis", "quadratic")
    if cg is None or cq is None:
        res.rows.append(Row("the two bases", "quadratic faster", "- (the run does not sweep "
                            "ran.basis over both)", "-", INCONCLUSIVE, True))
        return res
    tg, tq = group_timing(run, cg), group_timing(run, cq)
    what = "wall time saved per training step by the quadratic basis (relative)"
    saving_text = "time saved: -"
    if tg is None or tq is None or min(len(tg.get("chunk_s", [])), len(tq.get("chunk_s", []))) < 2:
        res.rows.append(Row(what, "faster (Section III)", "- (fewer than 2 timed chunks after "
                            "the compiling one per basis)", "-", INCONCLUSIVE, True))
    else:
        a, b = np.asarray(tg["chunk_s"], float), np.asarray(tq["chunk_s"], float)
        rng = np.random.default_rng(BOOT_SEED)
        ma = a[rng.integers(0, a.size, (N_BOOT, a.size))].mean(1)
        mb = b[rng.integers(0, b.size, (N_BOOT, b.size))].mean(1)
        saving = 1 - b.mean() / a.mean()
        ci = _interval(1 - mb / ma)
        saving_text = f"time saved {fmt(100 * saving, '+.1f')}%"
        res.rows.append(Row(what, "faster (Section III)",
                            f"{fmt(100 * saving, '+.1f')}% [{fmt(100 * ci[0], '+.1f')}, "
                            f"{fmt(100 * ci[1], '+.1f')}]% (chunk times after compilation, "
                            f"{a.size} and {b.size} chunks)",
                            f"Mann-Whitney (chunk times) {fmt_p(mannwhitney_p(a, b))}",
                            verdict_effect(*ci, MARGIN_SPEED, +1), True))
        for name, g in (("Gaussian", tg), ("quadratic", tq)):
            res.rows.append(Row(f"{name}: training wall time per agent step",
                                "(not reported)",
                                f"{fmt(1e6 * g['train_s'] / max(g['agent_steps'], 1), '.2f')} us "
                                f"over the training phase ({fmt(g['train_s'], '.1f')} s / "
                                f"{g['agent_steps']} agent steps; its first chunk compiles "
                                "unless an earlier experiment of the process compiled the same "
                                f"program); {fmt(1e6 * g['steady_s_per_step'], '.2f')} us over "
                                "the chunks after the first",
                                "-", NO_VERDICT))
    sg, stg, _ = run.eval("qran", cg)
    sq, stq, _ = run.eval("qran", cq)
    rg, rq = rate_stats(sg), rate_stats(sq)
    res.rows += no_gain_rows("the Gaussian", "the quadratic basis", (sg, stg), (sq, stq),
                             "none (implied)", primary=False)
    for name, c in (("Gaussian", cg), ("quadratic", cq)):
        n = run.train("neurons", c)
        if n.shape[1]:
            m = mean_stats(n[:, -1])
            res.rows.append(Row(f"{name}: neurons at the end of training", "(not reported)",
                                f"{fmt(m['mean'], '.1f')} {fmt_ci(m['ci'], '.1f')}", "-",
                                NO_VERDICT))
    res.paper = "quadratic basis for speed"
    res.ours = f"Gaussian {fmt(rg['rate'])}, quadratic {fmt(rq['rate'])}; {saving_text}"
    res.notes.append("Both bases compute every one of the capacity's padded slots at every "
                     "step (docs/benchmarks.md), so the saving is that of exp() against a few "
                     "multiplications, not that of fewer neurons. The timings come from one "
                     "machine that may have been shared with other jobs.")
    return res


def analyze(claim_id: str, runs: Mapping[str, RunData | None], dynamics: str = "") -> ClaimResult:
    """The analysis of claim ``claim_id`` from ``runs`` (claim id -> run or None)."""
    run = runs.get(claim_id)
    spec = CLAIM_BY_ID[claim_id]
    if run is None:
        return ClaimResult(spec, dynamics, None, paper="", ours="not run")
    fns: dict[str, Callable[[], ClaimResult]] = {
        "online-2m": lambda: analyze_online(run),
        "no-bootstrap": lambda: analyze_no_bootstrap(run, runs.get("online-2m")),
        "layered-4m": lambda: analyze_layered(run),
        "action-set": lambda: analyze_action_set(run),
        "basis": lambda: analyze_basis(run),
    }
    res = fns[claim_id]()
    res.dynamics = dynamics
    return res


# ---------------------------------------------------------------------------------------------
# Studies beyond Section V (configs/studies/<id>.toml; docs/studies.md): no claim, no verdict.


@dataclasses.dataclass(frozen=True)
class StudySpec:
    """One study of ``configs/studies/<id>.toml`` (run by ``qran reproduce --only <id>``)."""

    id: str
    title: str
    statement: str
    numeric: bool  # its factors are numbers (a panel per factor) or named cells (one panel)


STUDIES: tuple[StudySpec, ...] = (
    StudySpec("readings", "The paper's literal readings, one at a time",
              "Each literal option of docs/paper-notes.md (items 1, 4, 5, 6, 7, 14) against the "
              "canonical default, and all of them at once (one cell per basis), on claim 1's "
              "run (calibrated profile, camera sensing, 2 m, 23 episodes).", False),
    StudySpec("sensitivity", "Sensitivity to Table I's numbers and the training length",
              "rho, kappa, eta0, err_threshold, d_min, tau, epsilon0, gamma (four values each "
              "around Table I) and 23 to 300 training episodes, one factor at a time, on claim "
              "1's run. A study, not tuning: the defaults stay Table I.", True),
    StudySpec("variants", "Variants beyond the paper and non-growing baselines",
              "Per-action nets, P_hat in the state, bounded or fixed centres and scaled rewards "
              "one at a time and all together, and the fixed-grid and MLP baselines, on claim "
              "1's run.", False),
)
STUDY_IDS = tuple(s.id for s in STUDIES)
STUDY_BY_ID = {s.id: s for s in STUDIES}
# Where a study cell's departures from the faithful default are counted (besides the sections of
# ``reproduce.REFERENCE_SECTIONS``): the experiment's fields that change what is learned.
REFERENCE_EXPERIMENT = ("train_episodes",)
TAKES_LEVEL = 0.95  # "what it takes": the lower 95% bound of greedy Q-RAN's success rate
# The literal options of docs/paper-notes.md (a departure of this kind is a reading of the
# paper, not a change of it) and Table I's numbers; any other field is beyond the paper.
LITERAL_FIELDS = ("ran.width_form", "ran.novelty_test", "ran.center_update", "ran.decay",
                  "qlearning.epsilon_decay", "ran.basis", "ran.quadratic_form",
                  "qlearning.timeout")
TABLE_I_FIELDS = ("ran.rho", "ran.kappa", "ran.eta0", "ran.err_threshold", "ran.d_min",
                  "ran.d_max", "ran.tau", "qlearning.epsilon0", "qlearning.gamma")
HEALTH_FLAG_WORDS = {"centres_outside": "centres", "q_outside": "Q range",
                     "max_abs_q": "max |Q|", "no_failure_insertion": "no failure insertion"}


def departure_kind(key: str) -> str:
    """"reading" (a literal option of the paper), "Table I", "training length" or "beyond"."""
    if key in LITERAL_FIELDS:
        return "reading"
    if key in TABLE_I_FIELDS:
        return "Table I"
    if key == "experiment.train_episodes":
        return "training length"
    return "beyond"


def departures(config_dict: Mapping[str, Any], condition: int,
               reference: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """The fields of a run's condition that differ from ``reference`` (the faithful cell).

    Args:
      config_dict: the run's config.json.
      condition: the condition (its sweep labels apply).
      reference: section -> {field: value} (``reproduce.reference_of``); only these sections
        and fields are compared.

    Returns:
      {"section.field": the condition's value}, in the reference's order.
    """
    out = {}
    for name, ref in reference.items():
        ours = section(config_dict, name, condition)
        for field, value in ref.items():
            got = ours.get(field)
            if json.dumps(_plain(got)) != json.dumps(_plain(value)):
                out[f"{name}.{field}"] = got
    return out


def departures_text(deps: Mapping[str, Any]) -> str:
    """``{"ran.rho": 4.0}`` -> ``"ran.rho = 4"``; "none (faithful)" for none."""
    if not deps:
        return "none (faithful)"
    return ", ".join(f"{k} = {_value_text(v)}" for k, v in deps.items())


def _value_text(v: Any) -> str:
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_value_text(x) for x in v) + "]"
    return f"{v:g}" if isinstance(v, float) else str(v)


@dataclasses.dataclass
class StudyCell:
    """One condition of a study's run: greedy Q-RAN's evaluation and training measures."""

    study: str
    part: str
    run: str
    condition: int
    name: str
    about: str
    departures: dict[str, Any]
    rate: dict[str, Any]
    steps: dict[str, Any]
    neurons: dict[str, Any] = dataclasses.field(default_factory=dict)
    health: dict[str, float] = dataclasses.field(default_factory=dict)
    success: np.ndarray | None = dataclasses.field(default=None, repr=False)
    steps_array: np.ndarray | None = dataclasses.field(default=None, repr=False)
    reference: dict[str, Any] = dataclasses.field(default_factory=dict, repr=False)
    saturated: float = math.nan  # share of seeds whose net refused an insertion at capacity

    @property
    def n_departures(self) -> int:
        return len(self.departures)

    @property
    def lower(self) -> float:
        """The lower end of the success rate's 95% interval (NaN if undefined)."""
        lo = self.rate.get("ci", [math.nan])[0]
        return float(lo) if _finite(lo) else math.nan

    def to_dict(self) -> dict[str, Any]:
        return {"study": self.study, "part": self.part, "run": self.run,
                "condition": self.condition, "name": self.name, "about": self.about,
                "departures": self.departures, "kinds": {k: departure_kind(k)
                                                         for k in self.departures},
                "rate": self.rate, "steps": self.steps, "neurons": self.neurons,
                "health": self.health, "saturated": self.saturated}


def _health_shares(run: RunData, c: int) -> dict[str, float]:
    """Share of seeds with each health flag (docs/outputs.md) and with any (``"any"``)."""
    flags = {n: np.asarray(run.arrays[f"health_flag_{n}"][c], bool) for n in HEALTH_FLAG_WORDS
             if f"health_flag_{n}" in run.arrays}
    if not flags:
        return {}
    out = {n: float(f.mean()) for n, f in flags.items()}
    out["any"] = float(np.any(np.stack(list(flags.values())), axis=0).mean())
    return out


def study_cells(run: RunData) -> list[StudyCell]:
    """The cells (conditions) of one study part's run, greedy Q-RAN measured in each."""
    meta = run.meta
    reference = meta.get("reference") or {}
    labels = run.labels
    cells = []
    for c in range(run.arrays["train_success"].shape[0]):
        success, steps, _ = run.eval("qran", c)
        neurons = run.train("neurons", c)
        saturated = (float(np.mean(run.train("saturated", c)[:, -1]))
                     if "train_saturated" in run.arrays and neurons.shape[1] else math.nan)
        name = meta.get("part", run.name)
        if len(labels) > 1 or labels[c]:
            name += ": " + ", ".join(f"{k.partition('.')[2]}={_value_text(v)}"
                                     for k, v in labels[c].items())
        cells.append(StudyCell(
            meta.get("study", "?"), meta.get("part", run.name), run.name, c, name,
            meta.get("about", ""), departures(run.config, c, reference),
            rate_stats(success), steps_stats(success, steps),
            mean_stats(neurons[:, -1].astype(float)) if neurons.shape[1] else {},
            _health_shares(run, c), success, steps, reference, saturated))
    return cells


@dataclasses.dataclass
class StudyResult:
    """A study analysed on one dynamics: its cells, the linear reference, notes, figures."""

    spec: StudySpec
    dynamics: str
    runs: list[str]
    cells: list[StudyCell] = dataclasses.field(default_factory=list)
    linear: dict[str, Any] | None = None  # rate and steps of the linear controller
    linear_run: str | None = None
    notes: list[str] = dataclasses.field(default_factory=list)
    figures: list[str] = dataclasses.field(default_factory=list)
    seeds: int = 0
    poses: int = 0
    _linear_arrays: tuple[np.ndarray, np.ndarray] | None = dataclasses.field(default=None,
                                                                             repr=False)

    def to_dict(self) -> dict[str, Any]:
        return {"study": self.spec.id, "dynamics": self.dynamics, "runs": self.runs,
                "cells": [c.to_dict() for c in self.cells], "linear": self.linear,
                "linear_run": self.linear_run, "notes": self.notes, "figures": self.figures,
                "seeds": self.seeds, "poses": self.poses}


def analyze_study(study_id: str, runs: Sequence[RunData], dynamics: str = "") -> StudyResult:
    """A study from its parts' runs (in part order): every cell, and the linear controller from
    the first part that evaluated it (the same seeds and shared poses as every part)."""
    res = StudyResult(STUDY_BY_ID[study_id], dynamics, [r.name for r in runs])
    for run in runs:
        if "qran" in run.controllers:
            res.cells += study_cells(run)
        if res.linear is None and "linear" in run.controllers:
            s, t, _ = run.eval("linear", 0)
            res.linear = {"rate": rate_stats(s), "steps": steps_stats(s, t)}
            res.linear_run = run.name
            res._linear_arrays = (s, t)
    if runs:
        a = runs[0].arrays["eval_qran_success"] if "qran" in runs[0].controllers else None
        res.seeds = runs[0].seeds
        res.poses = int(a.shape[2]) if a is not None else 0
    res.notes += [n for n in (_study_health_note(res), _study_growth_note(res)) if n]
    return res


def _study_health_note(res: StudyResult) -> str | None:
    flagged = [(c.name, c.health) for c in res.cells if c.health.get("any", 0) > 0]
    if not flagged:
        return None
    return (f"Health flags (docs/outputs.md) raised on some seeds in {len(flagged)} of "
            f"{len(res.cells)} cells; the table gives the share of seeds with any flag and the "
            "flags behind it (centres: a centre outside the input box; Q range: a Q-value "
            "outside the reachable return range; max |Q|: beyond it or not finite; no failure "
            "insertion: a growing RAN met failures without inserting a neuron).")


def _study_growth_note(res: StudyResult) -> str | None:
    sat = [f"{c.name} ({fmt(c.saturated, '.2f')})" for c in res.cells
           if _finite(c.saturated) and c.saturated > 0]
    return ("Cells in which some seeds' nets reached `ran.capacity` and refused an insertion "
            f"(share of seeds): {', '.join(sat)}." if sat else None)


def factor_panels(res: StudyResult) -> list[dict[str, Any]]:
    """The points of a study's figure: greedy Q-RAN's success rate with its 95% interval.

    Numeric studies give one panel per factor (the cells that change that one field, with the
    faithful cell as the default point); the others one panel of every cell.

    Returns:
      [{"title", "x" (values or names), "rate", "lo", "hi", "default" (index or None),
        "numeric"}]; ``linear`` rate and interval are in the figure function's arguments.
    """
    def point(c: StudyCell) -> tuple[float, float, float]:
        return c.rate["rate"], c.rate["ci"][0], c.rate["ci"][1]

    faithful = next((c for c in res.cells if not c.departures), None)
    if not res.spec.numeric:
        pts = [point(c) for c in res.cells]
        return [{"title": res.spec.title, "x": [c.name for c in res.cells],
                 "rate": [p[0] for p in pts], "lo": [p[1] for p in pts],
                 "hi": [p[2] for p in pts],
                 "default": next((i for i, c in enumerate(res.cells) if not c.departures), None),
                 "numeric": False}]
    by_field: dict[str, list[tuple[float, StudyCell]]] = {}
    for c in res.cells:
        if len(c.departures) == 1:
            (key, value), = c.departures.items()
            if isinstance(value, int | float) and not isinstance(value, bool):
                by_field.setdefault(key, []).append((float(value), c))
    panels = []
    for key, pts in by_field.items():
        default = None
        if faithful is not None:
            ref = _reference_value(faithful, key)
            if ref is not None:
                pts = [*pts, (ref, faithful)]
        pts.sort(key=lambda p: p[0])
        if faithful is not None:
            default = next((i for i, (_, c) in enumerate(pts) if c is faithful), None)
        panels.append({"title": key, "x": [p[0] for p in pts],
                       "rate": [point(c)[0] for _, c in pts], "lo": [point(c)[1] for _, c in pts],
                       "hi": [point(c)[2] for _, c in pts], "default": default, "numeric": True})
    return panels


def _reference_value(faithful: StudyCell, key: str) -> float | None:
    """The faithful cell's value of ``key`` (its run's reference), if a number."""
    name, _, field = key.partition(".")
    value = (faithful.reference.get(name) or {}).get(field)
    return float(value) if isinstance(value, int | float) and not isinstance(value, bool) \
        else None


def select_smallest(cells: Sequence[StudyCell], level: float = TAKES_LEVEL
                    ) -> tuple[StudyCell | None, list[StudyCell]]:
    """"What it takes": the passing cell with the fewest departures from the faithful default.

    A cell passes if the lower end of its success rate's 95% interval (the union of the
    Clopper-Pearson and two-way bootstrap intervals, as every rate of the report) is at least
    ``level``. Among the passing cells the fewest departures (changed fields) win; ties go to the
    higher lower bound, then the higher rate, then the fewer mean steps, then the name.

    Returns:
      (the chosen cell or None, every passing cell in that order).
    """
    def key(c: StudyCell):
        steps = c.steps.get("mean", math.nan)
        return (c.n_departures, -c.lower, -float(c.rate.get("rate", 0.0)),
                steps if _finite(steps) else math.inf, c.name)

    passing = sorted((c for c in cells if _finite(c.lower) and c.lower >= level), key=key)
    return (passing[0] if passing else None), passing


def best_cells(cells: Sequence[StudyCell], n: int = 5) -> list[StudyCell]:
    """The ``n`` cells with the highest lower bound of the success rate (then rate, fewer
    departures); of cells with the same departures (the faithful cell of each study) the
    first."""
    out, seen = [], set()
    for c in sorted((c for c in cells if _finite(c.lower)),
                    key=lambda c: (-c.lower, -c.rate["rate"], c.n_departures, c.name)):
        key = canonical_json(_plain(c.departures))
        if key not in seen:
            seen.add(key)
            out.append(c)
    return out[:n]


@dataclasses.dataclass
class TakesResult:
    """The "What it takes" section: the chosen cell (or none) and the evidence."""

    dynamics: str
    n_cells: int
    studies: list[str]
    chosen: StudyCell | None
    passing: list[StudyCell]
    best: list[StudyCell]
    lines: list[str] = dataclasses.field(default_factory=list)
    rows: list[Row] = dataclasses.field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {"dynamics": self.dynamics, "n_cells": self.n_cells, "studies": self.studies,
                "level": TAKES_LEVEL,
                "chosen": self.chosen.to_dict() if self.chosen else None,
                "passing": [c.to_dict() for c in self.passing],
                "best": [c.to_dict() for c in self.best], "lines": self.lines,
                "rows": [dataclasses.asdict(r) for r in self.rows]}


def analyze_what_it_takes(studies: Sequence[StudyResult], dynamics: str = "") -> TakesResult:
    """"What it takes", from every cell of the studies run on ``dynamics``.

    The chosen cell (``select_smallest``) is then compared with the linear prior evaluated from
    the same seeds and shared poses: the differences of success rate and of steps to the goal
    with their paired two-way bootstrap intervals (verdict rule (a), Q-RAN the better), Fisher's
    exact test and Mann-Whitney on the per-seed mean steps.
    """
    cells = [c for s in studies for c in s.cells]
    chosen, passing = select_smallest(cells)
    res = TakesResult(dynamics, len(cells), [s.spec.id for s in studies], chosen, passing,
                      best_cells(cells))
    if not cells:
        res.lines.append("No study cell was run.")
        return res
    if chosen is None:
        res.lines.append(
            f"**No tested cell reaches the bar**: of the {len(cells)} cells run "
            f"({', '.join(res.studies)}), none has greedy Q-RAN docking with the lower end of "
            f"its 95% interval at {TAKES_LEVEL:.2f} or above. The cells with the highest lower "
            "bounds are in the table below. Untested combinations of departures may do better; "
            "this is a statement about the cells run, not a proof that none exists.")
        return res
    kinds = sorted({departure_kind(k) for k in chosen.departures})
    res.lines.append(
        f"The smallest tested set of departures under which greedy Q-RAN docks with the lower "
        f"end of its 95% interval at or above {TAKES_LEVEL:.2f}: **{chosen.name}** "
        f"({chosen.n_departures} changed field{'s' if chosen.n_departures != 1 else ''}: "
        f"{departures_text(chosen.departures)}; kind: {', '.join(kinds) or 'none'}), "
        f"success {fmt_rate(chosen.rate)}. {len(passing)} of the {len(cells)} cells "
        f"pass{'es' if len(passing) == 1 else ''}.")
    lin = next((s for s in studies if s.linear is not None and s.spec.id == chosen.study), None)
    lin = lin or next((s for s in studies if s.linear is not None), None)
    if lin is None or lin._linear_arrays is None:
        res.lines.append("No study run evaluated the linear controller, so the steps cannot be "
                         "compared with the prior's.")
        return res
    sl, tl = lin._linear_arrays
    sq, tq = chosen.success, chosen.steps_array
    paired = sq is not None and sq.shape == sl.shape
    rl, stl = lin.linear["rate"], lin.linear["steps"]
    mw = mannwhitney_p(per_seed_mean_steps(sq, tq), per_seed_mean_steps(sl, tl))
    if paired:
        d_rate, d_steps = rate_diff(sq, sl), steps_diff(sq, tq, sl, tl)
        v_steps = verdict_effect(*d_steps["ci"], MARGIN_STEPS, -1)
    else:
        d_rate = d_steps = {"diff": math.nan, "ci": [math.nan, math.nan]}
        v_steps = INCONCLUSIVE
    res.rows += [
        Row("Q-RAN − linear: success rate", "+0.20 (10/10 vs 8/10)", fmt_diff(d_rate),
            f"Fisher {fmt_p(fisher_p(chosen.rate['k'], chosen.rate['n'], rl['k'], rl['n']))}",
            verdict_effect(*d_rate["ci"], MARGIN_RATE, +1) if paired else INCONCLUSIVE),
        Row("Q-RAN − linear: steps to the goal", "-53 (405 vs 458)", fmt_diff(d_steps, "+.1f"),
            f"Mann-Whitney (per-seed means) {fmt_p(mw)}", v_steps),
        Row("Q-RAN: steps to the goal", fmt_paper_steps(PAPER_QRAN_2M), fmt_steps(chosen.steps),
            "-", NO_VERDICT),
        Row("linear: steps to the goal", fmt_paper_steps(PAPER_LINEAR_2M), fmt_steps(stl), "-",
            NO_VERDICT),
    ]
    beats = {HOLDS: "greedy Q-RAN **beats** the linear prior's steps",
             FAILS: "greedy Q-RAN does **not** beat the linear prior's steps",
             INCONCLUSIVE: "whether greedy Q-RAN beats the linear prior's steps is "
                           "**inconclusive**"}
    res.lines.append(f"In that cell {beats[v_steps]} (rule (a), margin {MARGIN_STEPS:.0f} steps; "
                     f"linear from `runs/{lin.linear_run}`, the same seeds and poses"
                     f"{'' if paired else ', not paired: other shapes'}).")
    return res


def study_table(res: StudyResult) -> str:
    """One row per cell: departures, greedy Q-RAN's success and steps, neurons, health."""
    lines = ["| cell | departures from the faithful default | Q-RAN success [95% CI] | steps "
             "[95% CI] | neurons [95% CI] | seeds flagged (health) |",
             "|---|---|---|---|---|---|"]
    if res.linear is not None:
        r, s = res.linear["rate"], res.linear["steps"]
        lines.append(_row(
            "linear controller (eq. 15)", f"- (`runs/{res.linear_run}`)",
            f"{fmt(r['rate'])} {fmt_ci(r['ci'])} ({r['k']}/{r['n']})",
            f"{fmt(s['mean'], '.1f')} {fmt_ci(s['ci'], '.1f')}" if s["n"] else "-", "-",
            "-"))
    for c in res.cells:
        h = c.health
        flags = ", ".join(f"{HEALTH_FLAG_WORDS[k]} {fmt(v, '.2f')}" for k, v in h.items()
                          if k != "any" and v > 0)
        health = f"{fmt(h['any'], '.2f')}" + (f" ({flags})" if flags else "") if h else "-"
        neurons = (f"{fmt(c.neurons.get('mean'), '.1f')} {fmt_ci(c.neurons['ci'], '.1f')}"
                   if c.neurons else "-")
        lines.append(_row(
            c.name, f"{len(c.departures)}: {departures_text(c.departures)}",
            f"{fmt(c.rate['rate'])} {fmt_ci(c.rate['ci'])} ({c.rate['k']}/{c.rate['n']})",
            f"{fmt(c.steps['mean'], '.1f')} {fmt_ci(c.steps['ci'], '.1f')}" if c.steps["n"]
            else "-", neurons, health))
    return "\n".join(lines)


def takes_table(cells: Sequence[StudyCell]) -> str:
    lines = ["| cell (study) | departures | kinds | Q-RAN success | 95% CI | steps |",
             "|---|---|---|---|---|---|"]
    for c in cells:
        lines.append(_row(
            f"{c.name} ({c.study})", f"{c.n_departures}: {departures_text(c.departures)}",
            ", ".join(sorted({departure_kind(k) for k in c.departures})) or "-",
            f"{fmt(c.rate['rate'])} ({c.rate['k']}/{c.rate['n']})", fmt_ci(c.rate["ci"]),
            fmt(c.steps["mean"], ".1f")))
    return "\n".join(lines)


def render_studies(studies: Sequence[StudyResult], takes: Sequence[TakesResult]) -> list[str]:
    """The markdown of the studies and of "What it takes" (lines)."""
    out = ["## Studies beyond Section V", ""]
    if not studies:
        out += ["No study was run (`qran reproduce --only "
                f"{','.join(STUDY_IDS)}` runs them; docs/studies.md).", ""]
        return out
    out += ["Studies of the paper's readings, of Table I's numbers and of variants beyond the "
            "paper (`configs/studies/`, docs/studies.md). They are not claims of the paper and "
            "get no verdict; the headline stays the faithful result (claim online-2m). Each "
            "cell is one condition of one part's run; its departures are the fields that differ "
            "from the faithful default (the study's base config). Rates: greedy Q-RAN over "
            "seeds x shared poses, with the union of the Clopper-Pearson and two-way bootstrap "
            "95% intervals; steps over successful episodes, neurons at the end of training, "
            "each with its two-way bootstrap interval.", ""]
    for i, res in enumerate(studies, 1):
        s = res.spec
        out += [f"### S{i}. {s.title} ({s.id}{', ' + res.dynamics if res.dynamics else ''})", "",
                s.statement, "",
                f"Runs {', '.join(f'`runs/{r}`' for r in res.runs)} (`configs/studies/{s.id}"
                f".toml`): {res.seeds} seeds x {res.poses} shared evaluation poses per cell, "
                f"{len(res.cells)} cells.", "", study_table(res), ""]
        out += [f"- {n}" for n in res.notes]
        if res.notes:
            out.append("")
        for fig in res.figures:
            out += [f"![{Path(fig).stem}]({fig})", ""]
    for t in takes:
        out += [f"## What it takes{' (' + t.dynamics + ')' if t.dynamics else ''}", "",
                f"Selection rule: among every study cell run ({', '.join(t.studies)}; "
                f"{t.n_cells} cells), those whose greedy Q-RAN success rate has the lower end of "
                f"its 95% interval at or above {TAKES_LEVEL:.2f}, from about 2 m on the "
                "calibrated profile; of these the one with the fewest departures (changed "
                "fields) from the faithful default, ties to the higher lower bound. Only the "
                "cells run are searched (one departure at a time and the combinations named in "
                "the study files), not every subset. The headline stays the faithful result.",
                ""]
        out += t.lines + [""]
        if t.rows:
            out += [claim_table(ClaimResult(CLAIMS[0], t.dynamics, "takes", rows=t.rows)), ""]
        shown = t.passing[:10] if t.chosen is not None else t.best
        if shown:
            out += [("Passing cells, in the order of the rule:" if t.chosen is not None else
                     "The cells with the highest lower bounds:"), "", takes_table(shown), ""]
    return out


# ---------------------------------------------------------------------------------------------
# Provenance.


def canonical_json(obj: Any) -> str:
    """JSON with sorted keys and no whitespace (the input of ``config_hash``)."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=list)


def config_hash(config_dict: Mapping[str, Any]) -> str:
    """sha256 of the canonical JSON of ``Config.to_dict()``."""
    return hashlib.sha256(canonical_json(config_dict).encode()).hexdigest()


def git_info(cwd: str | os.PathLike | None = None) -> dict[str, Any]:
    """{"commit": HEAD or None, "dirty": working tree differs from HEAD, or None without git}."""
    def run(*args: str) -> str | None:
        try:
            proc = subprocess.run(["git", *args], capture_output=True, text=True, timeout=20,
                                  cwd=cwd)
        except (OSError, subprocess.SubprocessError):
            return None
        return proc.stdout if proc.returncode == 0 else None

    commit = run("rev-parse", "HEAD")
    status = run("status", "--porcelain") if commit else None
    return {"commit": commit.strip() if commit else None,
            "dirty": None if status is None else bool(status.strip())}


VERSION_PACKAGES = ("qran_jax", "jax", "jaxlib", "mujoco", "mujoco-mjx", "optax", "numpy", "scipy",
                    "matplotlib")


def package_versions() -> dict[str, str | None]:
    """Installed versions of the packages the results depend on (None if not installed)."""
    out = {}
    for name in VERSION_PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    return out


def device_info() -> dict[str, Any]:
    """The JAX device the runs used, the XLA flags and the host CPU (``cpu_target``)."""
    import jax

    dev = jax.devices()[0]
    return {"device_kind": dev.device_kind, "platform": dev.platform,
            "device_count": jax.device_count(), "xla_flags": os.environ.get("XLA_FLAGS", ""),
            "cpu": cpu_target.fingerprint()}


def seed_list(root_seed: int, seeds: int) -> str:
    """The seeds of a run in words (``engine.make_setups``: key i = fold_in(key(root), i))."""
    return f"root_seed {root_seed}: seeds 0..{seeds - 1} (key_i = fold_in(key({root_seed}), i))"


# ---------------------------------------------------------------------------------------------
# Markdown.


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _row(*cells: Any) -> str:
    """One Markdown table row of ``cells`` (``_cell`` each)."""
    return "| " + " | ".join(_cell(x) for x in cells) + " |"


def claim_table(res: ClaimResult) -> str:
    lines = ["| | claim | paper | ours (95% interval) | test | verdict |", "|---|---|---|---|---|---|"]
    for r in res.rows:
        lines.append(_row(
            "*" if r.primary else "", r.what, r.paper, r.ours, r.test, r.verdict))
    return "\n".join(lines)


def summary_table(results: Sequence[ClaimResult]) -> str:
    lines = ["| claim | section | dynamics | paper | ours | verdict |",
             "|---|---|---|---|---|---|"]
    for r in results:
        lines.append(_row(
            f"{r.claim.id}: {r.claim.title}", r.claim.section, r.dynamics or "-",
            r.paper or "-", r.ours or "-", f"**{r.verdict}**"))
    return "\n".join(lines)


def differences(results: Sequence[ClaimResult]) -> list[str]:
    """One line per row that does not hold: where our result differs from the paper."""
    out = []
    for res in results:
        for r in res.rows:
            if r.verdict == FAILS:
                out.append(f"- {res.claim.id} ({res.dynamics}): {r.what}: paper {r.paper}; "
                           f"ours {r.ours}.")
    return out


def render_strips(res: ClaimResult) -> list[str]:
    """The markdown of a claim's episode strips (lines): what they are, then each one's line
    and image, then the note on those not drawn."""
    if not res.strips and not res.strip_note:
        return []
    out = []
    if res.strips:
        names = ", ".join(f"{NAMES.get(s.controller, s.controller)} {s.outcome}"
                          for s in res.strips)
        out += [f"Episode strips: {names} (for each controller the first evaluation episode of "
                "the trajectory seeds that reached the goal and the first that did not, "
                "replayed with the run's saved networks; frames from the first step to the "
                "last, one below the other).", ""]
    for s in res.strips:
        out += [f"**{NAMES.get(s.controller, s.controller)} {s.outcome}**: {s.text}.", ""]
        if s.path:
            out += [f"![{Path(s.path).stem}]({s.path})", ""]
    if res.strip_note:
        out += [res.strip_note, ""]
    return out


def render(results: Sequence[ClaimResult], provenance: Mapping[str, Any],
           runs_meta: Sequence[Mapping[str, Any]], command: str = "",
           studies: Sequence[StudyResult] | None = None,
           takes: Sequence[TakesResult] = ()) -> str:
    """REPORT.md: the verdict table, the rule, one section per claim, the differences from the
    paper and the provenance.

    Args:
      results: one ``ClaimResult`` per claim and dynamics, every claim present (not run ones
        included).
      provenance: ``git``, ``versions``, ``device`` (``device_info``), ``wall_s``,
        ``compile_cache`` and ``profile`` of the invocation.
      runs_meta: per run: ``run``, ``claim``, ``dynamics``, ``profile``, ``config_hash``,
        ``seeds``, ``root_seed``, ``eval_poses``, ``wall_s``, ``device_kind``.
      studies, takes: the studies run (``analyze_study``) and "What it takes"
        (``analyze_what_it_takes``), after the claims; None leaves the studies' section out.
    """
    seeds = sorted({m["seeds"] for m in runs_meta}) if runs_meta else []
    out = ["# Section V of the Q-RAN paper, reproduced over seeds", ""]
    out.append(
        f"Every claim of Section V tested over {', '.join(map(str, seeds)) or 'no'} seeds per "
        f"condition (the paper: 10 trials per controller, one training run), profile "
        f"`{provenance.get('profile', '?')}`. Table I parameters and the profile as given; "
        "nothing was retuned to match the paper. Where a result differs from the paper the "
        "verdict says so, with the measured cause where a probe gives one.")
    if command:
        out += ["", f"Command: `{command}`"]
    out += ["", "## Verdicts", "", summary_table(results), "", "## The rule", "", RULE, "",
            "## Statistics", "", METHODS, ""]
    for i, res in enumerate(results, 1):
        c = res.claim
        out += [f"## {i}. {c.title} ({c.id}, Section {c.section}"
                f"{', ' + res.dynamics if res.dynamics else ''})", "", f"Paper: {c.statement}", ""]
        if res.run is None:
            out += ["Not run in this reproduction (`qran reproduce --only` left it out).", ""]
            continue
        meta = next((m for m in runs_meta if m["run"] == res.run), None)
        if meta:
            out += [f"Run `runs/{res.run}` (`configs/paper/{c.id}.toml`): {meta['seeds']} seeds "
                    f"x {meta.get('eval_poses', '?')} shared evaluation poses, "
                    f"{meta.get('dynamics', '?')} dynamics, profile `{meta.get('profile', '?')}`.",
                    ""]
        out += [claim_table(res), "", f"**Verdict: {res.verdict}.**", ""]
        out += [f"- {n}" for n in res.notes]
        if res.notes:
            out.append("")
        for fig in res.figures:
            out += [f"![{Path(fig).stem}]({fig})", ""]
        out += render_strips(res)
    if studies is not None:
        out += render_studies(studies, takes)
    diffs = differences(results)
    out += ["## Where the results differ from the paper", ""]
    out += diffs or ["No row of this reproduction contradicts the paper."]
    out += ["", "The causes measured so far are in the claims' notes (evaluation failures by "
            "cause, the policy probe of docs/probes.md) and in README.md / docs/paper-notes.md.",
            "", "## Provenance", ""]
    git = provenance.get("git") or {}
    dev = provenance.get("device") or {}
    vers = provenance.get("versions") or {}
    out += [f"- git commit: {git.get('commit') or 'unknown (no git)'}"
            + ("" if git.get("dirty") is None else
               f", working tree {'dirty' if git['dirty'] else 'clean'}"),
            "- versions: " + ", ".join(f"{k} {v}" for k, v in vers.items()),
            f"- device: {dev.get('device_kind', '?')} ({dev.get('platform', '?')}, "
            f"{dev.get('device_count', '?')} device(s)); XLA_FLAGS="
            f"`{dev.get('xla_flags', '') or '(unset)'}`",
            "- host CPU: " + (cpu_target.describe(dev["cpu"]) if dev.get("cpu") else "not recorded")
            + " (CPU runs are bit-identical only on the same instruction set and jaxlib)",
            f"- JAX persistent compilation cache: {provenance.get('compile_cache') or 'off'}",
            f"- wall time: {fmt(provenance.get('wall_s'), '.1f')} s for this invocation; "
            f"{fmt(sum(m.get('wall_s') or 0.0 for m in runs_meta), '.1f')} s for the runs "
            "(sum of the table's last column, compilation included)", ""]
    out += ["| run | config sha256 | seeds | dynamics | profile | device | wall s |",
            "|---|---|---|---|---|---|---|"]
    for m in runs_meta:
        out.append(f"| {m['run']} | `{m['config_hash'][:16]}` | "
                   f"{_cell(seed_list(m['root_seed'], m['seeds']))} | {m.get('dynamics', '?')} | "
                   f"{m.get('profile', '?')} | {m.get('device_kind', '?')} | "
                   f"{fmt(m.get('wall_s'), '.1f')} |")
    out.append("")
    return "\n".join(out)
