"""A semiparametric kernel learner (issue 43, item 2): KLSPI with a global part.

Per action u, Q(s, u) = w_u . [1, x_alpha, x_beta] + sum_j v_uj k(s, d_j): the prior's own
policy class (poly degree 1, ``features.poly``) plus Gaussian kernels
k(s, d) = exp(-|s - d|^2 / (2 sigma^2)) on a dictionary of states, as in kernel LSPI (Xu, Hu
and Lu, 2007) with the parametric part of semiparametric models (Smola, Friess and
Schoelkopf, 1999): the linear part unpenalized (but for ``rls_ridge``, which keeps the solve
well posed), the kernel weights penalized by ``kernel_ridge``.

The dictionary grows online by approximate linear dependence (Engel, Mannor and Meir, 2004):
a state s enters when delta = k(s, s) - k_D(s)^T K_D^-1 k_D(s), its kernel's distance from the
span of the dictionary's, exceeds ``ald_threshold`` and there is room (``ran.capacity``
entries; a full dictionary refuses, and the net counts as saturated). K_D^-1 is kept by the
block inverse, so each test costs O(K^2). The weights are a batch solve over the agent's own
transitions (``batch.lspi`` with ``lspi_iterations``; 0 is LSTDQ of eq. (3)'s behaviour) at the
engine's refit points (``learner``). With an empty dictionary it is "lspi" on poly degree 1.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from qran_jax.learn import batch
from qran_jax.learn import features as feat
from qran_jax.learn.learner import Learner, LearnInfo, NetStats, unchanged


class KLSPIState(NamedTuple):
    """The dictionary (padded: rows from ``count`` on are unused), the inverse of its kernel
    matrix (zero outside [count, count]), the weights [A (m + 1 + K)] and the transitions
    seen."""

    centres: jax.Array
    count: jax.Array
    k_inv: jax.Array
    theta: jax.Array
    n_updates: jax.Array
    saturated: jax.Array


class KernelMap(NamedTuple):
    """The learner's feature map (``batch.FeatureMap``): per-action blocks of
    [poly degree 1, k(s, d_1), ..., k(s, d_K)], the unused entries 0."""

    centres: jax.Array
    count: jax.Array
    width: jax.Array
    n_actions: int

    def state_features(self, s: jax.Array) -> jax.Array:
        live = jnp.arange(self.centres.shape[0]) < self.count
        return jnp.concatenate([feat.poly(s, 1), jnp.where(live, kernel(self.centres, s,
                                                                          self.width), 0.0)])

    def q_features(self, s: jax.Array, a: jax.Array) -> jax.Array:
        onehot = jax.nn.one_hot(a, self.n_actions, dtype=jnp.float32)
        return (onehot[:, None] * self.state_features(s)[None, :]).ravel()

    def all_q_features(self, s: jax.Array) -> jax.Array:
        return jax.vmap(lambda a: self.q_features(s, a))(jnp.arange(self.n_actions))

    @property
    def size(self) -> int:
        return self.n_actions * (linear_size(self.centres.shape[1]) + self.centres.shape[0])


def linear_size(m: int) -> int:
    """The linear part's features per action: [1, x_1, ..., x_m] (poly degree 1)."""
    return m + 1


def kernel(centres: jax.Array, s: jax.Array, width: jax.Array) -> jax.Array:
    """[K] k(d_j, s) = exp(-|s - d_j|^2 / (2 width^2)), width in normalized state units."""
    return jnp.exp(-jnp.sum((centres - s) ** 2, -1) / (2.0 * width**2))


def feature_map(config: Any, centres: jax.Array, count: jax.Array) -> KernelMap:
    """The map of the first ``count`` of ``centres`` at the config's kernel width."""
    return KernelMap(centres, count, jnp.asarray(config.kernel_width, jnp.float32),
                     len(config.actions))


