"""NumPy baselines of the Q-RAN learner: sequential (one agent, float64) and vectorized (B agents).

Written independently of ``qran_jax.learn.ran`` / ``qran_jax.learn.qlearning`` (only their default
hyperparameters are read), as the baselines that ``experiments/bench_engine.py`` compares the
compiled engine with. The sequential learner (``NumpyRAN``, ``train``):

- Gaussian RAN of eqs. (6)-(11) in its canonical form (the defaults of ``qran_jax.learn.ran``): basis
  ``exp(-r^2 / (rho sigma^2))``, first sample into the bias with width ``kappa d_max``, novelty
  insertion when ``|err| > epsilon`` and ``ell > d``, else LMS on weights, bias and centres (the
  gradient of 0.5 err^2), ``d = max(d_max e^{-n/tau}, d_min)`` ticking per update, constant eta,
  no insertion once full. Neurons live in padded buffers of ``capacity`` rows; sums run over
  the ``count`` active rows only (the natural sequential choice: its cost grows with the net).
- Watkins' Q-learning, eqs. (2)-(5): x = [alpha_n, beta_n, u_n], target ``r + gamma max_u Q(s',
  u)`` (no bootstrap from a goal or failure; a time-out bootstraps, ``timeout="bootstrap"``).
- Behaviour of eq. (3): the linear prior of eq. (15) mapped to the nearest action (ties to the
  lower index), or a uniformly random action with probability epsilon (constant 0.2).
- The environment is ``NumpyDocking`` of ``experiments/bench_envs.py``: ideal sensing over the
  NumPy kinematic unicycle, or over MuJoCo C (``mjx_dynamics.mj_step``, the MJX scene) for
  ``dynamics="mjx"``.

Q(s, .) itself is not evaluated: with the linear prior the behaviour does not need it; only
Q(s', .) (the target) and the update are computed.

The vectorized learner (``VecRAN``, ``train_vectorized``, ``run_vectorized``) advances B agents
together with the same equations and hyperparameters: every quantity has a leading agent axis
([B, K, D] centres, [B, K] widths and weights, [B] bias, counts, update counts, d), one NumPy
call serves all agents, and insertion writes slot ``count[b]`` of just the inserting agents by
fancy indexing. The environment is ``NumpyDocking`` at batch B (its kinematic step is already
vectorized), ideal sensing, kinematic dynamics only, with auto-reset of finished agents.

- Span of the sums: by default ("active") they run over the first ``max_b count[b]`` slots,
  each agent's inactive slots among them masked, so the cost follows the largest net (with
  Table I's defaults, after 3000 steps, ~11 neurons on average and 40-50 in the largest of
  1024-4096 agents, against ``capacity`` = 512): the natural NumPy choice, as shapes are free
  to change between calls. ``span="capacity"`` masks over the whole padded capacity as the JAX
  engine must (static shapes), for comparison: ~5x slower at B = 256 over 3000 steps.
- dtype: float32 by default, as the JAX engine (the fair comparison); float64 on request (what
  the equivalence test uses). The environment stays float64 in both; the learner's inputs and
  targets are cast to the learner's dtype.
- Random numbers: the exploration draws come from an ``explore`` callable ([B] random action,
  or -1 where the prior acts) and the start poses from ``NumpyDocking``'s ``start_draws``, so
  the same draws can be fed to B independent sequential runs (``PerAgentStarts``,
  ``tests/test_baseline_numpy.py``). By default one Generator draws for all agents at once.

Usage:
  python experiments/baseline_numpy.py               # 5000 agent steps, kinematic and mjx
  python experiments/baseline_numpy.py --quick       # 1000 steps
  python experiments/baseline_numpy.py --steps 20000 --dynamics kinematic --out PATH.json
  python experiments/baseline_numpy.py --vectorized --batch 256 --steps 2000   # steps per agent
  python experiments/baseline_numpy.py --vectorized --batch 64,256,1024 --dtype float64
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_envs import NumpyDocking, linear_policy  # noqa: E402
from benchutil import REPO, device_info  # noqa: E402

DEFAULT_OUT = REPO / "experiments" / "results" / "baseline_numpy.json"
SPANS = ("active", "capacity")


class NumpyRAN:
    """A one-output Gaussian RAN with padded float64 buffers (canonical eqs. 6-11)."""

    def __init__(self, cfg):
        """``cfg``: a ``qran_jax.learn.ran.RANConfig`` (only its numbers are read)."""
        self.cap, self.eta = cfg.capacity, cfg.eta0
        self.tau, self.d_min, self.d_max = cfg.tau, cfg.d_min, cfg.d_max
        self.thr, self.rho, self.kappa = cfg.err_threshold, cfg.rho, cfg.kappa
        self.centers = np.zeros((cfg.capacity, cfg.input_dim))
        self.widths = np.ones(cfg.capacity)
        self.weights = np.zeros(cfg.capacity)
        self.bias, self.count, self.n, self.d = 0.0, 0, 0, cfg.d_max
        self.saturated = False

    def _phi(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x - mu_k [.., k, D], r^2 [.., k], phi [.., k]) over the active rows, for x [.., D]."""
        k = self.count
        diff = x[..., None, :] - self.centers[:k]
        r2 = np.einsum("...kd,...kd->...k", diff, diff)
        return diff, r2, np.exp(-r2 / (self.rho * self.widths[:k] ** 2))

    def predict(self, xs: np.ndarray) -> np.ndarray:
        """Outputs w^T phi(x) + b (eq. 2) for xs [n, D]."""
        return self._phi(xs)[2] @ self.weights[: self.count] + self.bias

    def update(self, x: np.ndarray, target: float) -> float:
        """One RAN step on (x, target): insert (eqs. 6, 9) or LMS (eq. 10); returns the error."""
        k = self.count
        diff, r2, phi = self._phi(x)
        err = target - (phi @ self.weights[:k] + self.bias)
        ell = np.sqrt(r2.min()) if k else np.inf
        novel = abs(err) > self.thr and ell > self.d
        if k == 0:  # eq. (6): the first error goes into the bias
            self._insert(x, self.kappa * self.d_max, 0.0)
            self.bias += err
        elif novel and k < self.cap:  # eq. (9)
            self._insert(x, self.kappa * ell, err)
        else:  # eq. (10), all from the pre-update parameters
            self.saturated |= novel
            step = self.eta * err
            s = self.rho * self.widths[:k] ** 2
            self.centers[:k] += (step * self.weights[:k] * 2.0 * phi / s)[:, None] * diff
            self.weights[:k] += step * phi
            self.bias += step
        self.n += 1
        self.d = max(self.d_max * np.exp(-self.n / self.tau), self.d_min)  # eq. (11)
        return err

    def _insert(self, x: np.ndarray, width: float, weight: float) -> None:
        k = self.count
        self.centers[k], self.widths[k], self.weights[k] = x, width, weight
        self.count += 1


