"""The value-signal probe: the true action gap Q^pi(s, a) - Q^pi(s, a') under the prior policy.

pi is the behaviour policy's non-random action (eq. 3 with epsilon = 0): the linear controller of
eq. (15) discretized onto the action set. A Q-learner bootstrapped by pi can only learn to prefer
one action over another where their values differ, so the gap measured here, beside the RAN's
error threshold and the step cost, says whether there is anything to learn. The probe:

1. draws N start poses and rolls each out under pi (``docking.step``, no auto-reset);
2. records the full ``EnvState`` at S times spread evenly over each episode (before its end);
3. from every recorded state and for every action a: takes a for one step, then follows pi until
   the episode terminates or truncates (the env's own t counter keeps going), and sums
   ``gamma^k r_k`` (the discounted return of eq. 5's target, with pi instead of the greedy
   policy). Every action's branch from one state uses the same key sequence for its env steps
   (common random numbers), so that the gap measures the action, not the image noise.

Everything is pure JAX under one ``jit``; trajectories, states and actions are vmapped, and
every loop is a ``while_loop`` that stops when its episode ends. ``docs/probes.md`` describes the
outputs and how to read them.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from qran_jax.run import cpu_tuning
from qran_jax.run.atomic import atomic_dir
from qran_jax.tasks import docking
from qran_jax.tasks.docking import EnvParams, EnvState, controllers
from qran_jax.tasks.docking.controllers import ControllerParams

# fold_in tags that separate the probe's random streams: start poses, the prior's own episodes
# (image noise), and the branches from the recorded states (shared by all actions: CRN).
RESET, PRIOR, BRANCH = 0, 1, 2
STEP_COST_GAP = 1e-3  # |gap| above this is larger than one step's cost (0.001)


class GapProbe(NamedTuple):
    """Q^pi at states sampled along the prior's own episodes. N trajectories, S states each.

    Attributes:
      q: [N, S, A] Q^pi(s, a) for every action a, discounted return (NaN where not valid).
      obs: [N, S, 3] (P_hat, alpha_hat, beta_hat) at the state, deg (NaN where not valid).
      valid: [N, S] bool, the state lies before the episode's end (False when the episode was
        shorter than S steps).
      t: [N, S] int32 step of the episode at which the state was recorded, steps.
      prior_action: [N, S] int32 index of pi's action at the state.
      length: [N] int32 steps of the prior's episode.
      goal: [N] bool, the prior's episode ended at the goal.
      actions: [A] the action set, deg/s.
    """

    q: jax.Array
    obs: jax.Array
    valid: jax.Array
    t: jax.Array
    prior_action: jax.Array
    length: jax.Array
    goal: jax.Array
    actions: jax.Array


def prior_action(obs: jax.Array, controller_params: ControllerParams,
                 actions: tuple[float, ...]) -> jax.Array:
    """pi(s): eq. (15)'s v_rot on ``obs`` [3] (deg) mapped to the nearest action's index."""
    return controllers.to_discrete(controllers.linear(obs, controller_params), actions)


def step_index(key: jax.Array, state: EnvState, action: jax.Array, env_params: EnvParams,
          actions: tuple[float, ...]) -> tuple[EnvState, jax.Array, jax.Array, jax.Array]:
    """One env step with action index ``action``: (state, reward, done, goal)."""
    v = jnp.asarray(actions, jnp.float32)[action]
    _, state, reward, terminated, truncated, info = docking.step(key, state, v, env_params)
    return state, reward, terminated | truncated, info["goal"]


def record_times(length: jax.Array, n_states: int) -> tuple[jax.Array, jax.Array]:
    """Steps ``floor(j * length / S)``, j = 0..S-1, and their validity mask ([S] each).

    An episode shorter than S steps gives each of its steps once (j < length) and masks the rest,
    rather than recording a step twice.
    """
    j = jnp.arange(n_states, dtype=jnp.int32)
    times = jnp.where(length >= n_states, (j * length) // n_states, j)
    return times, j < length


def _select(pred: jax.Array, a: Any, b: Any) -> Any:
    """Leaf by leaf ``where(pred, a, b)``; ``pred`` [S] broadcasts over the leaves' trailing axes."""
    def pick(x: jax.Array, y: jax.Array) -> jax.Array:
        return jnp.where(pred.reshape(pred.shape + (1,) * (jnp.ndim(y) - pred.ndim)), x, y)

    return jax.tree.map(pick, a, b)


