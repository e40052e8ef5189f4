"""Sequential NumPy baseline of the Q-RAN learner: one agent, a Python loop, float64.

Written independently of ``qran_jax.ran`` / ``qran_jax.qlearning`` (only their default
hyperparameters are read), as the baseline that ``experiments/bench_engine.py`` compares the
compiled engine with:

- Gaussian RAN of eqs. (6)-(11) in its canonical form (the defaults of ``qran_jax.ran``): basis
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

Usage:
  python experiments/baseline_numpy.py               # 5000 agent steps, kinematic and mjx
  python experiments/baseline_numpy.py --quick       # 1000 steps
  python experiments/baseline_numpy.py --steps 20000 --dynamics kinematic --out PATH.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_envs import NumpyDocking, linear_policy  # noqa: E402
from benchutil import REPO, device_info  # noqa: E402

DEFAULT_OUT = REPO / "experiments" / "results" / "baseline_numpy.json"


class NumpyRAN:
    """A one-output Gaussian RAN with padded float64 buffers (canonical eqs. 6-11)."""

    def __init__(self, cfg):
        """``cfg``: a ``qran_jax.ran.RANConfig`` (only its numbers are read)."""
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


class Stats(NamedTuple):
    """What a run did."""

    steps: int
    seconds: float
    episodes: int
    goals: int
    neurons: int


def learner_input(obs: np.ndarray, limits: tuple[float, float]) -> np.ndarray:
    """(alpha, beta) normalized by the failure bounds into [0, 1]."""
    lim = np.asarray(limits)
    return np.clip((obs[1:3] + lim) / (2.0 * lim), 0.0, 1.0)


def train(n_steps: int, seed: int, dynamics: str = "kinematic") -> Stats:
    """``n_steps`` agent steps of Q-RAN training (one agent, auto-reset), timed without setup."""
    from qran_jax import envs, qlearning, ran

    q_cfg, net = qlearning.QConfig(), NumpyRAN(ran.RANConfig())
    env = NumpyDocking(envs.EnvParams(dynamics=dynamics), 1, seed, dynamics)
    rng = np.random.default_rng(seed + 1)
    actions = np.asarray(q_cfg.actions, float)
    u = (actions - actions.min()) / (actions.max() - actions.min())
    limits, gamma, eps = env.c.limits, q_cfg.gamma, q_cfg.epsilon0
    episodes = goals = 0
    t0 = time.perf_counter()
    for _ in range(n_steps):
        obs = env.obs[0].copy()
        a = int(np.argmin(np.abs(linear_policy(obs[None])[0] - actions)))  # nearest, ties low
        if rng.random() < eps:
            a = int(rng.integers(len(actions)))
        _, reward, term, trunc, final = env.step(actions[a : a + 1])
        s, s_next = learner_input(obs, limits), learner_input(final[0], limits)
        q_next = net.predict(np.column_stack([np.tile(s_next, (len(u), 1)), u]))
        target = reward[0] + (0.0 if term[0] else gamma * q_next.max())
        net.update(np.append(s, u[a]), target)
        episodes += int(term[0] or trunc[0])
        goals += int(reward[0] == env.c.rewards[0] and term[0])
    return Stats(n_steps, time.perf_counter() - t0, episodes, goals, net.count)


def run_agent_steps(n_steps: int, seed: int, dynamics: str = "kinematic") -> float:
    """Agent steps per second (env + learner) of one sequential NumPy agent."""
    stats = train(n_steps, seed, dynamics)
    return stats.steps / stats.seconds


def crosscheck_ran(n: int = 150, seed: int = 0) -> dict:
    """Feeds one random stream to ``NumpyRAN`` and to ``qran_jax.ran.fit``; compares per sample.

    Table I's eta0 = 0.3 makes the LMS chaotic on such a stream (float64 against float64, the
    round-off difference grows ~10x per 25 samples), so the stream is short. Returns the
    neuron counts, whether every insertion decision agreed, and the max |error difference|.
    """
    from qran_jax import ran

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


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="1000 agent steps")
    p.add_argument("--steps", type=int, default=None, help="agent steps (default 5000)")
    p.add_argument("--dynamics", default="kinematic,mjx", help="comma list: kinematic, mjx")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help="JSON output path")
    a = p.parse_args(argv)
    n = a.steps or (1000 if a.quick else 5000)
    check = crosscheck_ran()
    print(f"RAN cross-check vs qran_jax.ran.fit: {check}")
    rows = []
    for dyn in a.dynamics.split(","):
        s = train(n, a.seed, dyn)
        rows.append(dict(dynamics=dyn, sensing="ideal", **s._asdict(),
                         agent_steps_per_s=s.steps / s.seconds))
        print(f"  {dyn:9s}: {rows[-1]['agent_steps_per_s']:8,.0f} agent-steps/s over {n} steps "
              f"({s.episodes} episodes, {s.goals} goals, {s.neurons} neurons)")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(dict(
        benchmark="baseline_numpy", created=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        device=device_info(), ran_crosscheck=check, loadavg_1_5_15_at_end=list(os.getloadavg()),
        results=rows), indent=2) + "\n")
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
