"""Geometry shared by the robot bases and the camera: angle wrapping, head limits, camera mount.

Both dynamics (``kinematic``, ``mjx_dynamics``), the camera pipeline (``vision``) and the task
rules (``core``) read these; none of them is imported back here (SI units, docs/conventions.md).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp

if TYPE_CHECKING:
    from qran_jax.tasks.docking.params import EnvParams


def wrap_angle(a: jax.Array) -> jax.Array:
    """Wraps an angle in radians to (-pi, pi]."""
    return jnp.pi - jnp.mod(jnp.pi - a, 2.0 * jnp.pi)


def head_limits(params: EnvParams) -> tuple[jax.Array, jax.Array]:
    """Lower and upper head limits ([2] each: pan, tilt) in radians."""
    lo = jnp.deg2rad(jnp.stack([params.pan_range_deg[0], params.tilt_range_deg[0]]))
    hi = jnp.deg2rad(jnp.stack([params.pan_range_deg[1], params.tilt_range_deg[1]]))
    return lo, hi


def mount_camera_pose(params: EnvParams, q: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Camera pose for a robot pose ``q`` [5] (x m, y m, theta rad, pan rad, tilt rad).

    The optical centre sits ``cam_forward_m`` ahead of the axle at height ``cam_height_m`` (the
    small offsets of the optical centre from the pan and tilt axes are neglected). The head pans
    about the robot's z axis, then tilts (depression) about the panned camera's x axis.

    Returns:
      pos: [3] world position, m.
      R: [3, 3] world-from-camera rotation; columns are the camera's x (image right), y (image
        up) and z (backwards: the camera looks along -z), MuJoCo's convention.
    """
    x, y, theta, pan, tilt = q[0], q[1], q[2], q[3], q[4]
    pos = jnp.stack([
        x + params.cam_forward_m * jnp.cos(theta),
        y + params.cam_forward_m * jnp.sin(theta),
        jnp.asarray(params.cam_height_m, q.dtype),
    ])
    yaw = theta + pan
    cy, sy, ct, st = jnp.cos(yaw), jnp.sin(yaw), jnp.cos(tilt), jnp.sin(tilt)
    zero = jnp.zeros_like(cy)
    right = jnp.stack([sy, -cy, zero])
    up = jnp.stack([st * cy, st * sy, ct])
    back = jnp.stack([-ct * cy, -ct * sy, st])
    return pos, jnp.stack([right, up, back], axis=1)
