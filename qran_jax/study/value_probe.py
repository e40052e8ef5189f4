"""The value-signal probe: the true action gap Q^pi(s, a) - Q^pi(s, a') under the prior policy.

pi is the behaviour policy's non-random action (eq. 3 with epsilon = 0): the linear controller of
eq. (15) discretized onto the action set, bang-bang on the sign of the switching variable
``v = K_alpha alpha_hat + K_beta beta_hat`` (deg/s) with A = {-8, 8}. A Q-learner bootstrapped by
pi can only learn to prefer one action over another where their values differ, so the gap
measured here, beside the RAN's error threshold and the step cost, says whether there is anything
to learn. The probe follows mu, eq. (3)'s behaviour over pi with exploration rate epsilon
(epsilon = 0: mu = pi):

1. draws N start poses and rolls each out under mu (``docking.step``, no auto-reset), counting
   the visited states by |v| bin (``V_EDGES``);
2. records the full ``EnvState`` at S times spread evenly over each episode (before its end);
3. from every recorded state and for every action a: holds a for H steps (the decision period),
   then follows mu until the episode terminates or truncates (the env's own t counter keeps
   going), and sums ``gamma^k r_k`` (the discounted return of eq. 5's target, with mu instead of
   the greedy policy); R rollouts per action, each with its own keys. Every action's r-th rollout
   from one state uses the same key sequence for its env steps and exploration draws (common
   random numbers), so that the gap measures the action, not the noise.

The gap's sign is read relative to pi's own action: pi's action strictly better than every
other, a tie (equal returns, exactly: no tolerance), or another action strictly better.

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

from qran_jax.base.stats import t_interval
from qran_jax.learn.qlearning import behaviour_action
from qran_jax.run import cpu_tuning, sharding
from qran_jax.run.atomic import atomic_dir
from qran_jax.tasks import docking
from qran_jax.tasks.docking import EnvParams, EnvState, controllers
from qran_jax.tasks.docking.controllers import ControllerParams

# fold_in tags that separate the probe's random streams: start poses, the prior's own episodes
# (image noise), and the branches from the recorded states (shared by all actions: CRN).
RESET, PRIOR, BRANCH = 0, 1, 2
EXPLORE = 3  # folded into a step's key for eq. (3)'s exploration draws
STEP_COST_GAP = 1e-3  # |gap| above this is larger than one step's cost (0.001)
# Bins of |v| (deg/s), v = K_alpha alpha_hat + K_beta beta_hat: pi's switching line is v = 0.
V_EDGES = (0.0, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0, float("inf"))


class GapProbe(NamedTuple):
    """Q^pi at states sampled along the prior's own episodes. N trajectories, S states each.

    Attributes:
      q: [N, S, A] Q^mu(s, a) for every action a, the mean discounted return over the R
        rollouts (NaN where not valid).
      q_rollouts: [N, S, A, R] each rollout's discounted return (NaN where not valid).
      obs: [N, S, 3] (P_hat, alpha_hat, beta_hat) at the state, deg (NaN where not valid).
      v: [N, S] pi's switching variable K_alpha alpha_hat + K_beta beta_hat at the state, deg/s
        (NaN where not valid).
      valid: [N, S] bool, the state lies before the episode's end (False when the episode was
        shorter than S steps).
      t: [N, S] int32 step of the episode at which the state was recorded, steps.
      prior_action: [N, S] int32 index of pi's action at the state.
      visits: [N, B] int32 the episode's states (every step, not only the recorded ones) by |v|
        bin of ``V_EDGES``; each row sums to ``length``.
      length: [N] int32 steps of the episode under mu.
      goal: [N] bool, the episode ended at the goal.
      actions: [A] the action set, deg/s.
    """

    q: jax.Array
    q_rollouts: jax.Array
    obs: jax.Array
    v: jax.Array
    valid: jax.Array
    t: jax.Array
    prior_action: jax.Array
    visits: jax.Array
    length: jax.Array
    goal: jax.Array
    actions: jax.Array


def prior_action(obs: jax.Array, controller_params: ControllerParams,
                 actions: tuple[float, ...]) -> jax.Array:
    """pi(s): eq. (15)'s v_rot on ``obs`` [3] (deg) mapped to the nearest action's index."""
    return controllers.to_discrete(controllers.linear(obs, controller_params), actions)


def switching_variable(obs: jax.Array, controller_params: ControllerParams) -> jax.Array:
    """v = K_alpha alpha_hat + K_beta beta_hat (deg/s), eq. (15)'s v_rot: pi switches at v = 0."""
    return controllers.linear(obs, controller_params)


