"""The Q-function of a trained run, probed on a grid of states and along visited states.

Q(s, u) = w^T phi([s, u]) + b (eq. 2) is evaluated for every action u of the set A on an
``n_grid x n_grid`` grid of (alpha_hat, beta_hat) spanning the failure bounds, with the inputs
normalized exactly as the learner sees them (``docking.learner_input``). The greedy action (eq. 4)
is compared with the prior's action, the linear controller of eq. (15) discretized onto A
(``controllers.to_discrete``). ``health`` gathers the learner's health measures (centres outside
the input box, Q values outside the reachable return range, max |Q|, insertions at failures) and
their flags on any task (its ``health_obs``); the grid and the agreement are the docking
task's (``Task.policy_grid``). All functions are pure and act on one agent; the engine vmaps
them.

With ``qlearning.state = "alpha_beta_p"`` the Q grid is the P_hat = 0 slice (the goal distance);
the health grid takes ``docking.task.P_SLICES`` slices of P_hat over its range.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from qran_jax.learn import learner_health, qlearning, ran
from qran_jax.tasks import docking, protocol
from qran_jax.tasks.docking import controllers
from qran_jax.tasks.docking.task import TASK as DOCKING
from qran_jax.tasks.docking.task import angle_obs, grid_axes, grid_obs

GRID = 41  # grid nodes per axis of the engine's probe (odd: alpha = beta = 0 is a node)


def q_at(ran_config: ran.RANConfig, net: qlearning.QNet, q_config: qlearning.QConfig,
         env_params, obs: jax.Array, task: protocol.Task = DOCKING) -> jax.Array:
    """Q(s, u) for every u in A (eq. 2) at observations ``obs`` [..., obs] of ``task`` (docking:
    (P_hat, alpha_hat, beta_hat), deg); returns [..., A]."""
    s = task.learner_state(obs, env_params, q_config.state)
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
    return q_at(ran_config, net, q_config, env_params, grid_obs(env_params, n_grid)), alpha, beta


def greedy_map(q: jax.Array) -> jax.Array:
    """[...] int32 greedy action index argmax_u Q(s, u) (eq. 4) of Q-values [..., A]; ties low."""
    return jnp.argmax(q, axis=-1).astype(jnp.int32)


def prior_actions(controller_params: controllers.ControllerParams, q_config: qlearning.QConfig,
                  alpha_deg: jax.Array, beta_deg: jax.Array) -> jax.Array:
    """[...] int32 index of the prior's action: eq. (15) ``K_a alpha + K_b beta`` (deg/s) mapped
    to the nearest action of A (``controllers.to_discrete``); angles in deg."""
    v = controllers.linear(angle_obs(alpha_deg, beta_deg), controller_params)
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
    greedy = greedy_map(q_at(ran_config, net, q_config, env_params, angle_obs(alpha_deg, beta_deg)))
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
      Scalar float32 in [0, 1]; 0 when the network has no neuron; NaN for the MLP and the
      tiles (no centres).
    """
    del ran_config
    if q_config is not None and q_config.approximator != "ran":
        return jnp.full((), jnp.nan, jnp.float32)
    active = jnp.arange(net.centers.shape[-2]) < net.count[..., None]
    outside = jnp.any((net.centers < 0.0) | (net.centers > 1.0), axis=-1) & active
    return (jnp.sum(outside) / jnp.maximum(jnp.sum(net.count), 1)).astype(jnp.float32)


def q_health(task: protocol.Task, ran_config: ran.RANConfig, net: qlearning.QNet,
             q_config: qlearning.QConfig, env_params, n_grid: int = GRID
             ) -> tuple[jax.Array, jax.Array]:
    """Max |Q(s, u)| and the share of Q(s, u) outside the return range, on the health grid.

    The grid is the task's ``health_obs`` (docking: ``q_grid``'s, at ``docking.task.P_SLICES``
    slices of P_hat if it is in the state) with every action, evaluated one row at a time
    (``lax.map``), so the memory does not grow with the grid's size times the neurons.

    Returns:
      (max_abs_q, share_outside), float32 scalars: NaN max if some Q is not finite;
      ``learner_health.outside_range`` of ``learner_health.return_bounds`` decides "outside".
    """
    lo, hi = learner_health.return_bounds(q_config, task.reward_levels(env_params))

    def row(obs_row):
        q = q_at(ran_config, net, q_config, env_params, obs_row, task)
        return jnp.max(jnp.abs(q)), jnp.sum(learner_health.outside_range(q, lo, hi))

    rows = task.health_obs(env_params, q_config.state, n_grid)
    max_abs, n_out = jax.lax.map(row, rows)
    total = rows.shape[0] * rows.shape[1] * len(q_config.actions)
    return jnp.max(max_abs).astype(jnp.float32), (jnp.sum(n_out) / total).astype(jnp.float32)


def health(task: protocol.Task, ran_config: ran.RANConfig, net: qlearning.QNet,
           q_config: qlearning.QConfig, env_params, train: learner_health.HealthLog,
           n_grid: int = GRID) -> dict[str, jax.Array]:
    """The health measures of one trained learner and their flags.

    Args:
      task: the learner's task (its health grid and reward levels).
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
    lo, hi = learner_health.return_bounds(q_config, task.reward_levels(env_params))
    max_q, share = q_health(task, ran_config, net, q_config, env_params, n_grid)
    limit = jnp.maximum(jnp.abs(lo), jnp.abs(hi)) + learner_health.RANGE_TOL * (hi - lo)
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
