"""Watkins' one-step Q-learning with a RAN as the Q-function (paper Section III, steps 1-12).

Q(s, u) is one RAN with one output over the input x = [s, u] (eq. 2), evaluated for every action of
the discrete set A. The behaviour policy (eq. 3) is the prior controller's action, or a random one
with probability epsilon; the target (eqs. 4-5) is greedy, so learning is off-policy and the prior
only decides which samples are seen. All functions are pure and act on one agent; the experiment
engine vmaps them over seeds.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from qran_jax import ran
from qran_jax.validate import check_choice, check_range

PRIORS = ("linear", "ran", "none")
EPSILON_DECAYS = ("constant", "literal", "exponential")
EPSILON_UNITS = ("episode", "step")
TIMEOUTS = ("bootstrap", "terminal")


@dataclasses.dataclass(frozen=True)
class QConfig:
    """Q-learning hyperparameters. Defaults are the paper's Table I.

    Attributes:
      actions: the discrete rotational velocities A, deg/s (static: it sets the Q-vector size).
      gamma: discount factor of eq. (5).
      epsilon0: exploration rate epsilon_0 of eq. (3).
      epsilon_decay: "constant" (epsilon = epsilon0), "literal" (eq. 11 as printed:
        epsilon0 e^{-1/tau} after the first tick) or "exponential" (epsilon0 e^{-n/tau}).
      epsilon_tau: decay constant of the exploration schedule, in ``epsilon_unit`` ticks (static).
      epsilon_unit: whether n counts episodes or agent steps.
      prior: the behaviour controller of eq. (3): "linear" (eq. 15), "ran" (the supervised RAN
        controller of Section V-B) or "none" (greedy on Q: the "without bootstrapping" run).
      timeout: at t = t_max, "bootstrap" from the last state (a time limit is not a state of the
        task) or treat it as "terminal" (Table I lists it as a failure state).
    """

    actions: tuple[float, ...] = (-8.0, 8.0)
    gamma: float = 0.99
    epsilon0: float = 0.2
    epsilon_decay: str = "constant"
    epsilon_tau: float = 50.0
    epsilon_unit: str = "episode"
    prior: str = "linear"
    timeout: str = "bootstrap"

    def __post_init__(self) -> None:
        own = "QConfig"
        if len(self.actions) < 2 or len(set(self.actions)) != len(self.actions):
            raise ValueError(
                f"QConfig.actions = {self.actions!r}: need at least two distinct velocities (deg/s)"
            )
        for a in self.actions:
            check_range(own, "actions", a, -180.0, 180.0)
        check_range(own, "gamma", self.gamma, 0.0, 1.0)
        check_range(own, "epsilon0", self.epsilon0, 0.0, 1.0)
        check_range(own, "epsilon_tau", self.epsilon_tau, 0.0, lo_open=True)
        check_choice(own, "epsilon_decay", self.epsilon_decay, EPSILON_DECAYS)
        check_choice(own, "epsilon_unit", self.epsilon_unit, EPSILON_UNITS)
        check_choice(own, "prior", self.prior, PRIORS)
        check_choice(own, "timeout", self.timeout, TIMEOUTS)


jax.tree_util.register_dataclass(
    QConfig,
    data_fields=["gamma", "epsilon0"],
    meta_fields=["actions", "epsilon_decay", "epsilon_tau", "epsilon_unit", "prior", "timeout"],
)


class LearnInfo(NamedTuple):
    """What one learning step did (per agent step)."""

    td_error: jax.Array
    target: jax.Array
    inserted: jax.Array
    refused: jax.Array


def exploration_rate(config: QConfig, n: jax.Array) -> jax.Array:
    """Epsilon after ``n`` ticks of its schedule (eq. 11)."""
    return ran.decayed_rate(config.epsilon_decay, config.epsilon0, config.epsilon_tau, n)


def action_features(config: QConfig) -> jax.Array:
    """[A] the actions normalized to [0, 1] by the set's range (Section IV-C normalizes x)."""
    u = jnp.asarray(config.actions, jnp.float32)
    return (u - u.min()) / (u.max() - u.min())


def q_values(
    ran_config: ran.RANConfig, net: ran.RANState, config: QConfig, s: jax.Array
) -> jax.Array:
    """Q(s, u) for every u in A (eq. 2). s: normalized state [m]; returns [A]."""
    u = action_features(config).astype(net.centers.dtype)
    xs = jnp.concatenate([jnp.broadcast_to(s, (u.shape[0], s.shape[-1])), u[:, None]], axis=-1)
    return ran.predict_batch(ran_config, net, xs)


def greedy_action(q: jax.Array) -> jax.Array:
    """a' = argmax_u Q(s, u) (eq. 4); ties go to the lowest index."""
    return jnp.argmax(q)


def behaviour_action(
    key: jax.Array, prior_action: jax.Array, epsilon: jax.Array, n_actions: int
) -> jax.Array:
    """Eq. (3): a uniformly random action with probability epsilon, else the prior's action."""
    k_explore, k_action = jax.random.split(key)
    random_action = jax.random.randint(k_action, (), 0, n_actions)
    return jnp.where(jax.random.uniform(k_explore) < epsilon, random_action, prior_action)


def td_target(
    reward: jax.Array, q_next: jax.Array, gamma: jax.Array, terminal: jax.Array
) -> jax.Array:
    """Q^t(s, a) = r + gamma max_u Q(s', u) (eqs. 4-5), with no bootstrap from a terminal s'."""
    return reward + jnp.where(terminal, 0.0, gamma * jnp.max(q_next))


def learn(
    ran_config: ran.RANConfig,
    config: QConfig,
    net: ran.RANState,
    s: jax.Array,
    action: jax.Array,
    reward: jax.Array,
    s_next: jax.Array,
    terminal: jax.Array,
) -> tuple[ran.RANState, LearnInfo]:
    """Steps 4-10 of Section III for one transition (s, a, r, s').

    The TD error of eq. (5) is the RAN's error on the sample (x = [s, a], Q^t(s, a)), so the RAN
    grows or makes an LMS step on it (eqs. 6-10). Q(s', .) is evaluated before the update, with
    the same parameters as Q(s, a).

    Args:
      ran_config, config: hyperparameters.
      net: the Q-network.
      s, s_next: normalized states [m].
      action: index into ``config.actions``.
      reward: the reward of the transition.
      terminal: s' is a goal or failure state (or a time-out with ``timeout="terminal"``).
    """
    target = td_target(reward, q_values(ran_config, net, config, s_next), config.gamma, terminal)
    u = action_features(config)[action].astype(net.centers.dtype)
    x = jnp.concatenate([s.astype(net.centers.dtype), u[None]])
    net, info = ran.update(ran_config, net, x, target)
    return net, LearnInfo(
        td_error=info.error, target=target, inserted=info.inserted, refused=info.refused
    )