def v_bin(v: jax.Array) -> jax.Array:
    """Index of |v|'s bin in ``V_EDGES`` (a bin holds [low, high)), int32."""
    inner = jnp.asarray(V_EDGES[1:-1], jnp.float32)
    return jnp.searchsorted(inner, jnp.abs(v), side="right").astype(jnp.int32)


def behaviour_index(key: jax.Array, obs: jax.Array, controller_params: ControllerParams,
                    actions: tuple[float, ...], epsilon: jax.Array | None) -> jax.Array:
    """mu(s): eq. (3) over pi with exploration rate ``epsilon`` (None: pi itself, no draws).

    The draws use ``fold_in(key, EXPLORE)`` of the step's env key, so every branch that shares
    the env keys shares the exploration too (the CRN).
    """
    pi = prior_action(obs, controller_params, actions)
    if epsilon is None:
        return pi
    return behaviour_action(jax.random.fold_in(key, EXPLORE), pi, epsilon, len(actions))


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
    visits: jax.Array  # [B] the first pass's states by |v| bin


def prior_states(noise_key: jax.Array, state: EnvState, n_states: int, env_params: EnvParams,
                 controller_params: ControllerParams, actions: tuple[float, ...],
                 epsilon: jax.Array | None = None
                 ) -> tuple[EnvState, jax.Array, jax.Array, jax.Array, jax.Array, jax.Array]:
    """Rolls mu out from ``state`` and records the states at ``record_times`` of its episode.

    The times depend on the episode's length, so the episode is run twice with the same keys
    (step k uses ``fold_in(noise_key, k)``): a first pass measures its length (<= t_max) and
    counts its states by |v| bin, the replay records. Both passes are one loop, so the env step
    is compiled once.

    Returns:
      (rec [S, ...] stacked ``EnvState``, times [S] steps, valid [S], length steps, goal,
      visits [B]).
    """
    def body(c: _PriorCarry) -> _PriorCarry:
        times, _ = record_times(c.length, n_states)
        hit = c.replay & (times == c.k)  # record the state before stepping from it
        rec = _select(hit, jax.tree.map(lambda x: x[None], c.state), c.rec)
        alive = jnp.where(hit, ~c.done, c.alive)
        step_key = jax.random.fold_in(noise_key, c.k)
        a = behaviour_index(step_key, c.state.obs, controller_params, actions, epsilon)
        s, _, d, goal = step_index(step_key, c.state, a, env_params, actions)
        restart = ~c.replay & d  # the first pass ended after k + 1 steps: replay from the start
        seen = jax.nn.one_hot(v_bin(switching_variable(c.state.obs, controller_params)),
                              len(V_EDGES) - 1, dtype=jnp.int32)
        return _PriorCarry(
            replay=c.replay | d, k=jnp.where(restart, 0, c.k + 1),
            state=_select(restart, state, s), done=c.replay & (c.done | d),
            length=jnp.where(restart, c.k + 1, c.length), goal=jnp.where(restart, goal, c.goal),
            rec=rec, alive=alive, visits=c.visits + jnp.where(c.replay, 0, seen))

    def cond(c: _PriorCarry) -> jax.Array:
        times, valid = record_times(c.length, n_states)
        return ~c.replay | (c.k <= jnp.max(jnp.where(valid, times, 0)))

    rec = jax.tree.map(lambda x: jnp.broadcast_to(x, (n_states,) + x.shape), state)
    init = _PriorCarry(jnp.bool_(False), jnp.int32(0), state, jnp.bool_(False),
                       jnp.int32(env_params.t_max), jnp.bool_(False), rec,
                       jnp.zeros(n_states, bool), jnp.zeros(len(V_EDGES) - 1, jnp.int32))
    c = jax.lax.while_loop(cond, body, init)
    times, valid = record_times(c.length, n_states)
    return c.rec, times, valid & c.alive, c.length, c.goal, c.visits


