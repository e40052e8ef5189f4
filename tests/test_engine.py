"""The engine and the agent: reference equivalence, reproducibility, sweeps, sharding, pinned run."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qran_jax.run import agent, cpu_target, engine
from qran_jax.run import config as C
from qran_jax.tasks import docking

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
        for mu, sg, w in zip(self.mu, self.sigma, self.w, strict=True):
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
                for k, (mu, sg, w) in enumerate(zip(self.mu, self.sigma, self.w, strict=True)):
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
        setup = engine.make_setups([agent.condition_of(cfg)], 1, cfg.experiment.root_seed)
        setup = jax.tree.map(lambda x: jnp.asarray(x[0]), setup)
        setup = engine.with_keys(setup)
        learner = agent.init_agent(setup, 1, False)
        step = jax.jit(lambda a: agent.train_step(setup, a, 1))
        r = cfg.ran
        ref = NumpyQRAN(r.eta0, r.tau, r.d_min, r.d_max, r.err_threshold, r.rho, r.kappa,
                        cfg.qlearning.gamma, cfg.qlearning.actions)
        env_state, obs = learner.env_state, np.asarray(learner.obs)
        env_step = jax.jit(lambda st, v: docking.step(jax.random.key(0), st, v, setup.cond.env))
        for t in range(cfg.env.t_max):
            s = np.asarray(docking.learner_input(jnp.asarray(obs), setup.cond.env))
            v = 0.25 * obs[1] + 0.35 * obs[2]  # eq. (15), the prior; epsilon = 0
            a = 0 if abs(v + 8.0) <= abs(v - 8.0) else 1
            obs2, env_state, rew, term, trunc, _ = env_step(env_state, cfg.qlearning.actions[a])
            obs2 = np.asarray(obs2)
            s2 = np.asarray(docking.learner_input(jnp.asarray(obs2), setup.cond.env))
            ref.learn(s, a, float(rew), s2, bool(term))
            learner = step(learner)
            net = learner.net
            assert int(net.count) == len(ref.mu), f"step {t}: neuron count"
            np.testing.assert_allclose(np.asarray(net.weights[: len(ref.w)]), ref.w, atol=1e-9)
            np.testing.assert_allclose(float(net.bias), ref.b, atol=1e-9)
            np.testing.assert_allclose(np.asarray(net.centers[: len(ref.mu)]), ref.mu, atol=1e-9)
            if bool(term) or bool(trunc):
                assert int(learner.episode) == 1 and int(learner.log.steps[0]) == t + 1
                break
            np.testing.assert_allclose(np.asarray(learner.obs), obs2, atol=1e-9)
            obs = obs2
        else:
            pytest.fail("episode did not end")
        assert t > 50  # a real episode, not a one-step failure


def _train_arrays(res: engine.Results) -> dict[str, np.ndarray]:
    return {k: np.asarray(v) for k, v in res.train._asdict().items()}


def test_same_seed_same_numbers_and_independent_of_batch():
    small = engine.run(small_config(seeds=2), progress=False)
    compiled = engine.eval_batch._jitted._cache_size()
    # another subset of the controllers: the same evaluation program (agent.program_names)
    again = engine.run(small_config("experiment.controllers=['qran']", seeds=2), progress=False)
    assert engine.eval_batch._jitted._cache_size() == compiled
    big = engine.run(small_config(seeds=5), progress=False)
    for k, v in _train_arrays(small).items():
        np.testing.assert_array_equal(v, _train_arrays(again)[k], err_msg=k)
        np.testing.assert_array_equal(v, _train_arrays(big)[k][:, :2], err_msg=k)
    assert list(again.eval) == ["qran"]
    np.testing.assert_array_equal(small.eval["qran"].steps, again.eval["qran"].steps)
    for name, o in small.eval.items():
        np.testing.assert_array_equal(np.asarray(o.steps), np.asarray(big.eval[name].steps)[:, :2])
    assert small.train.steps.shape == (1, 2, 2)


def test_reuse_cuts_a_finished_group_to_a_fresh_runs_numbers():
    """A group cut from a run that evaluated more controllers and kept more trajectory seeds
    equals the same group run afresh, to the bit; the agreement, whose states are "linear"'s
    where it is evaluated, is probed again on "qran"'s."""
    def first_group(*sets):
        program = engine.build(small_config(*sets, seeds=2))
        return program, program.groups[0]

    wide, group = first_group("experiment.trajectory_seeds=2")  # linear and qran
    done = wide.run_group(group)
    narrow, group = first_group("experiment.controllers=['qran']")  # one trajectory seed
    fresh, cut = narrow.run_group(group), narrow.reuse(group, done, 2)
    assert list(cut.outcomes) == list(cut.trajectories) == ["qran"]
    for name, (a, b) in {"log": (fresh.log, cut.log), "outcomes": (fresh.outcomes, cut.outcomes),
                         "trajectories": (fresh.trajectories, cut.trajectories),
                         "probe": (fresh.probe, cut.probe), "nets": (fresh.nets, cut.nets)}.items():
        assert jax.tree.structure(a) == jax.tree.structure(b), name
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=name)
    assert cut.probe["agreement"].shape == (1,) and done.probe["agreement"].shape == (2,)


