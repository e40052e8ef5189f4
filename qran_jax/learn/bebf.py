"""Bellman-error basis functions (issue 43, item 3): poly-1 grown one Gaussian unit at a time.

After Parr, Painter-Wakefield, Li and Littman (2007): the basis starts as the prior's own class,
per action [1, x_alpha, x_beta] (``klspi.KernelMap`` with no unit), and at each solve the unit
that best fits the current TD residual is added, a Gaussian k(s, c) of width ``kernel_width``
shared by every action's block (its weight per action). A candidate centre c is scored by the
residual's normalized correlation with it, summed over the actions:

    score(c) = sum_a (sum_{i: a_i = a} delta_i k(s_i, c))^2 / sum_i k(s_i, c)^2,

over ``CANDIDATES`` states of the data (evenly strided). The unit is kept only if the TD error on
held-out transitions (every ``HOLD_OUT``-th block of ``BLOCK`` rows, about one episode: data the
solve did not see) falls; the first unit that does not help ends the growth, as does
``ran.capacity``. The weights are LSPI's (``lspi_iterations``; 0 is LSTDQ of eq. (3)'s
behaviour), the units penalized by ``kernel_ridge`` as in ``klspi``, the final solve over all the
transitions. Growth starts afresh at every refit from poly-1: the basis is a function of the data.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from qran_jax.learn import batch, klspi
from qran_jax.learn.learner import Learner, LearnInfo, NetStats, no_growth, unchanged

CANDIDATES = 256  # candidate centres per added unit: states of the data, evenly strided
BLOCK, HOLD_OUT = 512, 5  # held-out rows: every HOLD_OUT-th block of BLOCK rows


class BEBFState(NamedTuple):
    """The units (padded as ``klspi``'s dictionary: ``count`` in use), the weights, the
    transitions seen."""

    centres: jax.Array
    count: jax.Array
    theta: jax.Array
    n_updates: jax.Array


def init(ran_config: Any, config: Any, key: jax.Array, m: int) -> BEBFState:
    """No unit and theta = 0: Q = 0 everywhere."""
    cap = ran_config.capacity
    return BEBFState(jnp.zeros((cap, m), jnp.float32), jnp.zeros((), jnp.int32),
                     jnp.zeros(len(config.actions) * (klspi.linear_size(m) + cap), jnp.float32),
                     jnp.zeros((), jnp.int32))


def solve(config: Any, fm: klspi.KernelMap, data: batch.Transitions) -> jax.Array:
    """LSPI's weights on the feature map (the units penalized)."""
    return batch.lspi(fm, data, klspi.ridge(config, fm.centres), config.lspi_iterations,
                      config.epsilon0)


def td_errors(config: Any, fm: klspi.KernelMap, data: batch.Transitions, theta: jax.Array
              ) -> jax.Array:
    """[T] the TD residual R + discount phi'^T theta - phi^T theta of every row, phi' the
    evaluated policy's next features (the greedy one's after LSPI's iterations, else eq. (3)'s
    behaviour's expectation); 0 on padding."""
    nxt = (batch.greedy_next(fm, data, theta) if config.lspi_iterations
           else batch.expected_next(fm, data, config.epsilon0))
    delta = data.reward + data.discount * (nxt @ theta) - batch.phi(fm, data) @ theta
    return jnp.where(data.mask, delta, 0.0)


def held_out(data: batch.Transitions) -> jax.Array:
    """[T] bool: the held-out rows (every ``HOLD_OUT``-th block of ``BLOCK``)."""
    return (jnp.arange(data.mask.shape[0]) // BLOCK) % HOLD_OUT == HOLD_OUT - 1


def best_centre(config: Any, data: batch.Transitions, delta: jax.Array) -> jax.Array:
    """[m] the candidate state whose unit best fits the residual ``delta`` (``score``), the
    sums accumulated over chunks of rows (``batch.accumulate``)."""
    n = data.mask.shape[0]
    idx = jnp.linspace(0, n - 1, CANDIDATES).astype(jnp.int32)
    cand, live = data.s[idx], data.mask[idx]
    width = jnp.asarray(config.kernel_width, jnp.float32)
    n_actions = len(config.actions)

    def part(rows: batch.Transitions) -> tuple[jax.Array, jax.Array]:
        k = jax.vmap(lambda s: klspi.kernel(cand, s, width))(rows.s)  # [rows, C]
        k = jnp.where(rows.mask[:, None], k, 0.0)
        onehot = jax.nn.one_hot(rows.a, n_actions, dtype=k.dtype)
        return jnp.einsum("tc,t,ta->ca", k, rows.ret, onehot), jnp.sum(k**2, 0)

    # the residual rides in the rows' ``ret`` (unused here)
    corr, k2 = batch.accumulate(data._replace(ret=delta), part)
    score = jnp.sum(corr**2, -1) / jnp.maximum(k2, 1e-12)
    return cand[jnp.argmax(jnp.where(live, score, -jnp.inf))]


def grow(config: Any, net: BEBFState, data: batch.Transitions) -> tuple[jax.Array, jax.Array]:
    """The units kept by BEBF's growth on ``data``, from none (``net`` gives the capacity):
    (centres, count)."""
    out = held_out(data)
    train, test = data._replace(mask=data.mask & ~out), data._replace(mask=data.mask & out)
    cap = net.centres.shape[0]

    def test_error(centres: jax.Array, count: jax.Array) -> jax.Array:
        fm = klspi.feature_map(config, centres, count)
        d = td_errors(config, fm, test, solve(config, fm, train))
        return jnp.sum(d**2) / jnp.maximum(jnp.sum(test.mask), 1)

    def step(carry):
        centres, count, err, _ = carry
        fm = klspi.feature_map(config, centres, count)
        c = best_centre(config, train, td_errors(config, fm, train, solve(config, fm, train)))
        grown = centres.at[count].set(c)
        new_err = test_error(grown, count + 1)
        keep = new_err < err
        return (jnp.where(keep, grown, centres), count + keep.astype(jnp.int32),
                jnp.where(keep, new_err, err), keep)

    zero = jnp.zeros((), jnp.int32)
    empty = jnp.zeros_like(net.centres)
    init = (empty, zero, test_error(empty, zero), jnp.ones((), bool))
    centres, count, _, _ = jax.lax.while_loop(lambda c: c[3] & (c[1] < cap), step, init)
    return centres, count


def observe(ran_config: Any, config: Any, net: BEBFState, s: jax.Array, action: jax.Array,
            reward: jax.Array, s_next: jax.Array, discount: jax.Array
            ) -> tuple[BEBFState, LearnInfo]:
    """Counts the transition (the engine's buffer keeps it); the TD error is the current
    solve's against the greedy bootstrap."""
    error, target, _ = batch.greedy_td(klspi.feature_map(config, net.centres, net.count),
                                       net.theta, s, action, reward, discount, s_next)
    return net._replace(n_updates=net.n_updates + 1), no_growth(error, target)


def refit(ran_config: Any, config: Any, net: BEBFState, data: batch.Transitions) -> BEBFState:
    """BEBF's growth from poly-1 (``grow``), then LSPI over every transition on its units."""
    centres, count = grow(config, net, data)
    theta = solve(config, klspi.feature_map(config, centres, count), data)
    return net._replace(centres=centres, count=count, theta=theta.astype(net.theta.dtype))


def q(ran_config: Any, config: Any, net: BEBFState, s: jax.Array) -> jax.Array:
    return klspi.feature_map(config, net.centres, net.count).all_q_features(s) @ net.theta


def stats(config: Any, net: BEBFState) -> NetStats:
    """The units kept (its basis-size curve), the transitions seen; never saturated (growth
    stops at the capacity)."""
    return NetStats(net.count, net.n_updates, jnp.zeros((), bool))


LEARNER = Learner(init=init, q=q, fit=None, observe=observe, advance=unchanged, stats=stats,
                  refit=refit)