def branch_return(noise_key: jax.Array, state: EnvState, first: jax.Array, env_params: EnvParams,
                  controller_params: ControllerParams, actions: tuple[float, ...],
                  gamma: jax.Array, hold: jax.Array | int = 1,
                  epsilon: jax.Array | None = None, skip: jax.Array | bool = False
                  ) -> jax.Array:
    """Q^mu(s, a): take action index ``first`` (for ``hold`` steps), then follow mu (pi with
    eq. (3)'s exploration at rate ``epsilon``; None: pi) to the episode's end.

    Returns ``sum_k gamma^k r_k`` over the env's own rewards (goal +1, failure or time-out -0.2,
    else -0.001), truncation at ``t_max`` counting from ``state.t``. Step k uses
    ``fold_in(noise_key, k)`` whatever ``first`` is: that is the CRN. ``skip`` True returns 0
    without a step: for a state whose value is thrown away (an episode already over), whose
    rollout would otherwise hold every lane of a vmapped loop until it ends.
    """
    def body(carry):
        k, s, _, ret, disc = carry
        step_key = jax.random.fold_in(noise_key, k)
        a = jnp.where(k < hold, first,
                      behaviour_index(step_key, s.obs, controller_params, actions, epsilon))
        s, r, done, _ = step_index(step_key, s, a, env_params, actions)
        return k + 1, s, done, ret + disc * r, disc * gamma

    zero = jnp.zeros((), jnp.float32)
    init = (jnp.int32(0), state, jnp.asarray(skip, jnp.bool_), zero, zero + 1.0)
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


def rollout_keys(key: jax.Array, rollouts: int) -> jax.Array:
    """[R] the keys of a branch's R rollouts: ``key`` itself for R = 1, else ``fold_in(key, r)``."""
    if rollouts == 1:
        return key[None]
    return jax.vmap(lambda r: jax.random.fold_in(key, r))(jnp.arange(rollouts))


