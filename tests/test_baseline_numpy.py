"""The vectorized NumPy learner of experiments/baseline_numpy.py against B sequential runs.

Each agent b of the vectorized learner gets what an independent batch-1 run gets: its start
poses (``PerAgentStarts``, one Generator per agent seeded as the batch-1 env) and its
exploration draws (one pre-drawn table [T, B], column b for run b). The environment then moves
both alike, so trajectories must agree to round-off and the learners must agree to the float
tolerance of their dtype. Table I's eta0 = 0.3 makes the LMS amplify round-off (float64 1e-17
differences reach ~1e-1 within ~1000 steps of some runs), so the runs are short (600 steps) and
the start poses near (0.5 m, t_max 200): goals, failures and time-outs all happen in that time.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from qran_jax.learn import qlearning, ran
from qran_jax.tasks import docking

ROOT = Path(__file__).resolve().parents[1]
B, T = 6, 600
SEEDS = [10 + b for b in range(B)]
PARAMS = dataclasses.replace(
    docking.EnvParams(), t_max=200, start_distance_m=0.5, position_angle_range_deg=(-40.0, 40.0),
    heading_offset_range_deg=(-50.0, 50.0))
Q_CFG, RAN_CFG = qlearning.QConfig(), ran.RANConfig()


def _load(name: str):
    """Imports ``experiments/<name>.py`` by path (experiments/ is not a package)."""
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, ROOT / "experiments" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


bn = _load("baseline_numpy")
bench_envs = _load("bench_envs")


def explore_table(seed: int = 99) -> np.ndarray:
    """[T, B] pre-drawn exploration of eq. (3): a random action, or -1 where the prior acts."""
    rng = np.random.default_rng(seed)
    explore = rng.random((T, B)) < Q_CFG.epsilon0
    return np.where(explore, rng.integers(len(Q_CFG.actions), size=(T, B)), -1)


def stack(trace: list, column: int):
    """A run's ``Step`` trace as one ``Step`` of [T] arrays (agent ``column``)."""
    return bn.Step(*(np.stack(field)[:, column] for field in zip(*trace, strict=True)))


@pytest.fixture(scope="module")
def sequential() -> list:
    """(net, Step of [T] arrays) of B independent batch-1 runs, run b on column b's draws."""
    table, runs = explore_table(), []
    for b, seed in enumerate(SEEDS):
        draws = iter(table[:, b])

        def draw(draws=draws) -> int | None:
            a = int(next(draws))
            return None if a < 0 else a

        env, net, trace = bench_envs.NumpyDocking(PARAMS, 1, seed), bn.NumpyRAN(RAN_CFG), []
        bn.run_sequential(T, env, net, draw, Q_CFG, trace)
        runs.append((net, stack(trace, 0)))
    return runs


def vectorized(dtype: str, span: str = "active") -> tuple:
    """(VecRAN, Step of [T, B] arrays, VecStats) of one batch run on the same draws."""
    starts = bn.PerAgentStarts(bench_envs.constants(PARAMS).start, SEEDS)
    env = bench_envs.NumpyDocking(PARAMS, B, seed=0, start_draws=starts)
    net, trace, rows = bn.VecRAN(RAN_CFG, B, dtype, span), [], iter(explore_table())
    stats = bn.run_batch(T, env, net, lambda: next(rows), Q_CFG, trace)
    return net, bn.Step(*(np.stack(field) for field in zip(*trace, strict=True))), stats


def test_the_runs_cover_every_branch(sequential):
    """The comparison means something: resets of all kinds, growth, LMS and exploration."""
    steps = [s for _, s in sequential]
    goals = sum(int((s.terminated & (s.reward > 0)).sum()) for s in steps)
    failures = sum(int((s.terminated & (s.reward < 0)).sum()) for s in steps)
    timeouts = sum(int(s.truncated.sum()) for s in steps)
    assert goals > 0 and failures > 0 and timeouts > 0, (goals, failures, timeouts)
    counts = [net.count for net, _ in sequential]
    assert max(counts) >= 4 and min(counts) < max(counts)  # growth, and ragged nets to mask
    assert all(np.count_nonzero(s.error) > T - 10 for s in steps)  # the nets learn every step
    assert (explore_table() >= 0).mean() == pytest.approx(Q_CFG.epsilon0, abs=0.03)


