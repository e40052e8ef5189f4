"""Health measures: the return range, constructed nets with centres outside the box and Q outside
the range, the training counters, and the arrays and summaries of a tiny run."""

from __future__ import annotations

import itertools
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from qran_jax.learn import learner_health, qlearning, ran
from qran_jax.run import config as C
from qran_jax.run import engine, policy_probe, results
from qran_jax.tasks import docking
from qran_jax.tasks.docking.task import TASK as DOCKING

ROOT = Path(__file__).resolve().parents[1]
RAN = ran.RANConfig(capacity=8, input_dim=3)
Q = qlearning.QConfig()
ENV = docking.EnvParams()


def net_with(centres, weights, bias=0.0, width=0.3) -> ran.RANState:
    """A Q-network whose first len(centres) slots are active."""
    centres = np.asarray(centres, np.float32)
    n = len(centres)
    net = ran.init(RAN)
    return net._replace(centers=net.centers.at[:n].set(centres),
                        widths=net.widths.at[:n].set(width),
                        weights=net.weights.at[:n].set(np.asarray(weights, np.float32)),
                        bias=jnp.float32(bias), count=jnp.int32(n))


def train_log(failures=0, insertions=0, q_outside=0, max_abs_q=0.0, steps=100):
    return learner_health.HealthLog(jnp.int32(steps), jnp.int32(failures), jnp.int32(insertions),
                               jnp.int32(q_outside), jnp.float32(max_abs_q))


def returns(rewards, gamma):
    return sum(gamma**t * r for t, r in enumerate(rewards))


def test_return_bounds_terminal_timeout_is_the_convex_hull():
    """Every episode's return lies in [min(c, r_g, r_f), max(...)]; the ends are reached."""
    q = qlearning.QConfig(timeout="terminal")
    lo, hi = (float(v) for v in learner_health.return_bounds(q, docking.reward_levels(ENV)))
    assert lo == pytest.approx(-0.2) and hi == pytest.approx(1.0)
    for length, end in itertools.product((1, 2, 10, 100, 1000), (1.0, -0.2)):
        g = returns([-0.001] * (length - 1) + [end], 0.99)
        assert lo - 1e-6 <= g <= hi + 1e-6
    # with a step cost larger than the failure reward's share, c = r_s / (1 - gamma) is the low end
    env = docking.EnvParams(reward_step=-0.01)
    lo2, _ = learner_health.return_bounds(q, docking.reward_levels(env))
    assert float(lo2) == pytest.approx(-1.0)
    assert returns([-0.01] * 3000, 0.99) == pytest.approx(-1.0, abs=1e-6)


def test_return_bounds_bootstrap_covers_repeated_timeouts():
    """Brute force: time-outs at least t_max apart, then a goal or failure; lo is nearly tight."""
    gamma, t_max = 0.9, 3
    env = docking.EnvParams(t_max=t_max)
    q = qlearning.QConfig(gamma=gamma, timeout="bootstrap")
    lo, hi = (float(v) for v in learner_health.return_bounds(q, docking.reward_levels(env)))
    worst, best = np.inf, -np.inf
    for length in range(1, 11):
        for outs in itertools.product((False, True), repeat=length - 1):
            at = [t for t, o in enumerate(outs) if o]
            if any(b - a < t_max for a, b in itertools.pairwise(at)):
                continue
            steps = [-0.2 if o else -0.001 for o in outs]
            for end in (1.0, -0.2):
                g = returns(steps + [end], gamma)
                worst, best = min(worst, g), max(best, g)
    assert lo - 1e-6 <= worst and best <= hi + 1e-6 and best == pytest.approx(1.0)
    # with Table I (gamma^t_max ~ 4e-5) a time-out then a failure nearly reaches the bound
    lo_paper = float(learner_health.return_bounds(Q, docking.reward_levels(ENV))[0])
    assert lo_paper <= returns([-0.2, -0.2], 0.99) < lo_paper + 2e-3
    k = qlearning.QConfig(gamma=gamma, reward_scale=4.0)
    np.testing.assert_allclose(learner_health.return_bounds(k, docking.reward_levels(env)),
                               [4 * lo, 4 * hi], rtol=1e-6)