def test_program_names_add_what_every_run_of_the_prior_has():
    assert agent.program_names(["linear_discrete", "qran"], "linear") == \
        agent.program_names(["qran", "linear"], "linear") == ("linear", "linear_discrete", "qran")
    assert agent.program_names(["qran"], "none") == ("qran",)
    assert agent.program_names(["qran_fallback"], "ran") == (
        "qran", "qran_fallback", "ran", "ran_discrete")


# seven runs (~20 s); test_same_seed_same_numbers_and_independent_of_batch keeps the batch
# independence in the unit suite
@pytest.mark.slow
def test_sweep_grid_equals_separate_runs():
    sweep = ["sweep.ran.eta0=[0.1, 0.3]", "sweep.qlearning.epsilon0=[0.0, 0.1, 0.2]"]
    grid = engine.run(small_config(*sweep, seeds=2), progress=False)
    assert len(grid.labels) == 6
    for c, labels in enumerate(grid.labels):
        sets = [f"{k}={v}" for k, v in labels.items()]
        alone = engine.run(small_config(*sets, seeds=2), progress=False)
        for k, v in _train_arrays(alone).items():
            np.testing.assert_array_equal(v[0], _train_arrays(grid)[k][c], err_msg=f"{labels} {k}")


SHARDED = textwrap.dedent("""
    import json, sys
    import jax
    jax.config.update("jax_num_cpu_devices", 4)
    import numpy as np
    from qran_jax.run import config as C, engine
    assert jax.device_count() == 4
    cfg = C.load(sys.argv[1], json.loads(sys.argv[2]))
    res = engine.run(cfg, progress=False)
    out = {k: np.asarray(v).tolist() for k, v in res.train._asdict().items()}
    out["eval_steps"] = np.asarray(res.eval["qran"].steps).tolist()
    print(json.dumps(out))
""")


