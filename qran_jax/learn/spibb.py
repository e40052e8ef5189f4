"""SPIBB: safe policy improvement with baseline bootstrapping, over a grid of visit counts.

Laroche, Trichelair and Tachet des Combes (2019), "Safe policy improvement with baseline
bootstrapping", keep the baseline's policy on the state-action pairs the data have seen fewer
than N_wedge times and improve on it elsewhere. Here the baseline is the prior controller, and
the state is continuous, so the counts N(s, a) (in transitions) are kept over a fixed grid of
the learner's normalized state box (``bins`` equal cells per dimension): an array
[bins] * m + [A], a state's cell by ``cell``. Beyond the paper (issue 43): the behaviour of
``QConfig.behaviour_spibb`` and the evaluated controller "qran_spibb".
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from qran_jax.learn import qlearning


def init(bins: int, n_state_dims: int, n_actions: int) -> jax.Array:
    """No visits: float32 zeros [bins] * n_state_dims + [n_actions] (bins = 0: zero size, for
    an agent that counts nothing)."""
    return jnp.zeros((bins,) * n_state_dims + (n_actions,), jnp.float32)


def cell(s: jax.Array, bins: int, low: float = 0.0, high: float = 1.0) -> tuple[jax.Array, ...]:
    """The grid index of state ``s`` [m] (in the units of ``low``, ``high``: the normalized
    learner state's box is [0, 1]): one int32 per dimension, of ``bins`` equal cells over
    [low, high]; a state outside the box is clipped into the edge cell, and ``high`` is in the
    last one."""
    frac = (s - low) / (high - low)
    return tuple(jnp.clip(jnp.floor(frac * bins).astype(jnp.int32), 0, bins - 1))


def update(counts: jax.Array, s: jax.Array, a: jax.Array, live: jax.Array) -> jax.Array:
    """``counts`` (``init``'s grid over the unit box) with one more visit of (``cell(s)``,
    action index ``a``) where ``live`` (a bool: nothing from a frozen agent)."""
    return counts.at[(*cell(s, counts.shape[0]), a)].add(live.astype(counts.dtype))


def choice(q: jax.Array, prior: jax.Array, counts_at_s: jax.Array,
           threshold: jax.Array) -> jax.Array:
    """Pi_b-SPIBB's action at one state: the prior's where its own action was seen fewer than
    ``threshold`` (N_wedge, in transitions) times in the state's cell (``counts_at_s`` [A]),
    else the greedy action on ``q`` [A] among the actions seen at least that often.

    Pi_b-SPIBB (Laroche et al., 2019) copies the baseline's probabilities onto the rarely seen
    pairs and gives the rest of the mass to the best well-seen action. A deterministic baseline
    puts all its mass on one action: if that pair is rare the policy is the baseline's, else
    it is the greedy choice over the well-seen actions (a set that holds the baseline's). A
    threshold of 0 sees every action: greedy on ``q`` everywhere.
    """
    seen = counts_at_s >= threshold
    best = qlearning.greedy_action(jnp.where(seen, q, -jnp.inf))
    return jnp.where(seen[prior], best, prior)
