"""Camera sensing of the docking task (paper Section IV-B): pinhole camera, colour blobs, servo.

The real robot thresholds green (the can) and red (the table-edge stripe) pixels in HSV. Here a
fixed number of points sampled on the can's visible side and along the stripe stand for those
pixels: they are projected through a 320 x 240 pinhole, perturbed by Gaussian pixel noise, dropped
with a probability, quantized to integer pixels and kept when they fall inside the image in front
of the camera. From the kept samples:

- the can's blob centre ``(x_o, y_o)`` is their median (Section IV-B);
- the table-edge slope ``b_r`` is the least-squares fit of eqs. (16)-(17) and ``beta_hat =
  arctan(b_r)``;
- the pan-tilt PD servo of eqs. (18)-(19) moves the head to re-centre the can, and the state is
  read off the head: ``P_hat = 80 - a_tilt``, ``alpha_hat = a_pan``.

Frames and signs are those of docs/conventions.md (MuJoCo camera axes; u right, v down; pan
positive left; tilt = depression). Every function is pure and has fixed shapes, so it runs under
``jit`` and ``vmap``; the sample counts are static fields of ``EnvParams``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp

from qran_jax.tasks.docking.geometry import head_limits, wrap_angle

if TYPE_CHECKING:
    from qran_jax.tasks.docking.params import EnvParams

_NEAR_M = 1e-3  # points closer than this to the camera plane (or behind it) are not imaged


class Sensed(NamedTuple):
    """What one sensing pass gives the robot.

    Attributes:
      obs: [3] (P_hat tilt deg, alpha_hat deg, beta_hat deg).
      head_target: [2] (pan, tilt) target for the head servo, rad.
      px: [2] can blob centre (x_o, y_o) in pixels (the previous one where the can is lost).
      can_visible: bool, at least one can sample was kept.
    """

    obs: jax.Array
    head_target: jax.Array
    px: jax.Array
    can_visible: jax.Array


def image_center(params: EnvParams) -> jax.Array:
    """The image centre (x_I, y_I) in pixels: (160, 120) for 320 x 240."""
    return jnp.array([0.5 * params.camera_width, 0.5 * params.camera_height], float)


def project(
    points: jax.Array, cam_pos: jax.Array, cam_R: jax.Array, params: EnvParams
) -> tuple[jax.Array, jax.Array]:
    """Pinhole projection of world points.

    ``u = x_I + f X / Z``, ``v = y_I - f Y / Z`` with (X, Y, -Z) the point in camera axes
    (MuJoCo: the camera looks along -z, +y is image up) and ``f = (W / 2) / tan(FOV / 2)``.

    Args:
      points: [N, 3] world points, m.
      cam_pos: [3] camera optical centre, m.
      cam_R: [3, 3] world-from-camera rotation.
      params: supplies the image size and the FOV.

    Returns:
      uv: [N, 2] continuous pixel coordinates (u right, v down); meaningless where not in front.
      in_front: [N] bool, the point is at least 1 mm in front of the camera.
    """
    local = (points - cam_pos) @ cam_R  # rows: R^T (p - pos)
    depth = -local[:, 2]
    in_front = depth > _NEAR_M
    scale = params.focal_px / jnp.where(in_front, depth, 1.0)
    uv = image_center(params) + jnp.stack([local[:, 0], -local[:, 1]], axis=1) * scale[:, None]
    return uv, in_front


def pixelize(
    key: jax.Array, uv: jax.Array, in_front: jax.Array, params: EnvParams
) -> tuple[jax.Array, jax.Array]:
    """Turns projected samples into detected pixels: noise, dropout, quantization, image bounds.

    Args:
      key: PRNG key for the noise and the dropout.
      uv: [N, 2] continuous pixel coordinates.
      in_front: [N] bool.
      params: supplies ``pixel_noise_px`` (std, px), ``dropout_prob`` and the image size.

    Returns:
      px: [N, 2] integer pixel indices (as floats): pixel (i, j) covers [i, i+1) x [j, j+1).
      mask: [N] bool, the sample was detected (in front, not dropped, inside the image).
    """
    # One uniform draw per sample feeds both the noise (Box-Muller) and the dropout: each
    # separate PRNG call costs about a second of XLA compile time on CPU.
    u = jax.random.uniform(key, (uv.shape[0], 3), uv.dtype)
    radius = jnp.sqrt(-2.0 * jnp.log1p(-u[:, :1]))  # log(1 - u), u in [0, 1): finite
    angle = 2.0 * jnp.pi * u[:, 1:2]
    noise = radius * jnp.concatenate([jnp.cos(angle), jnp.sin(angle)], axis=1)
    noisy = uv + params.pixel_noise_px * noise
    px = jnp.floor(jnp.where(in_front[:, None], noisy, -1.0))
    size = jnp.array([params.camera_width, params.camera_height], px.dtype)
    inside = jnp.all((px >= 0) & (px < size), axis=1)
    kept = u[:, 2] >= params.dropout_prob
    return px, in_front & kept & inside


def blob_center(uv: jax.Array, mask: jax.Array) -> jax.Array:
    """Median x and y of the kept pixels, the can's blob centre (x_o, y_o) (Section IV-B).

    For an even count the two middle values are averaged.

    Args:
      uv: [N, 2] pixel coordinates.
      mask: [N] bool, which rows count.

    Returns:
      [2] the median (x_o, y_o); NaN where no pixel is kept.
    """
    n = jnp.sum(mask)
    # The lower half in ascending order, from top_k of the negated values: XLA:CPU runs it as
    # a partial sort in its runtime, where jnp.sort compares through a compiled callback (three
    # quarters of a camera step). The values are selected, not computed: the same bits.
    neg_low, _ = jax.lax.top_k(jnp.where(mask[:, None], -uv, -jnp.inf).T, uv.shape[0] // 2 + 1)
    lo = -neg_low[:, jnp.maximum((n - 1) // 2, 0)]
    hi = -neg_low[:, jnp.maximum(n // 2, 0)]
    return jnp.where(n > 0, 0.5 * (lo + hi), jnp.nan)


def edge_slope(uv: jax.Array, mask: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Least-squares line ``y = a_r + b_r x`` through the kept red pixels, eqs. (16)-(17).

    Eq. (16) is evaluated in its centred form ``b_r = sum (x - x_bar)(y - y_bar) / sum (x -
    x_bar)^2`` (the same number: multiply both sums by N_r), which loses no float32 digits to
    the cancellation of ``N sum x^2 - (sum x)^2`` at 320-pixel coordinates.

    Args:
      uv: [N, 2] pixel coordinates (x right, y down).
      mask: [N] bool, which rows count.

    Returns:
      b_r: slope (dy/dx in pixels); 0 where fewer than two distinct x are kept.
      a_r: intercept ``y_bar - b_r x_bar`` (eq. 17), px; 0 where nothing is kept.
    """
    w = mask.astype(uv.dtype)
    n = jnp.maximum(jnp.sum(w), 1.0)
    mean = jnp.sum(w[:, None] * uv, axis=0) / n
    dx, dy = uv[:, 0] - mean[0], uv[:, 1] - mean[1]
    sxx = jnp.sum(w * dx * dx)
    sxy = jnp.sum(w * dx * dy)
    b_r = jnp.where(sxx > 0, sxy / jnp.where(sxx > 0, sxx, 1.0), 0.0)
    return b_r, mean[1] - b_r * mean[0]


