"""The semiparametric kernel learner (learn/klspi.py): the ALD test by hand, its inverse kernel
matrix against NumPy, and with an empty dictionary the poly-1 LSPI it extends."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qran_jax.learn import batch, klspi, qlearning, ran

RAN = ran.RANConfig(capacity=6, input_dim=2)
CFG = qlearning.QConfig(approximator="klspi", q_form="per_action", kernel_width=0.2,
                        ald_threshold=0.3, rls_ridge=1e-2, kernel_ridge=0.5, lspi_iterations=2)


def _net(config=CFG):
    return klspi.init(RAN, config, jax.random.key(0), 2)


def _ald(net, s, config=CFG):
    return klspi.ald_step(net.centres, net.count, net.k_inv, jnp.asarray(s, jnp.float32),
                          jnp.float32(config.kernel_width), jnp.float32(config.ald_threshold))


@pytest.mark.parametrize("above", [True, False])
def test_ald_admits_a_state_exactly_when_its_residual_exceeds_the_threshold(above):
    """One entry d: delta(s) = 1 - k(s, d)^2 = 1 - exp(-r^2 / sigma^2), r = |s - d|; the
    threshold 0.3 is crossed at r = sigma sqrt(-ln 0.7) = 0.1194."""
    net = _net()
    c, n, inv, admitted, refused = _ald(net, [0.5, 0.5])
    assert bool(admitted) and int(n) == 1 and float(inv[0, 0]) == pytest.approx(1.0)
    r = 0.2 * math.sqrt(-math.log(0.7)) * (1.02 if above else 0.98)
    c, n2, inv2, admitted, refused = _ald(net._replace(centres=c, count=n, k_inv=inv),
                                          [0.5 + r, 0.5])
    assert bool(admitted) == above and int(n2) == 1 + above and not bool(refused)


def test_the_kept_inverse_is_the_dictionarys_kernel_matrix_inverse():
    net = _net()
    rng = np.random.default_rng(0)
    for s in rng.uniform(size=(40, 2)):
        c, n, inv, *_ = _ald(net, s)
        net = net._replace(centres=c, count=n, k_inv=inv)
    k = int(net.count)
    assert k == RAN.capacity  # the dictionary filled
    d = np.asarray(net.centres, np.float64)[:k]
    gram = np.exp(-((d[:, None] - d[None]) ** 2).sum(-1) / (2 * 0.2**2))
    np.testing.assert_allclose(np.asarray(net.k_inv)[:k, :k], np.linalg.inv(gram), rtol=1e-3,
                               atol=1e-3)
    *_, admitted, refused = _ald(net, [5.0, 5.0])  # novel, but no room
    assert not bool(admitted) and bool(refused)


def _data(n: int, seed: int) -> batch.Transitions:
    rng = np.random.default_rng(seed)
    f = lambda *shape: jnp.asarray(rng.uniform(size=shape), jnp.float32)  # noqa: E731
    return batch.Transitions(
        s=f(n, 2), a=jnp.asarray(rng.integers(0, 2, n), jnp.int32),
        reward=jnp.asarray(rng.normal(size=n), jnp.float32),
        discount=jnp.asarray(np.where(rng.uniform(size=n) < 0.1, 0.0, 0.99), jnp.float32),
        s_next=f(n, 2), prior_next=jnp.asarray(rng.integers(0, 2, n), jnp.int32),
        ret=jnp.zeros(n, jnp.float32), mask=jnp.ones(n, bool))


def test_with_an_empty_dictionary_it_is_poly1_lspi():
    data = _data(80, seed=1)
    net = klspi.refit(RAN, CFG, _net(), data)
    lspi_cfg = dataclasses.replace(CFG, approximator="lspi", features="poly", poly_degree=1)
    lspi = qlearning.LEARNERS["lspi"]
    want = lspi.refit(RAN, lspi_cfg, lspi.init(RAN, lspi_cfg, jax.random.key(0), 2), data)
    theta = np.asarray(net.theta).reshape(2, 3 + RAN.capacity)
    np.testing.assert_allclose(theta[:, :3].ravel(), np.asarray(want.theta), rtol=1e-4,
                               atol=1e-5)
    np.testing.assert_array_equal(theta[:, 3:], 0.0)


def test_observe_grows_the_dictionary_and_a_refit_uses_it():
    net = _net()
    data = _data(60, seed=2)
    for i in range(60):
        net, info = klspi.observe(RAN, CFG, net, data.s[i], data.a[i], data.reward[i],
                                  data.s_next[i], data.discount[i])
    assert 0 < int(net.count) <= RAN.capacity and int(net.n_updates) == 60
    fitted = klspi.refit(RAN, CFG, net, data)
    theta = np.asarray(fitted.theta).reshape(2, 3 + RAN.capacity)
    assert np.abs(theta[:, 3:3 + int(net.count)]).sum() > 0  # the kernels carry weight
    q = klspi.q(RAN, CFG, fitted, data.s[0])
    assert q.shape == (2,) and bool(jnp.all(jnp.isfinite(q)))
    assert int(klspi.stats(CFG, fitted).neurons) == int(net.count)
