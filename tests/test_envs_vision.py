"""Camera sensing: pinhole projection, blob median, edge slope (eqs. 16-17), servo (eqs. 18-19)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qran_jax.tasks import docking
from qran_jax.tasks.docking import EnvParams, geometry, kinematic, vision

P = EnvParams(sensing="camera", pixel_noise_px=0.0, dropout_prob=0.0)
F = 160.0 / np.tan(np.deg2rad(47.5 / 2))  # focal length, px


def camera(pan_deg, tilt_deg, x=0.0, y=0.0, theta_deg=0.0):
    q = jnp.array([x, y, np.deg2rad(theta_deg), np.deg2rad(pan_deg), np.deg2rad(tilt_deg)])
    return geometry.mount_camera_pose(P, q)


def test_rotation_is_mujocos_camera_convention():
    pos, rot = camera(0.0, 0.0)
    # Looking along world +x (camera -z), image right = world -y, image up = world +z.
    np.testing.assert_allclose(rot, [[0, 0, -1], [-1, 0, 0], [0, 1, 0]], atol=1e-7)
    np.testing.assert_allclose(pos, [P.cam_forward_m, 0.0, P.cam_height_m], atol=1e-7)
    _, rot = camera(35.0, 50.0, theta_deg=-20.0)
    np.testing.assert_allclose(rot.T @ rot, np.eye(3), atol=1e-6)
    assert np.linalg.det(np.asarray(rot)) == pytest.approx(1.0, abs=1e-6)


@pytest.mark.parametrize("pan, tilt, theta",
                         [(0.0, 0.0, 0.0), (30.0, 40.0, -15.0), (-60.0, 75.0, 5.0)])
def test_projection_of_hand_computed_points(pan, tilt, theta):
    pos, rot = camera(pan, tilt, x=0.4, y=-0.2, theta_deg=theta)
    yaw, dep = np.deg2rad(pan + theta), np.deg2rad(tilt)
    ahead = np.array([np.cos(dep) * np.cos(yaw), np.cos(dep) * np.sin(yaw), -np.sin(dep)])
    right = np.array([np.sin(yaw), -np.cos(yaw), 0.0])
    down = np.cross(ahead, right)  # image down, completes (right, down, ahead)
    gamma, delta = np.deg2rad(12.0), np.deg2rad(-7.0)  # 12 deg right, 7 deg up of the axis
    points = np.stack([
        pos + 2.0 * ahead,  # on the optical axis
        pos + 1.5 * (ahead + np.tan(gamma) * right),
        pos + 0.8 * (ahead + np.tan(delta) * down),
        pos - 1.0 * ahead,  # behind the camera
    ])
    uv, front = vision.project(jnp.asarray(points, jnp.float32), pos, rot, P)
    np.testing.assert_allclose(uv[0], [160.0, 120.0], atol=1e-3)
    np.testing.assert_allclose(uv[1], [160.0 + F * np.tan(gamma), 120.0], atol=1e-3)
    np.testing.assert_allclose(uv[2], [160.0, 120.0 + F * np.tan(delta)], atol=1e-3)
    assert list(np.asarray(front)) == [True, True, True, False]


def test_focal_length_from_the_fov():
    np.testing.assert_allclose(P.focal_px, F, rtol=1e-6)
    # The image border is at half the FOV: a point 23.75 deg right projects to u = 320.
    pos, rot = camera(0.0, 0.0)
    g = np.deg2rad(47.5 / 2)
    uv, _ = vision.project(pos + jnp.array([[1.0, -np.tan(g), 0.0]]), pos, rot, P)
    np.testing.assert_allclose(uv[0, 0], 320.0, atol=1e-3)


def test_edge_slope_matches_polyfit():
    rng = np.random.default_rng(1)
    for _ in range(20):
        n = 40
        x = rng.uniform(0, 320, n)
        y = 100 + rng.uniform(-2, 2) * x + rng.normal(0, 5, n)
        mask = rng.uniform(size=n) < 0.7
        b, a = vision.edge_slope(jnp.asarray(np.stack([x, y], 1), jnp.float32), jnp.asarray(mask))
        b_ref, a_ref = np.polyfit(x[mask], y[mask], 1)
        np.testing.assert_allclose([b, a], [b_ref, a_ref], rtol=1e-3, atol=1e-2)


def test_edge_slope_degenerate_cases():
    uv = jnp.array([[10.0, 5.0], [10.0, 9.0], [30.0, 50.0]])
    b, a = vision.edge_slope(uv, jnp.array([True, True, False]))  # one distinct x
    assert float(b) == 0.0 and float(a) == 7.0
    b, _ = vision.edge_slope(uv, jnp.zeros(3, bool))
    assert float(b) == 0.0


@pytest.mark.parametrize("n_rows,n_kept", [(30, 1), (30, 6), (30, 7), (30, 30), (35, 1), (35, 18),
                                           (35, 35), (2, 2)])
def test_blob_center_is_the_masked_median(n_rows, n_kept):
    rng = np.random.default_rng(n_rows * 100 + n_kept)
    # integer pixels (ties are common) and, as a second column, off-grid values
    uv = np.stack([rng.integers(0, 24, n_rows), rng.normal(100, 50, n_rows)], 1).astype(np.float32)
    mask = np.zeros(n_rows, bool)
    mask[rng.choice(n_rows, n_kept, replace=False)] = True
    got = np.asarray(vision.blob_center(jnp.asarray(uv), jnp.asarray(mask)))
    kept = np.sort(uv[mask], axis=0)  # float32 like the function: the median bit for bit
    want = np.float32(0.5) * (kept[(n_kept - 1) // 2] + kept[n_kept // 2])
    np.testing.assert_array_equal(got, want)
    assert np.all(np.isnan(np.asarray(vision.blob_center(jnp.asarray(uv),
                                                         jnp.zeros(n_rows, bool)))))


def test_servo_delta_signs_and_gains():
    centre = jnp.array([160.0, 120.0])
    d = vision.servo_delta(jnp.array([210.0, 100.0]), jnp.array([200.0, 104.0]), P)
    # can right of centre -> pan decreases; can above centre -> tilt (depression) decreases
    np.testing.assert_allclose(d, [-(0.04 * 50 + 0.0015 * 10), 0.04 * -20 + 0.0015 * -4], rtol=1e-6)
    np.testing.assert_allclose(vision.servo_delta(centre, centre, P), [0.0, 0.0])


def track_moving_can(params, sign=1.0, speed=0.05, distance=0.8, steps=120):
    """Pixel error [steps, 2] of the PD servo of eqs. (18)-(19) and the slew-limited head
    tracking a can that crosses the view sideways at ``speed`` m/s, ``distance`` m ahead;
    ``sign = -1`` applies the servo's step the wrong way round."""
    can0 = jnp.array([distance + params.cam_forward_m, -0.5 * speed * steps * params.dt,
                      params.can_center_z])
    q = jnp.zeros(5)
    pos, _ = geometry.mount_camera_pose(params, q)
    # look_at_can assumes the can at the world origin: shift the camera instead.
    head = vision.look_at_can(params, pos - can0.at[2].set(0.0), 0.0)
    dyn = kinematic.init(params, q.at[3:].set(head))

    def body(carry, t):
        dyn, prev = carry
        can = can0 + jnp.array([0.0, speed * params.dt, 0.0]) * t
        uv, _ = vision.project(can[None], *kinematic.camera_pose(params, dyn), params)
        px = jnp.floor(uv[0])
        target = dyn.q[3:] + sign * jnp.deg2rad(vision.servo_delta(px, prev, params))
        dyn = kinematic.step(params, dyn, jnp.concatenate([jnp.zeros(2), target]))
        return (dyn, px), px - vision.image_center(params)

    return np.asarray(jax.lax.scan(body, (dyn, vision.image_center(params)),
                                   jnp.arange(float(steps)))[1])


