"""The docking task of Section IV as a ``protocol.Task``: today's numbers, behind the protocol.

The action is the robot's rotational velocity (deg/s, ``QConfig.actions``); the priors are the
linear controller of eq. (15) and the supervised RAN controller of Section V-B, whose
demonstration is recorded under the linear one; a trajectory row is the true pose, the sensed
angles and the command.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from qran_jax.tasks import protocol
from qran_jax.tasks.docking import controllers, core

TRAJ_FIELDS = ("x_mm", "y_mm", "theta_deg", "alpha_deg", "beta_deg", "v_rot_deg_s")
PRIORS = ("linear", "ran")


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


TASK = protocol.Task(
    name="docking", reset=core.reset, step=core.step, learner_state=core.learner_state,
    action=action, nearest=controllers.to_discrete, priors=PRIORS, prior=prior,
    demonstration=demonstration, reward_levels=core.reward_levels,
    trajectory_fields=TRAJ_FIELDS, trajectory_row=trajectory_row,
)
