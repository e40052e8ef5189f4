"""Q-RAN with a global part (issue 43, item 1): a constructive learner that can see the line.

Per action u, Q(s, u) = w_u . [1, x_alpha, x_beta] + sum_k v_uk phi_uk(s): the prior's own
policy class (a linear part on ``features.poly`` of degree 1, unpenalized but for the ridge)
plus Gaussian units grown where the TD error is large and the state is novel, by the paper's
criterion (eqs. 8-9: |delta| > ``err_threshold`` and the nearest unit of that action farther
than the novelty distance d of eq. 11, a new unit's width ``kappa`` times that distance). All
output weights, the linear part's and every unit's, are one recursive least-squares TD solve
(Bradtke and Barto, 1996; ``batch.rls_update``) over the padded features [linear, units]: a
unit that is not yet active has feature 0, so its row and column of the inverse are still the
prior's I / ridge when it enters (a new unit starts with the prior variance, weight 0). None of
Platt's RAN family keeps such a global part; semiparametric models do (Smola, Friess and
Schoelkopf, 1999).

The units reuse the RAN's buffers (``ran.RANState``, one per action: centres, widths, count
and the novelty schedule; its own output weights stay 0): ``ran.capacity`` units per action, so
the solve is over D = A (3 + capacity) features (keep ``ran.capacity`` small: 64 gives D = 134).
With no unit (a huge ``err_threshold``) it is the "rls" learner on poly degree 1. With
``qlearning.ran_rls_weights = "lms"`` the weights take a normalized LMS step of the TD error
instead (the RAN's own kind of update, eq. 10's, for the linear part and the units alike).
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from qran_jax.learn import batch, ran
from qran_jax.learn import features as feat
from qran_jax.learn.learner import Learner, LearnInfo, NetStats


class RANRLSState(NamedTuple):
    """The units of every action ([A] leading axis of ``ran.RANState``'s leaves) and the RLS
    solve over [linear part, units] per action (``batch.RLS``, theta = inv b)."""

    units: ran.RANState
    rls: batch.RLS
    n_updates: jax.Array


def unit_config(ran_config: ran.RANConfig, m: int) -> ran.RANConfig:
    """The units' RAN config: Gaussian units over the state's ``m`` components."""
    return dataclasses.replace(ran_config, input_dim=m)


def _m(net: RANRLSState) -> int:
    return net.units.centers.shape[-1]


def state_features(ran_config: ran.RANConfig, net: RANRLSState, s: jax.Array,
                   a: jax.Array | int) -> jax.Array:
    """[3 + K] action a's features at s: poly degree 1, then its units' activations."""
    cfg = unit_config(ran_config, _m(net))
    units = jax.tree.map(lambda leaf: leaf[a], net.units)
    phi = ran.features(cfg, units, jnp.asarray(s, units.centers.dtype))
    return jnp.concatenate([feat.poly(s, 1), phi.astype(jnp.float32)])


def q_features(ran_config: ran.RANConfig, net: RANRLSState, s: jax.Array,
               a: jax.Array | int) -> jax.Array:
    """[D] phi(s, a) = e_a x ``state_features`` (per-action blocks)."""
    n_actions = net.units.count.shape[0]
    x = state_features(ran_config, net, s, a)
    onehot = jax.nn.one_hot(a, n_actions, dtype=jnp.float32)
    return (onehot[:, None] * x[None, :]).ravel()


def all_q_features(ran_config: ran.RANConfig, net: RANRLSState, s: jax.Array) -> jax.Array:
    """[A, D] phi(s, a) of every action."""
    n_actions = net.units.count.shape[0]
    return jax.vmap(lambda a: q_features(ran_config, net, s, a))(jnp.arange(n_actions))


def init(ran_config: ran.RANConfig, config: Any, key: jax.Array, m: int) -> RANRLSState:
    """No unit and theta = 0: Q = 0 everywhere."""
    cfg = unit_config(ran_config, m)
    n_actions = len(config.actions)
    units = jax.tree.map(lambda x: jnp.broadcast_to(x, (n_actions, *jnp.shape(x))),
                         ran.init(cfg))
    d = n_actions * (3 + ran_config.capacity)
    # LMS weights live in b with inv = I, so that theta = inv b is theirs too
    ridge = 1.0 if config.ran_rls_weights == "lms" else config.rls_ridge
    return RANRLSState(units, batch.rls_init(d, ridge), jnp.zeros((), jnp.int32))


def q(ran_config: ran.RANConfig, config: Any, net: RANRLSState, s: jax.Array) -> jax.Array:
    return all_q_features(ran_config, net, s) @ net.rls.theta


def _grow(ran_config: ran.RANConfig, units: ran.RANState, s: jax.Array, a: jax.Array,
          error: jax.Array) -> tuple[ran.RANState, jax.Array, jax.Array]:
    """Eqs. (8)-(9) on action a's units (``ran.novel``: the error exceeds epsilon and s is
    farther than d from every unit of a): a unit at s of width kappa times that distance
    (kappa d_max for the first). When the units are full it is refused (saturation).
    Returns (units, inserted, refused); the novelty schedule ticks per update (eq. 11)."""
    cfg = unit_config(ran_config, s.shape[-1])
    one = jax.tree.map(lambda leaf: leaf[a], units)
    x = jnp.asarray(s, one.centers.dtype)
    ell = ran.nearest_distance(one, x)
    novel = ran.novel(cfg, one, error, ell)  # the RAN's own test, eq. (9)
    full = one.count >= cfg.capacity
    insert, refused = novel & ~full, novel & full
    width = jnp.where(one.count == 0, cfg.kappa * cfg.d_max, cfg.kappa * ell)
    centers, widths = ran.write_neuron(insert, one.count, (one.centers, one.widths),
                                       (x, width.astype(one.widths.dtype)))
    grown = one._replace(
        centers=centers, widths=widths,
        count=one.count + insert.astype(jnp.int32), n_updates=one.n_updates + 1,
        n_inserted=one.n_inserted + insert.astype(jnp.int32),
        saturated=one.saturated | refused)
    if cfg.decay_unit == "update":
        grown = ran.advance(cfg, grown)
    return jax.tree.map(lambda leaf, new: leaf.at[a].set(new), units, grown), insert, refused


def observe(ran_config: ran.RANConfig, config: Any, net: RANRLSState, s: jax.Array,
            action: jax.Array, reward: jax.Array, s_next: jax.Array, discount: jax.Array
            ) -> tuple[RANRLSState, LearnInfo]:
    """The TD error against the greedy bootstrap, the units' growth on it, then one
    recursive LSTDQ step over the features with the new unit active (``ran_rls_weights =
    "lms"``: one normalized LMS step of ``lms_lr`` on that error instead)."""
    theta = net.rls.theta
    q_s = all_q_features(ran_config, net, s) @ theta
    target = reward + discount * jnp.max(all_q_features(ran_config, net, s_next) @ theta)
    error = target - q_s[action]
    units, inserted, refused = _grow(ran_config, net.units, s, action, error)
    grown = net._replace(units=units)
    x = q_features(ran_config, grown, s, action)
    if config.ran_rls_weights == "lms":
        rls = net.rls._replace(b=batch.lms_update(net.rls.b, x, error, config.lms_lr))
    else:
        every = all_q_features(ran_config, grown, s_next)
        rls = batch.rls_step(net.rls, x, every[jnp.argmax(every @ theta)], reward, discount)
    info = LearnInfo(td_error=error, target=target, inserted=inserted, refused=refused)
    return RANRLSState(units, rls, net.n_updates + 1), info


def advance(ran_config: ran.RANConfig, config: Any, net: RANRLSState) -> RANRLSState:
    """Eq. (11)'s external tick of every action's novelty schedule."""
    cfg = unit_config(ran_config, _m(net))
    return net._replace(units=jax.vmap(lambda u: ran.advance(cfg, u))(net.units))


def stats(config: Any, net: RANRLSState) -> NetStats:
    """Units in use (over the actions) beside the linear part's 3 per action, and updates."""
    return NetStats(jnp.sum(net.units.count).astype(jnp.int32), net.n_updates,
                    jnp.any(net.units.saturated))


LEARNER = Learner(init=init, q=q, fit=None, observe=observe, advance=advance, stats=stats)