def test_servo_keeps_a_moving_can_near_the_centre():
    err = track_moving_can(P)
    # The can moves ~0.36 deg per step; with dPan = 0.04 deg/px the steady pixel lag is that / 0.04.
    lag = np.rad2deg(0.05 * P.dt / 0.8) / P.k_pp
    assert np.all(np.abs(err[20:, 0]) <= lag + 2), np.abs(err[20:, 0]).max()
    assert np.all(np.abs(err[:, 0]) <= lag + 4) and np.all(np.abs(err[:, 1]) <= 2)
    # With the opposite sign the can runs out of the image.
    assert np.abs(track_moving_can(P, sign=-1.0)).max() > 160


def test_pixelize_noise_dropout_and_bounds():
    n = 20000
    uv = jnp.tile(jnp.array([[100.3, 60.7]]), (n, 1))
    front = jnp.ones(n, bool)
    px, mask = vision.pixelize(jax.random.key(0), uv, front, P)
    assert bool(jnp.all(mask)) and bool(jnp.all(px == jnp.array([100.0, 60.0])))
    noisy = dataclasses.replace(P, pixel_noise_px=2.0, dropout_prob=0.3)
    px, mask = vision.pixelize(jax.random.key(1), uv, front, noisy)
    assert abs(float(jnp.mean(mask)) - 0.7) < 0.02
    err = np.asarray(px - uv)  # noise plus floor quantization: var = 4 + 1/12, mean -0.5 + ...
    np.testing.assert_allclose(err.std(axis=0), np.sqrt(4 + 1 / 12), rtol=0.05)
    edge = jnp.array([[-0.2, 10.0], [319.9, 239.9], [320.0, 10.0], [10.0, 240.0], [5.0, 5.0]])
    _, mask = vision.pixelize(jax.random.key(2), edge, jnp.array([True] * 4 + [False]), P)
    assert list(np.asarray(mask)) == [False, True, False, False, False]


