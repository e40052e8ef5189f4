"""The experiment engine: reference equivalence, reproducibility, sweeps, sharding."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qran_jax import config as C
from qran_jax import envs, experiment

ROOT = Path(__file__).resolve().parents[1]
SMALL = [
    "experiment.train_episodes=2", "experiment.eval_poses=2", "experiment.chunk_steps=300",
    "experiment.trajectory_seeds=1", "env.sensing='ideal'", "env.dynamics='kinematic'",
    "ran.capacity=64",
]


def small_config(*extra: str, seeds: int = 3) -> C.Config:
    return C.load(ROOT / "configs" / "quickstart.toml", [*SMALL, f"experiment.seeds={seeds}", *extra])


# ---------------------------------------------------------------------------------------------
# An independent plain-Python / NumPy float64 Q-RAN (Section III), written from the paper.


class NumpyQRAN:
    """Gaussian RAN (eq. 1 width form, |delta| test, gradient centres, Platt decay) + Q-learning."""

    def __init__(self, eta, tau, d_min, d_max, thr, rho, kappa, gamma, actions):
        self.eta, self.tau, self.d_min, self.d_max = eta, tau, d_min, d_max
        self.thr, self.rho, self.kappa, self.gamma = thr, rho, kappa, gamma
        self.u = (np.asarray(actions) - min(actions)) / (max(actions) - min(actions))
        self.mu, self.sigma, self.w, self.b, self.n = [], [], [], 0.0, 0

    def q(self, x):
        out = self.b
        for mu, sg, w in zip(self.mu, self.sigma, self.w):
            out += w * np.exp(-np.sum((x - mu) ** 2) / (self.rho * sg**2))
        return out

    def q_all(self, s):
        return np.array([self.q(np.append(s, u)) for u in self.u])

    def learn(self, s, a, r, s_next, terminal):
        target = r + (0.0 if terminal else self.gamma * self.q_all(s_next).max())
        x = np.append(s, self.u[a])
        delta = target - self.q(x)
        d = max(self.d_max * np.exp(-self.n / self.tau), self.d_min)
        if not self.mu:
            self.mu, self.sigma, self.w, self.b = [x], [self.kappa * self.d_max], [0.0], self.b + delta
        else:
            dist = min(np.linalg.norm(x - mu) for mu in self.mu)
            if abs(delta) > self.thr and dist > d:
                self.mu.append(x), self.sigma.append(self.kappa * dist), self.w.append(delta)
            else:
                new_mu = []
                for k, (mu, sg, w) in enumerate(zip(self.mu, self.sigma, self.w)):
                    s2 = self.rho * sg**2
                    phi = np.exp(-np.sum((x - mu) ** 2) / s2)
                    new_mu.append(mu + self.eta * delta * w * phi * 2 * (x - mu) / s2)
                    self.w[k] = w + self.eta * delta * phi
                self.mu, self.b = new_mu, self.b + self.eta * delta
        self.n += 1
        return delta


def test_first_episode_matches_plain_python_reference():
    """Exploration 0, fixed start: each engine step equals the NumPy reference step."""
    with jax.enable_x64(True):
        cfg = small_config("qlearning.epsilon0=0.0", "ran.dtype='float64'", seeds=1)
        setup = experiment.make_setups(
            [experiment._condition_parts(cfg)], 1, cfg.experiment.root_seed)
        setup = jax.tree.map(lambda x: jnp.asarray(x[0]), setup)
        setup = experiment._with_keys(setup)
        agent = experiment.init_agent(setup, 1, False)
        step = jax.jit(lambda a: experiment._train_step(setup, a, 1))
        r = cfg.ran
        ref = NumpyQRAN(r.eta0, r.tau, r.d_min, r.d_max, r.err_threshold, r.rho, r.kappa,
                        cfg.qlearning.gamma, cfg.qlearning.actions)
        env_state, obs = agent.env_state, np.asarray(agent.obs)
        env_step = jax.jit(lambda st, v: envs.step(jax.random.key(0), st, v, setup.env))
        for t in range(cfg.env.t_max):
            s = np.asarray(envs.learner_input(jnp.asarray(obs), setup.env))
            v = 0.25 * obs[1] + 0.35 * obs[2]  # eq. (15), the prior; epsilon = 0
            a = 0 if abs(v + 8.0) <= abs(v - 8.0) else 1
            obs2, env_state, rew, term, trunc, _ = env_step(env_state, cfg.qlearning.actions[a])
            obs2 = np.asarray(obs2)
            s2 = np.asarray(envs.learner_input(jnp.asarray(obs2), setup.env))
            ref.learn(s, a, float(rew), s2, bool(term))
            agent = step(agent)
            net = agent.net
            assert int(net.count) == len(ref.mu), f"step {t}: neuron count"
            np.testing.assert_allclose(np.asarray(net.weights[: len(ref.w)]), ref.w, atol=1e-9)
            np.testing.assert_allclose(float(net.bias), ref.b, atol=1e-9)
            np.testing.assert_allclose(np.asarray(net.centers[: len(ref.mu)]), ref.mu, atol=1e-9)
            if bool(term) or bool(trunc):
                assert int(agent.episode) == 1 and int(agent.log.steps[0]) == t + 1
                break
            np.testing.assert_allclose(np.asarray(agent.obs), obs2, atol=1e-9)
            obs = obs2
        else:
            pytest.fail("episode did not end")
        assert t > 50  # a real episode, not a one-step failure


def _train_arrays(res: experiment.Results) -> dict[str, np.ndarray]:
    return {k: np.asarray(v) for k, v in res.train._asdict().items()}


def test_same_seed_same_numbers_and_independent_of_batch():
    small = experiment.run(small_config(seeds=2), progress=False)
    again = experiment.run(small_config(seeds=2), progress=False)
    big = experiment.run(small_config(seeds=5), progress=False)
    for k, v in _train_arrays(small).items():
        np.testing.assert_array_equal(v, _train_arrays(again)[k], err_msg=k)
        np.testing.assert_array_equal(v, _train_arrays(big)[k][:, :2], err_msg=k)
    for name, o in small.eval.items():
        np.testing.assert_array_equal(np.asarray(o.steps), np.asarray(big.eval[name].steps)[:, :2])
    assert small.train.steps.shape == (1, 2, 2)


def test_sweep_grid_equals_separate_runs():
    sweep = ["sweep.ran.eta0=[0.1, 0.3]", "sweep.qlearning.epsilon0=[0.0, 0.1, 0.2]"]
    grid = experiment.run(small_config(*sweep, seeds=2), progress=False)
    assert len(grid.labels) == 6
    for c, labels in enumerate(grid.labels):
        sets = [f"{k}={v}" for k, v in labels.items()]
        alone = experiment.run(small_config(*sets, seeds=2), progress=False)
        for k, v in _train_arrays(alone).items():
            np.testing.assert_array_equal(v[0], _train_arrays(grid)[k][c], err_msg=f"{labels} {k}")


SHARDED = textwrap.dedent("""
    import json, sys
    import jax
    jax.config.update("jax_num_cpu_devices", 4)
    import numpy as np
    from qran_jax import config as C, experiment
    assert jax.device_count() == 4
    cfg = C.load(sys.argv[1], json.loads(sys.argv[2]))
    res = experiment.run(cfg, progress=False)
    out = {k: np.asarray(v).tolist() for k, v in res.train._asdict().items()}
    out["eval_steps"] = np.asarray(res.eval["qran"].steps).tolist()
    print(json.dumps(out))
""")


def test_four_devices_equal_one_device():
    sets = [*SMALL, "experiment.seeds=6"]  # 6 agents padded to 8 over 4 devices
    proc = subprocess.run(
        [sys.executable, "-c", SHARDED, str(ROOT / "configs" / "quickstart.toml"), json.dumps(sets)],
        capture_output=True, text=True, timeout=600, cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    sharded = json.loads(proc.stdout.strip().splitlines()[-1])
    single = experiment.run(C.load(ROOT / "configs" / "quickstart.toml", sets), progress=False)
    for k, v in _train_arrays(single).items():
        np.testing.assert_array_equal(v, np.asarray(sharded[k]), err_msg=k)
    np.testing.assert_array_equal(np.asarray(single.eval["qran"].steps), sharded["eval_steps"])