@cpu_tuning.jit(static_argnames=("actions", "states_per_trajectory", "rollouts"))
def _action_gaps(env_params: EnvParams, controller_params: ControllerParams,
                 actions: tuple[float, ...], gamma: jax.Array, key: jax.Array,
                 trajectories: jax.Array, states_per_trajectory: int, hold: jax.Array,
                 epsilon: jax.Array, rollouts: int) -> tuple[jax.Array, ...]:
    """The compiled probe (see ``action_gaps``) of the trajectory indices ``trajectories``
    [N], each device its own share of them (``sharding.per_device``): the ``GapProbe`` fields
    but the last."""
    def trajectory(i: jax.Array):
        reset_key, noise_key = trajectory_keys(key, i)
        _, state = docking.reset(reset_key, env_params)
        return prior_states(noise_key, state, states_per_trajectory, env_params,
                            controller_params, actions, epsilon)

    def state_values(i: jax.Array, j: jax.Array, s: EnvState, ok: jax.Array) -> jax.Array:
        keys = rollout_keys(branch_key(key, i, j), rollouts)  # shared by every action: CRN
        return jax.vmap(lambda a: jax.vmap(lambda k: branch_return(
            k, s, a, env_params, controller_params, actions, gamma, hold, epsilon, ~ok))(keys))(
                jnp.arange(len(actions)))

    def local(idx: jax.Array) -> tuple[jax.Array, ...]:
        rec, times, valid, length, goal, visits = jax.vmap(trajectory)(idx)

        def at_state(j: jax.Array, s: EnvState, ok: jax.Array) -> jax.Array:
            """[N, A, R] the rollouts from state j of every trajectory (``s``, ``ok``: [N])."""
            return jax.vmap(lambda i, s, ok: state_values(i, j, s, ok))(idx, s, ok)

        # A vmapped while loop runs until its longest lane ends: vmapped over the S states too,
        # every rollout would last as long as those from the first state (a whole episode).
        # State j's rollouts start about j / S of the way in and end together, so the states go
        # one after another (the same floats; 2.7x faster at S = 9).
        by_state = jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), (rec, valid))
        qr = jnp.swapaxes(jax.lax.map(lambda x: at_state(*x), (
            jnp.arange(states_per_trajectory), *by_state)), 0, 1)
        obs = rec.obs
        pi = prior_action(obs, controller_params, actions)
        nan = jnp.float32(jnp.nan)
        qr = jnp.where(valid[..., None, None], qr, nan)
        return (jnp.mean(qr, -1), qr, jnp.where(valid[..., None], obs, nan),
                jnp.where(valid, switching_variable(obs, controller_params), nan),
                valid, times, pi, visits, length, goal)

    return sharding.per_device(local)(trajectories)


def action_gaps(env_params: EnvParams, controller_params: ControllerParams,
                actions: tuple[float, ...], gamma: float, key: jax.Array, n_trajectories: int,
                states_per_trajectory: int, hold: int = 1, epsilon: float = 0.0,
                rollouts: int = 1) -> GapProbe:
    """Q^mu(s, a) for every action a at states sampled along mu's own episodes.

    Args:
      env_params: the task (``config.env``); its ``t_max`` bounds every episode, steps.
      controller_params: the gains of eq. (15) (``config.controller``).
      actions: the discrete action set, deg/s (``config.qlearning.actions``). Passed as given:
        duplicates are allowed here (a CRN check), unlike in ``QConfig``.
      gamma: discount factor of eq. (5) (``config.qlearning.gamma``).
      key: PRNG key of every random stream of the probe.
      n_trajectories: N start poses, each rolled out under pi.
      states_per_trajectory: S states recorded per episode, at steps floor(j * length / S).
      hold: H, the decision period: the first action is held H steps, steps.
      epsilon: eq. (3)'s exploration rate of mu, in the episodes and after the hold (0: mu =
        pi; data, so every epsilon shares one program).
      rollouts: R rollouts per action (their mean is ``q``); 1 suffices where mu and the
        env are deterministic.

    Returns:
      A ``GapProbe`` of device arrays, leading axes [N, S].

    Raises:
      ValueError: a count below 1 or epsilon outside [0, 1].
    """
    for name, n in (("n_trajectories", n_trajectories),
                    ("states_per_trajectory", states_per_trajectory), ("hold", hold),
                    ("rollouts", rollouts)):
        if n < 1:
            raise ValueError(f"{name} = {n}: must be at least 1")
    if not 0.0 <= epsilon <= 1.0:
        raise ValueError(f"epsilon = {epsilon}: allowed: 0 to 1")
    actions = tuple(float(a) for a in actions)
    idx = sharding.spread(np.arange(n_trajectories, dtype=np.int32))
    fields = _action_gaps(env_params, controller_params, actions, jnp.float32(gamma), key, idx,
                          states_per_trajectory, jnp.int32(hold), jnp.float32(epsilon),
                          rollouts)
    return GapProbe(*sharding.first_rows(fields, n_trajectories), jnp.asarray(actions, jnp.float32))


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