def servo_delta(px: jax.Array, prev_px: jax.Array, params: EnvParams) -> jax.Array:
    """Pan-tilt PD servo step of eqs. (18)-(19), deg.

    ``dPan = -(K_pp (x_o - x_I) + K_dp dx)`` and ``dTilt = K_pt (y_o - y_I) + K_dt dy``, with
    ``(dx, dy)`` the blob's motion since the previous image. The paper prints both with a plus
    sign; the signs here make the servo reduce the pixel error in this package's conventions:
    pan is positive to the left, so a can right of centre (x_o > x_I) needs less pan; tilt is a
    depression, so a can below centre (y_o > y_I) needs more tilt.

    Args:
      px: [2] current blob centre (x_o, y_o), px.
      prev_px: [2] previous blob centre, px.
      params: supplies K_pp, K_pt (deg/px) and K_dp, K_dt (deg/px per step).

    Returns:
      [2] (dPan, dTilt), deg, to add to the current head angles.
    """
    err = px - image_center(params)
    motion = px - prev_px
    pan = -(params.k_pp * err[0] + params.k_dp * motion[0])
    tilt = params.k_pt * err[1] + params.k_dt * motion[1]
    return jnp.stack([pan, tilt])


def look_at_can(params: EnvParams, cam_pos: jax.Array, theta: jax.Array) -> jax.Array:
    """Head angles that put the can centre on the optical axis, rad, before range clipping.

    Args:
      params: supplies the can height.
      cam_pos: [3] camera optical centre, m (world; the can is at the origin).
      theta: robot heading, rad.

    Returns:
      [2] (pan relative to the heading, positive left; depression below horizontal).
    """
    pan = wrap_angle(jnp.arctan2(-cam_pos[1], -cam_pos[0]) - theta)
    depression = jnp.arctan2(cam_pos[2] - params.can_center_z, jnp.hypot(cam_pos[0], cam_pos[1]))
    return jnp.stack([pan, depression])


