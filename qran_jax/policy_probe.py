"""The Q-function of a trained run, probed on a grid of states and along visited states.

Q(s, u) = w^T phi([s, u]) + b (eq. 2) is evaluated for every action u of the set A on an
``n_grid x n_grid`` grid of (alpha_hat, beta_hat) spanning the failure bounds, with the inputs
normalized exactly as the learner sees them (``envs.learner_input``). The greedy action (eq. 4)
is compared with the prior's action, the linear controller of eq. (15) discretized onto A
(``controllers.to_discrete``). All functions are pure and act on one agent; the engine vmaps them.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from qran_jax import controllers, envs, qlearning, ran

GRID = 41  # grid nodes per axis of the engine's probe (odd: alpha = beta = 0 is a node)


def grid_axes(env_params: envs.EnvParams, n_grid: int) -> tuple[jax.Array, jax.Array]:
    """The probe grid's axes, deg: ``n_grid`` points spanning each failure bound.

    Returns:
      (alpha_deg [G] in [-alpha_limit, alpha_limit], beta_deg [G] in [-beta_limit, beta_limit]).
    """
    a_lim = jnp.asarray(env_params.alpha_limit_deg, jnp.float32)
    b_lim = jnp.asarray(env_params.beta_limit_deg, jnp.float32)
    return jnp.linspace(-a_lim, a_lim, n_grid), jnp.linspace(-b_lim, b_lim, n_grid)


def _obs(alpha_deg: jax.Array, beta_deg: jax.Array) -> jax.Array:
    """Observations [..., 3] (P_hat = 0, alpha_hat, beta_hat), deg, from equal-shaped angles."""
    alpha_deg, beta_deg = jnp.broadcast_arrays(alpha_deg, beta_deg)
    return jnp.stack([jnp.zeros_like(alpha_deg), alpha_deg, beta_deg], axis=-1)


def _grid_obs(env_params: envs.EnvParams, n_grid: int) -> jax.Array:
    """[G, G, 3] observations of the grid (axis 0 alpha, axis 1 beta)."""
    alpha, beta = grid_axes(env_params, n_grid)
    return _obs(alpha[:, None], beta[None, :])


def q_at(ran_config: ran.RANConfig, net: ran.RANState, q_config: qlearning.QConfig,
         env_params: envs.EnvParams, obs: jax.Array) -> jax.Array:
    """Q(s, u) for every u in A (eq. 2) at observations ``obs`` [..., 3] (deg); returns [..., A]."""
    s = envs.learner_input(obs, env_params)
    flat = s.reshape(-1, s.shape[-1])
    q = jax.vmap(lambda x: qlearning.q_values(ran_config, net, q_config, x))(flat)
    return q.reshape(s.shape[:-1] + (len(q_config.actions),))


def q_grid(ran_config: ran.RANConfig, net: ran.RANState, q_config: qlearning.QConfig,
           env_params: envs.EnvParams, n_grid: int = GRID
           ) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Q(s, u) (eq. 2: w^T phi([s, u]) + b) for every action on the (alpha_hat, beta_hat) grid.

    Args:
      ran_config, net: the Q-network.
      q_config: supplies the action set A (deg/s).
      env_params: supplies the failure bounds (deg) and so the learner's input normalization.
      n_grid: grid nodes per axis (static).

    Returns:
      (q [G, G, A], alpha_deg [G], beta_deg [G]): axis 0 of ``q`` is alpha_hat, axis 1 beta_hat.
    """
    alpha, beta = grid_axes(env_params, n_grid)
    return q_at(ran_config, net, q_config, env_params, _grid_obs(env_params, n_grid)), alpha, beta


def greedy_map(q: jax.Array) -> jax.Array:
    """[...] int32 greedy action index argmax_u Q(s, u) (eq. 4) of Q-values [..., A]; ties low."""
    return jnp.argmax(q, axis=-1).astype(jnp.int32)


def prior_actions(controller_params: controllers.ControllerParams, q_config: qlearning.QConfig,
                  alpha_deg: jax.Array, beta_deg: jax.Array) -> jax.Array:
    """[...] int32 index of the prior's action: eq. (15) ``K_a alpha + K_b beta`` (deg/s) mapped
    to the nearest action of A (``controllers.to_discrete``); angles in deg."""
    v = controllers.linear(_obs(alpha_deg, beta_deg), controller_params)
    return controllers.to_discrete(v, q_config.actions)


def prior_map(controller_params: controllers.ControllerParams, q_config: qlearning.QConfig,
              env_params: envs.EnvParams, n_grid: int = GRID) -> jax.Array:
    """[G, G] int32 prior action index (eq. 15, discretized) on the grid of ``q_grid``."""
    alpha, beta = grid_axes(env_params, n_grid)
    return prior_actions(controller_params, q_config, alpha[:, None], beta[None, :])


def agreement(ran_config: ran.RANConfig, net: ran.RANState, q_config: qlearning.QConfig,
              env_params: envs.EnvParams, controller_params: controllers.ControllerParams,
              alpha_deg: jax.Array, beta_deg: jax.Array, mask: jax.Array) -> jax.Array:
    """Share of visited states where the greedy action (eq. 4) equals the prior's (eq. 15).

    Args:
      ran_config, net, q_config, env_params: the Q-network, its action set and input scaling.
      controller_params: the linear prior's gains (1/s).
      alpha_deg, beta_deg: [...] visited alpha_hat, beta_hat, deg.
      mask: [...] bool, which entries are visited states.

    Returns:
      Scalar float32 in [0, 1]; NaN where ``mask`` holds no state.
    """
    greedy = greedy_map(q_at(ran_config, net, q_config, env_params, _obs(alpha_deg, beta_deg)))
    same = (greedy == prior_actions(controller_params, q_config, alpha_deg, beta_deg)) & mask
    n = jnp.sum(mask)
    return jnp.where(n > 0, jnp.sum(same) / jnp.maximum(n, 1), jnp.nan).astype(jnp.float32)


def centres_outside_box(ran_config: ran.RANConfig, net: ran.RANState) -> jax.Array:
    """Share of the active neurons whose centre has a coordinate outside the input box [0, 1]^D.

    Learner inputs are clipped to [0, 1] (``envs.learner_input``) and actions normalized to it,
    so such a centre has drifted (eq. 10's centre update) out of the region samples come from.
    ``ran_config`` is taken for uniformity with the other probes (the centres carry D).

    Returns:
      Scalar float32 in [0, 1]; 0 when the network has no neuron.
    """
    del ran_config
    outside = jnp.any((net.centers < 0.0) | (net.centers > 1.0), axis=-1) & ran.active_mask(net)
    return (jnp.sum(outside) / jnp.maximum(net.count, 1)).astype(jnp.float32)
