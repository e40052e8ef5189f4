"""The batch learners (learn/batch_learners.py) and the engine's transition buffer
(batch.Replay): refits against float64 NumPy solves, the buffer against the episodes the engine
ran, the refit points, checkpoints and sweeps."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_checkpoint import resumed_after_crash

from qran_jax import cli
from qran_jax.learn import approximators, batch, batch_learners, qlearning, ran
from qran_jax.run import config as C
from qran_jax.run import engine, results

RAN = ran.RANConfig(capacity=8, input_dim=3)
BASE = qlearning.QConfig(q_form="per_action", rls_ridge=1e-2, epsilon0=0.3)
TINY = """
[experiment]
name = "tiny"
seeds = 2
train_episodes = 3
eval_poses = 2
chunk_steps = 40
trajectory_seeds = 0
controllers = ["qran"]
[env]
dynamics = "kinematic"
sensing = "ideal"
[qlearning]
approximator = "lstdq"
q_form = "per_action"
"""


def _replay(n: int, cap: int, seed: int) -> tuple[batch.Replay, dict[str, np.ndarray]]:
    """``n`` random transitions written one by one into a buffer of ``cap`` rows, in episodes
    of random lengths (some ending by a time-out, which bootstraps), and the same rows in NumPy."""
    rng = np.random.default_rng(seed)
    last = rng.uniform(size=n) < 0.15
    terminal = last & (rng.uniform(size=n) < 0.6)
    rows = {"s": rng.uniform(size=(n, 2)), "a": rng.integers(0, 2, n),
            "reward": rng.normal(size=n), "discount": np.where(terminal, 0.0, 0.99),
            "s_next": rng.uniform(size=(n, 2)), "prior_next": rng.integers(0, 2, n),
            "last": last}
    buf = batch.replay_init(cap, 2)
    for i in range(n):
        buf = batch.replay_write(buf, jnp.bool_(True), *(jnp.asarray(rows[k][i]) for k in (
            "s", "a", "reward", "discount", "s_next", "prior_next", "last")))
    return buf, rows


def _phi(s: np.ndarray, a: int) -> np.ndarray:
    """poly degree 1 per action in float64: e_a x [1, 2 s - 1]."""
    out = np.zeros(6)
    out[3 * a: 3 * a + 3] = [1.0, *(2.0 * s - 1.0)]
    return out


def _returns(rows: dict[str, np.ndarray]) -> np.ndarray:
    g, out = 0.0, np.zeros(len(rows["reward"]))
    for i in reversed(range(len(out))):
        g = rows["reward"][i] + (0.0 if rows["last"][i] else rows["discount"][i]) * g
        out[i] = g
    return out


def test_replay_keeps_the_rows_in_order_and_its_returns_stop_at_each_episode_end():
    buf, rows = _replay(40, 64, seed=0)
    data = batch.replay_transitions(buf)
    assert int(buf.count) == 40 and np.asarray(data.mask).sum() == 40
    np.testing.assert_allclose(np.asarray(data.s)[:40], rows["s"], rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(data.a)[:40], rows["a"])
    np.testing.assert_allclose(np.asarray(data.ret)[:40], _returns(rows), rtol=1e-5, atol=1e-5)


def test_a_full_replay_drops_what_is_past_its_rows_and_says_so():
    buf, rows = _replay(12, 8, seed=1)
    assert int(buf.count) == 12
    np.testing.assert_allclose(np.asarray(buf.reward), rows["reward"][:8], rtol=1e-6)
    cfg = dataclasses.replace(BASE, approximator="lstdq", replay_capacity=8)
    assert qlearning.replay_rows(cfg, 3, 100) == 8
    assert qlearning.replay_rows(dataclasses.replace(cfg, replay_capacity=0), 3, 100) == 303
    assert qlearning.replay_rows(dataclasses.replace(cfg, replay_capacity=0,
                                                     decision_period=4), 3, 100) == 78
    assert qlearning.replay_rows(dataclasses.replace(BASE, approximator="rls"), 3, 100) == 0


def _numpy_solve(name: str, rows: dict[str, np.ndarray], ridge: float, eps: float
                 ) -> np.ndarray:
    """The normal equations of each estimator, float64, one row at a time."""
    a_mat, b = np.zeros((6, 6)), np.zeros(6)
    ret = _returns(rows)
    for i in range(len(rows["a"])):
        s, a, s2 = rows["s"][i], int(rows["a"][i]), rows["s_next"][i]
        x = _phi(s, a)
        if name == "lstdq":
            nxt = (1 - eps) * _phi(s2, int(rows["prior_next"][i])) + eps * 0.5 * (
                _phi(s2, 0) + _phi(s2, 1))
            a_mat += np.outer(x, x - rows["discount"][i] * nxt)
            b += rows["reward"][i] * x
        elif name == "mc":
            a_mat += np.outer(x, x)
            b += ret[i] * x
        else:  # bc: every action's features against the one-hot action taken
            for u in (0, 1):
                a_mat += np.outer(_phi(s, u), _phi(s, u))
                b += float(u == a) * _phi(s, u)
    return np.linalg.solve(a_mat + ridge * np.eye(6), b)


@pytest.mark.parametrize("name", ["lstdq", "mc", "bc"])
def test_a_refit_over_the_replay_equals_a_float64_numpy_solve(name):
    buf, rows = _replay(50, 64, seed=2)
    config = dataclasses.replace(BASE, approximator=name)
    lrn = qlearning.LEARNERS[name]
    net = lrn.init(RAN, config, jax.random.key(0), 2)
    net = lrn.refit(RAN, config, net, batch.replay_transitions(buf))
    want = _numpy_solve(name, rows, config.rls_ridge, config.epsilon0)
    np.testing.assert_allclose(np.asarray(net.theta), want, rtol=2e-3, atol=2e-4)
    np.testing.assert_allclose(lrn.q(RAN, config, net, jnp.asarray([0.2, 0.7])),
                               [want[:3] @ [1, -0.6, 0.4], want[3:] @ [1, -0.6, 0.4]],
                               rtol=2e-3, atol=2e-4)


def test_lspi_with_no_iteration_is_lstdq_and_each_iteration_evaluates_the_last_greedy():
    buf, rows = _replay(50, 64, seed=3)
    data = batch.replay_transitions(buf)
    config = dataclasses.replace(BASE, approximator="lspi", lspi_iterations=0)
    net = qlearning.LEARNERS["lspi"].init(RAN, config, jax.random.key(0), 2)
    lspi0 = qlearning.LEARNERS["lspi"].refit(RAN, config, net, data).theta
    lstdq = qlearning.LEARNERS["lstdq"].refit(RAN, config, net, data).theta
    np.testing.assert_array_equal(lspi0, lstdq)
    one = qlearning.LEARNERS["lspi"].refit(
        RAN, dataclasses.replace(config, lspi_iterations=1), net, data).theta
    fc = approximators.features_of(config, 2)
    greedy = batch.lstdq(fc, data, config.rls_ridge, lambda c, r: batch.greedy_next(c, r, lstdq))
    np.testing.assert_allclose(one, greedy, rtol=1e-6)


def test_lms_is_the_ladders_online_estimator_step_for_step():
    buf, _ = _replay(40, 40, seed=4)
    data = batch.replay_transitions(buf)
    config = dataclasses.replace(BASE, approximator="lms", lms_lr=0.3)
    net = qlearning.init_net(RAN, config, jax.random.key(0), 2)

    def step(net, row):
        s, a, r, d, s2 = row
        return qlearning.learn(RAN, config, net, s, a, r, s2, d == 0.0, discount=d)[0], None

    net = jax.lax.scan(step, net, (data.s, data.a, data.reward, data.discount, data.s_next))[0]
    want = batch.online_q(approximators.features_of(config, 2), data, 0.3)
    np.testing.assert_allclose(net.theta, want, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("extra, says", [
    ({"approximator": "rls", "refit_every": 2}, "refit_every = 2"),
    ({"approximator": "lspi", "behaviour_after": 5}, "refit_every >= 1"),
    ({"approximator": "lstdq", "epsilon_decay": "exponential"}, "'constant'"),
    ({"approximator": "mc", "q_form": "joint"}, "'per_action'"),
])
def test_batch_learners_refuse_what_does_not_apply(extra, says):
    with pytest.raises(ValueError, match=says):
        dataclasses.replace(BASE, **extra)


def _tiny(tmp_path: Path, *sets: str) -> C.Config:
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    return C.load(path, list(sets))


def test_the_engines_replay_holds_every_transition_it_trained_on(tmp_path):
    cfg = _tiny(tmp_path)
    prog = engine.build(cfg)
    group = prog.groups[0]
    setups = prog.setups(group)
    agents = prog.train(group, setups)
    steps = np.asarray(agents.log.steps)[:2].sum(-1)
    np.testing.assert_array_equal(np.asarray(agents.replay.count)[:2], steps)
    last = np.asarray(agents.replay.last)[:2]
    assert list(last.sum(-1)) == [3, 3]  # one episode end per episode
    held = _tiny(tmp_path, "qlearning.decision_period=4")
    prog = engine.build(held)
    agents = prog.train(prog.groups[0], prog.setups(prog.groups[0]))
    decisions = -(-np.asarray(agents.log.steps)[:2] // 4)  # each episode's options
    np.testing.assert_array_equal(np.asarray(agents.replay.count)[:2], decisions.sum(-1))


def test_refit_points_change_no_number_while_the_behaviour_is_the_priors(tmp_path):
    """The behaviour of eq. (3) does not read Q, so solving after every episode as well
    leaves the data, and so the final solve, as they are; only the training-time health
    counters, which read Q as it was at each step, see the earlier solves."""
    plain = results.metrics_arrays(engine.run(_tiny(tmp_path), progress=False))
    every = _tiny(tmp_path, "qlearning.refit_every=1")
    assert engine.build(every).waits(engine.build(every).groups[0]) == (1, 2)
    again = results.metrics_arrays(engine.run(every, progress=False))
    moved = [k for k in plain if not np.array_equal(
        plain[k], again[k], equal_nan=plain[k].dtype.kind == "f")]
    assert moved == ["health_max_abs_q_train"] or set(moved) == {
        "health_max_abs_q_train", "health_q_outside_train"}, moved


def test_behaviour_after_acts_on_the_solve_of_the_refit_point(tmp_path):
    plain = engine.run(_tiny(tmp_path), progress=False)
    own = engine.run(_tiny(tmp_path, "qlearning.refit_every=1", "qlearning.behaviour_after=2"),
                     progress=False)
    a, b = np.asarray(plain.train.steps), np.asarray(own.train.steps)
    np.testing.assert_array_equal(a[..., :2], b[..., :2])  # the prior's first two episodes
    assert not np.array_equal(a[..., 2], b[..., 2])  # then its own greedy policy


def test_a_batch_learner_resumed_from_a_checkpoint_is_bit_identical(tmp_path):
    cfg = _tiny(tmp_path)
    reference = results.metrics_arrays(engine.run(cfg, progress=False))
    resumed = resumed_after_crash(cfg, tmp_path / "run.ckpt", 5)
    got = results.metrics_arrays(resumed)
    for k in reference:
        np.testing.assert_array_equal(reference[k], got[k], err_msg=k)


def test_a_sweep_over_a_batch_learners_ridge_is_one_compiled_program(tmp_path):
    path = tmp_path / "sweep.toml"
    path.write_text(TINY + '[sweep]\n"qlearning.rls_ridge" = [1e-3, 1e-1]\n'
                    '"qlearning.epsilon0" = [0.1, 0.3]\n')
    prog = engine.build(C.load(path))
    assert len(prog.groups) == 1 and len(prog.labels) == 4
    before = engine.refit_batch._jitted._cache_size()
    res = prog.run(progress=False)
    assert engine.refit_batch._jitted._cache_size() <= before + 1
    rates = np.asarray(res.eval["qran"].success).mean(axis=(1, 2))
    assert rates.shape == (4,)


@pytest.mark.slow  # ~80 s: a compile per learner
def test_qran_run_trains_every_learner_of_the_registry(tmp_path, capsys):
    path = tmp_path / "tiny.toml"
    path.write_text(TINY.replace('approximator = "lstdq"\n', "").replace(
        'q_form = "per_action"\n', ""))
    for name in qlearning.LEARNERS:
        per_action = name in qlearning.TRANSITION_LEARNERS
        args = ["run", str(path), "--quiet", "--out", str(tmp_path / name),
                "--set", f"qlearning.approximator={name}", "--set", "ran.capacity=8",
                "--set", "experiment.eval_at=[1, 2]"]
        if per_action:
            args += ["--set", "qlearning.q_form=per_action"]
        assert cli.main(args) == 0, name
        with np.load(tmp_path / name / "metrics.npz") as z:
            assert "curve_qran_success" in z.files, name
    assert set(batch_learners.LEARNERS) <= set(qlearning.LEARNERS)


def test_a_behaviour_that_falls_back_on_the_prior_beyond_any_gap_is_the_priors(tmp_path):
    plain = engine.run(_tiny(tmp_path), progress=False)
    kept = engine.run(_tiny(tmp_path, "qlearning.refit_every=1", "qlearning.behaviour_after=1",
                            "qlearning.behaviour_fallback=true",
                            "qlearning.fallback_margin=1e6"), progress=False)
    np.testing.assert_array_equal(np.asarray(plain.train.steps), np.asarray(kept.train.steps))
    with pytest.raises(ValueError, match="behaviour_after >= 1"):
        dataclasses.replace(BASE, behaviour_fallback=True)
