"""The learner protocol: a Q-function approximator as a value of pure functions over one net.

As an optax ``GradientTransformation`` plugs into any training loop, a ``Learner`` plugs into
the one Q-learning step (``qlearning.learn``) and so into the engine, its checkpoints, sweeps,
replays and probes. ``qlearning.LEARNERS`` names every learner the project has (the config's
``qlearning.approximator``); a new learner is one module of its functions and one registry line
(docs/architecture.md, "A new learner").

Two kinds of step:

- ``fit``: a step toward a target, eq. (5)'s Q^t(s, a), which ``qlearning.learn`` computes from
  the learner's own ``q`` at s' (the paper's RAN, eqs. 6-10; the MLP, tiles, poly by LMS). The
  variants of the target (double Q-learning, advantage learning, clipped targets) apply.
- ``observe``: a learner of whole transitions (s, a, r, s', discount), which forms its own
  bootstrap (recursive least-squares TD: Bradtke and Barto, 1996). The target's variants do not
  apply to it; the config says so (``qlearning.QConfig``).

A batch learner (LSTDQ, LSPI, Monte Carlo regression, behaviour cloning: ``batch_learners``)
also has ``refit``: a solve over the agent's own transitions, which the engine keeps in a
fixed-capacity padded buffer (``batch.Replay``) and hands over when every agent has reached a
refit point (``qlearning.QConfig.refit_every``) and before every evaluation. Its ``observe``
only counts; its Q is the last solve's.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp


class LearnInfo(NamedTuple):
    """What one learning step did (per agent step)."""

    td_error: jax.Array
    target: jax.Array
    inserted: jax.Array
    refused: jax.Array


class NetStats(NamedTuple):
    """Counters of a Q-network, summed over the per-action nets (``qlearning.net_stats``):
    neurons (or basis functions) in use, training examples seen, and saturation."""

    neurons: jax.Array
    examples: jax.Array
    saturated: jax.Array


class Learner(NamedTuple):
    """One approximator of Q(s, .) over the action set, as pure functions of one net.

    ``ran_config`` and ``config`` (``ran.RANConfig``, ``qlearning.QConfig``) come first in every
    function; a learner reads the fields it needs. Either ``fit`` or ``observe`` is set.

    Attributes:
      init: (ran_config, config, key, m) -> net, Q = 0 everywhere; m the state's dimension.
      q: (ran_config, config, net, s) -> [A] Q(s, u) of every action (eq. 2).
      fit: (ran_config, config, net, s, action, target) -> (net, LearnInfo): a step toward
        the target.
      observe: (ran_config, config, net, s, action, reward, s_next, discount) -> (net,
        LearnInfo): a step on the transition; ``discount`` is 0 where s' is terminal.
      advance: (ran_config, config, net) -> net: eq. (11)'s external decay tick.
      stats: (config, net) -> NetStats.
      refit: (ran_config, config, net, data) -> net: a batch learner's solve over the agent's
        transitions (``batch.Transitions``, padded: ``mask``); None for an online learner.
    """

    init: Callable[..., Any]
    q: Callable[..., jax.Array]
    fit: Callable[..., tuple[Any, LearnInfo]] | None
    observe: Callable[..., tuple[Any, LearnInfo]] | None
    advance: Callable[..., Any]
    stats: Callable[..., NetStats]
    refit: Callable[..., Any] | None = None


def no_growth(td_error: jax.Array, target: jax.Array) -> LearnInfo:
    """The ``LearnInfo`` of a learner that never inserts or refuses a neuron."""
    no = jnp.zeros((), bool)
    return LearnInfo(td_error=td_error, target=target, inserted=no, refused=no)


def unchanged(ran_config: Any, config: Any, net: Any) -> Any:
    """``advance`` of a learner with no decay schedule."""
    return net


def counted(config: Any, net: Any) -> NetStats:
    """``stats`` of a learner with no neurons: its updates, never saturated."""
    return NetStats(jnp.zeros((), jnp.int32), net.n_updates, jnp.zeros((), bool))


def action_features(actions: tuple[float, ...]) -> jax.Array:
    """[A] the actions normalized to [0, 1] by the set's range (Section IV-C normalizes x)."""
    u = jnp.asarray(actions, jnp.float32)
    return (u - u.min()) / (u.max() - u.min())


def joint_inputs(actions: tuple[float, ...], s: jax.Array, dtype: Any) -> jax.Array:
    """[A, m + 1] the inputs x = [s, u] of every action (eq. 2)."""
    u = action_features(actions).astype(dtype)
    return jnp.concatenate([jnp.broadcast_to(s, (u.shape[0], s.shape[-1])), u[:, None]], axis=-1)