def test_can_samples_lie_on_the_visible_side():
    cam_pos = jnp.array([-0.8, 0.3, P.cam_height_m])
    pts = np.asarray(vision.can_points(P, cam_pos))
    assert pts.shape == (P.n_can_heights * P.n_can_angles, 3)
    r = P.can_diameter_m / 2
    np.testing.assert_allclose(np.hypot(pts[:, 0], pts[:, 1]), r, rtol=1e-5)
    normal = pts[:, :2] / r
    assert np.all(np.sum(normal * (np.asarray(cam_pos[:2]) - pts[:, :2]), axis=1) > 0)
    assert np.all(np.abs(pts[:, 2] - P.can_center_z) < P.can_height_m / 2)


@pytest.mark.parametrize("phi, offset", [(0.0, 0.0), (15.0, 5.0), (-15.0, -8.0)])
def test_camera_estimates_near_the_truth_after_reset(phi, offset):
    """At 0.7 m, the head pointed at the can centre (tilt inside its range): the blob sits a few
    pixels below the image centre (the samples are the can's near side, which a camera looking
    down sees lower); P_hat and alpha_hat are read off the head (alpha_hat is the pan to the can,
    not the true alpha to the goal point 0.3 m behind it); beta_hat has the sign of the true
    beta but a smaller size (arctan of the image slope, docs/simulation.md)."""
    pose = docking.start_pose(0.7, phi, offset, P)
    obs, state = docking.reset_to(pose, P)
    ideal_obs, _ = docking.reset_to(pose, dataclasses.replace(P, sensing="ideal"))
    np.testing.assert_allclose(state.prev_px[0], 160.0, atol=2.0)
    assert 120.0 <= float(state.prev_px[1]) <= 126.0
    head = np.rad2deg(np.asarray(state.dyn.q[3:]))
    np.testing.assert_allclose(obs[:2], [80.0 - head[1], head[0]], atol=1e-4)
    np.testing.assert_allclose(obs[0], ideal_obs[0], atol=1e-4)
    if phi != 0.0:
        assert np.sign(float(obs[2])) == np.sign(float(ideal_obs[2]))
        assert abs(float(obs[2])) < abs(float(ideal_obs[2]))
    else:
        assert abs(float(obs[2])) < 0.5


def _near_field(params: EnvParams, distances) -> tuple[np.ndarray, np.ndarray]:
    """(|beta_hat - beta|, stripe samples imaged) at the first image from each distance, 10 deg
    off the table normal, heading at the goal point, noise-free."""
    errors, counts = [], []
    for d in distances:
        obs, state = docking.reset_to(docking.start_pose(d, 10.0, 0.0, params), params)
        beta = float(docking.polar_state(params, state.dyn.q)[2])
        cam = kinematic.camera_pose(params, state.dyn)
        _, mask = vision.pixelize(jax.random.key(0), *vision.project(
            vision.stripe_points(params), *cam, params), params)
        errors.append(abs(float(obs[2]) - beta))
        counts.append(int(mask.sum()))
    return np.array(errors), np.array(counts)


@pytest.mark.parametrize("width, rows", [(0.0, 1), (0.03, 4)])
def test_near_field_slope_error_grows_as_the_stripe_leaves_the_view(width, rows):
    """Close to the table the camera looks steeply down, only a short piece of the stripe stays
    in the image, and arctan of its image slope (eq. 16) reads the camera's yaw, not beta."""
    p = EnvParams(sensing="camera", pixel_noise_px=0.0, dropout_prob=0.0, stripe_width_m=width,
                  n_stripe_rows=rows)
    near = [0.3, 0.2, 0.12, 0.08, 0.05, 0.03, 0.01]
    errors, counts = _near_field(p, near)
    assert np.all(np.diff(errors) > 0), errors
    assert errors[-1] > 3 * errors[0]
    _, far_counts = _near_field(p, [2.0])
    assert counts[-1] < 0.5 * far_counts[0]  # fewer stripe pixels near the goal
    assert far_counts[0] == p.n_stripe * rows  # far away the whole stripe is in view
