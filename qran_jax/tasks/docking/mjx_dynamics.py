"""MuJoCo/MJX PeopleBot: a base with momentum and servo lag and a pan-tilt head with slew limits.

The same interface as ``qran_jax/tasks/docking/kinematic.py`` (SI units, see docs/conventions.md)::

    init(params, pose) -> DynState          # pose [5] = (x m, y m, theta rad, pan rad, tilt rad)
    step(params, dyn, command) -> DynState  # command [4] = (v_trans m/s, v_rot rad/s,
                                            #                pan_target rad, tilt_target rad)
    pose(params, dyn) -> [5]                # true (x, y, theta, pan, tilt)
    camera_pose(params, dyn) -> (pos [3], R [3, 3])   # world-from-camera, MuJoCo camera axes

The only field of ``params`` read is ``dt`` (the control period, s), which may be a traced leaf:
every control period is ``SUBSTEPS`` physics steps of ``dt / SUBSTEPS`` (0.01 s at the default
0.1 s, the timestep written in the XML), so the number of steps is static and nothing retraces.

The scene is ``assets/docking.xml``; every constant in it is derived in docs/simulation-mjx.md.
The drive servos act through a site transmission in the base frame, so the body-frame command maps
onto the controls unchanged: forward velocity, zero lateral velocity (the wheels' non-holonomic
constraint, as a stiff servo) and yaw rate. ``load_mj_model`` and ``mj_init`` / ``mj_step`` run the
same scene sequentially in MuJoCo C (float64), the baseline for benchmarks and for cross-checks.
"""

from __future__ import annotations

import functools
import pathlib
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from qran_jax.tasks.docking.geometry import wrap_angle
from qran_jax.tasks.docking.params import MJX_MAX_TIMESTEP, MJX_SUBSTEPS

if TYPE_CHECKING:
    from qran_jax.tasks.docking.params import EnvParams

XML_PATH = pathlib.Path(__file__).parent / "assets" / "docking.xml"
CAMERA = "head"
# Physics steps per control period; 10 keeps the stiffest servo (the lateral one, tau = 0.02 s)
# well resolved at the default dt = 0.1 s (h / tau = 0.5). Defined in params.py, whose EnvParams
# checks every concrete (and every swept) dt against them when a config is built.
SUBSTEPS = MJX_SUBSTEPS
# Above h / tau_lateral = 1 the explicit lateral servo stops being monotone (stable up to 2).
MAX_TIMESTEP = MJX_MAX_TIMESTEP
_HEAD_JOINTS = ("pan", "tilt")

DynState = mjx.Data  # the state is the MJX data itself (qpos = the pose, qvel, servo state)


def load_mj_model(dt: float = 0.1) -> mujoco.MjModel:
    """A fresh MuJoCo C model of the scene, its timestep set to ``dt / SUBSTEPS``.

    Args:
      dt: control period in s (a Python float).
    """
    model = mujoco.MjModel.from_xml_path(str(XML_PATH))
    model.opt.timestep = _timestep(dt)
    return model


@functools.lru_cache(maxsize=1)
def _cached_mj_model() -> mujoco.MjModel:
    """The parsed scene, shared read-only by the MJX model and the index look-ups."""
    return mujoco.MjModel.from_xml_path(str(XML_PATH))


@functools.lru_cache(maxsize=1)
def mjx_model() -> mjx.Model:
    """The scene on the device, put once per process.

    ``ensure_compile_time_eval`` makes the first call safe inside ``jit``: the model is put
    eagerly and cached as concrete arrays, never as tracers.
    """
    with jax.ensure_compile_time_eval():
        return mjx.put_model(_cached_mj_model())


@functools.lru_cache(maxsize=1)
def camera_id() -> int:
    """Index of the head camera in ``cam_xpos`` / ``cam_xmat``."""
    return mujoco.mj_name2id(_cached_mj_model(), mujoco.mjtObj.mjOBJ_CAMERA, CAMERA)