class _PriorCarry(NamedTuple):
    """The loop state of ``prior_states``."""

    replay: jax.Array  # False: first pass (measuring the length); True: replay (recording)
    k: jax.Array  # step of the current pass, steps
    state: EnvState
    done: jax.Array  # the replay has ended
    length: jax.Array  # the episode's length, steps (known once the first pass ends)
    goal: jax.Array
    rec: EnvState  # [S, ...] recorded states
    alive: jax.Array  # [S] recorded before the replay ended


def prior_states(noise_key: jax.Array, state: EnvState, n_states: int, env_params: EnvParams,
                 controller_params: ControllerParams, actions: tuple[float, ...]
                 ) -> tuple[EnvState, jax.Array, jax.Array, jax.Array, jax.Array]:
    """Rolls pi out from ``state`` and records the states at ``record_times`` of its episode.

    The times depend on the episode's length, so the episode is run twice with the same keys
    (step k uses ``fold_in(noise_key, k)``): a first pass measures its length (<= t_max), the
    replay records. Both passes are one loop, so the env step is compiled once.

    Returns:
      (rec [S, ...] stacked ``EnvState``, times [S] steps, valid [S], length steps, goal).
    """
    def body(c: _PriorCarry) -> _PriorCarry:
        times, _ = record_times(c.length, n_states)
        hit = c.replay & (times == c.k)  # record the state before stepping from it
        rec = _select(hit, jax.tree.map(lambda x: x[None], c.state), c.rec)
        alive = jnp.where(hit, ~c.done, c.alive)
        a = prior_action(c.state.obs, controller_params, actions)
        s, _, d, goal = step_index(jax.random.fold_in(noise_key, c.k), c.state, a, env_params,
                                   actions)
        restart = ~c.replay & d  # the first pass ended after k + 1 steps: replay from the start
        return _PriorCarry(
            replay=c.replay | d, k=jnp.where(restart, 0, c.k + 1),
            state=_select(restart, state, s), done=c.replay & (c.done | d),
            length=jnp.where(restart, c.k + 1, c.length), goal=jnp.where(restart, goal, c.goal),
            rec=rec, alive=alive)

    def cond(c: _PriorCarry) -> jax.Array:
        times, valid = record_times(c.length, n_states)
        return ~c.replay | (c.k <= jnp.max(jnp.where(valid, times, 0)))

    rec = jax.tree.map(lambda x: jnp.broadcast_to(x, (n_states,) + x.shape), state)
    init = _PriorCarry(jnp.bool_(False), jnp.int32(0), state, jnp.bool_(False),
                       jnp.int32(env_params.t_max), jnp.bool_(False), rec,
                       jnp.zeros(n_states, bool))
    c = jax.lax.while_loop(cond, body, init)
    times, valid = record_times(c.length, n_states)
    return c.rec, times, valid & c.alive, c.length, c.goal


def branch_return(noise_key: jax.Array, state: EnvState, first: jax.Array, env_params: EnvParams,
                  controller_params: ControllerParams, actions: tuple[float, ...],
                  gamma: jax.Array, hold: jax.Array | int = 1) -> jax.Array:
    """Q^pi(s, a): take action index ``first`` (for ``hold`` steps), then follow pi to the
    episode's end.

    Returns ``sum_k gamma^k r_k`` over the env's own rewards (goal +1, failure or time-out -0.2,
    else -0.001), truncation at ``t_max`` counting from ``state.t``. Step k uses
    ``fold_in(noise_key, k)`` whatever ``first`` is: that is the CRN.
    """
    def body(carry):
        k, s, _, ret, disc = carry
        a = jnp.where(k < hold, first, prior_action(s.obs, controller_params, actions))
        s, r, done, _ = step_index(jax.random.fold_in(noise_key, k), s, a, env_params, actions)
        return k + 1, s, done, ret + disc * r, disc * gamma

    zero = jnp.zeros((), jnp.float32)
    init = (jnp.int32(0), state, jnp.bool_(False), zero, zero + 1.0)
    return jax.lax.while_loop(lambda c: ~c[2], body, init)[3]


