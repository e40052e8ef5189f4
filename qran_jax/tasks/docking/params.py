"""Constants of the docking task (paper Section IV): one frozen, validated pytree dataclass.

Every number here, its unit and its source is listed in ``docs/simulation.md``. Numeric fields are
pytree leaves (so a sweep can ``vmap`` over them); the strings that pick an implementation and the
integers that set array shapes or loop bounds are static (``meta``), as in ``qran_jax/learn/ran.py``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp

from qran_jax.base.validate import check_choice, check_int, check_range, show

DYNAMICS = ("kinematic", "mjx")
SENSINGS = ("ideal", "camera")

_OWN = "EnvParams"
MAX_LATENCY_STEPS = 50
# The drive servos' time constant written into assets/docking.xml (kv = mass / tau,
# docs/simulation-mjx.md); tests/test_envs_mjx.py checks the XML against it.
MJX_DRIVE_TAU_S = 0.2
# The MJX base integrates each control period in MJX_SUBSTEPS physics steps of dt / MJX_SUBSTEPS;
# above MJX_MAX_TIMESTEP s the explicit lateral servo (tau = 0.02 s) stops being monotone
# (mjx_dynamics.py, docs/simulation-mjx.md). Checked here, on every (swept) value of dt.
MJX_SUBSTEPS = 10
MJX_MAX_TIMESTEP = 0.02
# Fields whose values assets/docking.xml fixes for the MJX base: the camera height, the head's
# joint and servo ranges, and its slew rates (the servos' torque limit over the joint damping).
# Under dynamics = "mjx" they must equal these; tests/test_config.py checks them against the XML.
MJX_FIXED: dict[str, Any] = {
    "cam_height_m": 1.15, "pan_range_deg": (-90.0, 90.0), "tilt_range_deg": (20.0, 80.0),
    "pan_rate_deg_s": 90.0, "tilt_rate_deg_s": 70.0,
}
# The XML's camera mount ahead of the axle, m: ``cam_forward_m`` of the default geometry (it
# depends on gripper_reach_m, table_height_m, can_height_m, cam_height_m and the tilt range).
MJX_CAM_FORWARD_M = 0.234935


def _check_interval(name: str, value: Any, lo: float, hi: float) -> None:
    """Raises ValueError unless ``value`` is a pair (low < high) inside ``[lo, hi]``."""
    if not isinstance(value, tuple | list) or len(value) != 2:
        raise ValueError(f"{name} = {show(value)}: expected a pair [low, high]")
    for end in value:
        try:
            check_range(_OWN, name, end, lo, hi)
        except ValueError as err:  # "name = end: ..." as "name = (low, high): ..."
            raise ValueError(f"{name} = {show(value)}: {str(err).partition(': ')[2]}") from None
    if all(isinstance(end, int | float) for end in value) and not value[0] < value[1]:
        raise ValueError(f"{name} = {show(value)}: inverted; allowed: low < high")


def _concrete_numbers(value: Any) -> bool:
    """Whether ``value`` is a Python number or a tuple of them (not a tracer or an array)."""
    items = value if isinstance(value, tuple | list) else (value,)
    return all(isinstance(v, int | float) and not isinstance(v, bool) for v in items)


def _close(value: Any, fixed: Any) -> bool:
    """Whether a number or pair equals ``fixed`` to 1e-9."""
    a = value if isinstance(value, tuple | list) else (value,)
    b = fixed if isinstance(fixed, tuple) else (fixed,)
    return len(a) == len(b) and all(abs(x - y) <= 1e-9 for x, y in zip(a, b, strict=True))


@dataclasses.dataclass(frozen=True)
class EnvParams:
    """Docking-task constants. Defaults follow the paper where it gives a number (Section IV,
    Table I) and the PeopleBot / Canon VC-C4 specifications otherwise (see docs/simulation.md).

    Attributes:
      task: the task these are the constants of (``qran_jax.tasks.get``): "docking".
      dynamics: "kinematic" (the unicycle of eq. (14), this package) or "mjx" (MuJoCo/MJX base).
      sensing: "ideal" (true alpha, beta; P from the exact camera depression) or "camera"
        (pinhole projection, blob median, eqs. (16)-(19)).
      t_max: step limit per episode (Table I); ``t >= t_max`` truncates.
      camera_width, camera_height: image size in pixels (Section IV-A: 320 x 240).
      n_can_heights, n_can_angles: can-surface samples (heights x angles on the side facing the
        camera) standing for its green pixels.
      n_stripe: samples along the red table-edge stripe.
      dt: control period in s (derived in docs/simulation.md: ~0.1 s).
      k_p: translational gain K_P of eq. (15), mm/s per tilt degree (v_trans = K_P * P_hat).
      start_distance_m: mean start distance from the goal (axle to goal point), m.
      start_distance_jitter_m: half-width of the uniform jitter on that distance, m.
      position_angle_range_deg: where the robot starts around the goal, seen from the goal, deg
        (0 = straight behind on the table normal, positive = robot to the left, +y).
      heading_offset_range_deg: start heading minus the bearing to the goal point, deg
        (so alpha starts at minus this value).
      goal_lateral_tol_m, goal_longitudinal_tol_m: |e_lat|, |e_lon| bounds of the can centre
        relative to the gripper centre, m (the can between the paddles).
      goal_heading_tol_deg: |theta| bound at the goal, deg.
      reward_goal, reward_failure, reward_step: Section IV-C (+1.0, -0.2, -0.001); a time-out
        gets ``reward_failure`` too.
      alpha_limit_deg, beta_limit_deg: failure when |alpha_hat| or |beta_hat| exceeds these
        (Table I: 80, 60); also the learner's normalization bounds.
      pan_range_deg, tilt_range_deg: head ranges, deg (Section IV-A: [-90, 90], [20, 80]).
      pan_rate_deg_s, tilt_rate_deg_s: head slew-rate limits, deg/s (VC-C4, approximate).
      k_pp, k_pt: proportional servo gains of eqs. (18)-(19), deg/px (0.04).
      k_dp, k_dt: derivative servo gains of eqs. (18)-(19), deg/px per step (0.0015).
      fov_deg: horizontal field of view, deg (VC-C4 at its widest zoom: 47.5).
      pixel_noise_px: std of the Gaussian noise on each sample's pixel position, px.
      dropout_prob: probability that each sample is missed by the colour filter.
      can_diameter_m, can_height_m: the green can (a 330 ml soda can).
      table_height_m: table-top height, m.
      can_to_edge_m: can centre to the table edge (and its red stripe), m.
      stripe_length_m: length of the red stripe, m, centred at y = 0.
      gripper_reach_m: gripper centre ahead of the drive axle, m.
      cam_height_m: camera optical-centre height above the floor, m.
      front_offset_m: front of the body ahead of the axle, m (collision with the table edge).
      latency_steps: vision latency, control periods: the controller (and the task rules, which
        read the robot's own estimates) get the observation of this many frames ago; 0 = none.
      head_tau_s: first-order lag, s, between the servo's pan-tilt command (eqs. 18-19) and the
        target the head moves to, in both bases; 0 = none.
      base_tau_s: first-order lag, s, between the velocity command and the drive's motion in the
        kinematic base; 0 = none. The MJX base's lag is its actuators' (``MJX_DRIVE_TAU_S``), so
        with ``dynamics = "mjx"`` only 0 or that value is accepted.
        With ``dynamics = "mjx"``, ``dt`` is at most ``MJX_SUBSTEPS * MJX_MAX_TIMESTEP`` (0.2 s),
        and the fields of ``MJX_FIXED`` and the camera mount (``cam_forward_m``) must equal what
        assets/docking.xml fixes: they are rejected rather than silently ignored.
      stripe_width_m: width of the red stripe on the table top, from the edge toward the can, m;
        0 = a line. A band seen up close spans many pixel rows, and where the image border cuts
        it the least-squares slope of eq. (16) over all its pixels is biased.
      n_stripe_rows: sample rows across the stripe's width (static), each of ``n_stripe``.
    """

    task: str = "docking"
    dynamics: str = "kinematic"
    sensing: str = "ideal"
    t_max: int = 1000
    camera_width: int = 320
    camera_height: int = 240
    n_can_heights: int = 5
    n_can_angles: int = 7
    n_stripe: int = 32
    dt: float = 0.1
    k_p: float = 1.0
    start_distance_m: float = 2.0
    start_distance_jitter_m: float = 0.1
    position_angle_range_deg: tuple[float, float] = (-20.0, 20.0)
    heading_offset_range_deg: tuple[float, float] = (-10.0, 10.0)
    goal_lateral_tol_m: float = 0.04
    goal_longitudinal_tol_m: float = 0.04
    goal_heading_tol_deg: float = 10.0
    reward_goal: float = 1.0
    reward_failure: float = -0.2
    reward_step: float = -0.001
    alpha_limit_deg: float = 80.0
    beta_limit_deg: float = 60.0
    pan_range_deg: tuple[float, float] = (-90.0, 90.0)
    tilt_range_deg: tuple[float, float] = (20.0, 80.0)
    pan_rate_deg_s: float = 90.0
    tilt_rate_deg_s: float = 70.0
    k_pp: float = 0.04
    k_pt: float = 0.04
    k_dp: float = 0.0015
    k_dt: float = 0.0015
    fov_deg: float = 47.5
    pixel_noise_px: float = 0.5
    dropout_prob: float = 0.05
    can_diameter_m: float = 0.066
    can_height_m: float = 0.122
    table_height_m: float = 0.72
    can_to_edge_m: float = 0.06
    stripe_length_m: float = 1.2
    gripper_reach_m: float = 0.30
    cam_height_m: float = 1.15
    front_offset_m: float = 0.235
    latency_steps: int = 0
    head_tau_s: float = 0.0
    base_tau_s: float = 0.0
    stripe_width_m: float = 0.0
    n_stripe_rows: int = 1

    def __post_init__(self) -> None:
        check_choice(_OWN, "task", self.task, ("docking",))
        check_choice(_OWN, "dynamics", self.dynamics, DYNAMICS)
        check_choice(_OWN, "sensing", self.sensing, SENSINGS)
        check_int(_OWN, "t_max", self.t_max, 1)
        for name in ("camera_width", "camera_height", "n_can_heights", "n_can_angles"):
            check_int(_OWN, name, getattr(self, name), 1)
        check_int(_OWN, "n_stripe", self.n_stripe, 2)
        check_int(_OWN, "latency_steps", self.latency_steps, 0, MAX_LATENCY_STEPS)
        check_int(_OWN, "n_stripe_rows", self.n_stripe_rows, 1, 16)
        self._check_mjx_drive()
        self._check_numbers()
        _check_interval("position_angle_range_deg", self.position_angle_range_deg, -90.0, 90.0)
        _check_interval("heading_offset_range_deg", self.heading_offset_range_deg, -90.0, 90.0)
        _check_interval("pan_range_deg", self.pan_range_deg, -180.0, 180.0)
        _check_interval("tilt_range_deg", self.tilt_range_deg, -90.0, 90.0)
        if self.dynamics == "mjx":
            self._check_mjx_dt()
            self._check_mjx_geometry()

    def _check_numbers(self) -> None:
        positive = (
            "dt", "k_p", "start_distance_m", "goal_lateral_tol_m", "goal_longitudinal_tol_m",
            "goal_heading_tol_deg", "alpha_limit_deg", "beta_limit_deg", "pan_rate_deg_s",
            "tilt_rate_deg_s", "can_diameter_m", "can_height_m", "table_height_m",
            "stripe_length_m", "gripper_reach_m", "cam_height_m", "front_offset_m",
        )
        for name in positive:
            check_range(_OWN, name, getattr(self, name), 0.0, lo_open=True)
        for name in ("start_distance_jitter_m", "k_pp", "k_pt", "k_dp", "k_dt", "pixel_noise_px",
                     "can_to_edge_m", "head_tau_s", "base_tau_s", "stripe_width_m"):
            check_range(_OWN, name, getattr(self, name), 0.0)
        check_range(_OWN, "dropout_prob", self.dropout_prob, 0.0, 1.0, hi_open=True)
        check_range(_OWN, "fov_deg", self.fov_deg, 0.0, 180.0, lo_open=True, hi_open=True)
        for name in ("reward_goal", "reward_failure", "reward_step"):
            check_range(_OWN, name, getattr(self, name))

    def _check_mjx_drive(self) -> None:
        """Under MJX the drive lag is the XML's; any other ``base_tau_s`` would be ignored."""
        tau = self.base_tau_s
        if self.dynamics == "mjx" and isinstance(tau, int | float) and tau not in (
                0.0, MJX_DRIVE_TAU_S):
            raise ValueError(
                f"base_tau_s = {tau!r} with dynamics = 'mjx': the MJX base's drive lag is "
                f"its actuators' ({MJX_DRIVE_TAU_S} s, assets/docking.xml); allowed: 0 or "
                f"{MJX_DRIVE_TAU_S}, or use dynamics = 'kinematic'")

    def _check_mjx_dt(self) -> None:
        """Under MJX, dt / MJX_SUBSTEPS must be a stable physics timestep."""
        if isinstance(self.dt, int | float) and self.dt / MJX_SUBSTEPS > MJX_MAX_TIMESTEP:
            raise ValueError(
                f"dt = {self.dt!r} with dynamics = 'mjx': a physics timestep of "
                f"{self.dt / MJX_SUBSTEPS:g} s ({MJX_SUBSTEPS} substeps), above the stable "
                f"{MJX_MAX_TIMESTEP} s; allowed: (0, {MJX_SUBSTEPS * MJX_MAX_TIMESTEP:g}]")

    def _check_mjx_geometry(self) -> None:
        """Under MJX, the fields that assets/docking.xml fixes must equal the XML's values."""
        for name, fixed in MJX_FIXED.items():
            value = getattr(self, name)
            if _concrete_numbers(value) and not _close(value, fixed):
                raise ValueError(
                    f"{name} = {show(value)} with dynamics = 'mjx': assets/docking.xml fixes "
                    f"it; allowed: {fixed!r}, or use dynamics = 'kinematic'")
        parts = (self.gripper_reach_m, self.cam_height_m, self.table_height_m, self.can_height_m,
                 self.tilt_range_deg)
        if not all(_concrete_numbers(v) for v in parts):
            return
        drop = self.cam_height_m - self.table_height_m - 0.5 * self.can_height_m
        forward = self.gripper_reach_m - drop / math.tan(math.radians(self.tilt_range_deg[1]))
        if abs(forward - MJX_CAM_FORWARD_M) > 1e-6:
            raise ValueError(
                f"gripper_reach_m, table_height_m, can_height_m = {self.gripper_reach_m!r}, "
                f"{self.table_height_m!r}, {self.can_height_m!r} with dynamics = 'mjx': they put "
                f"the camera mount {forward:.6f} m ahead of the axle, not assets/docking.xml's "
                f"{MJX_CAM_FORWARD_M} m; allowed: the defaults (0.3, 0.72, 0.122) or any values "
                "that keep the mount, or dynamics = 'kinematic'")

    @property
    def can_center_z(self) -> jax.Array:
        """Height of the can centre above the floor, m (table top + half the can)."""
        return jnp.asarray(self.table_height_m + 0.5 * self.can_height_m)

    @property
    def cam_forward_m(self) -> jax.Array:
        """Camera mount ahead of the axle, m, chosen so the goal is at full tilt (Fig. 2(c)).

        At the goal the gripper centre is on the can, ``gripper_reach_m`` ahead of the axle; the
        camera, ``cam_height_m - can_center_z`` above the can centre, looks down at the can at
        exactly ``tilt_range_deg[1]`` (80 deg), so ``P = 80 - a_tilt`` is zero there.
        """
        drop = self.cam_height_m - self.can_center_z
        return self.gripper_reach_m - drop / jnp.tan(jnp.deg2rad(self.tilt_range_deg[1]))

    @property
    def focal_px(self) -> jax.Array:
        """Pinhole focal length in pixels from the horizontal FOV (square pixels, so fx = fy)."""
        return 0.5 * self.camera_width / jnp.tan(0.5 * jnp.deg2rad(self.fov_deg))


_META = (
    "task", "dynamics", "sensing", "t_max", "camera_width", "camera_height", "n_can_heights",
    "n_can_angles", "n_stripe", "latency_steps", "n_stripe_rows",
)
jax.tree_util.register_dataclass(
    EnvParams,
    data_fields=[f.name for f in dataclasses.fields(EnvParams) if f.name not in _META],
    meta_fields=list(_META),
)
