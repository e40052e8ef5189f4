"""The Q-function probe: outside-box share, Q grid, greedy and prior maps, agreement, engine arrays."""

from __future__ import annotations

from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from qran_jax.learn import qlearning, ran
from qran_jax.run import config as C
from qran_jax.run import engine, policy_probe
from qran_jax.tasks import docking
from qran_jax.tasks.docking import controllers

ROOT = Path(__file__).resolve().parents[1]
RAN = ran.RANConfig(capacity=8, input_dim=3)
Q = qlearning.QConfig()
ENV = docking.EnvParams()
GAINS = controllers.ControllerParams()


def net_with(centres, weights, bias=0.0, widths=None) -> ran.RANState:
    """A Q-network whose first len(centres) slots are active, the padded rest zeros."""
    centres = np.asarray(centres, np.float32)
    n = len(centres)
    net = ran.init(RAN)
    widths = np.full(n, 0.3, np.float32) if widths is None else np.asarray(widths, np.float32)
    return net._replace(centers=net.centers.at[:n].set(centres),
                        widths=net.widths.at[:n].set(widths),
                        weights=net.weights.at[:n].set(np.asarray(weights, np.float32)),
                        bias=jnp.float32(bias), count=jnp.int32(n))


def test_centres_outside_box_counts_active_neurons_only():
    net = net_with([[0.2, 0.5, 0.0], [1.2, 0.5, 1.0], [0.5, 0.5, 1.0]], [1.0, -1.0, 0.5])
    # padded (inactive) slots far outside the box do not count
    net = net._replace(centers=net.centers.at[3:].set(-5.0))
    assert float(policy_probe.centres_outside_box(RAN, net)) == pytest.approx(1 / 3)
    assert float(policy_probe.centres_outside_box(RAN, ran.init(RAN))) == 0.0
    inside = net_with([[0.0, 1.0, 0.5]], [1.0])  # on the box's faces is inside
    assert float(policy_probe.centres_outside_box(RAN, inside)) == 0.0
    below = net_with([[0.5, -1e-3, 0.5], [0.5, 0.5, 0.5]], [1.0, 1.0])
    assert float(policy_probe.centres_outside_box(RAN, below)) == pytest.approx(0.5)


NET = net_with([[0.3, 0.6, 0.0], [0.7, 0.2, 1.0], [0.5, 0.5, 0.0]], [0.8, -0.6, 0.4], bias=0.1,
               widths=[0.3, 0.4, 0.2])


def test_q_grid_equals_q_values_point_by_point():
    q, alpha, beta = (np.asarray(x) for x in policy_probe.q_grid(RAN, NET, Q, ENV, 9))
    assert q.shape == (9, 9, 2) and alpha.shape == beta.shape == (9,)
    np.testing.assert_allclose(alpha[[0, 4, -1]], [-80.0, 0.0, 80.0])
    np.testing.assert_allclose(beta[[0, 4, -1]], [-60.0, 0.0, 60.0])
    for i, j in [(0, 0), (4, 4), (8, 0), (2, 7), (6, 3)]:
        obs = jnp.array([0.0, alpha[i], beta[j]])
        expected = qlearning.q_values(RAN, NET, Q, docking.learner_input(obs, ENV))
        np.testing.assert_allclose(q[i, j], expected, rtol=1e-6, atol=1e-7)
    assert float(np.ptp(q[..., 0])) > 0.1  # not a constant grid
    np.testing.assert_array_equal(policy_probe.greedy_map(q), jnp.argmax(q, axis=-1))


def test_prior_map_is_the_sign_of_the_linear_controller():
    alpha, beta = (np.asarray(x) for x in policy_probe.grid_axes(ENV, 11))
    got = np.asarray(policy_probe.prior_map(GAINS, Q, ENV, 11))
    v = 0.25 * alpha[:, None] + 0.35 * beta[None, :]
    np.testing.assert_array_equal(got, (v > 0).astype(np.int32))  # v = 0 maps to -8 (index 0)
    assert got.shape == (11, 11) and 0 < got.mean() < 1
    five = qlearning.QConfig(actions=controllers.FIVE_ACTIONS)
    idx = np.asarray(policy_probe.prior_map(GAINS, five, ENV, 11))
    expected = controllers.to_discrete(jnp.asarray(v), five.actions)
    np.testing.assert_array_equal(idx, expected)