def _centred_grid(n: int) -> jax.Array:
    """n points at the centres of n equal cells of [-0.5, 0.5]."""
    return (jnp.arange(n, dtype=float) + 0.5) / n - 0.5


def can_points(params: EnvParams, cam_pos: jax.Array) -> jax.Array:
    """Samples on the part of the can's side that the camera sees, [n_heights * n_angles, 3], m.

    A point of a vertical cylinder of radius r is visible from a camera at horizontal distance d
    from its axis when its angle from the camera direction is below ``arccos(r / d)``; the angles
    cover that arc evenly, the heights cover the can evenly.
    """
    radius = 0.5 * params.can_diameter_m
    toward = jnp.arctan2(cam_pos[1], cam_pos[0])
    dist = jnp.hypot(cam_pos[0], cam_pos[1])
    half_arc = jnp.arccos(jnp.clip(radius / dist, 0.0, 1.0))
    phi = toward + 2.0 * half_arc * _centred_grid(params.n_can_angles)
    z = params.can_center_z + params.can_height_m * _centred_grid(params.n_can_heights)
    ring = jnp.stack([radius * jnp.cos(phi), radius * jnp.sin(phi)], axis=1)
    xy = jnp.broadcast_to(ring, (z.shape[0],) + ring.shape).reshape(-1, 2)
    return jnp.concatenate([xy, jnp.repeat(z, phi.shape[0])[:, None]], axis=1)


def stripe_points(params: EnvParams) -> jax.Array:
    """Samples on the red stripe along the table edge, [n_stripe_rows * n_stripe, 3], m.

    The stripe lies on the table top: ``n_stripe`` samples along its length (y) in each of
    ``n_stripe_rows`` rows across its width, from the edge (x = -can_to_edge) toward the can.
    With the default width 0 and one row it is the edge line itself.
    """
    y = params.stripe_length_m * _centred_grid(params.n_stripe)
    across = params.stripe_width_m * (_centred_grid(params.n_stripe_rows) + 0.5)
    x = -params.can_to_edge_m + across
    xy = jnp.stack(jnp.broadcast_arrays(x[:, None], y[None, :]), axis=-1).reshape(-1, 2)
    return jnp.concatenate([xy, jnp.full_like(xy[:, :1], params.table_height_m)], axis=1)


def sense_camera(
    key: jax.Array,
    params: EnvParams,
    head: jax.Array,
    cam: tuple[jax.Array, jax.Array],
    prev_px: jax.Array,
    prev_beta_deg: jax.Array,
) -> Sensed:
    """One image: blob centre, edge slope, servo target and state estimate (Section IV-B).

    Args:
      key: PRNG key for pixel noise and dropout.
      params: task constants.
      head: [2] current (pan, tilt), rad, as the pan-tilt unit reports them.
      cam: (pos [3], R [3, 3]) the camera pose at this instant.
      prev_px: [2] blob centre of the previous image, px (the D-term of eqs. 18-19).
      prev_beta_deg: last beta_hat, deg, kept when fewer than two stripe pixels are seen.

    Returns:
      Sensed with ``obs = (80 - a_tilt, a_pan, arctan b_r)`` in degrees (80 being the top of
      ``tilt_range_deg``), the servo's new head target (current + delta, clipped to range) and
      the blob centre. A lost can keeps the previous blob centre (the episode fails on it).
    """
    points = jnp.concatenate([can_points(params, cam[0]), stripe_points(params)])
    px_all, mask_all = pixelize(key, *project(points, *cam, params), params)
    n_can = params.n_can_heights * params.n_can_angles
    can_px, can_mask = px_all[:n_can], mask_all[:n_can]
    edge_px, edge_mask = px_all[n_can:], mask_all[n_can:]
    visible = jnp.any(can_mask)
    px = jnp.where(visible, blob_center(can_px, can_mask), prev_px)
    b_r, _ = edge_slope(edge_px, edge_mask)
    beta = jnp.where(jnp.sum(edge_mask) >= 2, jnp.rad2deg(jnp.arctan(b_r)), prev_beta_deg)
    lo, hi = head_limits(params)
    target = jnp.clip(head + jnp.deg2rad(servo_delta(px, prev_px, params)), lo, hi)
    head_deg = jnp.rad2deg(head)
    obs = jnp.stack([params.tilt_range_deg[1] - head_deg[1], head_deg[0], beta])
    return Sensed(obs, target, px, visible)
