"""The docking task of Section IV as a gymnax-style pure-JAX environment.

A PeopleBot drives toward a table until its gripper is over a green can, steering by its
rotational velocity (the action, deg/s) while its translational velocity follows the tilt of its
camera, ``v_trans = K_P * P_hat`` mm/s with ``P_hat = 80 - a_tilt`` (Section IV-C). Every
function is pure over pytrees and runs under ``jax.jit(jax.vmap(...))``; ``params`` picks the
dynamics ("kinematic" or "mjx") and the sensing ("ideal" or "camera") statically.

Task rules (docs/simulation.md gives the numbers and their sources):

- goal: the can lies between the gripper paddles (true geometry: lateral and longitudinal offset
  of the can centre from the gripper centre and heading within tolerance) without a collision;
- failure: ``|alpha_hat| > 80`` or ``|beta_hat| > 60`` deg on the robot's own estimates
  (Table I), the can lost from the image, or the body's front past the table edge;
- truncation: ``t >= t_max`` (Table I); it is rewarded like a failure, but reported apart so a
  learner can bootstrap through it.

What the real robot adds to eq. (14) (Section IV-A: "time lag and the momentum of the robot and
camera control") is optional and off by default: vision latency (``latency_steps``: the robot
acts on, and judges failure by, an observation that many frames old), a lag between the head
servo's command and the head (``head_tau_s``), the drive's lag (``base_tau_s``, kinematic base;
``kinematic.py``) and a stripe of finite width (``stripe_width_m``, ``vision.py``).
"""

from __future__ import annotations

import importlib
from types import ModuleType
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from qran_jax.tasks import protocol
from qran_jax.tasks.docking import vision
from qran_jax.tasks.docking.geometry import head_limits, mount_camera_pose, wrap_angle
from qran_jax.tasks.docking.lag import first_order
from qran_jax.tasks.docking.params import EnvParams
from qran_jax.tasks.protocol import split_step_key

_DYNAMICS_MODULES = {"kinematic": "qran_jax.tasks.docking.kinematic",
                     "mjx": "qran_jax.tasks.docking.mjx_dynamics"}

# Failure reason codes (info["failure_reason"]); 0 = no failure. A step that fails for several
# reasons reports the first in this order.
FAIL_NONE, FAIL_COLLISION, FAIL_LOST, FAIL_ALPHA, FAIL_BETA = 0, 1, 2, 3, 4


class EnvState(NamedTuple):
    """Everything that changes during an episode.

    Attributes:
      dyn: the dynamics state (``kinematic.KinematicState`` or the MJX one).
      t: int32 steps taken in this episode.
      head_target: [2] (pan, tilt) target of the head servo for the next step, rad (after the
        command lag ``head_tau_s``).
      prev_px: [2] the can's blob centre in the last image, px (the D-term of eqs. 18-19).
      obs: [3] the observation the robot has now (P_hat, alpha_hat, beta_hat), deg: the image
        of ``latency_steps`` frames ago.
      pending: [latency_steps, 3] the newer observations still in the vision pipeline, oldest
        first (the last row is the latest image's).
    """

    dyn: Any
    t: jax.Array
    head_target: jax.Array
    prev_px: jax.Array
    obs: jax.Array
    pending: jax.Array


def dynamics_module(params: EnvParams) -> ModuleType:
    """The dynamics implementation named by ``params.dynamics``, imported on first use."""
    return importlib.import_module(_DYNAMICS_MODULES[params.dynamics])


def polar_state(params: EnvParams, q: jax.Array) -> jax.Array:
    """True polar state of eq. (14) for pose ``q`` [>= 3] (x m, y m, theta rad).

    Returns:
      [3] (P in m: axle to goal point; alpha in deg: bearing of the goal point relative to the
      heading; beta in deg = -beta_14 = theta + alpha, the world bearing of the goal point).
    """
    dx, dy = -params.gripper_reach_m - q[0], -q[1]
    bearing = jnp.arctan2(dy, dx)
    alpha = wrap_angle(bearing - q[2])
    return jnp.stack([jnp.hypot(dx, dy), jnp.rad2deg(alpha), jnp.rad2deg(bearing)])