@pytest.mark.parametrize("dtype, tol", [("float64", 1e-8), ("float32", 2e-3)])
def test_vectorized_matches_independent_sequential_runs(sequential, dtype, tol):
    net, steps, stats = vectorized(dtype)
    assert net.weights.dtype == np.dtype(dtype) and net.centers.shape == (B, 512, 3)
    assert stats.batch == B and stats.steps == T
    assert stats.episodes == sum(int((s.terminated | s.truncated).sum()) for _, s in sequential)
    assert stats.goals == sum(int((s.terminated & (s.reward > 0)).sum()) for _, s in sequential)
    assert np.isfinite(steps.error).all() and np.isfinite(net.weights).all()
    assert stats.max_neurons == max(net.count for net, _ in sequential), net.count
    for b, (seq_net, seq) in enumerate(sequential):
        # The env does not depend on the learner (the linear prior acts): same trajectory.
        np.testing.assert_allclose(steps.obs[:, b], seq.obs, rtol=0, atol=1e-12)
        for field in ("action", "reward", "terminated", "truncated", "neurons"):
            np.testing.assert_array_equal(getattr(steps, field)[:, b], getattr(seq, field),
                                          err_msg=f"agent {b}: {field}")
        np.testing.assert_allclose(steps.error[:, b], seq.error, rtol=0, atol=tol)
        k = seq_net.count
        assert net.count[b] == k and net.n[b] == seq_net.n == T
        assert bool(net.saturated[b]) == seq_net.saturated
        np.testing.assert_allclose(net.centers[b, :k], seq_net.centers[:k], rtol=0, atol=tol)
        np.testing.assert_allclose(net.widths[b, :k], seq_net.widths[:k], rtol=0, atol=tol)
        np.testing.assert_allclose(net.weights[b, :k], seq_net.weights[:k], rtol=0, atol=tol)
        np.testing.assert_allclose(net.bias[b], seq_net.bias, rtol=0, atol=tol)
        assert net.d[b] == pytest.approx(seq_net.d, rel=1e-12)
        # Slots past the count stay as initialized: masked out of every update.
        assert not net.weights[b, k:].any() and not net.centers[b, k:].any()
        assert (net.widths[b, k:] == 1).all()


@pytest.mark.parametrize("capacity", [512, 5])
def test_vec_ran_matches_numpy_ran_per_sample(capacity):
    """B RANs on B random streams, sample by sample: errors, growth, the d schedule, saturation.

    Random inputs insert often while d decays (eq. 11), so an off-by-one in the schedule or a
    wrong slot shows; capacity 5 fills up and exercises the refusal (``saturated``).
    """
    cfg, n = dataclasses.replace(RAN_CFG, capacity=capacity), 120
    rng = np.random.default_rng(5)
    xs = rng.uniform(0, 1, (n, B, 3))
    ys = np.sin(3 * xs[..., 0]) * np.cos(2 * xs[..., 1]) + 0.3 * xs[..., 2]
    nets, vec = [bn.NumpyRAN(cfg) for _ in range(B)], bn.VecRAN(cfg, B, "float64")
    for x, y in zip(xs, ys, strict=True):
        want = [net.update(x[b], y[b]) for b, net in enumerate(nets)]
        np.testing.assert_allclose(vec.update(x, y), want, rtol=0, atol=1e-8)
        np.testing.assert_array_equal(vec.count, [net.count for net in nets])
        np.testing.assert_allclose(vec.d, [net.d for net in nets], rtol=1e-14)
    np.testing.assert_array_equal(vec.saturated, [net.saturated for net in nets])
    assert vec.count.max() == capacity if capacity == 5 else vec.count.min() > 5
    assert vec.saturated.all() == (capacity == 5)
    probe = rng.uniform(0, 1, (B, 2, 3))
    np.testing.assert_allclose(vec.predict(probe), [net.predict(p) for net, p in
                                                    zip(nets, probe, strict=True)], atol=1e-8)


def test_capacity_span_matches_active_span():
    """Masking over the whole padded capacity gives the active-prefix result."""
    active, steps, _ = vectorized("float64", "active")
    full, steps_full, _ = vectorized("float64", "capacity")
    np.testing.assert_array_equal(steps_full.neurons, steps.neurons)
    np.testing.assert_allclose(steps_full.error, steps.error, rtol=0, atol=1e-8)
    np.testing.assert_allclose(full.weights, active.weights, rtol=0, atol=1e-8)
    np.testing.assert_allclose(full.centers, active.centers, rtol=0, atol=1e-8)


def test_run_vectorized_reports_a_benchmark_row():
    row = bn.run_vectorized(8, 60, seed=1)
    assert {"agent_steps_per_s", "batch", "steps", "seconds", "dtype"} <= row.keys()
    assert (row["batch"], row["steps"], row["agent_steps"], row["dtype"]) == (8, 60, 480,
                                                                              "float32")
    assert row["seconds"] > 0
    assert row["agent_steps_per_s"] == pytest.approx(480 / row["seconds"])
    assert row["mean_neurons"] >= 1  # every agent got at least its first neuron
    with pytest.raises(ValueError, match="span"):
        bn.VecRAN(RAN_CFG, 2, span="all")


def test_cli_vectorized_prints_agent_steps(capsys):
    bn.main(["--vectorized", "--batch", "4,8", "--steps", "20"])
    out = capsys.readouterr().out
    assert out.count("agent-steps/s") == 2 and "batch      8" in out


def test_sequential_results_pinned():
    """The sequential learner's seed-0 run (unchanged by the vectorized learner's refactor)."""
    s = bn.train(1000, 0)
    assert (s.steps, s.episodes, s.goals, s.neurons) == (1000, 2, 2, 3)
