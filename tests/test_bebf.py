"""Bellman-error basis functions (learn/bebf.py) on a small chain whose value poly-1 cannot
express: the first unit lowers the TD residual, and growth keeps units only while a held-out
TD error falls."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from qran_jax.learn import batch, bebf, klspi, qlearning, ran

RAN = ran.RANConfig(capacity=4, input_dim=2)
CFG = qlearning.QConfig(approximator="bebf", q_form="per_action", kernel_width=0.15,
                        rls_ridge=1e-3, kernel_ridge=1e-3, lspi_iterations=0, epsilon0=1.0)


def chain(n: int, seed: int) -> batch.Transitions:
    """A random walk on 21 states of a line (x from 0 to 1, y = 0.5): action 0 steps right,
    1 left; reaching x = 1 pays 1 and ends; gamma 0.9. Its value grows like 0.9^(distance),
    not along a line."""
    rng = np.random.default_rng(seed)
    pos = rng.integers(0, 20, n)
    a = rng.integers(0, 2, n)
    nxt = np.clip(pos + np.where(a == 0, 1, -1), 0, 20)
    end = nxt == 20
    s = np.stack([pos / 20, np.full(n, 0.5)], -1)
    s2 = np.stack([nxt / 20, np.full(n, 0.5)], -1)
    f = lambda x, dt=jnp.float32: jnp.asarray(x, dt)  # noqa: E731
    return batch.Transitions(f(s), f(a, jnp.int32), f(end.astype(float)),
                             f(np.where(end, 0.0, 0.9)), f(s2),
                             f(rng.integers(0, 2, n), jnp.int32), f(np.zeros(n)),
                             jnp.ones(n, bool))


def _residual(fm, data) -> float:
    theta = bebf.solve(CFG, fm, data)
    return float(jnp.mean(bebf.td_errors(CFG, fm, data, theta) ** 2))


def test_the_first_unit_lowers_the_td_residual():
    data = chain(3000, seed=0)
    empty = jnp.zeros((RAN.capacity, 2), jnp.float32)
    none = klspi.feature_map(CFG, empty, jnp.int32(0))
    before = _residual(none, data)
    theta = bebf.solve(CFG, none, data)
    c = bebf.best_centre(CFG, data, bebf.td_errors(CFG, none, data, theta))
    after = _residual(klspi.feature_map(CFG, empty.at[0].set(c), jnp.int32(1)), data)
    assert after < 0.9 * before, (before, after)
    assert float(c[0]) > 0.6  # where the value bends: near the rewarding end


def test_growth_keeps_units_while_the_held_out_error_falls():
    data = chain(3000, seed=1)
    net = bebf.init(RAN, CFG, jax.random.key(0), 2)
    fitted = bebf.refit(RAN, CFG, net, data)
    k = int(fitted.count)
    assert 1 <= k <= RAN.capacity
    out = bebf.held_out(data)
    assert 0 < int(out.sum()) < 3000  # one block in five held out
    q = bebf.q(RAN, CFG, fitted, data.s[0])
    assert q.shape == (2,) and bool(jnp.all(jnp.isfinite(q)))
    # a unit that does not help is not kept: on data a line fits exactly (r = 0), none is
    flat = data._replace(reward=jnp.zeros_like(data.reward))
    assert int(bebf.refit(RAN, CFG, net, flat).count) == 0


def test_with_no_unit_it_is_poly1_lspi():
    """BEBF's solve on a basis of no unit is LSPI over poly degree 1, by the "lspi" learner's
    own code (the empty units' weights stay 0)."""
    data = chain(600, seed=2)
    cfg = dataclasses.replace(CFG, lspi_iterations=3)
    empty = klspi.feature_map(cfg, jnp.zeros((RAN.capacity, 2), jnp.float32), jnp.int32(0))
    theta = np.asarray(bebf.solve(cfg, empty, data)).reshape(2, 3 + RAN.capacity)
    lspi_cfg = dataclasses.replace(cfg, approximator="lspi", features="poly", poly_degree=1)
    lspi = qlearning.LEARNERS["lspi"]
    want = lspi.refit(RAN, lspi_cfg, lspi.init(RAN, lspi_cfg, jax.random.key(0), 2), data)
    np.testing.assert_allclose(theta[:, :3].ravel(), np.asarray(want.theta), rtol=1e-4,
                               atol=1e-5)
    np.testing.assert_array_equal(theta[:, 3:], 0.0)