def grasp_errors(params: EnvParams, q: jax.Array) -> jax.Array:
    """Can centre relative to the gripper centre in the robot frame, [2] (e_lon, e_lat), m.

    ``e_lon > 0``: the can is ahead of the gripper centre; ``e_lat > 0``: to its left.
    """
    c, s = jnp.cos(q[2]), jnp.sin(q[2])
    gx = q[0] + params.gripper_reach_m * c
    gy = q[1] + params.gripper_reach_m * s
    return jnp.stack([-gx * c - gy * s, gx * s - gy * c])


def learner_input(obs: jax.Array, params: EnvParams) -> jax.Array:
    """The learner's (alpha, beta) in [0, 1], normalized by the failure bounds (Section IV-C).

    ``(alpha + 80) / 160`` and ``(beta + 60) / 120`` with the default limits, clipped.
    """
    lim = jnp.stack([params.alpha_limit_deg, params.beta_limit_deg])
    return jnp.clip((obs[..., 1:3] + lim) / (2.0 * lim), 0.0, 1.0)


def learner_state(obs: jax.Array, params: EnvParams, state: str = "alpha_beta") -> jax.Array:
    """The learner's state s [..., m] in [0, 1] from observations (P_hat, alpha_hat, beta_hat).

    [alpha, beta] normalized by the failure bounds (``learner_input``, Section IV-C); with
    ``state = "alpha_beta_p"`` (``QConfig.state``) also P_hat / 60 deg (the span of the tilt
    range: P = 80 - a_tilt lies in [0, 60] deg), clipped to [0, 1].
    """
    s = learner_input(obs, params)
    if state == "alpha_beta":
        return s
    lo, hi = params.tilt_range_deg
    p = jnp.clip(obs[..., :1] / (jnp.asarray(hi) - jnp.asarray(lo)), 0.0, 1.0)
    return jnp.concatenate([s, p.astype(s.dtype)], axis=-1)


def reward_levels(params: EnvParams) -> tuple[Any, Any, Any, Any]:
    """(goal, failure and step rewards, time limit in steps): what the returns are made of
    (Table I), for ``learner_health.return_bounds``."""
    return params.reward_goal, params.reward_failure, params.reward_step, params.t_max


def start_pose(
    distance_m: jax.Array, position_angle_deg: jax.Array, heading_offset_deg: jax.Array,
    params: EnvParams,
) -> jax.Array:
    """A start pose [3] (x m, y m, theta deg) for ``reset_to``.

    Args:
      distance_m: axle to goal point, m.
      position_angle_deg: robot position around the goal seen from the goal, deg (0 = straight
        behind, on the table normal; positive = to the left, +y).
      heading_offset_deg: heading minus the bearing to the goal point, deg (alpha = -offset).
      params: supplies the goal point.
    """
    phi = jnp.deg2rad(position_angle_deg)
    x = -params.gripper_reach_m - distance_m * jnp.cos(phi)
    y = distance_m * jnp.sin(phi)
    return jnp.stack([x, y, -position_angle_deg + heading_offset_deg])


def sample_start_pose(key: jax.Array, params: EnvParams) -> jax.Array:
    """Draws a start pose [3] (x m, y m, theta deg) from the configured uniform ranges."""
    k_d, k_phi, k_off = jax.random.split(key, 3)
    jitter = params.start_distance_jitter_m
    dist = params.start_distance_m + jax.random.uniform(k_d, (), minval=-jitter, maxval=jitter)
    phi = jax.random.uniform(k_phi, (), minval=params.position_angle_range_deg[0],
                             maxval=params.position_angle_range_deg[1])
    off = jax.random.uniform(k_off, (), minval=params.heading_offset_range_deg[0],
                             maxval=params.heading_offset_range_deg[1])
    return start_pose(dist, phi, off, params)


