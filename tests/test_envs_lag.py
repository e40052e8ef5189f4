"""Latency, command lag and drive lag of the docking env (envs/lag.py, core.py, kinematic.py)."""

from __future__ import annotations

import dataclasses
import xml.etree.ElementTree as ET
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qran_jax import cli
from qran_jax.tasks import docking
from qran_jax.tasks.docking import EnvParams, kinematic, lag
from qran_jax.tasks.docking.params import MJX_DRIVE_TAU_S

ROOT = Path(__file__).resolve().parents[1]


def test_first_order_step_response_matches_closed_form():
    dt, tau = 0.1, 0.35
    y, means = jnp.zeros(()), []
    got = []
    for _ in range(30):
        y, mean = lag.first_order(y, jnp.ones(()), dt, tau)
        got.append(float(y))
        means.append(float(mean))
    t = dt * np.arange(1, 31)
    np.testing.assert_allclose(got, 1.0 - np.exp(-t / tau), rtol=1e-5, atol=1e-6)
    # the mean over each period is the integral of the closed form divided by dt
    integral = t - tau * (1.0 - np.exp(-t / tau))
    np.testing.assert_allclose(means, np.diff(integral, prepend=0.0) / dt, rtol=1e-5, atol=1e-6)


def test_first_order_without_lag_returns_the_command_bit_for_bit():
    prev = jnp.array([0.1, -0.7, 3.3])
    cmd = jnp.array([0.3, 0.2, -1.1])
    end, mean = lag.first_order(prev, cmd, 0.1, 0.0)
    np.testing.assert_array_equal(end, cmd)
    np.testing.assert_array_equal(mean, cmd)


def test_kinematic_drive_lag_reproduces_the_step_response():
    """From rest, a constant forward command: v(t) = v (1 - e^{-t/tau}), x(t) its integral."""
    p = EnvParams(base_tau_s=0.4)
    dyn = kinematic.init(p, jnp.zeros(5))
    cmd = jnp.array([0.05, 0.0, 0.0, 0.0])
    xs, vs = [], []
    for _ in range(25):
        dyn = kinematic.step(p, dyn, cmd)
        xs.append(float(dyn.q[0]))
        vs.append(float(dyn.vel[0]))
    t = 0.1 * np.arange(1, 26)
    np.testing.assert_allclose(vs, 0.05 * (1 - np.exp(-t / 0.4)), rtol=1e-5, atol=1e-8)
    np.testing.assert_allclose(xs, 0.05 * (t - 0.4 * (1 - np.exp(-t / 0.4))), rtol=1e-4,
                               atol=1e-7)
    # without lag the same command moves at once: x = v t
    free = kinematic.step(EnvParams(), kinematic.init(EnvParams(), jnp.zeros(5)), cmd)
    assert float(free.q[0]) == pytest.approx(0.005, rel=1e-6)


def _rollout(p: EnvParams, n: int, v_rot: float = 4.0):
    obs, state = docking.reset_to(docking.start_pose(2.0, 10.0, 5.0, p), p, jax.random.key(1))

    def body(st, t):
        o, st, *_ = docking.step(jax.random.fold_in(jax.random.key(2), t), st, v_rot, p)
        return st, (o, st.pending)

    return obs, state, jax.lax.scan(body, state, jnp.arange(n))[1]


@pytest.mark.parametrize("sensing", ["ideal", "camera"])
def test_latency_delays_the_observation_by_exactly_k_steps(sensing):
    k = 3
    p = EnvParams(sensing=sensing, latency_steps=k)
    obs0, state0, (obs, pending) = _rollout(p, 40)
    assert pending.shape == (40, k, 3)
    np.testing.assert_array_equal(state0.pending, np.tile(obs0, (k, 1)))  # starts full of obs0
    fresh = np.asarray(pending[:, -1])  # the newest image's estimate after each step
    np.testing.assert_array_equal(obs[k:], fresh[:-k])  # delivered at n = fresh at n - k
    np.testing.assert_array_equal(obs[:k], np.tile(obs0, (k, 1)))
    assert np.abs(np.diff(fresh[:, 1])).max() > 0  # the estimates do change: a real check


def test_head_command_lag_filters_the_servo_target():
    """One step from the same state: lagged target = prev + (1 - e^{-dt/tau}) (servo - prev)."""
    base = EnvParams(sensing="camera")
    slow = EnvParams(sensing="camera", head_tau_s=0.5)
    pose = docking.start_pose(1.5, 15.0, 8.0, base)
    _, s0 = docking.reset_to(pose, base, jax.random.key(0))
    key = jax.random.key(3)
    _, fast_state, *_ = docking.step(key, s0, 0.0, base)
    _, slow_state, *_ = docking.step(key, s0, 0.0, slow)
    a = 1.0 - np.exp(-0.1 / 0.5)
    expected = s0.head_target + a * (fast_state.head_target - s0.head_target)
    np.testing.assert_allclose(slow_state.head_target, expected, rtol=1e-6, atol=1e-7)
    assert float(jnp.abs(fast_state.head_target - s0.head_target).max()) > 1e-4


def test_drive_lag_is_traced_and_vmapped():
    """base_tau_s is a leaf: a batch of values runs in one compiled rollout; 0 is the default."""
    p = EnvParams()

    def final_x(tau):
        q, cmd = dataclasses.replace(p, base_tau_s=tau), jnp.array([0.05, 0.1, 0.0, 0.0])
        dyn = jax.lax.fori_loop(0, 20, lambda _, d: kinematic.step(q, d, cmd),
                                kinematic.init(q, jnp.zeros(5)))
        return dyn.q[0]

    xs = np.asarray(jax.jit(jax.vmap(final_x))(jnp.array([0.0, 0.2, 0.5])))
    assert xs[0] > xs[1] > xs[2] > 0  # more lag, less distance covered
    np.testing.assert_array_equal(xs[0], np.asarray(jax.jit(final_x)(0.0)))


@pytest.mark.parametrize("setting, needle", [
    ("env.latency_steps=-1", "latency_steps"),
    ("env.head_tau_s=-0.1", "head_tau_s"),
    ("env.base_tau_s=-1", "base_tau_s"),
    ("env.profile='nowhere'", "profile"),
    ("env.n_stripe_rows=0", "n_stripe_rows"),
])
def test_bad_values_exit_2_with_one_line(tmp_path, capsys, setting, needle):
    code = cli.main(["run", str(ROOT / "configs" / "quickstart.toml"), "--set", setting, "--out",
                     str(tmp_path / "out"), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and needle in err
    assert not (tmp_path / "out").exists()


def test_mjx_accepts_only_its_own_drive_lag():
    EnvParams(dynamics="mjx", base_tau_s=MJX_DRIVE_TAU_S)
    with pytest.raises(ValueError, match="MJX base's drive lag"):
        EnvParams(dynamics="mjx", base_tau_s=0.3)
    # the constant is the XML's: tau = mass / kv of the forward and yaw servos
    xml = ET.parse(ROOT / "qran_jax" / "tasks" / "docking" / "assets" / "docking.xml").getroot()
    kv = {a.get("name"): float(a.get("kv")) for a in xml.iter("velocity")}
    masses = [float(i.get("mass")) for i in xml.iter("inertial")]
    assert sum(masses) / kv["drive_fwd"] == pytest.approx(MJX_DRIVE_TAU_S, rel=0.01)
