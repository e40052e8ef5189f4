"""The verdict rule (study/verdicts.py) on inputs with known answers."""

from __future__ import annotations

import math

import pytest

from qran_jax.study import verdicts
from qran_jax.study.verdicts import FAILS, HOLDS, INCONCLUSIVE


@pytest.mark.parametrize("ci, margin, direction, want", [
    ((0.10, 0.30), 0.05, +1, HOLDS),          # the whole interval on the claimed side
    ((-0.30, -0.10), 0.05, -1, HOLDS),        # fewer steps claimed and found
    ((-0.10, 0.04), 0.05, +1, FAILS),         # cannot reach the margin
    ((0.01, 0.04), 0.05, +1, FAILS),          # real but negligible
    ((5.0, 20.0), 10.0, -1, FAILS),           # reversed: more steps
    ((-0.10, 0.20), 0.05, +1, INCONCLUSIVE),  # straddles zero
    ((0.0, 0.20), 0.05, +1, INCONCLUSIVE),    # touches zero
    ((math.nan, 0.2), 0.05, +1, INCONCLUSIVE),
])
def test_verdict_effect(ci, margin, direction, want):
    assert verdicts.verdict_effect(*ci, margin, direction) == want


@pytest.mark.parametrize("ci, direction, want", [
    ((-0.10, 0.03), +1, HOLDS), ((0.06, 0.20), +1, FAILS), ((0.00, 0.10), +1, INCONCLUSIVE),
    ((-0.20, -0.06), -1, FAILS), ((math.nan, math.nan), +1, INCONCLUSIVE),
])
def test_verdict_no_gain(ci, direction, want):
    assert verdicts.verdict_no_gain(*ci, 0.05, direction) == want


@pytest.mark.parametrize("ours, paper, want", [
    ((0.60, 0.80), (0.444, 0.975), HOLDS), ((0.999, 1.0), (0.444, 0.975), FAILS),
    ((0.90, 1.00), (0.444, 0.975), INCONCLUSIVE), ((0.0, 0.1), (0.692, 1.0), FAILS),
    ((0.444, 0.975), (0.444, 0.975), HOLDS), ((math.nan, 1.0), (0.4, 0.9), INCONCLUSIVE),
])
def test_verdict_match(ours, paper, want):
    assert verdicts.verdict_match(ours, paper) == want


@pytest.mark.parametrize("x, q_lo, q_hi, limit, want", [
    (263, 200.0, 300.0, None, HOLDS), (263, 20.0, 60.0, None, FAILS),
    (263, 300.0, 400.0, None, FAILS), (30, 5.0, 20.0, 23, FAILS),  # ours reach it sooner
    (30, None, None, 23, INCONCLUSIVE),  # censored at 23 < 30: unknown
    (10, None, None, 23, FAILS),         # < 2.5% of seeds by 23 episodes, the paper's at 10
    (30, 10.0, None, 23, INCONCLUSIVE), (20, 10.0, None, 23, HOLDS),
    (5, 10.0, None, 23, FAILS), (263, None, None, None, INCONCLUSIVE),
])
def test_verdict_within(x, q_lo, q_hi, limit, want):
    assert verdicts.verdict_within(x, q_lo, q_hi, limit) == want


def test_combine():
    assert verdicts.combine([HOLDS, HOLDS]) == HOLDS
    assert verdicts.combine([HOLDS, INCONCLUSIVE]) == INCONCLUSIVE
    assert verdicts.combine([INCONCLUSIVE, FAILS, HOLDS]) == FAILS
    assert verdicts.combine([]) == INCONCLUSIVE
    assert verdicts.RULE.count("holds if") >= 4  # the rule's text names each case