def prior_gap(probe: GapProbe) -> np.ndarray:
    """[N, S] Q(s, pi(s)) - max_{a != pi(s)} Q(s, a) of the mean returns (NaN where not valid).

    Positive: pi's action strictly better than every other; 0: a tie; negative: another action
    strictly better.
    """
    q = np.asarray(probe.q, np.float64)
    pi = np.asarray(probe.prior_action)[..., None]
    own = np.take_along_axis(q, pi, -1)[..., 0]
    others = np.where(np.arange(q.shape[-1]) == pi, -np.inf, q)
    return own - others.max(-1)


def gap_sign(probe: GapProbe) -> np.ndarray:
    """[N, S] +1 pi's action strictly better, 0 a tie (equal mean returns, exactly), -1 another
    action strictly better (NaN where not valid)."""
    return np.sign(prior_gap(probe))


def resolved_sign(probe: GapProbe, level: float = 0.95) -> np.ndarray:
    """[N, S] the sign where the t interval (over the R rollouts) of the paired difference
    Q_r(pi) - Q_r(b), b the best other action by mean, excludes 0; else 0 (NaN where not valid).

    With R = 1 there is no interval: the sign of a tie-free state is ``gap_sign``'s.
    """
    qr = np.asarray(probe.q_rollouts, np.float64)
    if qr.shape[-1] == 1:
        return gap_sign(probe)
    q = np.asarray(probe.q, np.float64)
    pi = np.asarray(probe.prior_action)[..., None]
    best_other = np.argmax(np.where(np.arange(q.shape[-1]) == pi, -np.inf, q), -1)[..., None]
    d = (np.take_along_axis(qr, pi[..., None], -2) - np.take_along_axis(
        qr, best_other[..., None], -2))[..., 0, :]
    out = np.full(d.shape[:-1], np.nan)
    for idx in np.argwhere(np.asarray(probe.valid)):
        idx = tuple(idx)
        lo, hi = t_interval(float(d[idx].mean()), float(d[idx].std(ddof=1)), d.shape[-1], level)
        out[idx] = 1.0 if lo > 0 else -1.0 if hi < 0 else 0.0
    return out


def v_bin_ranges() -> list[list[float | None]]:
    """[low, high] of each |v| bin, deg/s (None: no upper end)."""
    return [[lo, None if np.isinf(hi) else hi] for lo, hi in zip(V_EDGES[:-1], V_EDGES[1:], strict=True)]


def _share(mask: np.ndarray) -> float | None:
    return float(np.mean(mask)) if mask.size else None


def by_abs_v(probe: GapProbe) -> list[dict[str, Any]]:
    """The recorded states by |v| bin (``V_EDGES``): per bin ``range``, ``states``, the shares
    ``prior_better``, ``tie``, ``other_better`` (``gap_sign``), and with R > 1 the shares whose
    interval resolves a sign (``resolved_prior_better``, ``resolved_other_better``), and the
    medians of ``prior_gap`` and |gap|."""
    valid = np.asarray(probe.valid)
    which = np.searchsorted(np.asarray(V_EDGES[1:-1]), np.abs(np.asarray(probe.v))[valid],
                            side="right")
    sign, gap = gap_sign(probe)[valid], prior_gap(probe)[valid]
    absg, resolved = abs_gap(probe)[valid], resolved_sign(probe)[valid]
    rows = []
    for b, rng in enumerate(v_bin_ranges()):
        m = which == b
        row = {"range": rng, "states": int(m.sum()), "prior_better": _share(sign[m] > 0),
               "tie": _share(sign[m] == 0), "other_better": _share(sign[m] < 0),
               "median_prior_gap": _stat(gap[m], np.median),
               "median_abs_gap": _stat(absg[m], np.median)}
        if np.asarray(probe.q_rollouts).shape[-1] > 1:
            row["resolved_prior_better"] = _share(resolved[m] > 0)
            row["resolved_other_better"] = _share(resolved[m] < 0)
        rows.append(row)
    return rows