@functools.lru_cache(maxsize=1)
def head_range() -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper limits ([2] each: pan, tilt) of the head joints, rad, from the XML."""
    model = _cached_mj_model()
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in _HEAD_JOINTS]
    limits = model.jnt_range[ids]
    return limits[:, 0].copy(), limits[:, 1].copy()


def _timestep(dt: float) -> float:
    """Physics timestep for a concrete control period ``dt`` (s); rejects unstable ones."""
    h = float(dt) / SUBSTEPS
    if not 0.0 < h <= MAX_TIMESTEP:
        raise ValueError(
            f"dt = {dt} s gives a physics timestep of {h} s; need 0 < dt <= "
            f"{SUBSTEPS * MAX_TIMESTEP} s (SUBSTEPS = {SUBSTEPS})"
        )
    return h


def _model_for(params: EnvParams) -> mjx.Model:
    """The device model with its timestep set from ``params.dt`` (which may be traced)."""
    model = mjx_model()
    if isinstance(params.dt, int | float):
        _timestep(params.dt)
    h = jnp.asarray(params.dt, model.opt.timestep.dtype) / SUBSTEPS
    return model.replace(opt=model.opt.replace(timestep=h))


def controls(command: jax.Array | np.ndarray, xp=jnp) -> jax.Array | np.ndarray:
    """Actuator controls [5] for a body-frame command [4] (see the module docstring).

    The order is the XML's: drive_fwd (m/s), drive_lat (m/s, always 0), drive_rot (rad/s),
    pan_servo (rad), tilt_servo (rad). MuJoCo clamps each to its ctrlrange. ``xp`` is ``jnp`` or
    ``np``, so MJX and MuJoCo C share the conversion.
    """
    command = xp.asarray(command)
    return xp.stack([command[0], xp.zeros_like(command[0]), command[1], command[2], command[3]])


def _start_qpos(pose: jax.Array | np.ndarray, xp=jnp) -> jax.Array | np.ndarray:
    """qpos [5] for a start pose [5]: the head clipped into its joint range."""
    lo, hi = head_range()
    return xp.concatenate([pose[:3], xp.clip(pose[3:], lo, hi)])


def init(params: EnvParams, pose: jax.Array) -> DynState:
    """The robot at rest at ``pose`` [5] (x m, y m, theta rad, pan rad, tilt rad).

    The head is clipped into its range and its servos hold it there; the drive is commanded to
    stand still. Positions, the camera pose and the actuator state are computed (``mjx.forward``).
    """
    model = _model_for(params)
    data = mjx.make_data(model)
    qpos = _start_qpos(jnp.asarray(pose, data.qpos.dtype))
    hold = jnp.concatenate([jnp.zeros(2, qpos.dtype), qpos[3:]])
    data = data.replace(qpos=qpos, ctrl=controls(hold))
    return mjx.forward(model, data)


def _refresh_camera(model: mjx.Model, data: mjx.Data) -> mjx.Data:
    """Recomputes body and camera poses for the current qpos.

    ``mjx.step`` evaluates positions before it integrates, so after a step ``cam_xpos`` is one
    physics step old; the camera must be where ``pose`` says the robot is.
    """
    return mjx.camlight(model, mjx.kinematics(model, data))


def step(params: EnvParams, dyn: DynState, command: jax.Array) -> DynState:
    """Advances one control period ``params.dt`` (s): ``SUBSTEPS`` physics steps in a scan.

    Args:
      params: the task constants (only ``dt`` is read).
      dyn: the current state.
      command: [4] (v_trans m/s, v_rot rad/s, pan_target rad, tilt_target rad), held for the
        whole period (zero-order hold, as a real velocity command is).

    Returns:
      The state ``params.dt`` seconds later, with the camera pose of the new configuration.
    """
    model = _model_for(params)
    data = dyn.replace(ctrl=controls(command).astype(dyn.ctrl.dtype))

    def physics_step(d, _):
        return mjx.step(model, d), None

    data, _ = jax.lax.scan(physics_step, data, None, length=SUBSTEPS)
    return _refresh_camera(model, data)


def pose(params: EnvParams, dyn: DynState) -> jax.Array:
    """The true pose [5] (x m, y m, theta rad in (-pi, pi], pan rad, tilt rad).

    The yaw hinge itself is unbounded (it counts whole turns); only the reported theta is wrapped,
    as the kinematic dynamics reports it.
    """
    del params  # the pose is the joint configuration
    return dyn.qpos.at[2].set(wrap_angle(dyn.qpos[2]))


def camera_pose(params: EnvParams, dyn: DynState) -> tuple[jax.Array, jax.Array]:
    """World pose of the head camera: position [3] (m) and world-from-camera rotation [3, 3].

    MuJoCo's camera axes: columns are image right, image up and backwards (it looks along -z).
    """
    del params  # read off the simulated kinematics
    i = camera_id()
    return dyn.cam_xpos[i], dyn.cam_xmat[i]


def mj_init(model: mujoco.MjModel, pose: np.ndarray) -> mujoco.MjData:
    """MuJoCo C counterpart of ``init``: a new MjData at rest at ``pose`` [5]."""
    data = mujoco.MjData(model)
    data.qpos[:] = _start_qpos(np.asarray(pose, np.float64), xp=np)
    data.ctrl[:] = controls(np.concatenate([np.zeros(2), data.qpos[3:]]), xp=np)
    mujoco.mj_forward(model, data)
    return data


def mj_step(model: mujoco.MjModel, data: mujoco.MjData, command: np.ndarray) -> None:
    """MuJoCo C counterpart of ``step``: one control period on ``data``, in place.

    The control period is ``SUBSTEPS * model.opt.timestep`` (see ``load_mj_model``).
    """
    data.ctrl[:] = controls(np.asarray(command, np.float64), xp=np)
    for _ in range(SUBSTEPS):
        mujoco.mj_step(model, data)
    mujoco.mj_kinematics(model, data)
    mujoco.mj_camlight(model, data)
