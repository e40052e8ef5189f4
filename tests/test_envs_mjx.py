"""Tests of ``qran_jax.tasks.docking.mjx_dynamics``: the MuJoCo/MJX base and pan-tilt head.

The kinematic reference is the closed-form unicycle arc, written here in NumPy (independent of
``qran_jax/tasks/docking/kinematic.py``). Every single-robot rollout goes through one jitted function with a
fixed horizon, so the whole file compiles MJX twice (that rollout and the batched rollout).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from qran_jax.tasks.docking import mjx_dynamics as md

DT = 0.1  # control period of every rollout here, s
T = 80  # control steps of every single-robot rollout (8 s)
TAU_DRIVE = 0.2  # drive servo time constant m / kv, s (docs/simulation-mjx.md)
A_MAX = 0.3  # forward acceleration limit, m/s^2
DEG = math.pi / 180.0


class Params:
    """Stands in for EnvParams: the dynamics read only ``dt``. A pytree, so ``dt`` is traced."""

    def __init__(self, dt):
        self.dt = dt


jax.tree_util.register_pytree_node(Params, lambda p: ((p.dt,), None), lambda _, c: Params(*c))
PARAMS = Params(jnp.float32(DT))


def _rollout(params, pose0, commands):
    """Init at ``pose0`` [5], then one ``step`` per command [n, 4]; returns per-step outputs."""

    def body(dyn, command):
        dyn = md.step(params, dyn, command)
        cam_pos, cam_rot = md.camera_pose(params, dyn)
        return dyn, (md.pose(params, dyn), dyn.qvel, cam_pos, cam_rot)

    _, out = jax.lax.scan(body, md.init(params, pose0), commands)
    return out


ROLLOUT = jax.jit(_rollout)


def rollout(pose0, commands):
    """Runs ``ROLLOUT`` and returns NumPy (poses [T, 5], qvel [T, 5], cam_pos [T, 3], cam_R)."""
    commands = np.asarray(commands, np.float32)
    assert commands.shape == (T, 4), "keep the horizon fixed: one compile for the whole file"
    out = ROLLOUT(PARAMS, jnp.asarray(pose0, jnp.float32), jnp.asarray(commands))
    return tuple(np.asarray(a, np.float64) for a in out)


def times():
    """Time (s) at the end of each control step of a rollout."""
    return DT * np.arange(1, T + 1)


def unicycle(pose0, v, w, t):
    """Exact unicycle pose (x, y, theta) at times ``t`` [n] from ``pose0`` at constant v, w."""
    x0, y0, th0 = pose0[:3]
    th = th0 + w * t
    if abs(w) < 1e-12:
        return np.stack([x0 + v * t * np.cos(th0), y0 + v * t * np.sin(th0), th], axis=1)
    r = v / w
    x = x0 + r * (np.sin(th) - np.sin(th0))
    y = y0 - r * (np.cos(th) - np.cos(th0))
    return np.stack([x, y, th], axis=1)


def wrap(a):
    """Angle (rad) into (-pi, pi]."""
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


def body_velocity(poses, qvel):
    """Forward and lateral base velocity (m/s) in the robot frame, [n] each."""
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    return c * qvel[:, 0] + s * qvel[:, 1], -s * qvel[:, 0] + c * qvel[:, 1]


def held(command, n=T):
    """``n`` copies of one command [4]."""
    return np.tile(np.asarray(command, np.float64), (n, 1))


# ------------------------------------------------------------------------------------------------
# The scene
# ------------------------------------------------------------------------------------------------


def test_xml_loads_in_mujoco_c_and_mjx():
    model = md.load_mj_model(DT)
    assert model.nq == model.nv == 5 and model.nu == 5
    assert model.opt.timestep == pytest.approx(DT / md.SUBSTEPS)
    assert model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT
    assert model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    assert isinstance(md.mjx_model(), mujoco.mjx.Model)
    assert md.mjx_model() is md.mjx_model()  # put once
    assert float(md.mjx_model().opt.timestep) == pytest.approx(0.01)
    # the robot: 19 kg in all, the head on top
    assert model.body_subtreemass[model.body("base").id] == pytest.approx(19.0)


def test_joint_ranges_and_camera_are_the_papers():
    model = md.load_mj_model(DT)
    np.testing.assert_allclose(np.rad2deg(model.joint("pan").range), [-90.0, 90.0], atol=1e-5)
    np.testing.assert_allclose(np.rad2deg(model.joint("tilt").range), [20.0, 80.0], atol=1e-5)
    lo, hi = md.head_range()
    np.testing.assert_allclose(np.rad2deg(lo), [-90.0, 20.0], atol=1e-5)
    np.testing.assert_allclose(np.rad2deg(hi), [90.0, 80.0], atol=1e-5)
    for servo, joint in (("pan_servo", "pan"), ("tilt_servo", "tilt")):
        np.testing.assert_allclose(model.actuator(servo).ctrlrange, model.joint(joint).range)
    cam = model.camera(md.CAMERA)
    assert tuple(model.cam_resolution[cam.id]) == (320, 240)
    hfov = 2.0 * math.degrees(math.atan(math.tan(math.radians(cam.fovy[0]) / 2.0) * 320 / 240))
    assert hfov == pytest.approx(47.5, abs=1e-3)
    data = md.mj_init(model, np.zeros(5))  # head clipped to tilt = 20 deg
    cam_x = 0.30 - (1.15 - 0.781) / math.tan(math.radians(80.0))
    np.testing.assert_allclose(data.cam_xpos[cam.id], [cam_x, 0.0, 1.15], atol=1e-4)


def test_scene_geometry_matches_env_params_defaults():
    params_mod = pytest.importorskip("qran_jax.tasks.docking.params")
    p = params_mod.EnvParams()
    model = md.load_mj_model(p.dt)
    data = md.mj_init(model, np.zeros(5))
    np.testing.assert_allclose(
        data.cam_xpos[md.camera_id()], [float(p.cam_forward_m), 0.0, p.cam_height_m], atol=1e-4
    )
    lo, hi = md.head_range()
    np.testing.assert_allclose(np.rad2deg(lo), [p.pan_range_deg[0], p.tilt_range_deg[0]], atol=1e-5)
    np.testing.assert_allclose(np.rad2deg(hi), [p.pan_range_deg[1], p.tilt_range_deg[1]], atol=1e-5)
    can = model.geom("can")
    np.testing.assert_allclose(can.size[:2], [p.can_diameter_m / 2, p.can_height_m / 2])
    np.testing.assert_allclose(data.geom_xpos[can.id], [0, 0, float(p.can_center_z)], atol=1e-9)
    top = model.geom("table_top")
    assert data.geom_xpos[top.id][2] + top.size[2] == pytest.approx(p.table_height_m)
    assert data.geom_xpos[top.id][0] - top.size[0] == pytest.approx(-p.can_to_edge_m)
    assert 2 * model.geom("edge_stripe").size[1] == pytest.approx(p.stripe_length_m)


def test_rejects_a_control_period_too_long_for_the_servos():
    with pytest.raises(ValueError, match="dt"):
        md.load_mj_model(1.0)
    with pytest.raises(ValueError, match="dt"):
        md.init(Params(1.0), jnp.zeros(5))


# ------------------------------------------------------------------------------------------------
# The base
# ------------------------------------------------------------------------------------------------


def test_slow_motion_follows_the_unicycle_up_to_the_servo_lag():
    pose0 = np.array([-2.0, 0.4, 0.3, 0.0, 0.5])
    v, w = 0.03, 4.0 * DEG
    poses, qvel, _, _ = rollout(pose0, held([v, w, 0.0, 0.5]))
    t = times()
    ref = unicycle(pose0, v, w, t)
    late = t >= 1.0  # after the initial lag (5 time constants)
    pos_err = np.hypot(*(poses[late, :2] - ref[late, :2]).T)
    ang_err = np.abs(wrap(poses[late, 2] - ref[late, 2]))
    assert pos_err.max() < 0.01  # v tau = 6 mm behind
    assert ang_err.max() < 1.0 * DEG  # w tau = 0.8 deg behind
    # ...and that difference is a pure first-order lag: the arc delayed by tau
    lagged = unicycle(pose0, v, w, t - TAU_DRIVE)
    assert np.hypot(*(poses[late, :2] - lagged[late, :2]).T).max() < 0.001
    assert np.abs(wrap(poses[late, 2] - lagged[late, 2])).max() < 0.05 * DEG
    # non-holonomic: no sideways slip
    v_fwd, v_lat = body_velocity(poses, qvel)
    np.testing.assert_allclose(v_fwd[t >= 2.0], v, rtol=1e-3)
    assert np.abs(v_lat).max() < 1e-4


def test_rotation_step_has_a_rise_time():
    w = 16.0 * DEG
    _, qvel, _, _ = rollout([-1.0, 0.0, 0.0, 0.0, 0.5], held([0.0, w, 0.0, 0.5]))
    t, frac = np.r_[0.0, times()], np.r_[0.0, qvel[:, 2] / w]
    assert 0.2 < frac[1] < 0.6  # 1 - e^{-0.5} = 0.39 after one control period
    t63 = np.interp(1 - math.exp(-1), frac[:20], t[:20])
    assert t63 == pytest.approx(TAU_DRIVE, abs=0.02)
    assert frac[20] == pytest.approx(1.0, abs=1e-3)  # settled after 10 tau, no overshoot
    assert frac.max() < 1.0 + 1e-3


def test_reversal_keeps_moving_the_old_way_for_a_while():
    v = 0.3
    commands = np.r_[held([v, 0.0, 0.0, 0.5], 30), held([-v, 0.0, 0.0, 0.5], T - 30)]
    poses, qvel, _, _ = rollout([-3.0, 0.0, 0.0, 0.0, 0.5], commands)
    v_fwd, _ = body_velocity(poses, qvel)
    assert v_fwd[29] == pytest.approx(v, abs=2e-3)
    # a unicycle reverses at once; the base needs v / a_max = 1 s to stop
    assert v_fwd[34] > 0.1  # 0.5 s after the reversal
    decel = -np.diff(v_fwd[30:36]) / DT
    np.testing.assert_allclose(decel, A_MAX, rtol=0.02)  # force-limited: 5.7 N / 19 kg
    overshoot = poses[30:, 0].max() - poses[29, 0]
    assert overshoot > 0.1  # ~ v^2 / (2 a_max) = 0.15 m further on
    assert v_fwd[-1] == pytest.approx(-v, abs=2e-3)


# ------------------------------------------------------------------------------------------------
# The head
# ------------------------------------------------------------------------------------------------


def test_head_follows_its_targets_within_its_range_and_slew_rates():
    targets = np.r_[
        held([0.0, 0.0, 30 * DEG, 60 * DEG], 20),
        held([0.0, 0.0, 120 * DEG, 5 * DEG], 20),  # beyond the range: clamped
        held([0.0, 0.0, -120 * DEG, 100 * DEG], 25),  # a 180 deg swing: 2 s at 90 deg/s
        held([0.0, 0.0, -85 * DEG, 75 * DEG], 15),  # small steps off the limits
    ]
    start = np.array([-1.0, 0.0, 0.0, 0.0, 40 * DEG])
    poses, _, _, _ = rollout(start, targets)
    head = np.rad2deg(poses[:, 3:])
    for end, want in ((19, [30, 60]), (39, [90, 20]), (64, [-90, 80]), (79, [-85, 75])):
        np.testing.assert_allclose(head[end], want, atol=0.05)  # settled
    # arriving at full slew, the servo overshoots a target by ~0.001 deg: a limit too
    assert head[:, 0].min() >= -90.0 - 0.01 and head[:, 0].max() <= 90.0 + 0.01
    assert head[:, 1].min() >= 20.0 - 0.01 and head[:, 1].max() <= 80.0 + 0.01
    rate = np.abs(np.diff(np.r_[[np.rad2deg(start[3:])], head], axis=0)) / DT
    assert rate[:, 0].max() <= 90.0 * 1.01 and rate[:, 1].max() <= 70.0 * 1.01
    assert rate[:, 0].max() > 85.0  # the 180 deg swing is slew-limited
    # a small step settles in a few tenths of a second, without overshoot
    small = head[65:] - head[64]
    assert np.abs(small[4] - [5, -5]).max() < 0.05 * 5  # 0.5 s after the step
    assert small[:, 0].max() <= 5 + 0.01 and small[:, 1].min() >= -5 - 0.01


# ------------------------------------------------------------------------------------------------
# The camera
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("theta_deg,tilt_deg", [(0.0, 20.0), (35.0, 45.0), (-150.0, 80.0)])
def test_camera_looks_forward_and_down_by_tilt(theta_deg, tilt_deg):
    theta, tilt = theta_deg * DEG, tilt_deg * DEG
    pose0 = np.array([-1.5, 0.2, theta, 0.0, tilt])
    poses, _, cam_pos, cam_rot = rollout(pose0, held([0.0, 0.0, 0.0, tilt]))
    cam_x = 0.30 - (1.15 - 0.781) / math.tan(math.radians(80.0))
    want_pos = [pose0[0] + cam_x * math.cos(theta), pose0[1] + cam_x * math.sin(theta), 1.15]
    np.testing.assert_allclose(cam_pos, np.tile(want_pos, (T, 1)), atol=1e-3)
    forward = [math.cos(tilt) * math.cos(theta), math.cos(tilt) * math.sin(theta), -math.sin(tilt)]
    np.testing.assert_allclose(-cam_rot[:, :, 2], np.tile(forward, (T, 1)), atol=1e-5)
    assert np.all(cam_rot[:, 2, 1] > 0)  # image up points up
    np.testing.assert_allclose(cam_rot[:, 2, 0], 0.0, atol=1e-5)  # image right is horizontal
    right = [math.sin(theta), -math.cos(theta), 0.0]
    np.testing.assert_allclose(cam_rot[:, :, 0], np.tile(right, (T, 1)), atol=1e-5)


def test_at_the_goal_pose_the_fully_tilted_camera_centres_the_can():
    model = md.load_mj_model(DT)
    goal = np.array([-0.30, 0.0, 0.0, 0.0, 80 * DEG])  # axle 0.30 m behind the can, full tilt
    data = md.mj_init(model, goal)
    pos, rot = data.cam_xpos[md.camera_id()], data.cam_xmat[md.camera_id()].reshape(3, 3)
    x, y, z = rot.T @ (data.geom_xpos[model.geom("can").id] - pos)  # in the camera frame
    f = 160.0 / math.tan(math.radians(47.5 / 2))  # px
    u, v = 160.0 + f * x / -z, 120.0 - f * y / -z  # image right = +x, image up = +y, v down
    assert z < 0  # in front of the camera
    assert (u, v) == pytest.approx((160.0, 120.0), abs=1e-3)


def test_camera_pose_is_that_of_the_new_configuration_after_a_step():
    commands = np.r_[
        held([0.2, 20 * DEG, 40 * DEG, 70 * DEG], 40),
        held([-0.1, -30 * DEG, -50 * DEG, 25 * DEG], 40),
    ]
    poses, _, cam_pos, cam_rot = rollout([-2.0, -0.3, 0.2, 0.0, 0.5], commands)
    x, y, theta, pan, tilt = poses.T
    cam_x = 0.30 - (1.15 - 0.781) / math.tan(math.radians(80.0))
    want = np.stack([x + cam_x * np.cos(theta), y + cam_x * np.sin(theta), np.full(T, 1.15)], 1)
    np.testing.assert_allclose(cam_pos, want, atol=1e-4)
    yaw = theta + pan
    forward = np.stack([np.cos(tilt) * np.cos(yaw), np.cos(tilt) * np.sin(yaw), -np.sin(tilt)], 1)
    np.testing.assert_allclose(-cam_rot[:, :, 2], forward, atol=1e-5)


# ------------------------------------------------------------------------------------------------
# Batching, compile once, and MuJoCo C
# ------------------------------------------------------------------------------------------------


def test_step_keeps_every_leaf_type_so_jit_never_retraces():
    def avals(tree):
        return jax.tree.map(lambda a: (a.shape, a.dtype, a.weak_type), tree)

    for params in (PARAMS, Params(DT)):  # a traced leaf or a Python float
        start = jax.eval_shape(md.init, params, jnp.zeros(5))
        after = jax.eval_shape(md.step, params, start, jnp.zeros(4))
        assert jax.tree.structure(start) == jax.tree.structure(after)
        assert avals(start) == avals(after)
        assert not any(leaf.weak_type for leaf in jax.tree.leaves(after))


TRACES = {"batched": 0}


def _batched(params, poses0, commands):
    TRACES["batched"] += 1
    return jax.vmap(_rollout, in_axes=(None, 0, None))(params, poses0, commands)


BATCHED = jax.jit(_batched)


@pytest.mark.slow  # an MJX batch compile; MJX = MuJoCo C and the single rollouts stay in the unit suite
def test_vmap_over_start_poses_compiles_once():
    key = jax.random.PRNGKey(0)
    lo = jnp.array([-3.0, -1.0, -math.pi, -90 * DEG, 20 * DEG])
    hi = jnp.array([-1.0, 1.0, math.pi, 90 * DEG, 80 * DEG])
    poses0 = jax.random.uniform(key, (32, 5), minval=lo, maxval=hi)
    commands = jnp.tile(jnp.array([0.05, 8 * DEG, 10 * DEG, 50 * DEG]), (50, 1))
    out = BATCHED(PARAMS, poses0, commands)
    assert out[0].shape == (32, 50, 5)
    assert all(bool(jnp.all(jnp.isfinite(a))) for a in out)
    before = TRACES["batched"]
    out2 = BATCHED(Params(jnp.float32(DT)), poses0 + 0.01, commands * 0.5)  # new values only
    jax.block_until_ready(out2)
    assert TRACES["batched"] == before == 1
    # each robot moved as its own: the batch agrees with a single rollout of robot 7
    single = _rollout_single(poses0[7], commands)
    np.testing.assert_allclose(np.asarray(out[0][7]), single, atol=1e-5)


def _rollout_single(pose0, commands):
    """Robot ``pose0`` under ``commands`` [50, 4], through the fixed-horizon rollout."""
    padded = np.r_[np.asarray(commands), held(commands[-1], T - len(commands))]
    return rollout(pose0, padded)[0][: len(commands)]


def test_mujoco_c_and_mjx_agree():
    rng = np.random.default_rng(3)
    # piecewise-constant commands, fast enough to hit the force and torque limits
    lo, hi = [-0.4, -40 * DEG, -100 * DEG, 10 * DEG], [0.4, 40 * DEG, 100 * DEG, 90 * DEG]
    pieces = rng.uniform(lo, hi, (8, 4))
    commands = np.repeat(pieces, T // 8, axis=0)
    pose0 = np.array([-2.5, 0.5, -0.4, 0.3, 0.6])
    poses, qvel, cam_pos, cam_rot = rollout(pose0, commands)
    model = md.load_mj_model(DT)
    data = md.mj_init(model, pose0)
    c_poses, c_qvel, c_cam = [], [], []
    for command in commands.astype(np.float32):
        md.mj_step(model, data, command)
        c_poses.append(np.r_[data.qpos[:2], wrap(data.qpos[2]), data.qpos[3:]])
        c_qvel.append(data.qvel.copy())
        c_cam.append(data.cam_xpos[md.camera_id()].copy())
    np.testing.assert_allclose(poses, c_poses, atol=2e-4)
    np.testing.assert_allclose(qvel, c_qvel, atol=2e-4)
    np.testing.assert_allclose(cam_pos, c_cam, atol=2e-4)
    assert data.time == pytest.approx(T * DT)