def visits_by_abs_v(probe: GapProbe) -> list[dict[str, Any]]:
    """Every step of the N episodes by |v| bin: per bin ``range``, ``steps`` and ``share``."""
    counts = np.asarray(probe.visits).sum(0)
    total = max(int(counts.sum()), 1)
    return [{"range": rng, "steps": int(c), "share": int(c) / total}
            for rng, c in zip(v_bin_ranges(), counts, strict=True)]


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
      (1e-3) and above ``err_threshold``, the gap's three-way sign relative to pi's action
      (``sign``: shares ``prior_better``, ``tie``, ``other_better``), the episodes' goal rate and
      mean length, the median |gap| in thirds of P_hat and of |alpha_hat|, and the recorded
      states and every visited step by |v| bin (``by_abs_v``, ``visits_by_abs_v``).
    """
    valid = np.asarray(probe.valid)
    gap = abs_gap(probe)[valid]
    obs = np.asarray(probe.obs)[valid]
    sign = gap_sign(probe)[valid]
    return {
        "states": int(valid.size), "valid_states": int(valid.sum()),
        "trajectories": int(valid.shape[0]), "actions": [float(a) for a in probe.actions],
        "median_abs_gap": _stat(gap, np.median), "q90_abs_gap": _stat(gap, np.quantile, 0.9),
        "max_abs_gap": _stat(gap, np.max),
        "share_abs_gap_above_step_cost": _stat(gap > STEP_COST_GAP, np.mean),
        "err_threshold": float(err_threshold),
        "share_abs_gap_above_err_threshold": _stat(gap > err_threshold, np.mean),
        "rollouts": int(np.asarray(probe.q_rollouts).shape[-1]),
        "sign": {"prior_better": _share(sign > 0), "tie": _share(sign == 0),
                 "other_better": _share(sign < 0)},
        "prior_goal_rate": float(np.mean(probe.goal)),
        "prior_length_mean": float(np.mean(probe.length)),
        "median_abs_gap_by_p_hat": binned_medians(obs[:, 0], gap),
        "median_abs_gap_by_abs_alpha_hat": binned_medians(np.abs(obs[:, 1]), gap),
        "by_abs_v": by_abs_v(probe),
        "visits_by_abs_v": visits_by_abs_v(probe),
    }


def probe_arrays(probe: GapProbe) -> dict[str, np.ndarray]:
    """The arrays of probe.npz: every ``GapProbe`` field, ``abs_gap``, ``prior_gap`` and, for
    2 actions, ``gap``."""
    arrays = {k: np.asarray(v) for k, v in probe._asdict().items()}
    arrays["abs_gap"] = abs_gap(probe)
    arrays["prior_gap"] = prior_gap(probe)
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
        ("pi's action strictly best / tie / other best",
         " / ".join(_fmt(summary["sign"][k]) for k in ("prior_better", "tie", "other_better"))),
    ]
    for name, key in (("P_hat", "median_abs_gap_by_p_hat"),
                      ("|alpha_hat|", "median_abs_gap_by_abs_alpha_hat")):
        for b in summary[key]:
            lo, hi = b["range"]
            rows.append((f"median |gap|, {name} {lo:.1f}..{hi:.1f}",
                         f"{_fmt(b['median_abs_gap'])} (n={b['n']})"))
    for b, seen in zip(summary["by_abs_v"], summary["visits_by_abs_v"], strict=True):
        lo, hi = b["range"]
        rows.append((f"|v| {lo:g}..{'' if hi is None else f'{hi:g}'} deg/s: visits, states",
                     f"{_fmt(seen['share'])}, {b['states']} (tie {_fmt(b['tie'])}, other best "
                     f"{_fmt(b['other_better'])}, median gap {_fmt(b['median_prior_gap'])})"))
    width = max(len(name) for name, _ in rows)
    return "\n".join(f"{name:<{width}}  {value}" for name, value in rows)