def test_constructed_net_outside_the_box_and_range_is_flagged():
    # one neuron at the grid node alpha = beta = 0 (x = 0.5, 0.5), u = -8, with Q = 3 there;
    # the other centred outside the box
    sick = net_with([[0.5, 0.5, 0.0], [1.5, 0.5, 1.0]], [3.0, 0.1], width=0.05)
    h = policy_probe.health(DOCKING, RAN, sick, Q, ENV, train_log(), n_grid=9)
    assert float(h["max_abs_q"]) == pytest.approx(3.0, rel=1e-5)
    # one grid point of 9 x 9 x 2 lies outside (the neuron is narrow)
    assert float(h["q_outside_grid"]) == pytest.approx(1 / 162)
    assert bool(h["flag_centres_outside"]) and bool(h["flag_q_outside"])
    assert bool(h["flag_max_abs_q"]) and not bool(h["flag_no_failure_insertion"])
    healthy = net_with([[0.5, 0.5, 0.0], [0.2, 0.9, 1.0]], [0.3, -0.1], bias=0.1)
    h = policy_probe.health(DOCKING, RAN, healthy, Q, ENV, train_log(), n_grid=9)
    assert float(h["q_outside_grid"]) == 0.0 and float(h["max_abs_q"]) < 0.5
    assert not any(bool(h[k]) for k in h if k.startswith("flag_"))
    # below the range: Q = -0.5 < -0.399 - tol
    low = net_with([[0.5, 0.5, 1.0]], [-0.5], width=0.05)
    h = policy_probe.health(DOCKING, RAN, low, Q, ENV, train_log(), n_grid=9)
    assert bool(h["flag_q_outside"]) and not bool(h["flag_max_abs_q"])  # |Q| = 0.5 < 1 + tol


def test_non_finite_q_and_training_counters_are_flagged():
    nan_net = net_with([[0.5, 0.5, 0.0]], [np.nan])
    h = policy_probe.health(DOCKING, RAN, nan_net, Q, ENV, train_log(), n_grid=5)
    assert np.isnan(float(h["max_abs_q"])) and bool(h["flag_max_abs_q"])
    empty = ran.init(RAN)
    h = policy_probe.health(DOCKING, RAN, empty, Q, ENV, train_log(failures=3, q_outside=7, max_abs_q=2.0,
                                                         steps=70), n_grid=5)
    assert bool(h["flag_no_failure_insertion"]) and bool(h["flag_q_outside"])
    assert bool(h["flag_max_abs_q"]) and float(h["q_outside_train"]) == pytest.approx(0.1)
    h = policy_probe.health(DOCKING, RAN, empty, Q, ENV, train_log(failures=3, insertions=1), n_grid=5)
    assert not bool(h["flag_no_failure_insertion"])
    grid = ran.RANConfig(capacity=8, growth="fixed_grid")
    h = policy_probe.health(DOCKING, grid, empty, Q, ENV, train_log(failures=3), n_grid=5)
    assert not bool(h["flag_no_failure_insertion"])  # a baseline that never grows


def test_update_health_counts():
    bounds = learner_health.return_bounds(Q, docking.reward_levels(ENV))
    h = learner_health.init_health()
    h = learner_health.update_health(h, jnp.array([0.5, 1.005]), jnp.bool_(True), jnp.bool_(True),
                                bounds)  # within the tolerance
    h = learner_health.update_health(h, jnp.array([0.5, 2.0]), jnp.bool_(True), jnp.bool_(False),
                                bounds)
    h = learner_health.update_health(h, jnp.array([jnp.nan, -0.1]), jnp.bool_(False), jnp.bool_(True),
                                bounds)
    assert [int(x) for x in h[:4]] == [3, 2, 1, 1]
    assert float(h.max_abs_q) == 2.0


def test_health_lines_name_the_flags():
    summary = [{"condition": 0, "train": {"health_return_bounds": [-0.399, 1.0],
                                          "health_centres_outside_flagged_fraction": 0.75,
                                          "health_q_outside_flagged_fraction": 0.0}},
               {"condition": 1, "train": {"health_return_bounds": [-0.399, 1.0],
                                          "health_centres_outside_flagged_fraction": 0.0}}]
    lines = results.health_lines(summary)
    assert lines == ["health: condition 0: some of the learner's neurons are centred "
                     "outside the input box on 75 % of the seeds (returns lie in [-0.399, "
                     "1.000]). For the faithful Q-RAN (approximator 'ran') this is its known "
                     "failure (README, 'The result'); what each flag means: docs/outputs.md, "
                     "'health'."]
    one = [{"condition": 0, "train": {"health_return_bounds": [-0.399, 1.0],
                                      "health_q_outside_flagged_fraction": 1.0,
                                      "health_max_abs_q_flagged_fraction": 1.0}}]
    assert results.health_lines(one)[0].startswith(
        "health: the learner's Q-values left the range a discounted return can reach on every "
        "seed; the learner's largest |Q| lies beyond that range on every seed (returns lie in "
        "[-0.399, 1.000]).")


