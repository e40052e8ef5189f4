"""The Q-function of a trained run, probed on a grid of states and along visited states.

Q(s, u) = w^T phi([s, u]) + b (eq. 2) is evaluated for every action u of the set A on an
``n_grid x n_grid`` grid of (alpha_hat, beta_hat) spanning the failure bounds, with the inputs
normalized exactly as the learner sees them (``docking.learner_input``). The greedy action (eq. 4)
is compared with the prior's action, the linear controller of eq. (15) discretized onto A
(``controllers.to_discrete``). ``health`` gathers the learner's health measures (centres outside
the input box, Q values outside the reachable return range, max |Q|, insertions at failures) and
their flags. All functions are pure and act on one agent; the engine vmaps them.

With ``qlearning.state = "alpha_beta_p"`` the Q grid is the P_hat = 0 slice (the goal distance);
the health grid takes ``P_SLICES`` slices of P_hat over its range.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from qran_jax.learn import qlearning, ran
from qran_jax.tasks import docking
from qran_jax.tasks.docking import controllers

GRID = 41  # grid nodes per axis of the engine's probe (odd: alpha = beta = 0 is a node)
P_SLICES = 5  # P_hat slices of the health grid when P_hat is in the learner's state


def grid_axes(env_params: docking.EnvParams, n_grid: int) -> tuple[jax.Array, jax.Array]:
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


def _grid_obs(env_params: docking.EnvParams, n_grid: int) -> jax.Array:
    """[G, G, 3] observations of the grid (axis 0 alpha, axis 1 beta)."""
    alpha, beta = grid_axes(env_params, n_grid)
    return _obs(alpha[:, None], beta[None, :])


def q_at(ran_config: ran.RANConfig, net: ran.RANState, q_config: qlearning.QConfig,
         env_params: docking.EnvParams, obs: jax.Array) -> jax.Array:
    """Q(s, u) for every u in A (eq. 2) at observations ``obs`` [..., 3] (deg); returns [..., A]."""
    s = docking.learner_state(obs, env_params, q_config.state)
    flat = s.reshape(-1, s.shape[-1])
    q = jax.vmap(lambda x: qlearning.q_values(ran_config, net, q_config, x))(flat)
    return q.reshape(s.shape[:-1] + (len(q_config.actions),))


def q_grid(ran_config: ran.RANConfig, net: ran.RANState, q_config: qlearning.QConfig,
           env_params: docking.EnvParams, n_grid: int = GRID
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
              env_params: docking.EnvParams, n_grid: int = GRID) -> jax.Array:
    """[G, G] int32 prior action index (eq. 15, discretized) on the grid of ``q_grid``."""
    alpha, beta = grid_axes(env_params, n_grid)
    return prior_actions(controller_params, q_config, alpha[:, None], beta[None, :])


def agreement(ran_config: ran.RANConfig, net: ran.RANState, q_config: qlearning.QConfig,
              env_params: docking.EnvParams, controller_params: controllers.ControllerParams,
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


def centres_outside_box(ran_config: ran.RANConfig, net: qlearning.QNet,
                        q_config: qlearning.QConfig | None = None) -> jax.Array:
    """Share of the active neurons whose centre has a coordinate outside the input box [0, 1]^D.

    Learner inputs are clipped to [0, 1] (``docking.learner_input``) and actions normalized to it,
    so such a centre has drifted (eq. 10's centre update) out of the region samples come from.
    With one RAN per action the share is over the neurons of all of them. ``ran_config`` is
    taken for uniformity with the other probes (the centres carry D).

    Returns:
      Scalar float32 in [0, 1]; 0 when the network has no neuron; NaN for the MLP (no centres).
    """
    del ran_config
    if q_config is not None and q_config.approximator == "mlp":
        return jnp.full((), jnp.nan, jnp.float32)
    active = jnp.arange(net.centers.shape[-2]) < net.count[..., None]
    outside = jnp.any((net.centers < 0.0) | (net.centers > 1.0), axis=-1) & active
    return (jnp.sum(outside) / jnp.maximum(jnp.sum(net.count), 1)).astype(jnp.float32)


def _health_obs(q_config: qlearning.QConfig, env_params: docking.EnvParams,
                n_grid: int) -> jax.Array:
    """[R, G, 3] observations (deg) of the health grid: the Q grid's, at every P_hat slice."""
    obs = _grid_obs(env_params, n_grid)
    if q_config.state != "alpha_beta_p":
        return obs
    lo, hi = env_params.tilt_range_deg
    p = jnp.linspace(0.0, 1.0, P_SLICES) * (jnp.asarray(hi) - jnp.asarray(lo))
    obs = jnp.broadcast_to(obs, (P_SLICES, *obs.shape)).at[..., 0].set(p[:, None, None])
    return obs.reshape(-1, n_grid, 3)


def q_health(ran_config: ran.RANConfig, net: qlearning.QNet, q_config: qlearning.QConfig,
             env_params: docking.EnvParams, n_grid: int = GRID) -> tuple[jax.Array, jax.Array]:
    """Max |Q(s, u)| and the share of Q(s, u) outside the return range, on the probe grid.

    The grid is ``q_grid``'s (every action, ``P_SLICES`` slices of P_hat if it is in the state),
    evaluated one alpha row at a time (``lax.map``), so the memory does not grow with G^2 K.

    Returns:
      (max_abs_q, share_outside), float32 scalars: NaN max if some Q is not finite;
      ``qlearning.outside_range`` of ``qlearning.return_bounds`` decides "outside".
    """
    lo, hi = qlearning.return_bounds(q_config, docking.reward_levels(env_params))

    def row(obs_row):
        q = q_at(ran_config, net, q_config, env_params, obs_row)
        return jnp.max(jnp.abs(q)), jnp.sum(qlearning.outside_range(q, lo, hi))

    rows = _health_obs(q_config, env_params, n_grid)
    max_abs, n_out = jax.lax.map(row, rows)
    total = rows.shape[0] * n_grid * len(q_config.actions)
    return jnp.max(max_abs).astype(jnp.float32), (jnp.sum(n_out) / total).astype(jnp.float32)


def health(ran_config: ran.RANConfig, net: qlearning.QNet, q_config: qlearning.QConfig,
           env_params: docking.EnvParams, train: qlearning.HealthLog,
           n_grid: int = GRID) -> dict[str, jax.Array]:
    """The health measures of one trained learner and their flags.

    Args:
      ran_config, net, q_config, env_params: the trained Q-network and its condition.
      train: the counters gathered during training.
      n_grid: probe grid nodes per axis.

    Returns:
      ``q_outside_grid`` (share of grid Q values outside the return range), ``max_abs_q`` (on
      the grid), ``q_outside_train`` (share of training steps with some Q(s, u) outside),
      ``max_abs_q_train``, ``failures``, ``failure_insertions`` (int32), and bool flags:
      ``flag_centres_outside`` (a centre outside the box), ``flag_q_outside`` (a grid or
      training Q outside the range), ``flag_max_abs_q`` (max |Q|, grid or training, beyond
      max(|lo|, |hi|) plus the tolerance, or not finite), ``flag_no_failure_insertion`` (a
      growing RAN met failures but inserted no neuron at any of them; never for the baselines).
    """
    lo, hi = qlearning.return_bounds(q_config, docking.reward_levels(env_params))
    max_q, share = q_health(ran_config, net, q_config, env_params, n_grid)
    limit = jnp.maximum(jnp.abs(lo), jnp.abs(hi)) + qlearning.RANGE_TOL * (hi - lo)
    grows = q_config.approximator == "ran" and ran_config.growth == "ran"
    return {
        "q_outside_grid": share, "max_abs_q": max_q,
        "q_outside_train": (train.q_outside / jnp.maximum(train.steps, 1)).astype(jnp.float32),
        "max_abs_q_train": train.max_abs_q,
        "failures": train.failures, "failure_insertions": train.failure_insertions,
        "flag_centres_outside": centres_outside_box(ran_config, net, q_config) > 0,
        "flag_q_outside": (share > 0) | (train.q_outside > 0),
        "flag_max_abs_q": ~(max_q <= limit) | (train.max_abs_q > limit),
        "flag_no_failure_insertion": jnp.asarray(grows) & (train.failures > 0)
        & (train.failure_insertions == 0),
    }