def ald_step(centres: jax.Array, count: jax.Array, k_inv: jax.Array, s: jax.Array,
             width: jax.Array, threshold: jax.Array
             ) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array, jax.Array]:
    """The ALD test of s against the dictionary and, if it is admitted, the dictionary with s
    and K^-1 by the block inverse [[K^-1 + a a^T / delta, -a / delta], [-a^T / delta,
    1 / delta]], a = K^-1 k_D(s).

    Returns:
      (centres, count, k_inv, admitted, refused: novel but the dictionary is full).
    """
    cap = centres.shape[0]
    live = jnp.arange(cap) < count
    k = jnp.where(live, kernel(centres, s, width), 0.0)
    a = k_inv @ k
    delta = 1.0 - k @ a  # k(s, s) = 1
    novel = delta > threshold
    admit = novel & (count < cap)
    grown = k_inv + jnp.outer(a, a) / delta
    col = jnp.where(jnp.arange(cap) == count, 1.0, -a) / delta
    grown = grown.at[count].set(col, mode="drop").at[:, count].set(col, mode="drop")
    return (jnp.where(admit, centres.at[count].set(s, mode="drop"), centres),
            count + admit.astype(jnp.int32), jnp.where(admit, grown, k_inv), admit,
            novel & ~admit)


def init(ran_config: Any, config: Any, key: jax.Array, m: int) -> KLSPIState:
    """An empty dictionary of ``ran.capacity`` entries and theta = 0: Q = 0 everywhere."""
    cap = ran_config.capacity
    return KLSPIState(jnp.zeros((cap, m), jnp.float32), jnp.zeros((), jnp.int32),
                      jnp.zeros((cap, cap), jnp.float32),
                      jnp.zeros(len(config.actions) * (linear_size(m) + cap), jnp.float32),
                      jnp.zeros((), jnp.int32), jnp.zeros((), bool))


def q(ran_config: Any, config: Any, net: KLSPIState, s: jax.Array) -> jax.Array:
    return feature_map(config, net.centres, net.count).all_q_features(s) @ net.theta


def observe(ran_config: Any, config: Any, net: KLSPIState, s: jax.Array, action: jax.Array,
            reward: jax.Array, s_next: jax.Array, discount: jax.Array
            ) -> tuple[KLSPIState, LearnInfo]:
    """The ALD test of s (the dictionary may grow); the TD error is the current solve's
    against the greedy bootstrap (the engine's buffer keeps the transition for the solve)."""
    fm = feature_map(config, net.centres, net.count)
    error, target, _ = batch.greedy_td(fm, net.theta, s, action, reward, discount, s_next)
    centres, count, k_inv, admit, refused = ald_step(
        net.centres, net.count, net.k_inv, jnp.asarray(s, jnp.float32), fm.width,
        jnp.asarray(config.ald_threshold, jnp.float32))
    info = LearnInfo(td_error=error, target=target, inserted=admit, refused=refused)
    return KLSPIState(centres, count, k_inv, net.theta, net.n_updates + 1,
                      net.saturated | refused), info


def ridge(config: Any, centres: jax.Array) -> jax.Array:
    """[D] the diagonal penalty of a map over ``centres`` [K, m]: ``rls_ridge`` on the linear
    part, ``kernel_ridge`` on the kernel weights."""
    cap, m = centres.shape
    block = jnp.concatenate([jnp.full(linear_size(m), config.rls_ridge),
                             jnp.full(cap, config.kernel_ridge)])
    return jnp.tile(block, len(config.actions)).astype(jnp.float32)


def refit(ran_config: Any, config: Any, net: KLSPIState, data: batch.Transitions
          ) -> KLSPIState:
    """LSPI over the agent's transitions on the current dictionary's features."""
    theta = batch.lspi(feature_map(config, net.centres, net.count), data,
                       ridge(config, net.centres), config.lspi_iterations, config.epsilon0)
    return net._replace(theta=theta.astype(net.theta.dtype))


def stats(config: Any, net: KLSPIState) -> NetStats:
    """The dictionary's size (its neuron curve), the transitions seen, saturation."""
    return NetStats(net.count, net.n_updates, net.saturated)


LEARNER = Learner(init=init, q=q, fit=None, observe=observe, advance=unchanged, stats=stats,
                  refit=refit)