def test_console_table_ends_with_a_plain_line_per_controller():
    ev = {"linear": {"success_rate": 1.0, "success_ci95": [1.0, 1.0], "episodes": 640,
                     "successes": 640, "steps_mean": 496.6, "steps_ci95": [496.2, 497.1]},
          "qran": {"success_rate": 0.0, "success_ci95": [0.0, 0.0], "episodes": 640,
                   "successes": 0, "steps_mean": float("nan"), "steps_ci95": [None, None]}}
    summary = [{"condition": 0, "labels": {}, "eval": ev,
                "train": {"final_neurons_mean": 34.2, "health_return_bounds": [-0.399, 1.0],
                          "health_q_outside_flagged_fraction": 1.0}}]
    text = results.console_table(summary).splitlines()
    assert "496.6 [496.2, 497.1]" in text[2]  # the mean and its interval, one decimal each
    assert text[-3:-1] == ["linear: reached the goal in 1.000 [1.000, 1.000] of its 640 "
                           "evaluation episodes, in 496.6 [496.2, 497.1] steps",
                           "qran: reached the goal in none of its 640 evaluation episodes"]
    assert text[-1].startswith("health: the learner's Q-values left the range")


def test_engine_writes_health_arrays_and_counts_failures():
    """Greedy on Q (prior "none") turns one way and fails fast: failures are counted."""
    sets = ["experiment.train_episodes=3", "experiment.eval_poses=1", "experiment.chunk_steps=300",
            "experiment.trajectory_seeds=1", "env.sensing='ideal'", "env.dynamics='kinematic'",
            "ran.capacity=64", "experiment.seeds=2", "env.t_max=300", "qlearning.prior='none'"]
    res = engine.run(C.load(ROOT / "configs" / "quickstart.toml", sets), progress=False)
    arrays = results.metrics_arrays(res)
    for name in engine.HEALTH_NAMES:
        assert arrays[f"health_{name}"].shape == (1, 2), name
    np.testing.assert_allclose(arrays["health_return_bounds"][0], [-0.2 - 0.199 / (1 - 0.99**300),
                                                                    1.0], rtol=1e-5)
    failed = ~res.train.success[0]
    short = failed & (res.train.steps[0] < 300)
    assert (arrays["health_failures"][0] >= short.sum(1)).all()
    assert (arrays["health_failures"][0] <= failed.sum(1)).all() and short.sum() > 0
    assert (arrays["health_failure_insertions"] <= arrays["health_failures"]).all()
    np.testing.assert_array_equal(arrays["health_flag_no_failure_insertion"],
                                  (arrays["health_failures"] > 0)
                                  & (arrays["health_failure_insertions"] == 0))
    train = results.summarize(res)[0]["train"]
    assert train["health_failures_mean"] == pytest.approx(arrays["health_failures"].mean())
    for flag in results.HEALTH_FLAGS:
        assert train[f"health_{flag}_flagged_fraction"] == pytest.approx(
            arrays[f"health_flag_{flag}"].mean())


def test_a_tiny_runs_printed_summary(tiny_run, capsys):
    """What `qran run` prints at its end, for a real (tiny) run: the table with each value and
    its interval in the same decimals, a plain line per controller, the health sentence."""
    import json

    from qran_jax.base import numfmt

    summary = json.loads((tiny_run / "summary.json").read_text())
    lines = results.console_table(summary).splitlines()
    ev = summary[0]["eval"]["qran"]
    row = next(ln for ln in lines if ln.split()[1:2] == ["qran"])
    assert numfmt.value_ci(ev["success_rate"], ev["success_ci95"]) in row
    plain = [ln for ln in lines if ln.startswith("qran: reached the goal in ")]
    assert len(plain) == 1 and f"of its {ev['episodes']} evaluation episodes" in plain[0]
    flagged = any((summary[0]["train"].get(f"health_{n}_flagged_fraction") or 0) > 0
                  for n in results.HEALTH_FLAGS)
    health = [ln for ln in lines if ln.startswith("health: ")]
    assert len(health) == int(flagged)
    if flagged:
        assert health[0].endswith("what each flag means: docs/outputs.md, 'health'.")