class VecRAN:
    """B one-output Gaussian RANs advanced together (canonical eqs. 6-11), one agent per row.

    ``NumpyRAN``'s equations with a leading agent axis on every buffer: ``centers`` [B, K, D],
    widths and weights [B, K], bias, count, update count n and novelty distance d [B]. Sums run
    over the first ``max_b count[b]`` slots (``span="active"``) or the whole capacity
    (``span="capacity"``, as the JAX engine); either way each agent's inactive slots are masked.

    ``centers`` is a [B, K, D] view of storage laid out [B, D, K]: the arithmetic runs one input
    dimension at a time on [B, .., k] arrays, because NumPy's loops over an innermost axis of
    length D = 3 cost several times more than over k.
    """

    def __init__(self, cfg, batch: int, dtype: str = "float32", span: str = "active"):
        """``cfg``: a ``qran_jax.learn.ran.RANConfig`` (only its numbers are read)."""
        if span not in SPANS:
            raise ValueError(f"VecRAN: span = {span!r}; need one of {SPANS}")
        self.dtype, self.span = np.dtype(dtype), span
        self.cap, self.eta = cfg.capacity, cfg.eta0
        self.tau, self.d_min, self.d_max = cfg.tau, cfg.d_min, cfg.d_max
        self.thr, self.rho, self.kappa = cfg.err_threshold, cfg.rho, cfg.kappa
        self._mu = np.zeros((batch, cfg.input_dim, cfg.capacity), self.dtype)
        self.centers = self._mu.transpose(0, 2, 1)  # a view: writes land in ``_mu``
        self.widths = np.ones((batch, cfg.capacity), self.dtype)
        self.weights = np.zeros((batch, cfg.capacity), self.dtype)
        self.bias = np.zeros(batch, self.dtype)
        self.count, self.n = np.zeros(batch, np.int64), np.zeros(batch, np.int64)
        self.d = np.full(batch, cfg.d_max)  # float64, as the sequential learner's schedule
        self.saturated = np.zeros(batch, bool)

    def _phi(self, x: np.ndarray) -> tuple[list[np.ndarray], np.ndarray, np.ndarray, np.ndarray]:
        """([x_j - mu_kj per dimension j], r^2, phi, active) for x [B, .., D].

        The first three are [B, .., k], ``..`` empty (the update's x) or the action axis (Q(s',
        .)); active is [B, k]. phi is 0 on inactive slots.
        """
        k = self.cap if self.span == "capacity" else int(self.count.max())
        active = np.arange(k) < self.count[:, None]
        mid = (slice(None),) + (None,) * (x.ndim - 2)  # [B, k] broadcast over the action axis
        diffs = [x[..., j, None] - self._mu[:, j, :k][mid] for j in range(x.shape[-1])]
        r2 = diffs[0] * diffs[0]
        for dj in diffs[1:]:
            r2 += dj * dj
        phi = np.exp(-r2 / (self.rho * self.widths[:, :k] ** 2)[mid])
        phi *= active[mid]
        return diffs, r2, phi, active

    def predict(self, xs: np.ndarray) -> np.ndarray:
        """Outputs w^T phi(x) + b (eq. 2) for xs [B, A, D]; returns [B, A]."""
        phi = self._phi(xs.astype(self.dtype))[2]
        return np.einsum("bak,bk->ba", phi, self.weights[:, : phi.shape[-1]]) + self.bias[:, None]

    def update(self, x: np.ndarray, target: np.ndarray) -> np.ndarray:
        """One RAN step per agent on (x [B, D], target [B]): insert (eqs. 6, 9) or LMS (eq. 10).

        Returns:
          The errors [B], target minus the prediction before the update.
        """
        x, target = x.astype(self.dtype), np.asarray(target).astype(self.dtype)
        diffs, r2, phi, active = self._phi(x)
        err = target - (np.einsum("bk,bk->b", phi, self.weights[:, : phi.shape[1]]) + self.bias)
        ell = self._nearest(r2, active)
        novel = (np.abs(err) > self.thr) & (ell > self.d)
        first = self.count == 0
        grow = novel & ~first & (self.count < self.cap)
        lms = ~(first | grow)
        self.saturated |= novel & lms  # novel but full
        self._lms(diffs, phi, np.where(lms, self.eta * err, 0.0))
        self._insert(x, err, ell, first, grow)
        self.n += 1
        self.d = np.maximum(self.d_max * np.exp(-self.n / self.tau), self.d_min)  # eq. (11)
        return err

    @staticmethod
    def _nearest(r2: np.ndarray, active: np.ndarray) -> np.ndarray:
        """[B] distance to each agent's nearest active centre (eq. 9's ell); inf with none.

        The minimum runs in float64 on an explicit copy: it is compared with the float64 d of
        eq. (11) anyway, and a float32 masked reduction gave no growth at all on one CI machine
        (not reproduced here), where float64 agreed with the sequential runs.
        """
        masked = np.where(active, r2.astype(np.float64), np.inf)
        if masked.shape[1] == 0:  # the first step: no slot yet
            return np.full(len(masked), np.inf)
        return np.sqrt(masked.min(axis=1))

    def _lms(self, diffs: list[np.ndarray], phi: np.ndarray, step: np.ndarray) -> None:
        """Eq. (10) for every agent, from the pre-update parameters, with step [B] = eta err.

        Agents that insert get step 0, which adds exact zeros: cheaper than indexing the
        (many) agents that make an LMS step.
        """
        k = phi.shape[1]
        s = self.rho * self.widths[:, :k] ** 2
        move = step[:, None] * self.weights[:, :k] * 2.0 * phi / s  # the gradient's factor
        for j, dj in enumerate(diffs):
            self._mu[:, j, :k] += move * dj
        self.weights[:, :k] += step[:, None] * phi
        self.bias += step

    def _insert(self, x: np.ndarray, err: np.ndarray, ell: np.ndarray, first: np.ndarray,
                grow: np.ndarray) -> None:
        """Eqs. (6) and (9): writes slot ``count[b]`` of each inserting agent b (fancy indexing)."""
        rows = np.flatnonzero(first | grow)
        if rows.size == 0:
            return
        slot, first = self.count[rows], first[rows]
        self.centers[rows, slot] = x[rows]
        self.widths[rows, slot] = np.where(first, self.kappa * self.d_max, self.kappa * ell[rows])
        self.weights[rows, slot] = np.where(first, 0.0, err[rows])  # eq. (6): first error -> bias
        self.bias[rows] += np.where(first, err[rows], 0.0)
        self.count[rows] += 1


