"""The kinematic docking environment: eq. (14), task rules, resets, batching, docking."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qran_jax.tasks import docking
from qran_jax.tasks.docking import EnvParams, controllers, kinematic

IDEAL = EnvParams()
CAMERA = EnvParams(sensing="camera", pixel_noise_px=0.0, dropout_prob=0.0)


@jax.jit
def run_episodes(params, poses, key):
    """Runs the linear controller from each start pose [B, 3] until done, as one lax.scan.

    Returns (goal [B], steps [B], failure_reason [B], truncated [B], final obs [B, 3],
    final info dict), each frozen at the step the episode ended.
    """

    def one(pose, k):
        obs, state = docking.reset_to(pose, params, k)

        def body(carry, k_t):
            obs, state, done, n, last = carry
            v_rot = controllers.linear(obs)
            obs2, state2, _, term, trunc, info = docking.step(k_t, state, v_rot, params)
            live = ~done
            pick = lambda new, old: jnp.where(live, new, old)  # noqa: E731
            state = jax.tree.map(pick, state2, state)
            last = jax.tree.map(pick, dict(info, truncated=trunc), last)
            return (pick(obs2, obs), state, done | term | trunc, n + live, last), None

        info0 = docking.step(k, state, 0.0, params)[5]
        last0 = jax.tree.map(jnp.zeros_like, dict(info0, truncated=jnp.bool_(False)))
        init = (obs, state, jnp.bool_(False), jnp.int32(0), last0)
        (obs, _, _, n, last), _ = jax.lax.scan(body, init, jax.random.split(k, params.t_max))
        return last["goal"], n, last["failure_reason"], last["truncated"], obs, last

    return jax.vmap(one)(poses, jax.random.split(key, poses.shape[0]))


def grid_poses(params, distance, angles, offsets):
    phi, off = np.meshgrid(angles, offsets)
    return jax.vmap(lambda a, b: docking.start_pose(distance, a, b, params))(
        jnp.asarray(phi.ravel(), jnp.float32), jnp.asarray(off.ravel(), jnp.float32))


# --- eq. (14) --------------------------------------------------------------------------------

def test_polar_rates_match_eq14_by_finite_differences():
    rng = np.random.default_rng(0)
    n, dt = 200, 1e-2
    params = dataclasses.replace(IDEAL, dt=dt)
    dist = rng.uniform(0.5, 3.0, n)
    phi = rng.uniform(-60, 60, n)
    off = rng.uniform(-40, 40, n)
    v = rng.uniform(0.0, 0.1, n)  # m/s
    w = rng.uniform(-0.3, 0.3, n)  # rad/s

    def rates(d, a, b, v, w):
        pose = docking.start_pose(d, a, b, params)
        q = jnp.concatenate([pose[:2], jnp.deg2rad(pose[2:]), jnp.zeros(2)])
        dyn = kinematic.init(params, q)
        # Central difference: the unicycle run backwards in time is the same arc with (-v, -w).
        ahead = kinematic.step(params, dyn, jnp.stack([v, w, 0.0, 0.0]))
        behind = kinematic.step(params, dyn, jnp.stack([-v, -w, 0.0, 0.0]))
        fd = (docking.polar_state(params, ahead.q) - docking.polar_state(params, behind.q)) / (2 * dt)
        polar = docking.polar_state(params, dyn.q)
        p, alpha = polar[0], jnp.deg2rad(polar[1])
        # eq. (14); beta = -beta_14 flips the sign of its last row.
        rhs = jnp.stack([-jnp.cos(alpha) * v,
                         jnp.rad2deg(jnp.sin(alpha) / p * v - w),
                         jnp.rad2deg(jnp.sin(alpha) / p * v)])
        return fd, rhs

    fd, rhs = jax.vmap(rates)(*(jnp.asarray(a, jnp.float32) for a in (dist, phi, off, v, w)))
    np.testing.assert_allclose(fd[:, 0], rhs[:, 0], atol=1e-4)  # m/s
    np.testing.assert_allclose(fd[:, 1:], rhs[:, 1:], atol=5e-3)  # deg/s


def test_arc_step_is_exact_integration():
    q0 = np.array([-1.0, 0.3, 0.4])
    v, w = 0.06, 0.5
    one = kinematic.step(IDEAL, kinematic.init(IDEAL, jnp.array([*q0, 0.0, 0.3])),
                         jnp.array([v, w, 0.0, 0.3])).q

    def rhs(q):  # eq. (14) in Cartesian form
        return np.array([v * np.cos(q[2]), v * np.sin(q[2]), w])

    q, h = q0.copy(), IDEAL.dt / 1000
    for _ in range(1000):  # RK4 in float64
        k1 = rhs(q)
        k2 = rhs(q + 0.5 * h * k1)
        k3 = rhs(q + 0.5 * h * k2)
        q = q + h / 6 * (k1 + 2 * k2 + 2 * k3 + rhs(q + h * k3))
    np.testing.assert_allclose(one[:3], q, atol=1e-6)
    straight = kinematic.step(IDEAL, kinematic.init(IDEAL, jnp.array([*q0, 0.0, 0.3])),
                              jnp.array([v, 0.0, 0.0, 0.3])).q
    chord = v * IDEAL.dt * np.array([np.cos(0.4), np.sin(0.4)])
    np.testing.assert_allclose(straight[:2], q0[:2] + chord, atol=1e-7)


def test_head_servo_slew_rate_and_range():
    dyn = kinematic.init(IDEAL, jnp.array([0.0, 0.0, 0.0, 0.0, jnp.deg2rad(50.0)]))
    far = jnp.deg2rad(jnp.array([170.0, 10.0]))
    head = kinematic.step(IDEAL, dyn, jnp.concatenate([jnp.zeros(2), far])).q[3:]
    np.testing.assert_allclose(jnp.rad2deg(head), [9.0, 43.0], atol=1e-4)  # 90 and 70 deg/s
    for _ in range(30):
        dyn = kinematic.step(IDEAL, dyn, jnp.concatenate([jnp.zeros(2), far]))
    np.testing.assert_allclose(jnp.rad2deg(dyn.q[3:]), [90.0, 20.0], atol=1e-4)  # clipped


# --- resets ----------------------------------------------------------------------------------

def test_reset_samples_distinct_poses_inside_the_ranges():
    keys = jax.random.split(jax.random.key(3), 256)
    _, states = jax.jit(jax.vmap(docking.reset, in_axes=(0, None)))(keys, IDEAL)
    q = np.asarray(states.dyn.q)
    gx = -IDEAL.gripper_reach_m
    dist = np.hypot(q[:, 0] - gx, q[:, 1])
    phi = np.rad2deg(np.arctan2(q[:, 1], gx - q[:, 0]))
    offset = np.rad2deg(q[:, 2]) + phi  # heading minus the bearing to the goal (= -phi)
    assert np.all(np.abs(dist - 2.0) <= 0.1 + 1e-5)
    assert np.all(np.abs(phi) <= 20.0 + 1e-3) and np.all(np.abs(offset) <= 10.0 + 1e-3)
    assert np.ptp(phi) > 30.0 and np.ptp(offset) > 15.0 and np.ptp(dist) > 0.15
    assert len(np.unique(q[:, :3], axis=0)) == 256
    # The head starts on the can: ideal alpha is the heading offset, and far away tilt is clipped.
    np.testing.assert_allclose(np.rad2deg(q[:, 4]), 20.0, atol=1e-4)


def test_reset_to_points_the_head_at_the_can():
    pose = docking.start_pose(0.5, 10.0, 5.0, IDEAL)
    obs, state = docking.reset_to(pose, IDEAL)
    cam_pos, cam_r = kinematic.camera_pose(IDEAL, state.dyn)
    axis = -cam_r[:, 2]
    to_can = jnp.array([0.0, 0.0, IDEAL.can_center_z]) - cam_pos
    np.testing.assert_allclose(axis, to_can / jnp.linalg.norm(to_can), atol=1e-5)
    assert 0.0 < obs[0] < 60.0
    np.testing.assert_allclose(obs[1], -5.0, atol=1e-4)  # alpha = -heading offset


def test_auto_reset_gives_a_fresh_sampled_pose():
    goal_pose = jnp.array([-IDEAL.gripper_reach_m, 0.0, 0.0])  # at the goal: done at once
    _, state = docking.reset_to(goal_pose, IDEAL)
    outs = [docking.auto_reset_step(jax.random.key(k), state, 0.0, IDEAL) for k in (1, 2)]
    fresh = []
    for obs, new, reward, term, trunc, info in outs:
        assert bool(term) and not bool(trunc) and bool(info["goal"])
        assert float(reward) == IDEAL.reward_goal
        assert int(new.t) == 0
        q = np.asarray(new.dyn.q)
        assert abs(np.hypot(q[0] + IDEAL.gripper_reach_m, q[1]) - 2.0) <= 0.1 + 1e-5
        np.testing.assert_allclose(obs, new.obs)
        np.testing.assert_allclose(info["final_obs"][0], 0.0, atol=1e-4)  # P_hat at the goal
        fresh.append(q)
    assert not np.allclose(fresh[0], fresh[1])
    # An episode that goes on is not reset.
    _, state = docking.reset(jax.random.key(5), IDEAL)
    obs, new, _, term, trunc, info = docking.auto_reset_step(jax.random.key(6), state, 0.0, IDEAL)
    assert not bool(term | trunc) and int(new.t) == 1
    np.testing.assert_allclose(info["final_obs"], obs)


# --- task rules ------------------------------------------------------------------------------

@jax.jit
def _first_step(pose, params):
    _, state = docking.reset_to(pose, params)
    return docking.step(jax.random.key(0), state, 0.0, params)


def first_step(pose, params=IDEAL):
    return _first_step(jnp.asarray(pose, jnp.float32), params)


@pytest.mark.parametrize("lateral, heading, goal", [
    (0.039, 0.0, True), (0.045, 0.0, False), (0.0, 9.5, True), (0.0, 10.5, False),
])
def test_goal_tolerance_on_the_gripper(lateral, heading, goal):
    th = np.deg2rad(heading)
    reach = IDEAL.gripper_reach_m
    # The gripper centre sits `lateral` to the right of the can (e_lat > 0), at the goal depth.
    pose = [-reach * np.cos(th) + lateral * np.sin(th), -reach * np.sin(th) - lateral * np.cos(th),
            heading]
    _, _, reward, term, _, info = first_step(pose)
    assert bool(info["goal"]) == goal
    np.testing.assert_allclose(info["e_lat"], lateral, atol=2e-3)
    if goal:
        assert bool(term) and float(reward) == 1.0


_BEARING = np.deg2rad(65.0)


@pytest.mark.parametrize("pose, reason, params", [
    ([-0.2, 0.0, 0.0], docking.FAIL_COLLISION, IDEAL),  # the front is past the table edge
    ([-2.3, 0.0, 82.0], docking.FAIL_ALPHA, IDEAL),  # the can still within the pan range
    # facing the goal point, which lies at a world bearing of -65 deg: beta = -65
    ([-0.3 - np.cos(_BEARING), np.sin(_BEARING), -65.0], docking.FAIL_BETA, IDEAL),
    ([-2.3, 0.0, 150.0], docking.FAIL_LOST, CAMERA),  # pan saturates at 90: the can leaves the image
])
def test_failure_reasons(pose, reason, params):
    _, _, reward, term, trunc, info = first_step(pose, params)
    assert bool(term) and bool(info["failure"]) and not bool(trunc)
    assert int(info["failure_reason"]) == reason
    assert float(reward) == pytest.approx(-0.2)


def test_truncation_is_not_termination():
    params = dataclasses.replace(IDEAL, t_max=3)
    obs, state = docking.reset(jax.random.key(0), params)
    rewards, flags = [], []
    for k in range(3):
        obs, state, r, term, trunc, _ = docking.step(jax.random.key(k), state, 0.0, params)
        rewards.append(float(r))
        flags.append((bool(term), bool(trunc)))
    assert flags == [(False, False), (False, False), (False, True)]
    assert rewards == pytest.approx([-0.001, -0.001, -0.2])


def test_learner_input_normalizes_by_the_failure_bounds():
    obs = jnp.array([[10.0, -80.0, 60.0], [0.0, 0.0, 0.0], [5.0, 200.0, -100.0]])
    np.testing.assert_allclose(docking.learner_input(obs, IDEAL), [[0, 1], [0.5, 0.5], [1, 0]])


# --- validation ------------------------------------------------------------------------------

@pytest.mark.parametrize("kwargs, field", [
    (dict(dt=-0.1), "dt = -0.1: out of range; allowed: > 0"),
    (dict(tilt_range_deg=(80.0, 20.0)), "tilt_range_deg = [80.0, 20.0]: inverted"),
    (dict(dynamics="foo"), "dynamics = 'foo': unknown"),
    (dict(sensing="sonar"), "sensing = 'sonar': unknown"),
    (dict(dropout_prob=1.0), "dropout_prob = 1.0: out of range; allowed: [0, 1)"),
    (dict(t_max=0), "t_max = 0: out of range; allowed: >= 1"),
    (dict(t_max=10.5), "t_max = 10.5: expected an integer"),
    (dict(n_stripe=1), "n_stripe = 1: out of range; allowed: >= 2"),
    (dict(pixel_noise_px=float("nan")), "pixel_noise_px = nan: not a finite number"),
    (dict(pan_range_deg=(-90.0,)), "pan_range_deg = [-90.0]: expected a pair"),
])
def test_bad_params_raise_a_clear_error(kwargs, field):
    with pytest.raises(ValueError) as err:
        EnvParams(**kwargs)
    assert str(err.value).startswith(field) and "EnvParams" not in str(err.value)


def test_unknown_dynamics_error_names_the_choices():
    with pytest.raises(ValueError, match="kinematic, mjx"):
        EnvParams(dynamics="foo")


# --- batching and compiled rollouts ----------------------------------------------------------

def test_jit_vmap_over_256_starts_and_params_compiles_once():
    traces = []

    def rollout(key, params):
        traces.append(1)
        obs, state = docking.reset(key, params)

        def body(carry, k):
            obs, state = carry
            obs, state, r, term, trunc, _ = docking.auto_reset_step(k, state, controllers.linear(obs),
                                                                 params)
            return (obs, state), (r, term | trunc)

        _, (r, done) = jax.lax.scan(body, (obs, state), jax.random.split(key, 600))
        return r.sum(), done.sum()

    run = jax.jit(jax.vmap(rollout, in_axes=(0, None)))
    keys = jax.random.split(jax.random.key(0), 256)
    ret, ends = run(keys, IDEAL)
    assert ret.shape == (256,) and len(traces) == 1
    assert np.all(np.asarray(ends) >= 1)  # 600 steps include at least one finished episode
    run(keys, dataclasses.replace(IDEAL, dt=0.11, k_p=0.9))  # numeric fields are traced
    assert len(traces) == 1


# --- docking ---------------------------------------------------------------------------------

def test_linear_controller_docks_from_a_2m_grid_with_ideal_sensing():
    poses = grid_poses(IDEAL, 2.0, np.linspace(-20, 20, 9), np.linspace(-10, 10, 5))
    goal, steps, reason, trunc, _, info = run_episodes(IDEAL, poses, jax.random.key(0))
    assert np.all(np.asarray(goal)), np.asarray(reason)
    assert 400 < float(np.mean(steps)) < 520  # paper, linear at ~2 m: 458 +- 14 steps
    assert np.all(np.abs(np.asarray(info["theta"])) <= 10.0)


_CAMERA_GRID = (np.array([-20.0, 0.0, 20.0]), np.array([-10.0, 10.0]))


@pytest.fixture(scope="module")
def camera_runs():
    """Camera sensing, no noise: six 2 m starts within 20 deg, then one from 40 deg (last)."""
    poses = jnp.concatenate([grid_poses(CAMERA, 2.0, *_CAMERA_GRID),
                             grid_poses(CAMERA, 2.0, np.array([40.0]), np.array([0.0]))])
    return run_episodes(CAMERA, poses, jax.random.key(1))


def test_linear_controller_docks_with_camera_sensing_from_2m(camera_runs):
    goal, steps, reason, _, _, _ = camera_runs
    assert np.all(np.asarray(goal[:-1])), np.asarray(reason)
    assert 420 < float(np.mean(steps[:-1])) < 560


def test_camera_linear_controller_stalls_from_a_wide_angle(camera_runs):
    """From 40 deg off the table normal the camera's beta_hat (the image slope of the edge) is
    too small far away, the robot arrives turned by ~16 deg, tilt reaches 80 deg so v_trans = 0,
    and turning on the spot cannot help: it keeps alpha_hat + beta_hat (the camera's yaw) fixed
    and settles where K_alpha alpha_hat + K_beta beta_hat = 0. Documented in docs/simulation.md.
    """
    goal, _, _, trunc, obs, info = camera_runs
    assert not bool(goal[-1]) and bool(trunc[-1])
    assert float(obs[-1, 0]) < 0.5  # P_hat ~ 0: the robot has stopped
    assert abs(float(controllers.linear(obs[-1]))) < 0.3  # at the controller's fixed point
    assert abs(float(info["theta"][-1])) > 10.0 and abs(float(info["e_lat"][-1])) < 0.04
    # The same start docks with ideal sensing.
    poses = grid_poses(IDEAL, 2.0, np.array([40.0]), np.array([0.0]))
    assert bool(run_episodes(IDEAL, poses, jax.random.key(2))[0][0])
