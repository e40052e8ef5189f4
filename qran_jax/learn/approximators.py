"""The learners beside the paper's RAN, as ``learner.Learner`` values (``qlearning.LEARNERS``).

- "mlp": the baseline MLP of ``mlp_q``, one optimizer step per transition on the TD error;
- "tiles": tile coding (``tiles``), one LMS step of ``tile_lr``;
- "poly": a linear Q over polynomial features (``poly_q``), one normalized LMS step of
  ``poly_lr`` (issue 30's online baseline, which fails: 0.005 at 256 seeds);
- "rls": beyond the paper, a linear Q over fixed features (``features``: ``poly`` of
  ``poly_degree``, ``grid``, ``tiles``, ``dueling``) learned by recursive least-squares TD
  (Bradtke and Barto, 1996; ``batch.rls_update``), LSTD's solution updated per transition by
  Sherman-Morrison with the greedy next action of the current solution. poly degree 1 is the
  ladder's poly1-rls (0.989 at 1024 seeds), here trained inside the engine.

The first three keep the joint form of eq. (2) (``q_form = "joint"``: one output over
x = [s, u]) or one output per action; "rls" has one weight vector per action (``features``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from qran_jax.learn import batch, mlp_q, poly_q, tiles
from qran_jax.learn import features as feat
from qran_jax.learn.learner import (
    Learner,
    LearnInfo,
    NetStats,
    counted,
    joint_inputs,
    no_growth,
    unchanged,
)


def tile_config(config: Any, dim: int) -> tiles.TileConfig:
    """The tile coder of ``config`` (a ``qlearning.QConfig``) over inputs of ``dim`` components."""
    return tiles.TileConfig(dim=dim, n_tilings=config.tile_tilings,
                            tiles_per_dim=config.tile_per_dim, hash_size=config.tile_hash)


def _outputs(config: Any) -> int:
    return 1 if config.q_form == "joint" else len(config.actions)


def _inputs(config: Any, m: int) -> int:
    return m + (1 if config.q_form == "joint" else 0)


def _q_of(apply_one: Callable[[Any, Any, jax.Array], jax.Array]) -> Callable[..., jax.Array]:
    """``q`` of a net with one output per action, or (joint) one output at each x = [s, u]."""
    def q(ran_config: Any, config: Any, net: Any, s: jax.Array) -> jax.Array:
        if config.q_form == "per_action":
            return apply_one(config, net, s)
        xs = joint_inputs(config.actions, s, jnp.float32)
        return jax.vmap(lambda x: apply_one(config, net, x)[0])(xs)
    return q


def _fit_of(update_one: Callable[..., tuple[Any, jax.Array]]) -> Callable[..., Any]:
    """``fit`` of such a net: a step of output ``head`` (the action's, or 0 at x = [s, a])."""
    def fit(ran_config: Any, config: Any, net: Any, s: jax.Array, action: jax.Array,
            target: jax.Array) -> tuple[Any, LearnInfo]:
        joint = config.q_form == "joint"
        x = joint_inputs(config.actions, s, jnp.float32)[action] if joint else s
        net, err = update_one(config, net, x, target, 0 if joint else action)
        return net, no_growth(err, target)
    return fit


MLP = Learner(
    init=lambda rc, c, key, m: mlp_q.init(key, _inputs(c, m), c.mlp_hidden, _outputs(c),
                                          c.mlp_optimizer),
    q=_q_of(lambda c, net, x: mlp_q.apply(net.params, x)),
    fit=_fit_of(lambda c, net, x, t, h: mlp_q.update(net, x, t, h, c.mlp_optimizer, c.mlp_lr)),
    observe=None, advance=unchanged, stats=counted)

TILES = Learner(
    init=lambda rc, c, key, m: tiles.init(tile_config(c, _inputs(c, m)), _outputs(c)),
    q=_q_of(lambda c, net, x: tiles.apply(tile_config(c, x.shape[-1]), net, x)),
    fit=_fit_of(lambda c, net, x, t, h: tiles.update(tile_config(c, x.shape[-1]), net, x, t, h,
                                                     c.tile_lr)),
    observe=None, advance=unchanged, stats=counted)

POLY = Learner(
    init=lambda rc, c, key, m: poly_q.init(_inputs(c, m), c.poly_degree, _outputs(c)),
    q=_q_of(lambda c, net, x: poly_q.apply(net, x, c.poly_degree)),
    fit=_fit_of(lambda c, net, x, t, h: poly_q.update(net, x, t, h, c.poly_lr, c.poly_degree)),
    observe=None, advance=unchanged, stats=counted)


class RLSState(NamedTuple):
    """A linear Q's recursive least-squares TD solve (``batch.RLS``: theta = inv b) and the
    transitions seen."""

    rls: batch.RLS
    n_updates: jax.Array

    @property
    def theta(self) -> jax.Array:
        """[..., D] the weights of the current solve (``batch.RLS.theta``)."""
        return self.rls.theta


def features_of(config: Any, m: int) -> feat.FeatureConfig:
    """The fixed features (``config.features``) of the linear learners ("rls", "lms" and the
    batch ones of ``batch_learners``) over a state of ``m`` components."""
    return feat.FeatureConfig(kind=config.features, dim=m, n_actions=len(config.actions),
                              degree=config.poly_degree, tile_tilings=config.tile_tilings,
                              tile_per_dim=config.tile_per_dim)


def _rls_init(ran_config: Any, config: Any, key: jax.Array, m: int) -> RLSState:
    d = feat.n_features(features_of(config, m))
    return RLSState(batch.rls_init(d, config.rls_ridge), jnp.zeros((), jnp.int32))


def _rls_q(ran_config: Any, config: Any, net: RLSState, s: jax.Array) -> jax.Array:
    fc = features_of(config, s.shape[-1])
    return feat.all_q_features(fc, s) @ net.theta


def _rls_observe(ran_config: Any, config: Any, net: RLSState, s: jax.Array, action: jax.Array,
                 reward: jax.Array, s_next: jax.Array, discount: jax.Array
                 ) -> tuple[RLSState, LearnInfo]:
    """One transition of recursive LSTDQ (``batch.rls_step`` with the greedy next features of
    the current solution); the info's TD error is the one before the step, against the
    greedy bootstrap r + discount max_u Q(s', u)."""
    fc = features_of(config, s.shape[-1])
    theta = net.theta
    x, every = feat.q_features(fc, s, action), feat.all_q_features(fc, s_next)
    q_next = every @ theta
    target = reward + discount * jnp.max(q_next)
    rls = batch.rls_step(net.rls, x, every[jnp.argmax(q_next)], reward, discount)
    return RLSState(rls, net.n_updates + 1), no_growth(target - x @ theta, target)


def _rls_stats(config: Any, net: RLSState) -> NetStats:
    """The basis functions in use (D, the features' length) and the transitions seen."""
    return NetStats(jnp.asarray(net.rls.b.shape[-1], jnp.int32), net.n_updates,
                    jnp.zeros((), bool))


RLS = Learner(init=_rls_init, q=_rls_q, fit=None, observe=_rls_observe, advance=unchanged,
              stats=_rls_stats)


class LinearQ(NamedTuple):
    """A linear Q over fixed features, Q(s, a) = theta . phi(s, a), and the transitions seen."""

    theta: jax.Array
    n_updates: jax.Array


def linear_init(ran_config: Any, config: Any, key: jax.Array, m: int) -> LinearQ:
    """theta = 0: Q = 0 everywhere."""
    d = feat.n_features(features_of(config, m))
    return LinearQ(jnp.zeros(d, jnp.float32), jnp.zeros((), jnp.int32))


def linear_q(ran_config: Any, config: Any, net: LinearQ, s: jax.Array) -> jax.Array:
    """[A] theta . phi(s, a) of every action."""
    return feat.all_q_features(features_of(config, s.shape[-1]), s) @ net.theta


def linear_stats(config: Any, net: LinearQ) -> NetStats:
    """The basis functions in use (D, the features' length) and the transitions seen."""
    return NetStats(jnp.asarray(net.theta.shape[-1], jnp.int32), net.n_updates,
                    jnp.zeros((), bool))


def _lms_observe(ran_config: Any, config: Any, net: LinearQ, s: jax.Array, action: jax.Array,
                 reward: jax.Array, s_next: jax.Array, discount: jax.Array
                 ) -> tuple[LinearQ, LearnInfo]:
    """One normalized LMS step of Watkins Q-learning (``batch.lms_step``, step ``lms_lr``)."""
    fc = features_of(config, s.shape[-1])
    delta, target, x = batch.greedy_td(fc, net.theta, s, action, reward, discount, s_next)
    return LinearQ(batch.lms_update(net.theta, x, delta, config.lms_lr),
                   net.n_updates + 1), no_growth(delta, target)


LMS = Learner(init=linear_init, q=linear_q, fit=None, observe=_lms_observe, advance=unchanged,
              stats=linear_stats)

LEARNERS = {"mlp": MLP, "tiles": TILES, "poly": POLY, "rls": RLS, "lms": LMS}