class Stats(NamedTuple):
    """What a sequential run did."""

    steps: int
    seconds: float
    episodes: int
    goals: int
    neurons: int


class VecStats(NamedTuple):
    """What a vectorized run did: ``steps`` per agent, ``episodes`` and ``goals`` over all."""

    batch: int
    steps: int
    seconds: float
    episodes: int
    goals: int
    mean_neurons: float
    max_neurons: int


class Step(NamedTuple):
    """One step of a run, as the equivalence test compares them; each [B] (B = 1: sequential)."""

    obs: np.ndarray  # [B, 3] observation at the end of the step (before any reset)
    action: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    error: np.ndarray  # TD error of the update
    neurons: np.ndarray  # after the update


Draw = Callable[[], int | None]  # one agent: a random action, or None where the prior acts
Explore = Callable[[], np.ndarray]  # B agents: [B] random actions, -1 where the prior acts


def epsilon_draw(rng: np.random.Generator, epsilon: float, n_actions: int) -> Draw:
    """Eq. (3)'s draws for one agent: one uniform per step, an action only when exploring."""

    def draw() -> int | None:
        return int(rng.integers(n_actions)) if rng.random() < epsilon else None

    return draw


def epsilon_explore(rng: np.random.Generator, epsilon: float, n_actions: int,
                    batch: int) -> Explore:
    """Eq. (3)'s draws for B agents at once: [B] random actions where exploring, else -1."""

    def explore() -> np.ndarray:
        return np.where(rng.random(batch) < epsilon, rng.integers(n_actions, size=batch), -1)

    return explore