def trajectory_keys(key: jax.Array, i: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Trajectory ``i``'s keys: (its start pose's for ``docking.reset``, its image noise's).

    Step k of the prior's episode uses ``fold_in(noise_key, k)``.
    """
    return (jax.random.fold_in(jax.random.fold_in(key, RESET), i),
            jax.random.fold_in(jax.random.fold_in(key, PRIOR), i))


def branch_key(key: jax.Array, i: jax.Array, j: jax.Array) -> jax.Array:
    """The key of every action's branch from state ``j`` of trajectory ``i`` (the CRN)."""
    return jax.random.fold_in(jax.random.fold_in(jax.random.fold_in(key, BRANCH), i), j)


@cpu_tuning.jit(static_argnames=("actions", "n_trajectories", "states_per_trajectory"))
def _action_gaps(env_params: EnvParams, controller_params: ControllerParams,
                 actions: tuple[float, ...], gamma: jax.Array, key: jax.Array,
                 n_trajectories: int, states_per_trajectory: int) -> GapProbe:
    """The compiled probe (see ``action_gaps``)."""
    def trajectory(i: jax.Array):
        reset_key, noise_key = trajectory_keys(key, i)
        _, state = docking.reset(reset_key, env_params)
        return prior_states(noise_key, state, states_per_trajectory, env_params,
                            controller_params, actions)

    def state_values(i: jax.Array, j: jax.Array, s: EnvState) -> jax.Array:
        k = branch_key(key, i, j)  # one key for every action's branch: CRN
        return jax.vmap(lambda a: branch_return(k, s, a, env_params, controller_params, actions,
                                                gamma))(jnp.arange(len(actions)))

    idx, jdx = jnp.arange(n_trajectories), jnp.arange(states_per_trajectory)
    rec, times, valid, length, goal = jax.vmap(trajectory)(idx)
    q = jax.vmap(lambda i, r: jax.vmap(lambda j, s: state_values(i, j, s))(jdx, r))(idx, rec)
    obs = rec.obs
    pi = prior_action(obs, controller_params, actions)
    nan = jnp.float32(jnp.nan)
    return GapProbe(jnp.where(valid[..., None], q, nan), jnp.where(valid[..., None], obs, nan),
                    valid, times, pi, length, goal, jnp.asarray(actions, jnp.float32))


def action_gaps(env_params: EnvParams, controller_params: ControllerParams,
                actions: tuple[float, ...], gamma: float, key: jax.Array, n_trajectories: int,
                states_per_trajectory: int) -> GapProbe:
    """Q^pi(s, a) for every action a at states sampled along pi's own episodes.

    Args:
      env_params: the task (``config.env``); its ``t_max`` bounds every episode, steps.
      controller_params: the gains of eq. (15) (``config.controller``).
      actions: the discrete action set, deg/s (``config.qlearning.actions``). Passed as given:
        duplicates are allowed here (a CRN check), unlike in ``QConfig``.
      gamma: discount factor of eq. (5) (``config.qlearning.gamma``).
      key: PRNG key of every random stream of the probe.
      n_trajectories: N start poses, each rolled out under pi.
      states_per_trajectory: S states recorded per episode, at steps floor(j * length / S).

    Returns:
      A ``GapProbe`` of device arrays, leading axes [N, S].
    """
    if n_trajectories < 1 or states_per_trajectory < 1:
        raise ValueError(f"n_trajectories = {n_trajectories}, states_per_trajectory = "
                         f"{states_per_trajectory}: both must be at least 1")
    actions = tuple(float(a) for a in actions)
    return _action_gaps(env_params, controller_params, actions, jnp.float32(gamma), key,
                        n_trajectories, states_per_trajectory)


def abs_gap(probe: GapProbe) -> np.ndarray:
    """[N, S] |gap| = max_a Q - min_a Q (NaN where not valid)."""
    q = np.asarray(probe.q)
    return q.max(-1) - q.min(-1)


def signed_gap(probe: GapProbe) -> np.ndarray:
    """[N, S] Q(a0) - Q(a1) for a two-action set (NaN where not valid)."""
    q = np.asarray(probe.q)
    if q.shape[-1] != 2:
        raise ValueError(f"a signed gap needs exactly two actions, not {q.shape[-1]}")
    return q[..., 0] - q[..., 1]


def _stat(x: np.ndarray, fn: Callable[..., Any], *args: Any) -> float | None:
    """``fn(x, *args)`` as a float, or None for an empty sample (JSON has no NaN)."""
    return float(fn(x, *args)) if x.size else None


def binned_medians(x: np.ndarray, gap: np.ndarray, n_bins: int = 3) -> list[dict[str, Any]]:
    """Median |gap| in bins of ``x`` cut at its quantiles (thirds by default).

    Returns one dict per bin: ``range`` [low, high] of x (the last bin includes its high end),
    ``n`` states and ``median_abs_gap`` (None when empty).
    """
    if not x.size:
        return []
    edges = np.quantile(x, np.linspace(0.0, 1.0, n_bins + 1))
    which = np.clip(np.searchsorted(edges[1:-1], x, side="right"), 0, n_bins - 1)
    return [{"range": [float(edges[b]), float(edges[b + 1])], "n": int(np.sum(which == b)),
             "median_abs_gap": _stat(gap[which == b], np.median)} for b in range(n_bins)]


def summarize(probe: GapProbe, err_threshold: float) -> dict[str, Any]:
    """The probe's statistics over its valid states (JSON-ready; None where undefined).

    Args:
      probe: from ``action_gaps``.
      err_threshold: the RAN's insertion threshold (``config.ran.err_threshold``), in units of Q.

    Returns:
      Counts, median / 90% quantile / max of |gap|, the shares of |gap| above the step cost
      (1e-3) and above ``err_threshold``, the share of states where pi's own action is the best,
      the prior's goal rate and mean length, and the median |gap| in thirds of P_hat and of
      |alpha_hat|.
    """
    valid = np.asarray(probe.valid)
    gap = abs_gap(probe)[valid]
    obs = np.asarray(probe.obs)[valid]
    q = np.asarray(probe.q)[valid]
    pi = np.asarray(probe.prior_action)[valid]
    pi_best = q[np.arange(len(q)), pi] >= q.max(-1)  # ties (a zero gap) count as best
    return {
        "states": int(valid.size), "valid_states": int(valid.sum()),
        "trajectories": int(valid.shape[0]), "actions": [float(a) for a in probe.actions],
        "median_abs_gap": _stat(gap, np.median), "q90_abs_gap": _stat(gap, np.quantile, 0.9),
        "max_abs_gap": _stat(gap, np.max),
        "share_abs_gap_above_step_cost": _stat(gap > STEP_COST_GAP, np.mean),
        "err_threshold": float(err_threshold),
        "share_abs_gap_above_err_threshold": _stat(gap > err_threshold, np.mean),
        "share_prior_action_best": _stat(pi_best, np.mean),
        "prior_goal_rate": float(np.mean(probe.goal)),
        "prior_length_mean": float(np.mean(probe.length)),
        "median_abs_gap_by_p_hat": binned_medians(obs[:, 0], gap),
        "median_abs_gap_by_abs_alpha_hat": binned_medians(np.abs(obs[:, 1]), gap),
    }


def probe_arrays(probe: GapProbe) -> dict[str, np.ndarray]:
    """The arrays of probe.npz: every ``GapProbe`` field, ``abs_gap`` and, for 2 actions, ``gap``."""
    arrays = {k: np.asarray(v) for k, v in probe._asdict().items()}
    arrays["abs_gap"] = abs_gap(probe)
    if arrays["q"].shape[-1] == 2:
        arrays["gap"] = signed_gap(probe)
    return arrays


def write_probe(out_dir: str | Path, document: dict[str, Any], probe: GapProbe,
                force: bool) -> None:
    """Writes probe.json (``document``) and probe.npz into ``out_dir`` atomically.

    As ``results.write_run`` does: the files go to a temporary sibling directory that is renamed
    into place, so an interrupted probe never leaves a directory that looks finished.

    Raises:
      FileExistsError: ``out_dir`` exists and ``force`` is false.
    """
    with atomic_dir(out_dir, force) as tmp:
        (tmp / "probe.json").write_text(json.dumps(document, indent=2, allow_nan=False))
        np.savez_compressed(tmp / "probe.npz", **probe_arrays(probe))


def _fmt(x: float | None) -> str:
    return "-" if x is None else f"{x:.3g}"


def console_table(summary: dict[str, Any]) -> str:
    """A short table, one line per statistic."""
    rows = [
        ("valid states", f"{summary['valid_states']} of {summary['states']}"),
        ("prior goal rate", _fmt(summary["prior_goal_rate"])),
        ("prior length mean", f"{_fmt(summary['prior_length_mean'])} steps"),
        ("median |gap|", _fmt(summary["median_abs_gap"])),
        ("90% quantile |gap|", _fmt(summary["q90_abs_gap"])),
        ("max |gap|", _fmt(summary["max_abs_gap"])),
        (f"share |gap| > {STEP_COST_GAP:g}", _fmt(summary["share_abs_gap_above_step_cost"])),
        (f"share |gap| > {summary['err_threshold']:g}",
         _fmt(summary["share_abs_gap_above_err_threshold"])),
        ("share pi's action best", _fmt(summary["share_prior_action_best"])),
    ]
    for name, key in (("P_hat", "median_abs_gap_by_p_hat"),
                      ("|alpha_hat|", "median_abs_gap_by_abs_alpha_hat")):
        for b in summary[key]:
            lo, hi = b["range"]
            rows.append((f"median |gap|, {name} {lo:.1f}..{hi:.1f}",
                         f"{_fmt(b['median_abs_gap'])} (n={b['n']})"))
    width = max(len(name) for name, _ in rows)
    return "\n".join(f"{name:<{width}}  {value}" for name, value in rows)