def _sense(
    key: jax.Array, params: EnvParams, dyn: Any, prev_px: jax.Array, prev_obs: jax.Array
) -> vision.Sensed:
    """Observation and head target for the robot in ``dyn``, by ``params.sensing``.

    Ideal sensing reads the truth: alpha and beta of eq. (14), and ``P_hat = 80 - depression``
    of the can seen from the camera (clipped to the tilt range), what a perfect servo reads; the
    head target points exactly at the can.
    """
    dynm = dynamics_module(params)
    q = dynm.pose(params, dyn)
    cam = dynm.camera_pose(params, dyn)
    if params.sensing == "camera":
        return vision.sense_camera(key, params, q[3:], cam, prev_px, prev_obs[2])
    lo, hi = head_limits(params)
    look = vision.look_at_can(params, cam[0], q[2])
    target = jnp.clip(look, lo, hi)
    polar = polar_state(params, q)
    p_hat = params.tilt_range_deg[1] - jnp.rad2deg(target[1])
    visible = (look[0] >= lo[0]) & (look[0] <= hi[0])
    return vision.Sensed(jnp.stack([p_hat, polar[1], polar[2]]), target, prev_px, visible)


def reset_to(pose: jax.Array, params: EnvParams, key: jax.Array | None = None
             ) -> tuple[jax.Array, EnvState]:
    """Starts an episode at ``pose`` [3] = (x m, y m, theta deg), the head pointed at the can.

    Args:
      pose: the start pose (e.g. from ``start_pose``).
      params: task constants.
      key: PRNG key for the first image's noise (camera sensing); a fixed key if None.

    Returns:
      (obs, state): obs = (P_hat, alpha_hat, beta_hat) in deg.
    """
    pose = jnp.asarray(pose, float)
    key = jax.random.key(0) if key is None else key
    base = jnp.concatenate([pose[:2], jnp.deg2rad(pose[2:3])])
    # The optical centre does not move with pan/tilt, so the mount geometry places it before the
    # head is set (both dynamics share that geometry).
    cam_pos, _ = mount_camera_pose(params, jnp.concatenate([base, jnp.zeros(2, base.dtype)]))
    lo, hi = head_limits(params)
    head = jnp.clip(vision.look_at_can(params, cam_pos, base[2]), lo, hi)
    dyn = dynamics_module(params).init(params, jnp.concatenate([base, head]))
    centre = vision.image_center(params)
    sensed = _sense(key, params, dyn, centre, jnp.zeros(3))
    # The robot starts at rest: the pipeline holds copies of the first image's estimate.
    pending = jnp.tile(sensed.obs, (params.latency_steps, 1))
    state = EnvState(dyn, jnp.int32(0), sensed.head_target, sensed.px, sensed.obs, pending)
    return sensed.obs, state


def reset(key: jax.Array, params: EnvParams) -> tuple[jax.Array, EnvState]:
    """Starts an episode at a start pose drawn from ``params``' ranges (never a cached state)."""
    k_pose, k_sense = jax.random.split(key)
    return reset_to(sample_start_pose(k_pose, params), params, k_sense)


def _outcome(params: EnvParams, q: jax.Array, sensed: vision.Sensed, t: jax.Array) -> dict:
    """Task rules on the state after a step: goal, failure (with its reason) and time-out."""
    err = grasp_errors(params, q)
    heading = jnp.rad2deg(q[2])
    in_box = ((jnp.abs(err[0]) <= params.goal_longitudinal_tol_m)
              & (jnp.abs(err[1]) <= params.goal_lateral_tol_m)
              & (jnp.abs(heading) <= params.goal_heading_tol_deg))
    front_x = q[0] + params.front_offset_m * jnp.cos(q[2])
    collision = front_x > -params.can_to_edge_m
    lost = ~sensed.can_visible
    alpha_out = jnp.abs(sensed.obs[1]) > params.alpha_limit_deg
    beta_out = jnp.abs(sensed.obs[2]) > params.beta_limit_deg
    # The grasp decides the goal; only a collision (the body is in the table) overrides it.
    goal = in_box & ~collision
    failure = ~goal & (collision | lost | alpha_out | beta_out)
    reason = jnp.select([collision, lost, alpha_out, beta_out],
                        [FAIL_COLLISION, FAIL_LOST, FAIL_ALPHA, FAIL_BETA], FAIL_NONE)
    terminated = goal | failure
    truncated = ~terminated & (t >= params.t_max)
    reward = jnp.where(goal, params.reward_goal,
                       jnp.where(failure | truncated, params.reward_failure, params.reward_step))
    return dict(goal=goal, failure=failure, failure_reason=jnp.where(failure, reason, FAIL_NONE),
                terminated=terminated, truncated=truncated, reward=reward,
                e_lon=err[0], e_lat=err[1])


