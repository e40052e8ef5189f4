"""Kinematic PeopleBot: the unicycle of eq. (14) and a slew-rate-limited pan-tilt head.

The dynamics interface shared with ``qran_jax/tasks/docking/mjx_dynamics.py`` (SI units, see
docs/conventions.md)::

    init(params, pose) -> DynState          # pose [5] = (x m, y m, theta rad, pan rad, tilt rad)
    step(params, dyn, command) -> DynState  # command [4] = (v_trans m/s, v_rot rad/s,
                                            #                pan_target rad, tilt_target rad)
    pose(params, dyn) -> [5]                # true (x, y, theta, pan, tilt)
    camera_pose(params, dyn) -> (pos [3], R [3, 3])   # world-from-camera, MuJoCo camera axes

The base moves along the exact arc of constant (v_trans, v_rot) over one control period, which is
the solution of eq. (14) written in Cartesian coordinates; the head is a servo that turns toward
its target at no more than its slew rate and stays inside its range. With ``base_tau_s > 0`` the
drive follows the velocity command through a first-order lag (``lag.first_order``, the momentum
the paper names in Section IV-A) and the arc is driven at the lagged velocities' mean over the
period; with 0 (the default) it is the command itself.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp

from qran_jax.tasks.docking.geometry import head_limits, mount_camera_pose, wrap_angle
from qran_jax.tasks.docking.lag import first_order

if TYPE_CHECKING:
    from qran_jax.tasks.docking.params import EnvParams


class KinematicState(NamedTuple):
    """State of the kinematic robot.

    Attributes:
      q: [5] float, (x m, y m, theta rad, pan rad, tilt rad); theta is kept in (-pi, pi].
      vel: [2] float, the drive's actual (v_trans m/s, v_rot rad/s) at the end of the last period
        (equal to the last command without lag; zero at rest).
    """

    q: jax.Array
    vel: jax.Array


def init(params: EnvParams, pose: jax.Array) -> KinematicState:
    """Places the robot at ``pose`` [5] (x m, y m, theta rad, pan rad, tilt rad), head clipped."""
    pose = jnp.asarray(pose, float)
    lo, hi = head_limits(params)
    head = jnp.clip(pose[3:], lo, hi)
    q = jnp.concatenate([pose[:2], wrap_angle(pose[2:3]), head])
    return KinematicState(q, jnp.zeros(2, q.dtype))


def _arc(xy_theta: jax.Array, v: jax.Array, w: jax.Array, dt: jax.Array) -> jax.Array:
    """Exact unicycle motion over ``dt`` at constant v (m/s) and w (rad/s), eq. (14).

    The chord of the arc has length ``v dt sinc(w dt / 2)`` and points along the mean heading
    ``theta + w dt / 2``; ``jnp.sinc`` keeps this exact and finite as w -> 0 (a straight line).
    """
    x, y, theta = xy_theta[0], xy_theta[1], xy_theta[2]
    half = 0.5 * w * dt
    chord = v * dt * jnp.sinc(half / jnp.pi)  # jnp.sinc(z) = sin(pi z) / (pi z)
    mid = theta + half
    x_new, y_new = x + chord * jnp.cos(mid), y + chord * jnp.sin(mid)
    return jnp.stack([x_new, y_new, wrap_angle(theta + 2.0 * half)])


def _head(params: EnvParams, head: jax.Array, target: jax.Array) -> jax.Array:
    """Moves the head [2] (rad) toward ``target`` by at most the slew rate times dt, in range."""
    rate = jnp.deg2rad(jnp.stack([params.pan_rate_deg_s, params.tilt_rate_deg_s])) * params.dt
    lo, hi = head_limits(params)
    return jnp.clip(head + jnp.clip(target - head, -rate, rate), lo, hi)


def step(params: EnvParams, dyn: KinematicState, command: jax.Array) -> KinematicState:
    """Advances one control period ``params.dt`` (s).

    Args:
      params: the task constants.
      dyn: the current state.
      command: [4] (v_trans m/s, v_rot rad/s, pan_target rad, tilt_target rad).

    Returns:
      The state after ``params.dt`` seconds.
    """
    vel, mean = first_order(dyn.vel, command[:2], params.dt, params.base_tau_s)
    base = _arc(dyn.q[:3], mean[0], mean[1], params.dt)
    return KinematicState(jnp.concatenate([base, _head(params, dyn.q[3:], command[2:])]), vel)


def pose(params: EnvParams, dyn: KinematicState) -> jax.Array:
    """The true pose [5] (x m, y m, theta rad, pan rad, tilt rad)."""
    del params  # the state is the pose
    return dyn.q


def camera_pose(params: EnvParams, dyn: KinematicState) -> tuple[jax.Array, jax.Array]:
    """World pose of the camera, see ``geometry.mount_camera_pose``."""
    return mount_camera_pose(params, dyn.q)