class PerAgentStarts:
    """``NumpyDocking`` ``start_draws`` for a batch from one Generator per agent.

    Agent b draws what ``NumpyDocking(params, 1, seeds[b])`` draws, in the same order, so a
    batch replays the start poses of B independent batch-1 runs.
    """

    def __init__(self, start: tuple, seeds: list[int]):
        """``start``: ``bench_envs.Constants.start``; ``seeds``: one per agent."""
        _, self.jitter, self.angle, self.offset = start
        self.rngs = [np.random.default_rng(s) for s in seeds]

    def __call__(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        draws = np.array([self._one(self.rngs[r]) for r in rows]).reshape(-1, 3)
        return draws[:, 0], draws[:, 1], draws[:, 2]

    def _one(self, rng: np.random.Generator) -> list[np.ndarray]:
        # size=1 draws, as NumpyDocking at batch 1 makes them.
        return [rng.uniform(-self.jitter, self.jitter, 1), rng.uniform(*self.angle, 1),
                rng.uniform(*self.offset, 1)]


def learner_input(obs: np.ndarray, limits: tuple[float, float]) -> np.ndarray:
    """(alpha, beta) of obs [.., 3] normalized by the failure bounds into [0, 1]."""
    lim = np.asarray(limits)
    return np.clip((obs[..., 1:3] + lim) / (2.0 * lim), 0.0, 1.0)


def action_features(actions: np.ndarray) -> np.ndarray:
    """[A] the actions normalized to [0, 1] by the set's range (the u of x = [s, u])."""
    return (actions - actions.min()) / (actions.max() - actions.min())


def _record(trace: list | None, *fields) -> None:
    """Appends a ``Step`` of copies (at least 1-D) to ``trace``, unless it is None."""
    if trace is not None:
        trace.append(Step(*(np.array(f, ndmin=1) for f in fields)))


def run_sequential(n_steps: int, env: NumpyDocking, net: NumpyRAN, draw: Draw, q_cfg,
                   trace: list | None = None) -> Stats:
    """``n_steps`` steps of one agent (``env`` at batch 1, auto-reset), timed from the first step.

    Args:
      n_steps: agent steps.
      env: the environment, batch 1.
      net: the Q-network, trained in place.
      draw: the exploration draws (``epsilon_draw``).
      q_cfg: a ``qran_jax.learn.qlearning.QConfig`` (actions and gamma are read).
      trace: a list to append one ``Step`` per step to, or None.
    """
    actions = np.asarray(q_cfg.actions, float)
    u = action_features(actions)
    limits, gamma = env.c.limits, q_cfg.gamma
    episodes = goals = 0
    t0 = time.perf_counter()
    for _ in range(n_steps):
        obs = env.obs[0].copy()
        a = int(np.argmin(np.abs(linear_policy(obs[None])[0] - actions)))  # nearest, ties low
        a_random = draw()
        a = a if a_random is None else a_random
        _, reward, term, trunc, final = env.step(actions[a : a + 1])
        s, s_next = learner_input(obs, limits), learner_input(final[0], limits)
        q_next = net.predict(np.column_stack([np.tile(s_next, (len(u), 1)), u]))
        target = reward[0] + (0.0 if term[0] else gamma * q_next.max())
        err = net.update(np.append(s, u[a]), target)
        episodes += int(term[0] or trunc[0])
        goals += int(reward[0] == env.c.rewards[0] and term[0])
        _record(trace, final, a, reward, term, trunc, err, net.count)
    return Stats(n_steps, time.perf_counter() - t0, episodes, goals, net.count)


def train(n_steps: int, seed: int, dynamics: str = "kinematic") -> Stats:
    """``n_steps`` agent steps of Q-RAN training (one agent, auto-reset), timed without setup."""
    from qran_jax.learn import qlearning, ran
    from qran_jax.tasks import docking

    q_cfg, net = qlearning.QConfig(), NumpyRAN(ran.RANConfig())
    env = NumpyDocking(docking.EnvParams(dynamics=dynamics), 1, seed, dynamics)
    draw = epsilon_draw(np.random.default_rng(seed + 1), q_cfg.epsilon0, len(q_cfg.actions))
    return run_sequential(n_steps, env, net, draw, q_cfg)


def run_agent_steps(n_steps: int, seed: int, dynamics: str = "kinematic") -> float:
    """Agent steps per second (env + learner) of one sequential NumPy agent."""
    stats = train(n_steps, seed, dynamics)
    return stats.steps / stats.seconds


def run_batch(n_steps: int, env: NumpyDocking, net: VecRAN, explore: Explore, q_cfg,
              trace: list | None = None) -> VecStats:
    """``n_steps`` steps of B agents together (``env`` at batch B, auto-reset), timed likewise.

    Args:
      n_steps: steps per agent.
      env: the environment, batch B.
      net: the B Q-networks, trained in place.
      explore: the exploration draws (``epsilon_explore``).
      q_cfg: a ``qran_jax.learn.qlearning.QConfig`` (actions and gamma are read).
      trace: a list to append one ``Step`` per step to, or None.
    """
    actions = np.asarray(q_cfg.actions, float)
    u = action_features(actions)
    limits, gamma, batch = env.c.limits, q_cfg.gamma, len(env.obs)
    u_col = np.broadcast_to(u[:, None], (batch, len(u), 1))  # the u column of x' = [s', u]
    episodes = goals = 0
    t0 = time.perf_counter()
    for _ in range(n_steps):
        obs = env.obs  # env.step replaces this array, never writes into it
        prior = np.argmin(np.abs(linear_policy(obs)[:, None] - actions), axis=1)  # ties low
        a_random = explore()
        a = np.where(a_random >= 0, a_random, prior)
        _, reward, term, trunc, final = env.step(actions[a])
        s, s_next = learner_input(obs, limits), learner_input(final, limits)
        xs_next = np.concatenate([np.broadcast_to(s_next[:, None], (batch, len(u), 2)), u_col], 2)
        target = reward + np.where(term, 0.0, gamma * net.predict(xs_next).max(axis=1))
        err = net.update(np.column_stack([s, u[a]]), target)
        episodes += int(np.count_nonzero(term | trunc))
        goals += int(np.count_nonzero((reward == env.c.rewards[0]) & term))
        _record(trace, final, a, reward, term, trunc, err, net.count)
    return VecStats(batch, n_steps, time.perf_counter() - t0, episodes, goals,
                    float(net.count.mean()), int(net.count.max()))


def train_vectorized(batch: int, n_steps: int, seed: int, dtype: str = "float32",
                     span: str = "active") -> VecStats:
    """``n_steps`` steps of ``batch`` agents trained together (kinematic, ideal sensing).

    One Generator (``seed``) draws every start pose, another (``seed + 1``) every exploration
    draw, each for all agents at once.
    """
    from qran_jax.learn import qlearning, ran
    from qran_jax.tasks import docking

    q_cfg, net = qlearning.QConfig(), VecRAN(ran.RANConfig(), batch, dtype, span)
    env = NumpyDocking(docking.EnvParams(), batch, seed)
    explore = epsilon_explore(np.random.default_rng(seed + 1), q_cfg.epsilon0,
                              len(q_cfg.actions), batch)
    return run_batch(n_steps, env, net, explore, q_cfg)


def run_vectorized(batch: int, steps: int, seed: int = 0, dtype: str = "float32",
                   span: str = "active") -> dict:
    """Agent steps per second of the vectorized NumPy learner, as a benchmark row.

    Args:
      batch: agents B.
      steps: steps per agent (agent steps = batch * steps).
      seed: seeds the start poses (``seed``) and the exploration (``seed + 1``).
      dtype: the learner's buffers, "float32" (as the JAX engine) or "float64".
      span: "active" (sums over the largest net's slots) or "capacity" (the padded buffers).

    Returns:
      A dict: impl, dynamics, sensing, batch, steps, agent_steps, seconds, agent_steps_per_s,
      dtype, span, episodes, goals, mean_neurons, max_neurons.
    """
    s = train_vectorized(batch, steps, seed, dtype, span)
    return dict(impl="numpy-vec", dynamics="kinematic", sensing="ideal", batch=batch,
                steps=steps, agent_steps=batch * steps, seconds=s.seconds,
                agent_steps_per_s=batch * steps / s.seconds, dtype=dtype, span=span,
                episodes=s.episodes, goals=s.goals, mean_neurons=s.mean_neurons,
                max_neurons=s.max_neurons)


def crosscheck_ran(n: int = 150, seed: int = 0) -> dict:
    """Feeds one random stream to ``NumpyRAN`` and to ``qran_jax.learn.ran.fit``; compares per sample.

    Table I's eta0 = 0.3 makes the LMS chaotic on such a stream (float64 against float64, the
    round-off difference grows ~10x per 25 samples), so the stream is short. Returns the
    neuron counts, whether every insertion decision agreed, and the max |error difference|.
    """
    from qran_jax.learn import ran

    cfg = ran.RANConfig()
    rng = np.random.default_rng(seed)
    xs = rng.uniform(0, 1, (n, 3))
    ys = np.sin(3 * xs[:, 0]) * np.cos(2 * xs[:, 1]) + 0.3 * xs[:, 2]
    net = NumpyRAN(cfg)
    errs, counts = [], []
    for x, y in zip(xs, ys, strict=True):
        errs.append(net.update(x, y))
        counts.append(net.count)
    state, info = ran.fit(cfg, xs.astype(np.float32), ys.astype(np.float32))
    jax_counts = np.cumsum(np.asarray(info.inserted))
    return dict(samples=n, numpy_neurons=net.count, jax_neurons=int(state.count),
                same_insertions=bool(np.array_equal(counts, jax_counts)),
                max_abs_error_diff=float(np.abs(np.asarray(info.error) - errs).max()))


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="1000 agent steps")
    p.add_argument("--steps", type=int, default=None,
                   help="agent steps (default 5000); with --vectorized, steps per agent (2000)")
    p.add_argument("--dynamics", default="kinematic,mjx", help="comma list: kinematic, mjx")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=None,
                   help=f"JSON output path (default {DEFAULT_OUT.relative_to(REPO)}; with "
                   "--vectorized, none unless given)")
    p.add_argument("--vectorized", action="store_true",
                   help="the vectorized learner (kinematic, ideal sensing) instead")
    p.add_argument("--batch", default="256", help="with --vectorized: comma list of batch sizes")
    p.add_argument("--dtype", default="float32", choices=("float32", "float64"),
                   help="with --vectorized: the learner's dtype")
    p.add_argument("--span", default="active", choices=SPANS,
                   help="with --vectorized: sums over the largest net's slots or the capacity")
    return p.parse_args(argv)


