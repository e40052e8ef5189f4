"""Headroom above the behaviour policy: one step of policy iteration computed by simulation.

The base policy pi is the behaviour policy's non-random action (eq. 3 with epsilon = 0): the
linear controller of eq. (15) mapped to the nearest action of the set (``linear_discrete``).
The improved policy pi' decides every H steps (the decision period): from the current state, for
every action a, it simulates R rollouts of "hold a for H steps, then follow pi" to the episode's
end (``value_probe.branch_return``), every action's r-th rollout with the same keys (common
random numbers: the gap measures the action, not the image noise), and holds the action of the
highest mean return for the next H steps. It is the upper reference a Q-learner of this state
and action set reaches after one improvement step on pi's values; with H = 1 it is the classic
rollout policy.

pi' and pi run from the same start poses with the same noise keys for their own steps, so their
success and steps are compared pairwise. The start poses are the engine's shared evaluation
poses of the root key (``agent.POSES``): with ``key = jax.random.key(experiment.root_seed)`` pose
i is a run's evaluation pose i, so the first ``eval_poses`` are those every learner of that
config was evaluated from (their image noise differs: each seed has its own). Everything is
one ``jit``, vmapped over poses, and over actions and rollouts inside each decision.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from qran_jax.base.stats import rate_diff, rate_stats, steps_diff, steps_stats
from qran_jax.run import cpu_tuning, sharding
from qran_jax.run.agent import POSES
from qran_jax.study import value_probe
from qran_jax.tasks import docking
from qran_jax.tasks.docking import EnvParams, EnvState
from qran_jax.tasks.docking.controllers import ControllerParams

# fold_in tags of the rollouts' keys (apart from value_probe's RESET and PRIOR streams)
ROLLOUT = 7


class Episode(NamedTuple):
    """One episode's outcome under pi or pi' (per pose)."""

    goal: jax.Array  # bool
    steps: jax.Array  # int32, steps to the episode's end
    ret: jax.Array  # float32, the discounted return sum_t gamma^t r_t of the episode
    decisions: jax.Array  # int32, decisions taken (pi': every H steps; pi: every step)
    departures: jax.Array  # int32, decisions where pi' chose another action than pi
    gaps: jax.Array  # [D] float32, max - min mean rollout return at each decision (NaN past)


class _Carry(NamedTuple):
    t: jax.Array
    state: EnvState
    done: jax.Array
    goal: jax.Array
    ret: jax.Array
    d: jax.Array
    departures: jax.Array
    gaps: jax.Array


def _hold(noise_key: jax.Array, c: _Carry, a: jax.Array, h: jax.Array | int, env_params: EnvParams,
          actions: tuple[float, ...], gamma: jax.Array) -> _Carry:
    """Steps the episode with action ``a`` for up to ``h`` steps (fewer if it ends)."""
    def body(i, c):
        s, r, done, goal = value_probe.step_index(jax.random.fold_in(noise_key, c.t), c.state,
                                                  a, env_params, actions)
        live = ~c.done
        keep = lambda new, old: jnp.where(live, new, old)  # noqa: E731
        return c._replace(t=c.t + live.astype(jnp.int32), state=jax.tree.map(keep, s, c.state),
                          done=c.done | done, goal=c.goal | (live & goal),
                          ret=c.ret + jnp.where(live, gamma ** c.t * r, 0.0))

    return jax.lax.fori_loop(0, h, body, c)


def improved_episode(pose_key: jax.Array, noise_key: jax.Array, rollout_key: jax.Array,
                     env_params: EnvParams, controller_params: ControllerParams,
                     actions: tuple[float, ...], gamma: jax.Array, period: jax.Array | int,
                     rollouts: int) -> Episode:
    """One episode of pi' from the pose of ``pose_key`` (module docstring). ``period`` may be
    traced: the gaps have room for a decision at every step."""
    _, state = docking.reset(pose_key, env_params)
    n_dec = env_params.t_max + 1
    idx = jnp.arange(len(actions))

    def decide(c: _Carry) -> _Carry:
        keys = jax.vmap(lambda r: jax.random.fold_in(jax.random.fold_in(rollout_key, c.t), r))(
            jnp.arange(rollouts))
        q = jax.vmap(lambda a: jnp.mean(jax.vmap(lambda k: value_probe.branch_return(
            k, c.state, a, env_params, controller_params, actions, gamma, period))(keys)))(idx)
        best = jnp.argmax(q).astype(jnp.int32)
        base = value_probe.prior_action(c.state.obs, controller_params, actions)
        c = c._replace(d=c.d + 1, departures=c.departures + (best != base).astype(jnp.int32),
                       gaps=c.gaps.at[c.d].set(jnp.max(q) - jnp.min(q), mode="drop"))
        return _hold(noise_key, c, best, period, env_params, actions, gamma)

    zero, no = jnp.int32(0), jnp.bool_(False)
    init = _Carry(zero, state, no, no, jnp.float32(0.0), zero, zero,
                  jnp.full((n_dec,), jnp.nan, jnp.float32))
    c = jax.lax.while_loop(lambda c: ~c.done, decide, init)
    return Episode(c.goal, c.t, c.ret, c.d, c.departures, c.gaps)


def base_episode(pose_key: jax.Array, noise_key: jax.Array, env_params: EnvParams,
                 controller_params: ControllerParams, actions: tuple[float, ...],
                 gamma: jax.Array) -> Episode:
    """One episode of pi from the pose of ``pose_key``, with pi''s noise keys step for step."""
    _, state = docking.reset(pose_key, env_params)

    def body(c: _Carry) -> _Carry:
        a = value_probe.prior_action(c.state.obs, controller_params, actions)
        return _hold(noise_key, c._replace(d=c.d + 1), a, 1, env_params, actions, gamma)

    zero, no = jnp.int32(0), jnp.bool_(False)
    c = jax.lax.while_loop(lambda c: ~c.done, body, _Carry(
        zero, state, no, no, jnp.float32(0.0), zero, zero, jnp.zeros((1,), jnp.float32)))
    return Episode(c.goal, c.t, c.ret, c.d, c.departures, jnp.zeros((0,), jnp.float32))


@cpu_tuning.jit(static_argnames=("actions", "rollouts"))
def _headroom(env_params: EnvParams, controller_params: ControllerParams,
              actions: tuple[float, ...], gamma: jax.Array, key: jax.Array, poses: jax.Array,
              period: jax.Array, rollouts: int) -> tuple[Episode, Episode]:
    """The compiled comparison (see ``headroom``) from the pose indices ``poses`` [P], each
    device its own share of them (``sharding.per_device``)."""
    def pose(i: jax.Array) -> tuple[Episode, Episode]:
        pose_key = jax.random.fold_in(jax.random.fold_in(key, POSES), i)
        _, noise_key = value_probe.trajectory_keys(key, i)
        rollout_key = jax.random.fold_in(jax.random.fold_in(key, ROLLOUT), i)
        return (improved_episode(pose_key, noise_key, rollout_key, env_params,
                                 controller_params, actions, gamma, period, rollouts),
                base_episode(pose_key, noise_key, env_params, controller_params, actions, gamma))

    return sharding.per_device(jax.vmap(pose))(poses)


def headroom(env_params: EnvParams, controller_params: ControllerParams,
             actions: tuple[float, ...], gamma: float, key: jax.Array, n_poses: int,
             period: int = 1, rollouts: int = 1) -> tuple[Episode, Episode]:
    """pi' and pi from ``n_poses`` start poses (leading axis [P]): (improved, base).

    Args:
      env_params, controller_params: the task and eq. (15)'s gains.
      actions: the discrete action set, deg/s.
      gamma: the discount of the rollouts' returns (``qlearning.gamma``).
      key: the root key: the poses are the engine's shared ones of it, the noise
        ``value_probe``'s, the rollouts their own stream.
      n_poses: P start poses.
      period: H, steps between decisions (each decision's action is held H steps).
      rollouts: R rollouts per action and decision (their mean return decides).

    Raises:
      ValueError: a count below 1.
    """
    for name, v in (("n_poses", n_poses), ("period", period), ("rollouts", rollouts)):
        if v < 1:
            raise ValueError(f"{name} = {v}: must be at least 1")
    poses = sharding.spread(np.arange(n_poses, dtype=np.int32))
    out = _headroom(env_params, controller_params, tuple(float(a) for a in actions),
                    jnp.float32(gamma), key, poses, jnp.int32(period), rollouts)
    return sharding.first_rows(out, n_poses)


def summarize(improved: Episode, base: Episode) -> dict[str, Any]:
    """Success and steps of pi' and pi with paired differences, pi''s departures and gaps.

    The poses are the one axis of the two-way bootstrap ([1, P]: one "seed", P poses), so the
    intervals are over start poses; steps count successful episodes, as everywhere.
    """
    si, sb = (np.asarray(e.goal, bool)[None] for e in (improved, base))
    ti, tb = (np.asarray(e.steps, float)[None] for e in (improved, base))
    gaps = np.asarray(improved.gaps, float)
    gaps = gaps[np.isfinite(gaps)]
    return {
        "poses": int(si.size),
        "improved": {"rate": rate_stats(si), "steps": steps_stats(si, ti)},
        "base": {"rate": rate_stats(sb), "steps": steps_stats(sb, tb)},
        "rate_diff": rate_diff(si, sb), "steps_diff": steps_diff(si, ti, sb, tb),
        "decisions": int(np.sum(improved.decisions)),
        "share_departing": float(np.sum(improved.departures) / max(np.sum(improved.decisions), 1)),
        "gap_median": float(np.median(gaps)) if gaps.size else None,
        "gap_q90": float(np.quantile(gaps, 0.9)) if gaps.size else None,
        "share_gap_above_step_cost": float(np.mean(gaps > value_probe.STEP_COST_GAP))
        if gaps.size else None,
    }


def console_table(summary: dict[str, Any], period: int, rollouts: int) -> str:
    """The comparison as a few lines (success, steps, the paired differences, departures)."""
    def rate(r):
        return f"{r['rate']:.3f} [{r['ci'][0]:.3f}, {r['ci'][1]:.3f}] ({r['k']}/{r['n']})"

    def steps(s):
        return (f"{s['mean']:.1f} [{s['ci'][0]:.1f}, {s['ci'][1]:.1f}]" if s["n"] else "-")

    def diff(d, f):
        return f"{d['diff']:{f}} [{d['ci'][0]:{f}}, {d['ci'][1]:{f}}]"

    imp, base = summary["improved"], summary["base"]
    rows = [
        (f"rollout-improved (H = {period}, R = {rollouts}): success", rate(imp["rate"])),
        ("  steps to the goal", steps(imp["steps"])),
        ("behaviour policy (linear discretized): success", rate(base["rate"])),
        ("  steps to the goal", steps(base["steps"])),
        ("improved - behaviour: success (paired)", diff(summary["rate_diff"], "+.3f")),
        ("improved - behaviour: steps (paired)", diff(summary["steps_diff"], "+.1f")),
        ("decisions departing from the behaviour policy",
         f"{summary['share_departing']:.3f} of {summary['decisions']}"),
        ("median |gap| at decisions", "-" if summary["gap_median"] is None
         else f"{summary['gap_median']:.3g} (90%: {summary['gap_q90']:.3g})"),
    ]
    width = max(len(n) for n, _ in rows)
    return "\n".join(f"{n:<{width}}  {v}" for n, v in rows)
