"""Tests of ``qran_jax.study.basis_cost`` and the basis claim's own-cost rows."""

import numpy as np

from qran_jax.learn import ran
from qran_jax.study import basis_cost, verdicts
from qran_jax.study.claim_analyses import basis_cost_rows


def test_measure_times_both_bases_per_slot_alternately():
    cost = basis_cost.measure(ran.RANConfig(input_dim=3), batch=2, capacity=16, samples=4,
                              repeats=3)
    assert (cost["capacity"], cost["batch"], cost["samples"]) == (16, 2, 4)
    for b in basis_cost.BASES:
        assert len(cost["ns_per_slot"][b]) == 3 and all(t > 0 for t in cost["ns_per_slot"][b])


def _cost(gaussian, quadratic):
    return {"capacity": 256, "batch": 64, "samples": 200,
            "ns_per_slot": {"gaussian": gaussian, "quadratic": quadratic}}


def test_the_rows_give_the_saving_and_judge_it_by_the_speed_margin():
    g = [10.0, 10.4, 9.8, 10.1, 10.2]
    half = basis_cost_rows(_cost(g, list(np.asarray(g) / 2)))
    assert "+50.0%" in half[0].ours and half[0].verdict == verdicts.HOLDS
    assert not half[0].primary  # the claim's verdict stays with the training-step row
    assert "10.10 (median of 5)" in half[1].ours and "5.05" in half[2].ours
    slower = basis_cost_rows(_cost(g, list(2 * np.asarray(g))))
    assert "-100.0%" in slower[0].ours and slower[0].verdict == verdicts.FAILS
    assert basis_cost_rows(None) == [] and basis_cost_rows({}) == []