def write(out: Path, **fields) -> None:
    """Writes the JSON record of a run (device, load and ``fields``) to ``out``."""
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(dict(
        benchmark="baseline_numpy", created=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        device=device_info(), **fields, loadavg_1_5_15_at_end=list(os.getloadavg())),
        indent=2) + "\n")
    print(f"wrote {out}")


def main_vectorized(a: argparse.Namespace) -> None:
    """``--vectorized``: one row per batch size, printed as it is measured."""
    n = a.steps or (500 if a.quick else 2000)
    print(f"load average at start: {os.getloadavg()[0]:.2f}", flush=True)
    rows = []
    for batch in (int(b) for b in a.batch.split(",")):
        r = run_vectorized(batch, n, a.seed, a.dtype, a.span)
        rows.append(r)
        print(f"  numpy-vec {a.dtype} span={a.span} batch {batch:6d}: "
              f"{r['agent_steps_per_s']:12,.0f} agent-steps/s over {n} steps per agent "
              f"({r['episodes']} episodes, {r['goals']} goals, {r['mean_neurons']:.1f} neurons "
              f"mean, {r['max_neurons']} max)", flush=True)
    print(f"load average at end: {os.getloadavg()[0]:.2f}")
    if a.out is not None:
        write(a.out, vectorized=True, results=rows)


def main(argv: list[str] | None = None) -> None:
    a = parse_args(argv)
    if a.vectorized:
        main_vectorized(a)
        return
    n = a.steps or (1000 if a.quick else 5000)
    check = crosscheck_ran()
    print(f"RAN cross-check vs qran_jax.learn.ran.fit: {check}")
    rows = []
    for dyn in a.dynamics.split(","):
        s = train(n, a.seed, dyn)
        rows.append(dict(dynamics=dyn, sensing="ideal", **s._asdict(),
                         agent_steps_per_s=s.steps / s.seconds))
        print(f"  {dyn:9s}: {rows[-1]['agent_steps_per_s']:8,.0f} agent-steps/s over {n} steps "
              f"({s.episodes} episodes, {s.goals} goals, {s.neurons} neurons)")
    write(a.out or DEFAULT_OUT, ran_crosscheck=check, results=rows)


if __name__ == "__main__":
    main()
