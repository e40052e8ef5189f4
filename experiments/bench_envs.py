"""Benchmark of the docking environment: environment steps per second.

The JAX environment (``qran_jax.tasks.docking``) runs as one jitted ``lax.scan`` of ``steps`` steps of
``jax.vmap(auto_reset_step)`` over a batch, driven by the linear controller of eq. (15)
(continuous v_rot). Beside it, two sequential baselines written here:

- ``numpy``: a plain float64 NumPy implementation of the same task (exact-arc unicycle, slew-rate
  limited head, ideal sensing, the task rules and auto-reset), run as a Python loop at batch 1 and
  also vectorized over the batch (``numpy-vec``);
- ``mujoco-c``: the same NumPy task on top of the MuJoCo C model of the MJX scene (``mj_step`` of
  ``qran_jax.tasks.docking.mjx_dynamics``: same XML, same control period, 10 physics substeps), batch 1,
  plus ``mj_step`` alone (the physics without sensing or task rules).

``NumpyDocking`` is also the environment of ``experiments/baseline_numpy.py``. Times exclude
compilation (reported apart), end with ``block_until_ready`` after a warm-up call; best and median
of several repeats. steps/s = batch * steps / time. Speedup = best steps/s over the best of the
sequential batch-1 loop of the same dynamics (numpy for kinematic, mujoco-c for mjx); camera
sensing has no NumPy counterpart, so its rows compare with the ideal-sensing loop.

Usage:
  python experiments/bench_envs.py                  # batches 1,256,4096
  python experiments/bench_envs.py --quick          # small sizes (< 2 min on a 2-core CPU)
  python experiments/bench_envs.py --batches 1,256,4096,65536 --out PATH.json
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchutil import REPO, device_info  # noqa: E402

DEFAULT_OUT = REPO / "experiments" / "results" / "bench_envs.json"
K_ALPHA, K_BETA = 0.25, 0.35  # eq. (15), as qran_jax.tasks.docking.controllers.ControllerParams


# ----------------------------------------------------------------------------------------------
# NumPy reference environment (float64). Arrays carry a leading batch axis [B, ...].


class Constants(NamedTuple):
    """The task constants as Python floats (derived ones included), from an ``EnvParams``."""

    dt: float
    k_p: float
    t_max: int
    reach: float  # gripper reach ahead of the axle, m
    cam_forward: float
    cam_height: float
    can_z: float
    head_lo: np.ndarray  # [2] pan, tilt, rad
    head_hi: np.ndarray
    head_rate: np.ndarray  # [2] max head motion per control period, rad
    start: tuple  # (distance, jitter, position-angle range, heading-offset range)
    tol: tuple  # (lateral m, longitudinal m, heading deg)
    limits: tuple  # (alpha deg, beta deg)
    rewards: tuple  # (goal, failure, step)
    front_offset: float
    can_to_edge: float


def constants(p) -> Constants:
    """``Constants`` of an ``EnvParams`` (the camera mount puts the goal at full tilt)."""
    can_z = p.table_height_m + 0.5 * p.can_height_m
    tilt_hi = np.deg2rad(p.tilt_range_deg[1])
    return Constants(
        dt=p.dt, k_p=p.k_p, t_max=p.t_max, reach=p.gripper_reach_m,
        cam_forward=p.gripper_reach_m - (p.cam_height_m - can_z) / np.tan(tilt_hi),
        cam_height=p.cam_height_m, can_z=can_z,
        head_lo=np.deg2rad([p.pan_range_deg[0], p.tilt_range_deg[0]]),
        head_hi=np.deg2rad([p.pan_range_deg[1], p.tilt_range_deg[1]]),
        head_rate=np.deg2rad([p.pan_rate_deg_s, p.tilt_rate_deg_s]) * p.dt,
        start=(p.start_distance_m, p.start_distance_jitter_m, p.position_angle_range_deg,
               p.heading_offset_range_deg),
        tol=(p.goal_lateral_tol_m, p.goal_longitudinal_tol_m, p.goal_heading_tol_deg),
        limits=(p.alpha_limit_deg, p.beta_limit_deg),
        rewards=(p.reward_goal, p.reward_failure, p.reward_step),
        front_offset=p.front_offset_m, can_to_edge=p.can_to_edge_m,
    )


def wrap(a: np.ndarray) -> np.ndarray:
    """Wraps angles (rad) into (-pi, pi]."""
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


def look_at_can(c: Constants, cam: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """[B, 2] head angles (pan rel. heading, depression) that aim the camera at the can, rad."""
    pan = wrap(np.arctan2(-cam[:, 1], -cam[:, 0]) - theta)
    dep = np.arctan2(cam[:, 2] - c.can_z, np.hypot(cam[:, 0], cam[:, 1]))
    return np.stack([pan, dep], axis=1)


class KinematicNp:
    """Unicycle of eq. (14) integrated along the exact arc, and a slew-limited head."""

    def __init__(self, c: Constants, batch: int):
        self.c, self.q = c, np.zeros((batch, 5))

    def reset(self, rows: np.ndarray, pose: np.ndarray) -> None:
        """Places robots ``rows`` at ``pose`` [n, 5] (x, y, theta, pan, tilt; rad)."""
        self.q[rows] = np.concatenate(
            [pose[:, :2], wrap(pose[:, 2:3]), np.clip(pose[:, 3:], self.c.head_lo, self.c.head_hi)],
            axis=1)

    def step(self, command: np.ndarray) -> None:
        """One control period of command [B, 4] (v m/s, w rad/s, pan, tilt targets rad)."""
        c, q = self.c, self.q
        half = 0.5 * command[:, 1] * c.dt
        chord = command[:, 0] * c.dt * np.sinc(half / np.pi)
        mid = q[:, 2] + half
        head = q[:, 3:] + np.clip(command[:, 2:] - q[:, 3:], -c.head_rate, c.head_rate)
        self.q = np.concatenate([
            (q[:, 0] + chord * np.cos(mid))[:, None], (q[:, 1] + chord * np.sin(mid))[:, None],
            wrap(q[:, 2] + 2.0 * half)[:, None], np.clip(head, c.head_lo, c.head_hi)], axis=1)

    def pose(self) -> np.ndarray:
        return self.q

    def cam_pos(self) -> np.ndarray:
        """[B, 3] optical centre (mount geometry; it does not move with pan/tilt), m."""
        q, c = self.q, self.c
        return np.stack([q[:, 0] + c.cam_forward * np.cos(q[:, 2]),
                         q[:, 1] + c.cam_forward * np.sin(q[:, 2]),
                         np.full(len(q), c.cam_height)], axis=1)


class MujocoC:
    """The MJX scene in MuJoCo C (float64), one ``MjData`` per robot, stepped in a Python loop."""

    def __init__(self, c: Constants, batch: int):
        from qran_jax.tasks.docking import mjx_dynamics as md

        self.md, self.model = md, md.load_mj_model(c.dt)
        self.cam_id = md.camera_id()
        self.datas = [md.mj_init(self.model, np.zeros(5)) for _ in range(batch)]

    def reset(self, rows: np.ndarray, pose: np.ndarray) -> None:
        for i, p in zip(rows, pose, strict=True):
            self.datas[i] = self.md.mj_init(self.model, p)

    def step(self, command: np.ndarray) -> None:
        for d, u in zip(self.datas, command, strict=True):
            self.md.mj_step(self.model, d, u)

    def pose(self) -> np.ndarray:
        q = np.stack([d.qpos for d in self.datas])
        q[:, 2] = wrap(q[:, 2])
        return q

    def cam_pos(self) -> np.ndarray:
        return np.stack([d.cam_xpos[self.cam_id] for d in self.datas])


StartDraws = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]


class NumpyDocking:
    """The docking task with ideal sensing and auto-reset over a batch, in NumPy.

    ``dynamics``: "kinematic" (``KinematicNp``) or "mjx" (``MujocoC``, the same scene as MJX).
    ``start_draws``: where the start poses' random numbers come from, given the rows to reset:
    (distance jitter m, position angle deg, heading offset deg), [n] each. By default one
    Generator seeded with ``seed`` draws them for all rows at once; a per-robot source lets a
    batch replay the starts of independent batch-1 runs.
    """

    def __init__(self, params, batch: int, seed: int, dynamics: str = "kinematic",
                 start_draws: StartDraws | None = None):
        self.c = constants(params)
        self.rng = np.random.default_rng(seed)
        self.start_draws = start_draws or self._draw_starts
        self.dyn = (KinematicNp if dynamics == "kinematic" else MujocoC)(self.c, batch)
        self.t = np.zeros(batch, np.int64)
        self.obs, self.target = np.zeros((batch, 3)), np.zeros((batch, 2))
        self.reset_rows(np.arange(batch))

    def reset_rows(self, rows: np.ndarray) -> None:
        """Fresh start poses for ``rows`` (drawn from the configured ranges), head on the can."""
        n = len(rows)
        jitter, phi_deg, offset_deg = self.start_draws(rows)
        d = self.c.start[0] + jitter
        phi = np.deg2rad(phi_deg)
        theta = -phi + np.deg2rad(offset_deg)
        x, y = -self.c.reach - d * np.cos(phi), d * np.sin(phi)
        cam = np.stack([x + self.c.cam_forward * np.cos(theta),
                        y + self.c.cam_forward * np.sin(theta), np.full(n, self.c.cam_height)], 1)
        head = np.clip(look_at_can(self.c, cam, theta), self.c.head_lo, self.c.head_hi)
        self.dyn.reset(rows, np.concatenate([np.stack([x, y, theta], 1), head], axis=1))
        obs, target, _ = self._sense(self.dyn.pose()[rows], self.dyn.cam_pos()[rows])
        self.obs[rows], self.target[rows], self.t[rows] = obs, target, 0

    def _draw_starts(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The default ``start_draws``: ``self.rng`` for all rows at once (uniform ranges)."""
        _, jit, phi_r, off_r = self.c.start
        n = len(rows)
        # Drawn in this order (jitter, angle, offset), each for all rows: the order of the draws
        # is what fixes the start poses of a seed.
        jitter = self.rng.uniform(-jit, jit, n)
        phi_deg = self.rng.uniform(*phi_r, n)
        return jitter, phi_deg, self.rng.uniform(*off_r, n)

    def _sense(self, q: np.ndarray, cam: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Ideal sensing from poses q [n, 5] and camera positions [n, 3].

        Returns obs [n, 3] (P_hat, alpha, beta deg), head target [n, 2] rad, visible [n].
        """
        c = self.c
        look = look_at_can(c, cam, q[:, 2])
        visible = (look[:, 0] >= c.head_lo[0]) & (look[:, 0] <= c.head_hi[0])
        target = np.clip(look, c.head_lo, c.head_hi)
        bearing = np.arctan2(-q[:, 1], -c.reach - q[:, 0])
        obs = np.stack([np.rad2deg(c.head_hi[1] - target[:, 1]),
                        np.rad2deg(wrap(bearing - q[:, 2])), np.rad2deg(bearing)], axis=1)
        return obs, target, visible

    def _outcome(self, obs: np.ndarray, visible: np.ndarray) -> tuple[np.ndarray, ...]:
        """Task rules after a step: (reward, terminated, truncated, goal), [B] each."""
        c, q = self.c, self.dyn.pose()
        cos, sin = np.cos(q[:, 2]), np.sin(q[:, 2])
        gx, gy = q[:, 0] + c.reach * cos, q[:, 1] + c.reach * sin
        lat_tol, lon_tol, head_tol = c.tol
        e_lon, e_lat = -gx * cos - gy * sin, gx * sin - gy * cos
        in_box = ((np.abs(e_lon) <= lon_tol) & (np.abs(e_lat) <= lat_tol)
                  & (np.abs(np.rad2deg(q[:, 2])) <= head_tol))
        collision = q[:, 0] + c.front_offset * cos > -c.can_to_edge
        out = (np.abs(obs[:, 1]) > c.limits[0]) | (np.abs(obs[:, 2]) > c.limits[1])
        goal = in_box & ~collision
        failure = ~goal & (collision | ~visible | out)
        terminated = goal | failure
        truncated = ~terminated & (self.t >= c.t_max)
        r_goal, r_fail, r_step = c.rewards
        reward = np.where(goal, r_goal, np.where(failure | truncated, r_fail, r_step))
        return reward, terminated, truncated, goal

    def step(self, v_rot_deg_s: np.ndarray) -> tuple[np.ndarray, ...]:
        """Drives with (K_P * P_hat, v_rot) [B] deg/s, senses, applies the rules, auto-resets.

        Returns:
          (obs after any reset, reward, terminated, truncated, final_obs before the reset).
        """
        v_trans = 1e-3 * self.c.k_p * self.obs[:, 0]
        self.dyn.step(np.concatenate(
            [np.stack([v_trans, np.deg2rad(v_rot_deg_s)], 1), self.target], axis=1))
        obs, target, visible = self._sense(self.dyn.pose(), self.dyn.cam_pos())
        self.t = self.t + 1
        self.obs, self.target = obs, target
        reward, terminated, truncated, _ = self._outcome(obs, visible)
        done = terminated | truncated
        if done.any():
            self.obs = obs.copy()  # reset_rows writes in place; ``obs`` stays the final one
            self.reset_rows(np.flatnonzero(done))
        return self.obs, reward, terminated, truncated, obs


def linear_policy(obs: np.ndarray) -> np.ndarray:
    """Eq. (15): v_rot = K_alpha alpha + K_beta beta, deg/s."""
    return K_ALPHA * obs[:, 1] + K_BETA * obs[:, 2]


# ----------------------------------------------------------------------------------------------
# Timing


def time_repeats(fn: Callable[[], object], repeats: int, max_seconds: float) -> list[float]:
    """Wall times of ``repeats`` calls of ``fn`` after one warm-up call (stops early, >= 2)."""
    fn()
    times: list[float] = []
    while len(times) < repeats and (len(times) < 2 or sum(times) < max_seconds):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return times


def jax_row(dynamics: str, sensing: str, batch: int, steps: int, repeats: int,
            max_seconds: float) -> dict:
    """The JAX env as a jitted scan of ``steps`` steps of ``vmap(auto_reset_step)``."""
    import jax

    from qran_jax.tasks import docking
    from qran_jax.tasks.docking import controllers

    params = docking.EnvParams(dynamics=dynamics, sensing=sensing)
    one = lambda k, s, o: docking.auto_reset_step(k, s, controllers.linear(o), params)  # noqa: E731

    def rollout(key, state, obs):
        def body(carry, k):
            obs, state, *_ = jax.vmap(one)(jax.random.split(k, batch), carry[0], carry[1])
            return (state, obs), None
        return jax.lax.scan(body, (state, obs), jax.random.split(key, steps))[0]

    obs, state = jax.jit(jax.vmap(lambda k: docking.reset(k, params)))(
        jax.random.split(jax.random.key(0), batch))
    key = jax.random.key(1)
    t0 = time.perf_counter()
    compiled = jax.jit(rollout).lower(key, state, obs).compile()
    compile_s = time.perf_counter() - t0
    times = time_repeats(lambda: jax.block_until_ready(compiled(key, state, obs)), repeats,
                         max_seconds)
    return _row("jax-scan", dynamics, sensing, batch, steps, times, compile_s)


def numpy_row(impl: str, dynamics: str, batch: int, steps: int, repeats: int,
              max_seconds: float) -> dict:
    """A Python loop of ``NumpyDocking.step`` (batch 1: sequential; B > 1: vectorized)."""
    from qran_jax.tasks import docking

    env = NumpyDocking(docking.EnvParams(), batch, seed=0, dynamics=dynamics)

    def loop():
        for _ in range(steps):
            env.step(linear_policy(env.obs))

    return _row(impl, dynamics, "ideal", batch, steps, time_repeats(loop, repeats, max_seconds))


def mj_step_row(steps: int, repeats: int, max_seconds: float) -> dict:
    """``mjx_dynamics.mj_step`` alone, fixed command: the physics without sensing or rules."""
    from qran_jax.tasks.docking import mjx_dynamics as md

    model = md.load_mj_model(0.1)
    data = md.mj_init(model, np.array([-2.3, 0.0, 0.0, 0.0, 0.5]))
    command = np.array([0.05, 0.05, 0.0, 0.5])

    def loop():
        for _ in range(steps):
            md.mj_step(model, data, command)

    return _row("mj_step only", "mjx", "none", 1, steps, time_repeats(loop, repeats, max_seconds))


def _row(impl: str, dynamics: str, sensing: str, batch: int, steps: int, times: list[float],
         compile_s: float | None = None) -> dict:
    runs_on = "host CPU (NumPy / MuJoCo C)" if compile_s is None else "jax.devices()[0]"
    return dict(impl=impl, dynamics=dynamics, sensing=sensing, batch=batch, steps=steps,
                runs_on=runs_on,
                repeats=len(times), times_s=times, best_s=min(times),
                median_s=statistics.median(times), steps_per_s_best=batch * steps / min(times),
                steps_per_s_median=batch * steps / statistics.median(times), compile_s=compile_s)


def crosscheck(dynamics: str = "kinematic", steps: int = 1000) -> tuple[float, int]:
    """Max |obs difference| (deg) of the JAX and NumPy envs over one episode from one start pose.

    Both run ``step`` with the NumPy side's linear-controller actions until either episode ends;
    float32 JAX against float64 NumPy (or MuJoCo C), so ~1e-3 deg agreement is expected.

    Returns:
      (max |obs diff| in deg, steps compared).
    """
    import jax.numpy as jnp

    from qran_jax.tasks import docking

    params = docking.EnvParams(dynamics=dynamics)
    env = NumpyDocking(params, 1, seed=3, dynamics=dynamics)
    q = env.dyn.pose()[0]
    obs_j, state = docking.reset_to(jnp.array([q[0], q[1], np.rad2deg(q[2])]), params)
    worst = float(np.abs(np.asarray(obs_j) - env.obs[0]).max())
    step = jax_jit_step(params)
    for n in range(1, steps + 1):  # noqa: B007 (n is returned)
        v = linear_policy(env.obs)
        _, _, term, trunc, final = env.step(v)
        obs_j, state, _, term_j, trunc_j = step(state, jnp.float32(v[0]))
        worst = max(worst, float(np.abs(np.asarray(obs_j) - final[0]).max()))
        if term[0] or trunc[0] or bool(term_j) or bool(trunc_j):
            break
    return worst, n


def jax_jit_step(params):
    """A jitted single-robot ``docking.step`` returning (obs, state, reward, terminated, truncated)."""
    import jax

    from qran_jax.tasks import docking

    return jax.jit(lambda s, v: docking.step(jax.random.key(0), s, v, params)[:5])


# ----------------------------------------------------------------------------------------------
# Reporting


def add_speedups(rows: list[dict]) -> None:
    """Speedup over the sequential batch-1 env loop of the same dynamics (best vs best)."""
    base = {r["dynamics"]: r["steps_per_s_best"] for r in rows
            if r["impl"] in ("numpy", "mujoco-c") and r["batch"] == 1}
    for r in rows:
        r["speedup_vs_sequential"] = r["steps_per_s_best"] / base[r["dynamics"]] \
            if r["dynamics"] in base else None


def table(rows: list[dict]) -> str:
    lines = ["| impl | dynamics | sensing | batch | steps/s (best) | steps/s (median) "
             "| speedup vs sequential | compile s |", "|" + "---|" * 8]
    for r in rows:
        sp = "-" if r["speedup_vs_sequential"] is None else f"{r['speedup_vs_sequential']:,.1f}x"
        comp = "-" if r["compile_s"] is None else f"{r['compile_s']:.1f}"
        lines.append(
            f"| {r['impl']} | {r['dynamics']} | {r['sensing']} | {r['batch']} "
            f"| {r['steps_per_s_best']:,.0f} | {r['steps_per_s_median']:,.0f} | {sp} | {comp} |")
    return "\n".join(lines)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="small sizes (< 2 min on a 2-core CPU)")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help="JSON output path")
    p.add_argument("--batches", default=None, help="comma list (default 1,256,4096; quick 1,64)")
    p.add_argument("--mjx-batches", default=None,
                   help="comma list for MJX (default: --batches; quick 1,16)")
    p.add_argument("--steps", type=int, default=None,
                   help="kinematic scan length (1000; quick 200)")
    p.add_argument("--mjx-steps", type=int, default=None, help="MJX scan length (100; quick 20)")
    p.add_argument("--loop-steps", type=int, default=None,
                   help="steps per timed Python-loop call (1000; quick 200)")
    p.add_argument("--repeats", type=int, default=None, help="timed repeats (5; quick 3)")
    p.add_argument("--max-seconds", type=float, default=30.0,
                   help="stop repeating a configuration after this much timed run (>= 2 repeats)")
    p.add_argument("--no-camera", action="store_true", help="skip kinematic + camera sensing")
    p.add_argument("--no-mjx", action="store_true", help="skip MJX / MuJoCo C rows")
    return p.parse_args(argv)


def run_all(a: argparse.Namespace) -> list[dict]:
    """Every row of the table, printed as it is measured."""
    batches = [int(b) for b in (a.batches or ("1,64" if a.quick else "1,256,4096")).split(",")]
    mjx_batches = [int(b) for b in (a.mjx_batches or ("1,16" if a.quick else ",".join(
        map(str, batches)))).split(",")]
    steps = a.steps or (200 if a.quick else 1000)
    mjx_steps = a.mjx_steps or (20 if a.quick else 100)
    loop_steps = a.loop_steps or (200 if a.quick else 1000)
    reps = a.repeats or (3 if a.quick else 5)
    jobs: list[Callable[[], dict]] = [lambda: numpy_row("numpy", "kinematic", 1, loop_steps, reps,
                                                        a.max_seconds)]
    jobs += [lambda b=b: numpy_row("numpy-vec", "kinematic", b, loop_steps, reps, a.max_seconds)
             for b in batches if b > 1]
    for sensing in ("ideal",) + (() if a.no_camera else ("camera",)):
        jobs += [lambda b=b, s=sensing: jax_row("kinematic", s, b, steps, reps, a.max_seconds)
                 for b in batches]
    if not a.no_mjx:
        mj_steps = max(loop_steps // 4, 50)
        jobs += [lambda: numpy_row("mujoco-c", "mjx", 1, mj_steps, reps, a.max_seconds),
                 lambda: mj_step_row(mj_steps, reps, a.max_seconds)]
        jobs += [lambda b=b: jax_row("mjx", "ideal", b, mjx_steps, reps, a.max_seconds)
                 for b in mjx_batches]
    rows = []
    for job in jobs:
        rows.append(job())
        r = rows[-1]
        print(f"  {r['impl']:13s} {r['dynamics']:9s} {r['sensing']:6s} batch {r['batch']:6d}: "
              f"{r['steps_per_s_best']:14,.0f} steps/s (best)", flush=True)
    return rows


def main(argv: list[str] | None = None) -> None:
    a = parse_args(argv)
    info = device_info()
    print(f"device: {info['device_kind']} ({info['platform']}, {info['cpu_model']}), jax "
          f"{info['jax_version']}, {info['cpu_count']} CPUs (load average "
          f"{info['loadavg_1_5_15_at_start'][0]:.2f})", flush=True)
    check = {d: crosscheck(d) for d in ("kinematic",) + (() if a.no_mjx or a.quick else ("mjx",))}
    for d, (diff, n) in check.items():
        print(f"cross-check JAX vs NumPy/MuJoCo C env, {d}: max |obs diff| = {diff:.1e} deg over "
              f"{n} steps", flush=True)
    rows = run_all(a)
    add_speedups(rows)
    print("\n" + table(rows))
    print(f"\nload average at end: {os.getloadavg()[0]:.2f} (other processes share the CPUs)")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    payload = dict(benchmark="bench_envs", created=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                   device=info, quick=a.quick, argv=sys.argv[1:], policy="linear eq. (15)",
                   crosscheck_max_obs_diff_deg_and_steps=check,
                   loadavg_1_5_15_at_end=list(os.getloadavg()), results=rows)
    a.out.write_text(json.dumps(payload, indent=2) + "\n")
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