def _latest(params: EnvParams, state: EnvState) -> jax.Array:
    """The newest estimate [3] in the pipeline (the sensor's own memory, e.g. the last beta)."""
    return state.pending[-1] if params.latency_steps else state.obs


def _deliver(params: EnvParams, state: EnvState, fresh: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Pushes the new image's estimate into the pipeline; returns (the delivered obs, pending)."""
    if not params.latency_steps:
        return fresh, state.pending
    queue = jnp.concatenate([state.pending, fresh[None]])
    return queue[0], queue[1:]


def step(
    key: jax.Array, state: EnvState, v_rot_deg_s: jax.Array, params: EnvParams
) -> tuple[jax.Array, EnvState, jax.Array, jax.Array, jax.Array, dict]:
    """Advances one control period: drive with (K_P * P_hat, v_rot), move the head, sense.

    Args:
      key: PRNG key for the image noise (camera sensing).
      state: the current state.
      v_rot_deg_s: rotational velocity, deg/s (positive = counter-clockwise, to the left).
      params: task constants.

    Returns:
      (obs, state, reward, terminated, truncated, info). ``terminated`` = goal or failure,
      ``truncated`` = ``t >= t_max`` without either. ``info`` holds the true pose (x, y m; theta
      deg), P_mm (true distance to the goal point), alpha_true, beta_true (deg), goal, failure,
      failure_reason (FAIL_* codes), can_visible, e_lon, e_lat (m, can relative to gripper).
    """
    dynm = dynamics_module(params)
    v_trans = 1e-3 * params.k_p * state.obs[0]  # v_trans = K_P * P_hat mm/s -> m/s (eq. 15)
    v_rot = jnp.deg2rad(jnp.asarray(v_rot_deg_s, float))
    command = jnp.concatenate([jnp.stack([v_trans, v_rot]), state.head_target])
    dyn = dynm.step(params, state.dyn, command)
    sensed = _sense(key, params, dyn, state.prev_px, _latest(params, state))
    obs, pending = _deliver(params, state, sensed.obs)
    head_target, _ = first_order(state.head_target, sensed.head_target, params.dt,
                                 params.head_tau_s)
    sensed = sensed._replace(obs=obs, head_target=head_target)
    t = state.t + 1
    q = dynm.pose(params, dyn)
    out = _outcome(params, q, sensed, t)
    polar = polar_state(params, q)
    info = dict(
        x=q[0], y=q[1], theta=jnp.rad2deg(q[2]), P_mm=1e3 * polar[0], alpha_true=polar[1],
        beta_true=polar[2], goal=out["goal"], failure=out["failure"],
        failure_reason=out["failure_reason"], can_visible=sensed.can_visible,
        e_lon=out["e_lon"], e_lat=out["e_lat"],
    )
    new_state = EnvState(dyn, t, sensed.head_target, sensed.px, sensed.obs, pending)
    return sensed.obs, new_state, out["reward"], out["terminated"], out["truncated"], info


def auto_reset_step(
    key: jax.Array, state: EnvState, v_rot_deg_s: jax.Array, params: EnvParams
) -> tuple[jax.Array, EnvState, jax.Array, jax.Array, jax.Array, dict]:
    """``step``, then a fresh ``reset`` wherever the episode ended.

    The new start pose is sampled from a key split off ``key`` (``reset_key``; never a cached
    start state), and the stepped and fresh states are selected leaf by leaf with ``jnp.where``,
    so it batches. ``info["final_obs"]`` is the observation the episode ended on (equal to
    ``obs`` while it goes on); reward, terminated and truncated are those of the step.
    """
    k_step, k_reset = split_step_key(key)
    final, stepped, reward, terminated, truncated, info = step(k_step, state, v_rot_deg_s, params)
    obs, new_state = reset_where(terminated | truncated, k_reset, final, stepped, params)
    return obs, new_state, reward, terminated, truncated, dict(info, final_obs=final)


def reset_where(done: jax.Array, key: jax.Array, obs: jax.Array, state: EnvState,
                params: EnvParams) -> tuple[jax.Array, EnvState]:
    """(obs, state) of a fresh ``reset(key)`` if ``done``, else the ones given."""
    return protocol.reset_where(reset, done, key, obs, state, params)