def test_four_devices_equal_one_device():
    # 5 agents padded to 8 over 4 devices; on one device, the program of
    # test_same_seed_same_numbers_and_independent_of_batch's 5 seeds
    sets = [*SMALL, "experiment.seeds=5"]
    proc = subprocess.run(
        [sys.executable, "-c", SHARDED, str(ROOT / "configs" / "quickstart.toml"), json.dumps(sets)],
        capture_output=True, text=True, timeout=600, cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    sharded = json.loads(proc.stdout.strip().splitlines()[-1])
    single = engine.run(C.load(ROOT / "configs" / "quickstart.toml", sets), progress=False)
    for k, v in _train_arrays(single).items():
        np.testing.assert_array_equal(v, np.asarray(sharded[k]), err_msg=k)
    np.testing.assert_array_equal(np.asarray(single.eval["qran"].steps), sharded["eval_steps"])


# A small run pinned on the CPU backend: refactors and performance work must leave every array
# unchanged. Camera sensing and the supervised controller are on, so the image pipeline, the
# demonstration and the fit are pinned too. tests/data/pinned_run_float64.npz holds the run in
# float64, written by commit e585607 (whose float32 arrays were those of 0f3a59e, before the
# engine split); tests/data/pinned_run.npz holds the float32 run, written again when the reset
# left the agent step (reset_batch): XLA then fused the step differently and rounded a few float32
# sums otherwise, while the float64 arrays stayed bit-identical to e585607's. Trajectories are
# compared where their masks say the episode ran: one evaluation program for every controller
# (eval_batch) leaves the steps after an episode's end empty.
#
# The floats depend on the program XLA:CPU writes, so on the jaxlib version and the instruction
# set it compiles for (qran_jax.run.cpu_target: AVX2 on every x86-64 unless QRAN_CPU_ISA says
# otherwise). tests/data/pinned_run.json names the cpu_target key each pin was written under;
# a host of that key must match every array to the bit. A host of another key (another jaxlib,
# an ARM CPU, another cap) still checks the outcomes that no instruction set tried has moved
# (STABLE: SSE4.2, AVX, AVX2 and AVX-512 give the same), and warns that the rest went unchecked.
PINNED = [
    "experiment.seeds=3", "experiment.train_episodes=3", "experiment.eval_poses=2",
    "experiment.chunk_steps=400", "experiment.trajectory_seeds=1",
    "experiment.controllers=['linear', 'ran', 'qran']", "env.sensing='camera'",
    "env.dynamics='kinematic'", "ran.capacity=64", "supervised.demo_steps=600",
]
PIN_FILES = {"float32": "pinned_run.npz", "float64": "pinned_run_float64.npz"}
# The linear controller's outcomes, and the training episodes' lengths and goals (the prior and
# the seed's draws choose the behaviour, not the learner's floats).
STABLE = ("eval_linear_success", "eval_linear_steps", "traj_linear_mask", "train_success",
          "train_steps")


def run_arrays(res: engine.Results) -> dict[str, np.ndarray]:
    """Every array of a run, named as in metrics.npz."""
    arrays = {f"train_{k}": np.asarray(v) for k, v in res.train._asdict().items()}
    for c, o in res.eval.items():
        arrays.update({f"eval_{c}_{k}": np.asarray(v) for k, v in o._asdict().items()})
    for c, (traj, mask) in res.trajectories.items():
        arrays[f"traj_{c}"], arrays[f"traj_{c}_mask"] = traj, mask
    return arrays


def pinned_arrays(dtype: str) -> dict[str, np.ndarray]:
    """The pinned run in ``dtype``, computed on this host."""
    sets = PINNED + [f"ran.dtype='{dtype}'", f"supervised_ran.dtype='{dtype}'"]
    return run_arrays(engine.run(C.load(ROOT / "configs" / "quickstart.toml", sets),
                                 progress=False))


def pin_mismatches(got: dict[str, np.ndarray], pinned, names) -> list[str]:
    """The ``names`` whose arrays differ from the pin's (trajectories where the mask is set)."""
    bad = []
    for name in names:
        a, b = got[name], pinned[name]
        if name.startswith("traj_") and not name.endswith("_mask"):
            # Rows after an episode's end are not part of the result (their masks are pinned).
            keep = pinned[f"{name}_mask"][..., None]
            a, b = np.where(keep, a, 0), np.where(keep, b, 0)
        if a.shape != b.shape or not np.array_equal(a, b):
            bad.append(f"{name}: {np.sum(a != b) if a.shape == b.shape else 'shape'} differ")
    return bad


@pytest.mark.parametrize("dtype", ["float32", pytest.param("float64", marks=pytest.mark.slow)])
def test_pinned_run_is_bit_identical(dtype):
    pinned = np.load(ROOT / "tests" / "data" / PIN_FILES[dtype])
    written = json.loads((ROOT / "tests" / "data" / "pinned_run.json").read_text())[
        PIN_FILES[dtype]]
    got = pinned_arrays(dtype)
    assert sorted(got) == sorted(pinned.files)
    assert pinned["train_steps"].min() > 50  # real episodes, not one-step failures
    host = cpu_target.fingerprint()["key"]
    names = pinned.files if host == written["key"] else STABLE
    assert pin_mismatches(got, pinned, names) == []
    if host != written["key"]:
        warnings.warn(f"{PIN_FILES[dtype]} was written under '{written['key']}' and this host "
                      f"is '{host}': only {', '.join(STABLE)} were compared", stacklevel=1)


@pytest.mark.slow  # two pinned runs in subprocesses, about 60 s
def test_stable_outcomes_hold_under_another_instruction_set():
    """What a host of no pin's key checks is what another instruction set leaves alone, and
    the full check would catch that instruction set's rounding (so the cap matters)."""
    if not cpu_target.is_x86():
        pytest.skip("XLA names instruction sets of x86-64 only")
    code = textwrap.dedent("""
        import json, sys
        sys.path.insert(0, "tests")
        import test_engine as T
        from qran_jax.run import cpu_target
        got = T.pinned_arrays("float32")
        pinned = T.np.load("tests/data/pinned_run.npz")
        print(json.dumps({"key": cpu_target.fingerprint()["key"],
                          "stable": T.pin_mismatches(got, pinned, T.STABLE),
                          "all": T.pin_mismatches(got, pinned, pinned.files)}))
    """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=600, cwd=ROOT, env={**os.environ, cpu_target.ENV_VAR: "SSE4_2"})
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert "SSE4_2" in out["key"]
    assert out["stable"] == []
    assert out["all"] != []  # SSE4.2's float32 sums round otherwise: the full pin sees it


def test_program_groups_by_compile_structure():
    cfg = small_config("sweep.ran.eta0=[0.1, 0.3]", "sweep.ran.capacity=[32, 64]",
                       "sweep.controller.k_beta=[0.35, 0.5]", seeds=2)
    program = engine.build(cfg)
    assert len(program.labels) == 8 and program.n_agents == 16
    # capacity is static: two groups of four (eta0 and k_beta traced), in label order
    assert [len(g.indices) for g in program.groups] == [4, 4]
    assert sorted(i for g in program.groups for i in g.indices) == list(range(8))
    for g in program.groups:
        caps = {program.labels[i]["ran.capacity"] for i in g.indices}
        assert len(caps) == 1 and all(c.ran.capacity in caps for c in g.conditions)
    assert not any(g.needs_supervised for g in program.groups)


def test_controller_gains_reach_the_linear_controller():
    """A swept k_alpha changes the linear controller's evaluation; the default equals eq. (15)."""
    sets = ["experiment.train_episodes=0", "experiment.controllers=['linear']",
            "experiment.trajectory_seeds=1", "sweep.controller.k_alpha=[0.25, 0.6]"]
    res = engine.run(small_config(*sets, seeds=1), progress=False)
    traj, mask = res.trajectories["linear"]
    for c, k_alpha in enumerate((0.25, 0.6)):
        rows = traj[c, 0, 0][mask[c, 0, 0]]
        # v_rot at step t is computed from the observation after step t - 1 (alpha, beta columns)
        expected = k_alpha * rows[:-1, 3] + 0.35 * rows[:-1, 4]
        np.testing.assert_allclose(rows[1:, 5], expected, rtol=1e-5, atol=1e-5)
    assert not np.array_equal(traj[0, 0, 0], traj[1, 0, 0])


def _all_arrays(res: engine.Results) -> dict[str, np.ndarray]:
    return {**run_arrays(res), **{f"probe_{k}": np.asarray(v) for k, v in res.probe.items()}}


@pytest.mark.slow  # ~55 s; test_checkpoint's growing-slots resume covers the mechanism in the suite
def test_growing_slots_match_full_capacity():
    """Buffers that start at 32 slots and double (a chunk is run again after an overflow) give
    the run of buffers that hold ran.capacity = 256 from the start, up to rounding: in float64
    every count, step and outcome is equal and every float close. The centres stay put: the
    gradient step of eq. (10) amplifies a difference of 1e-18 to 1e-6 within 300 steps here."""
    sets = ["experiment.train_episodes=4", "ran.capacity=256",
            "experiment.chunk_steps=300", "experiment.controllers=['linear', 'qran']",
            "ran.err_threshold=0.003", "ran.d_min=0.005",  # many neurons: they outgrow 32 slots
            "ran.dtype='float64'", "ran.center_step='none'"]
    full = engine.run(small_config(*sets), progress=False)
    program = engine.build(small_config(*sets, "experiment.start_capacity=32"))
    slots_in, slots_out, chunk = [], [], program.chunk

    def spy(setups, agents, until=None):
        slots_in.append(agents.net.weights.shape[-1])
        out = chunk(setups, agents, until)
        slots_out.append(int(np.max(np.asarray(out.net.count))))
        return out

    object.__setattr__(program, "chunk", spy)
    grown = program.run(progress=False)
    assert slots_in[0] == 32 and slots_in == sorted(slots_in) and slots_in[-1] == 256
    reruns = [i for i in range(1, len(slots_in)) if slots_out[i - 1] > slots_in[i - 1]]
    assert reruns and all(slots_in[i] == 2 * slots_in[i - 1] for i in reruns)
    assert int(grown.train.neurons.max()) > 128
    a, b = _all_arrays(full), _all_arrays(grown)
    assert sorted(a) == sorted(b)
    for name in a:
        if np.issubdtype(a[name].dtype, np.floating):
            np.testing.assert_allclose(a[name], b[name], rtol=1e-9, atol=1e-9, err_msg=name)
        else:
            np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def test_working_slots():
    assert engine.working_slots(0, 64, 512) == 64
    assert engine.working_slots(0, 64, 16) == 16
    assert engine.working_slots(48, 64, 512) == 64
    assert engine.working_slots(49, 64, 512) == 128
    assert engine.working_slots(49, 64, 100) == 100


@pytest.mark.slow  # ~30 s
@pytest.mark.skipif(jax.default_backend() != "cpu", reason="cpu_tuning is for XLA:CPU")
def test_growing_slots_are_bit_identical_in_float32():
    """Buffers that start at 32 slots and double give every array of the run in full buffers of
    256, in float32: without YNNPACK's fusions (``cpu_tuning``), whose sums rounded by length,
    the padded slots' exact zeros change nothing. With them (QRAN_CPU_TUNING=0) the Q-RAN
    arrays differ."""
    sets = ["experiment.train_episodes=4", "ran.capacity=256", "ran.err_threshold=0.003",
            "ran.d_min=0.005", "experiment.controllers=['linear', 'qran']"]
    full = _all_arrays(engine.run(small_config(*sets, "experiment.start_capacity=0", seeds=8),
                                  progress=False))
    grown = _all_arrays(engine.run(small_config(*sets, "experiment.start_capacity=32", seeds=8),
                                   progress=False))
    assert full["train_neurons"].max() > 64  # the nets outgrew 32 and 64 slots
    assert sorted(full) == sorted(grown)
    for name in full:
        np.testing.assert_array_equal(full[name], grown[name], err_msg=name)


@pytest.mark.slow  # 45-75 s each; the unit suite's pinned run takes the every-agent path
@pytest.mark.parametrize("sensing", ["ideal", "camera"])
def test_reset_of_ended_episodes_only_is_exact(sensing, monkeypatch):
    """Resets gathered for at most 1 agent a step (and for all when more end) give the arrays
    of resets computed for every agent at every step."""
    sets = [f"env.sensing='{sensing}'", "experiment.train_episodes=3", "env.t_max=330",
            "env.start_distance_m=0.8"]
    monkeypatch.setattr(engine, "reset_slots", lambda batch: batch)
    jax.clear_caches()
    every = _all_arrays(engine.run(small_config(*sets, seeds=16), progress=False))
    monkeypatch.setattr(engine, "reset_slots", lambda batch: 1)
    jax.clear_caches()
    some = _all_arrays(engine.run(small_config(*sets, seeds=16), progress=False))
    ends = np.cumsum(every["train_steps"][0], axis=1)  # [seeds, episodes] steps of each end
    _, per_step = np.unique(ends, return_counts=True)
    assert (per_step == 1).any() and (per_step > 1).any()  # both paths of reset_batch ran
    for name in every:
        np.testing.assert_array_equal(every[name], some[name], err_msg=name)
