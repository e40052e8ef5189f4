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
    assert half[0].primary and not half[1].primary  # Section III's claim: the basis's cost
    assert "10.10 (median of 5)" in half[1].ours and "5.05" in half[2].ours
    slower = basis_cost_rows(_cost(g, list(2 * np.asarray(g))))
    assert "-100.0%" in slower[0].ours and slower[0].verdict == verdicts.FAILS
    assert basis_cost_rows(None) == [] and basis_cost_rows({}) == []


def test_the_own_cost_is_the_basis_claims_primary_row(tmp_path):
    """With the own cost measured, the claim's verdict follows it, not the whole step's."""
    import json

    from fake_runs import claim_runs

    from qran_jax.run import results
    from qran_jax.study import claim_analyses

    path = claim_runs(tmp_path)["basis"]  # its whole training step is 50% faster quadratic
    meta = json.loads((path / "config.json").read_text())
    meta["reproduce"]["basis_cost"] = _cost([10.0, 10.2, 9.9], [12.0, 12.1, 11.8])
    (path / "config.json").write_text(json.dumps(meta))
    res = claim_analyses.analyze("basis", {"basis": results.load_run(path)}, "kinematic")
    primary = [r for r in res.rows if r.primary]
    assert [r.what for r in primary] == [
        "the basis's own cost: time saved per slot of a RAN update at equal capacity"]
    assert res.verdict == verdicts.FAILS and "-19.3%" in res.ours
    step = next(r for r in res.rows if r.what.startswith("wall time saved per training step"))
    assert step.verdict == verdicts.HOLDS and not step.primary
