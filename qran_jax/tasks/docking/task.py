"""The docking task of Section IV as a ``protocol.Task``: today's numbers, behind the protocol.

The action is the robot's rotational velocity (deg/s, ``QConfig.actions``); the priors are the
linear controller of eq. (15) and the supervised RAN controller of Section V-B, whose
demonstration is recorded under the linear one; a trajectory row is the true pose, the sensed
angles and the command. Its ``[env]`` section is ``EnvParams`` over a simulation profile
(``profiles``); the probes' grid spans the (alpha_hat, beta_hat) failure bounds.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp

from qran_jax.tasks import protocol
from qran_jax.tasks.docking import controllers, core
from qran_jax.tasks.docking.params import EnvParams
from qran_jax.tasks.docking.profiles import DEFAULT_PROFILE, PROFILES

TRAJ_FIELDS = ("x_mm", "y_mm", "theta_deg", "alpha_deg", "beta_deg", "v_rot_deg_s")
PRIORS = ("linear", "ran")
STATES = ("alpha_beta", "alpha_beta_p")
P_SLICES = 5  # P_hat slices of the health grid when P_hat is in the learner's state


def action(actions: Any, index: jax.Array) -> jax.Array:
    """The rotational velocity (deg/s) of action ``index`` of the set ``actions``."""
    return jnp.asarray(actions)[index]


def prior(which: str, cond: Any, prior_net: Any, obs: jax.Array) -> jax.Array:
    """The rotational velocity (deg/s) of the "linear" (eq. 15, ``cond.controller``'s gains) or
    the supervised "ran" controller (Section V-B, the trained ``prior_net``)."""
    if which == "ran":
        return controllers.supervised_ran(cond.supervised_ran, prior_net, obs, cond.env,
                                          cond.supervised.output_scale)
    return controllers.linear(obs, cond.controller)


def demonstration(key: jax.Array, reset_key: jax.Array, cond: Any) -> tuple[jax.Array, jax.Array]:
    """Records (learner input, v_rot / scale) under the linear controller (Section V-B), for
    ``cond.supervised.demo_steps`` steps with auto-reset from ``reset(reset_key)``.

    Returns:
      xs: [demo_steps, 2] normalized (alpha, beta); ys: [demo_steps] v_rot / output_scale.
    """
    obs, state = core.reset(reset_key, cond.env)

    def body(carry, t):
        obs, state = carry
        v = controllers.linear(obs, cond.controller)
        sample = (core.learner_input(obs, cond.env), v / cond.supervised.output_scale)
        obs, state, *_ = core.auto_reset_step(jax.random.fold_in(key, t), state, v, cond.env)
        return (obs, state), sample

    _, (xs, ys) = jax.lax.scan(body, (obs, state), jnp.arange(cond.supervised.demo_steps))
    return xs, ys


def trajectory_row(info: dict, obs: jax.Array, v_rot: jax.Array) -> jax.Array:
    """``TRAJ_FIELDS`` after a step: x, y (mm), theta (deg), alpha_hat, beta_hat (deg), the
    command (deg/s)."""
    return jnp.stack([info["x"] * 1e3, info["y"] * 1e3, info["theta"], obs[1], obs[2], v_rot])


def resolve_env(table: Mapping[str, Any]) -> tuple[dict[str, Any], str]:
    """The ``[env]`` table over its profile's values (``profiles``), and the profile's name.

    Raises:
      ValueError: the profile is not one of ``profiles.PROFILES`` (the message lists them).
    """
    table = dict(table)
    name = table.pop("profile", DEFAULT_PROFILE)
    if not isinstance(name, str) or name not in PROFILES:
        raise ValueError(f"[env] profile = {name!r}: unknown; "
                         f"allowed: {', '.join(PROFILES)}")
    return {**PROFILES[name], **table}, name


def check_actions(actions: tuple[float, ...], params: EnvParams) -> None:
    """Any rotational velocities do (``QConfig`` bounds them to +-180 deg/s)."""
    del actions, params


def grid_axes(env_params: EnvParams, n_grid: int) -> tuple[jax.Array, jax.Array]:
    """The probe grid's axes, deg: ``n_grid`` points spanning each failure bound.

    Returns:
      (alpha_deg [G] in [-alpha_limit, alpha_limit], beta_deg [G] in [-beta_limit, beta_limit]).
    """
    a_lim = jnp.asarray(env_params.alpha_limit_deg, jnp.float32)
    b_lim = jnp.asarray(env_params.beta_limit_deg, jnp.float32)
    return jnp.linspace(-a_lim, a_lim, n_grid), jnp.linspace(-b_lim, b_lim, n_grid)


def angle_obs(alpha_deg: jax.Array, beta_deg: jax.Array) -> jax.Array:
    """Observations [..., 3] (P_hat = 0, alpha_hat, beta_hat), deg, from equal-shaped angles."""
    alpha_deg, beta_deg = jnp.broadcast_arrays(alpha_deg, beta_deg)
    return jnp.stack([jnp.zeros_like(alpha_deg), alpha_deg, beta_deg], axis=-1)


def grid_obs(env_params: EnvParams, n_grid: int) -> jax.Array:
    """[G, G, 3] observations of the grid (axis 0 alpha, axis 1 beta)."""
    alpha, beta = grid_axes(env_params, n_grid)
    return angle_obs(alpha[:, None], beta[None, :])


def health_obs(env_params: EnvParams, form: str, n_grid: int) -> jax.Array:
    """[R, G, 3] observations (deg) of the health grid: the (alpha, beta) grid, at ``P_SLICES``
    slices of P_hat over its range if it is in the learner's state (``form``)."""
    obs = grid_obs(env_params, n_grid)
    if form != "alpha_beta_p":
        return obs
    lo, hi = env_params.tilt_range_deg
    p = jnp.linspace(0.0, 1.0, P_SLICES) * (jnp.asarray(hi) - jnp.asarray(lo))
    obs = jnp.broadcast_to(obs, (P_SLICES, *obs.shape)).at[..., 0].set(p[:, None, None])
    return obs.reshape(-1, n_grid, 3)


TASK = protocol.Task(
    name="docking", reset=core.reset, step=core.step, learner_state=core.learner_state,
    action=action, nearest=controllers.to_discrete, priors=PRIORS, prior=prior,
    demonstration=demonstration, reward_levels=core.reward_levels,
    trajectory_fields=TRAJ_FIELDS, trajectory_row=trajectory_row, params_type=EnvParams,
    resolve_env=resolve_env, states=STATES, defaults=(), check_actions=check_actions,
    health_obs=health_obs, policy_grid=True,
)
