"""The batch learners of learn/batch.py against float64 NumPy references and a tabular MDP."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qran_jax.learn import batch
from qran_jax.learn import features as feat

GAMMA = 0.9


def _random_data(rng: np.random.Generator, t: int, m: int = 2) -> batch.Transitions:
    s, s_next = rng.uniform(size=(t, m)), rng.uniform(size=(t, m))
    disc = np.where(rng.uniform(size=t) < 0.1, 0.0, GAMMA)
    mask = rng.uniform(size=t) < 0.9
    return batch.Transitions(
        jnp.asarray(s, jnp.float32), jnp.asarray(rng.integers(0, 2, t), jnp.int32),
        jnp.asarray(rng.normal(size=t), jnp.float32), jnp.asarray(disc, jnp.float32),
        jnp.asarray(s_next, jnp.float32), jnp.asarray(rng.integers(0, 2, t), jnp.int32),
        jnp.asarray(rng.normal(size=t), jnp.float32), jnp.asarray(mask))


def test_lstdq_equals_a_numpy_float64_solve():
    cfg = feat.FeatureConfig(kind="poly", degree=2)
    data = _random_data(np.random.default_rng(0), 200)
    phi_sa = np.asarray(batch.phi(cfg, data), np.float64)
    phi_next = np.asarray(batch.expected_next(cfg, data, 0.2), np.float64)
    m = np.asarray(data.mask)
    a = (phi_sa[m].T @ (phi_sa[m] - np.asarray(data.discount, np.float64)[m, None]
                        * phi_next[m])) + 1e-3 * np.eye(phi_sa.shape[1])
    ref = np.linalg.solve(a, phi_sa[m].T @ np.asarray(data.reward, np.float64)[m])
    theta = batch.behaviour_lstdq(cfg, data, 1e-3, 0.2)
    np.testing.assert_allclose(np.asarray(theta), ref, rtol=1e-3, atol=1e-4)
    # the expected next features: (1 - eps) phi(s', prior) + eps mean_a phi(s', a)
    every = np.stack([np.asarray(jax.vmap(lambda s, a=a: feat.q_features(cfg, s, a))(
        data.s_next)) for a in range(2)], 1)
    prior = every[np.arange(200), np.asarray(data.prior_next)]
    np.testing.assert_allclose(phi_next, 0.8 * prior + 0.2 * every.mean(1), atol=1e-6)


def test_mc_regression_equals_numpy_lstsq():
    cfg = feat.FeatureConfig(kind="grid", grid=3)
    data = _random_data(np.random.default_rng(1), 150)
    m = np.asarray(data.mask)
    x = np.asarray(batch.phi(cfg, data), np.float64)[m]
    ref = np.linalg.solve(x.T @ x + 1e-2 * np.eye(x.shape[1]),
                          x.T @ np.asarray(data.ret, np.float64)[m])
    got = batch.mc_regression(cfg, data, 1e-2)
    np.testing.assert_allclose(np.asarray(got), ref, rtol=1e-3, atol=1e-3)
    # the same sums in chunks of 7 rows (the last one padded)
    part = lambda rows: (batch.phi(cfg, rows).T @ jnp.where(  # noqa: E731
        rows.mask[:, None], batch.phi(cfg, rows), 0.0), jnp.zeros(()))
    gram, _ = batch.accumulate(data, part, chunk=7)
    np.testing.assert_allclose(np.asarray(gram), x.T @ x, rtol=1e-4, atol=1e-3)


# A chain of N states (tile centres of one tiling: one-hot features), actions left / right;
# right from the last state reaches the goal (+1, terminal), every other step costs 0.1.
N = 5


def _chain() -> tuple[feat.FeatureConfig, batch.Transitions, np.ndarray]:
    cfg = feat.FeatureConfig(kind="tiles", dim=1, tile_tilings=1, tile_per_dim=N)
    s, a, r, disc, s2 = [], [], [], [], []
    for i in range(N):
        for act in (0, 1):
            j = max(i - 1, 0) if act == 0 else i + 1
            s.append(i), a.append(act), s2.append(min(j, N - 1))
            r.append(1.0 if j == N else -0.1), disc.append(0.0 if j == N else GAMMA)
    pos = lambda idx: ((np.asarray(idx, np.float32) + 0.5) / N)[:, None]  # noqa: E731
    prior = np.zeros(len(s), np.int32)  # the prior always goes left
    data = batch.Transitions(jnp.asarray(pos(s)), jnp.asarray(a, jnp.int32),
                             jnp.asarray(r, jnp.float32), jnp.asarray(disc, jnp.float32),
                             jnp.asarray(pos(s2)), jnp.asarray(prior),
                             jnp.zeros(len(s), jnp.float32), jnp.ones(len(s), bool))
    return cfg, data, np.asarray(s)


def _exact_q(policy: np.ndarray) -> np.ndarray:
    """[N, 2] Q of a stochastic policy [N, 2] on the chain, by a float64 linear solve."""
    idx = lambda i, act: 2 * i + act  # noqa: E731
    m, rhs = np.eye(2 * N), np.zeros(2 * N)
    for i in range(N):
        for act in (0, 1):
            j = max(i - 1, 0) if act == 0 else i + 1
            rhs[idx(i, act)] = 1.0 if j == N else -0.1
            if j < N:
                for b in (0, 1):
                    m[idx(i, act), idx(j, b)] -= GAMMA * policy[j, b]
    return np.linalg.solve(m, rhs).reshape(N, 2)


def _tabular(cfg, theta) -> np.ndarray:
    s = (np.arange(N, dtype=np.float32)[:, None] + 0.5) / N
    return np.asarray(jax.vmap(lambda x: feat.all_q_features(cfg, x) @ theta)(jnp.asarray(s)))


def test_lstdq_with_one_hot_features_is_the_behaviours_exact_q():
    cfg, data, _ = _chain()
    theta = batch.behaviour_lstdq(cfg, data, 1e-7, 0.2)
    behaviour = np.tile([0.9, 0.1], (N, 1))  # eq. (3): left (the prior) w.p. 0.8 + 0.2 / 2
    np.testing.assert_allclose(_tabular(cfg, theta), _exact_q(behaviour), atol=2e-4)


def test_lspi_finds_the_optimal_policy_of_the_chain():
    cfg, data, _ = _chain()
    q_star = _exact_q(np.tile([0.0, 1.0], (N, 1)))  # always right is optimal here
    theta = batch.lspi(cfg, data, 1e-7, 8, 0.2)
    q = _tabular(cfg, theta)
    assert (q.argmax(-1) == 1).all()
    np.testing.assert_allclose(q, q_star, atol=2e-4)


def test_online_q_and_rls_q_match_numpy_loops():
    cfg = feat.FeatureConfig(kind="poly", degree=1)
    data = _random_data(np.random.default_rng(2), 60)
    every = lambda s: np.asarray(feat.all_q_features(cfg, jnp.asarray(s)), np.float64)  # noqa
    theta, b = np.zeros(6), np.zeros(6)
    big_a = 0.5 * np.eye(6)
    for t in range(60):
        if not data.mask[t]:
            continue
        x = every(data.s[t])[int(data.a[t])]
        nxt = every(data.s_next[t])
        delta = float(data.reward[t]) + float(data.discount[t]) * (nxt @ theta).max() - x @ theta
        theta = theta + 0.3 * delta * x / (x @ x)
        # RLS: the greedy next action of the current solution, A grown by x (x - d x')^T
        x_next = nxt[np.argmax(nxt @ np.linalg.solve(big_a, b))]
        big_a = big_a + np.outer(x, x - float(data.discount[t]) * x_next)
        b = b + float(data.reward[t]) * x
    np.testing.assert_allclose(np.asarray(batch.online_q(cfg, data, 0.3)), theta, atol=1e-4)
    np.testing.assert_allclose(np.asarray(batch.rls_q(cfg, data, 0.5)),
                               np.linalg.solve(big_a, b), rtol=1e-3, atol=1e-3)


def test_behaviour_cloning_recovers_a_deterministic_policy_from_noisy_data():
    # the policy: action 1 where x_alpha > x_beta (a line: poly-1's class; the box is symmetric
    # about it, so least squares finds its direction), 20% random actions
    rng = np.random.default_rng(3)
    s = rng.uniform(size=(2000, 2))
    x = 2 * s - 1
    truth = (x[:, 0] - x[:, 1] > 0).astype(np.int32)
    taken = np.where(rng.uniform(size=2000) < 0.2, rng.integers(0, 2, 2000), truth)
    zeros = jnp.zeros(2000, jnp.float32)
    data = batch.Transitions(jnp.asarray(s, jnp.float32), jnp.asarray(taken, jnp.int32), zeros,
                             zeros, jnp.asarray(s, jnp.float32), jnp.asarray(taken, jnp.int32),
                             zeros, jnp.ones(2000, bool))
    cfg = feat.FeatureConfig(kind="poly", degree=1)
    theta = batch.behaviour_cloning(cfg, data, 1e-3)
    test = rng.uniform(size=(500, 2))
    margin = np.abs((2 * test - 1) @ [1.0, -1.0]) > 0.1
    got = np.asarray(jax.vmap(lambda q: batch.greedy(cfg, theta, q))(jnp.asarray(test)))
    want = ((2 * test - 1) @ [1.0, -1.0] > 0).astype(int)
    assert (got[margin] == want[margin]).all()


def test_poly_and_dueling_features_by_hand():
    s = jnp.asarray([0.75, 0.25])  # x = (0.5, -0.5)
    np.testing.assert_allclose(feat.poly(s, 1), [1.0, 0.5, -0.5])
    np.testing.assert_allclose(feat.poly(s, 2), [1.0, 0.5, -0.5, 0.25, -0.25, 0.25])
    assert feat.poly_exponents(2, 3).shape == (10, 2)
    cfg = feat.FeatureConfig(kind="poly", degree=1)
    np.testing.assert_allclose(feat.q_features(cfg, s, 1), [0, 0, 0, 1.0, 0.5, -0.5])
    duel = feat.FeatureConfig(kind="dueling", degree=1, grid=2)
    phi = np.asarray(feat.q_features(duel, s, 0))
    corners = np.array([[0, 0], [0, 1], [1, 0], [1, 1]], float)
    np.testing.assert_allclose(phi[:4], np.exp(-((corners - [0.75, 0.25]) ** 2).sum(-1) / 2),
                               rtol=1e-6)
    np.testing.assert_allclose(phi[4:], [0.5, 0.25, -0.25, -0.5, -0.25, 0.25])
    assert feat.n_features(duel) == phi.size == 10
    tiles_cfg = feat.FeatureConfig(kind="tiles", dim=2, tile_tilings=4, tile_per_dim=3)
    one = np.asarray(feat.state_features(tiles_cfg, s))
    assert one.sum() == 4 and set(np.unique(one)) == {0.0, 1.0}


@pytest.mark.parametrize("bad, message", [({"kind": "nope"}, "kind"), ({"degree": 4}, "degree"),
                                          ({"n_actions": 1}, "n_actions")])
def test_bad_feature_config_is_one_line(bad, message):
    with pytest.raises(ValueError, match=message):
        feat.FeatureConfig(**bad)