def test_agreement_on_hand_made_states():
    # A net whose Q favours +8 (index 1) everywhere: Q(s, u) = w * phi + b with one neuron at
    # u = 1 of huge width, so Q(., +8) > Q(., -8) at every state.
    always_plus = net_with([[0.5, 0.5, 1.0]], [1.0], widths=[100.0])
    alpha = jnp.array([10.0, -10.0, 20.0, -30.0, 50.0])
    beta = jnp.array([0.0, 0.0, 5.0, 0.0, 0.0])
    # prior: +8 where 0.25 a + 0.35 b > 0: states 0 and 2 (state 4 is masked out)
    mask = jnp.array([True, True, True, True, False])
    got = policy_probe.agreement(RAN, always_plus, Q, ENV, GAINS, alpha, beta, mask)
    assert float(got) == pytest.approx(2 / 4)
    none = policy_probe.agreement(RAN, always_plus, Q, ENV, GAINS, alpha, beta, mask & False)
    assert np.isnan(float(none))
    # an empty net: Q = 0 for both actions, greedy ties go to -8 (index 0): agrees where v <= 0
    empty = policy_probe.agreement(RAN, ran.init(RAN), Q, ENV, GAINS, alpha, beta, mask)
    assert float(empty) == pytest.approx(2 / 4)
    # 2-D visited arrays (poses x steps) work like flat ones
    flat = policy_probe.agreement(RAN, always_plus, Q, ENV, GAINS, alpha[:4].reshape(2, 2),
                                  beta[:4].reshape(2, 2), mask[:4].reshape(2, 2))
    assert float(flat) == pytest.approx(2 / 4)


SMALL = [
    "experiment.train_episodes=2", "experiment.eval_poses=2", "experiment.chunk_steps=300",
    "experiment.trajectory_seeds=1", "env.sensing='ideal'", "env.dynamics='kinematic'",
    "ran.capacity=64", "experiment.seeds=2",
]


def test_engine_returns_probe_arrays():
    cfg = C.load(ROOT / "configs" / "quickstart.toml", SMALL)
    p = engine.run(cfg, progress=False).probe
    g = policy_probe.GRID
    assert p["q_grid"].shape == (1, 1, g, g, 2) and p["q_grid"].dtype == np.float32
    assert p["grid_alpha_deg"].shape == (1, g) and p["grid_beta_deg"].shape == (1, g)
    np.testing.assert_allclose(p["grid_alpha_deg"][0, [0, g // 2, -1]], [-80.0, 0.0, 80.0])
    np.testing.assert_allclose(p["grid_beta_deg"][0, [0, g // 2, -1]], [-60.0, 0.0, 60.0])
    assert p["centres_outside"].shape == (1, 2) and p["agreement"].shape == (1, 1)
    assert p["centres_outside"].dtype == p["agreement"].dtype == np.float32
    assert np.all((p["centres_outside"] >= 0) & (p["centres_outside"] <= 1))
    assert 0.0 <= p["agreement"][0, 0] <= 1.0
    assert np.all(np.isfinite(p["q_grid"])) and float(np.ptp(p["q_grid"])) > 0

    # The same values from the Program's steps, recomputed on the host for seed 0.
    program = engine.build(cfg)
    group = program.groups[0]
    setups = program.setups(group)
    agents = program.train(group, setups)
    _, trajectories = program.evaluate(group, setups, agents)
    probe = program.probe(group, setups, agents, trajectories)
    np.testing.assert_array_equal(probe["q_grid"], p["q_grid"][0])
    np.testing.assert_array_equal(probe["centres_outside"], p["centres_outside"][0])
    cond = group.conditions[0]
    net = ran.RANState(*(jnp.asarray(np.asarray(x)[0]) for x in agents.net))
    q, _, _ = policy_probe.q_grid(cond.ran, net, cond.q, cond.env, g)
    np.testing.assert_allclose(probe["q_grid"][0], q, rtol=1e-5, atol=1e-6)
    traj, mask = trajectories["linear"]
    assert mask[0].any()
    agree = policy_probe.agreement(cond.ran, net, cond.q, cond.env, cond.controller,
                                   traj[0, ..., 3], traj[0, ..., 4], mask[0])
    assert probe["agreement"][0] == pytest.approx(float(agree), abs=1e-6)
    active = np.asarray(net.centers)[: int(net.count)]
    outside = np.mean(np.any((active < 0) | (active > 1), axis=-1)) if len(active) else 0.0
    assert probe["centres_outside"][0] == pytest.approx(outside)
