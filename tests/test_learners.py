"""The learner protocol (learn/learner.py) and its learners beside the RAN (learn/approximators.py):
the registry, and recursive least-squares TD against float64 NumPy references."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qran_jax import cli
from qran_jax.learn import approximators, batch, qlearning, ran, ran_rls
from qran_jax.learn import features as feat

RAN = ran.RANConfig(capacity=8, input_dim=3)
RLS_Q = qlearning.QConfig(approximator="rls", q_form="per_action", rls_ridge=1e-2)


def test_every_approximator_is_one_learner_of_the_registry():
    assert set(qlearning.APPROXIMATORS) == set(qlearning.LEARNERS)
    for name, lrn in qlearning.LEARNERS.items():
        assert (lrn.fit is None) != (lrn.observe is None), name  # one kind of step


def _transitions(n: int, seed: int, terminal: bool) -> batch.Transitions:
    rng = np.random.default_rng(seed)
    s, s_next = rng.uniform(size=(n, 2)), rng.uniform(size=(n, 2))
    disc = np.zeros(n) if terminal else np.where(rng.uniform(size=n) < 0.2, 0.0, 0.99)
    return batch.Transitions(
        s=jnp.asarray(s, jnp.float32), a=jnp.asarray(rng.integers(0, 2, n), jnp.int32),
        reward=jnp.asarray(rng.normal(size=n), jnp.float32), discount=jnp.asarray(disc,
                                                                                  jnp.float32),
        s_next=jnp.asarray(s_next, jnp.float32), prior_next=jnp.zeros(n, jnp.int32),
        ret=jnp.zeros(n, jnp.float32), mask=jnp.ones(n, bool))


def _phi(s: np.ndarray, a: int) -> np.ndarray:
    """poly degree 1 per action in float64: e_a x [1, 2 s - 1]."""
    out = np.zeros(6)
    out[3 * a: 3 * a + 3] = [1.0, *(2.0 * s - 1.0)]
    return out


def _numpy_rls(data: batch.Transitions, ridge: float) -> np.ndarray:
    """Bradtke and Barto's recursive LSTD of the greedy policy, float64, one row at a time."""
    inv, b = np.eye(6) / ridge, np.zeros(6)
    for s, a, r, d, s2 in zip(*(np.asarray(x, np.float64) for x in (
            data.s, data.a, data.reward, data.discount, data.s_next)), strict=True):
        x = _phi(s, int(a))
        theta = inv @ b
        nxt = max((_phi(s2, u) for u in (0, 1)), key=lambda f: f @ theta)  # ties: the first
        u = x - d * nxt
        inv = inv - np.outer(inv @ x, u @ inv) / (1.0 + u @ inv @ x)
        b = b + r * x
    return inv @ b


def _through_learn(data: batch.Transitions, config: qlearning.QConfig) -> jax.Array:
    """The transitions through ``qlearning.learn``, one after another, as the engine steps."""
    net = qlearning.init_net(RAN, config, jax.random.key(0), 2)

    def step(net, row):
        s, a, r, d, s2 = row
        net, _ = qlearning.learn(RAN, config, net, s, a, r, s2, d == 0.0, discount=d)
        return net, None

    net = jax.lax.scan(step, net, (data.s, data.a, data.reward, data.discount, data.s_next))[0]
    return net.rls.inv @ net.rls.b


def test_rls_in_order_equals_a_float64_numpy_recursion():
    data = _transitions(60, seed=1, terminal=False)
    want = _numpy_rls(data, RLS_Q.rls_ridge)
    np.testing.assert_allclose(_through_learn(data, RLS_Q), want, rtol=2e-3, atol=2e-4)
    cfg = approximators.features_of(RLS_Q, 2)
    np.testing.assert_allclose(batch.rls_q(cfg, data, RLS_Q.rls_ridge), want, rtol=2e-3,
                               atol=2e-4)


def test_rls_on_terminal_transitions_is_the_ridge_solve_lstd_gives():
    """With every s' terminal there is no bootstrap: RLS, LSTD and ridge regression agree."""
    data = _transitions(40, seed=2, terminal=True)
    phi = np.stack([_phi(np.asarray(s, np.float64), int(a)) for s, a in zip(data.s, data.a,
                                                                             strict=True)])
    ridge = RLS_Q.rls_ridge
    want = np.linalg.solve(phi.T @ phi + ridge * np.eye(6),
                           phi.T @ np.asarray(data.reward, np.float64))
    np.testing.assert_allclose(_through_learn(data, RLS_Q), want, rtol=1e-3, atol=1e-4)
    lstd = batch.lstdq(approximators.features_of(RLS_Q, 2), data, ridge,
                       lambda c, rows: batch.greedy_next(c, rows, jnp.zeros(6)))
    np.testing.assert_allclose(lstd, want, rtol=1e-3, atol=1e-4)


def test_rls_q_values_and_stats():
    net = qlearning.init_net(RAN, RLS_Q, jax.random.key(0), 2)
    s = jnp.asarray([0.3, 0.8])
    np.testing.assert_array_equal(qlearning.q_values(RAN, net, RLS_Q, s), [0.0, 0.0])
    net, info = qlearning.learn(RAN, RLS_Q, net, s, jnp.asarray(1), jnp.asarray(1.0), s,
                                jnp.asarray(True))
    assert float(info.td_error) == 1.0 and not bool(info.inserted)
    q = qlearning.q_values(RAN, net, RLS_Q, s)
    theta = net.rls.inv @ net.rls.b
    np.testing.assert_allclose(q, feat.all_q_features(approximators.features_of(RLS_Q, 2), s)
                               @ theta, rtol=1e-6)
    assert float(q[1]) > 0.9 and float(q[0]) == 0.0  # action 1's weights alone moved
    stats = qlearning.net_stats(RLS_Q, net)
    assert int(stats.neurons) == 6 and int(stats.examples) == 1


@pytest.mark.parametrize("extra, says", [
    (["qlearning.q_form='joint'"], "[qlearning] q_form = 'joint': approximator = 'rls' has one "
     "weight vector per action; allowed with it: 'per_action'"),
    (["qlearning.q_form='per_action'", "qlearning.double=true"], "[qlearning] double = True: a "
     "variant of eq. (5)'s target, and approximator = 'rls' learns whole transitions"),
])
def test_rls_refuses_what_does_not_apply(extra, says, capsys):
    args = ["run", "configs/quickstart.toml", "--set", "qlearning.approximator='rls'"]
    for item in extra:
        args += ["--set", item]
    assert cli.main(args) == 2
    assert says in capsys.readouterr().err


def test_linear_features_follow_the_config():
    cfg = approximators.features_of(dataclasses.replace(RLS_Q, features="grid"), 2)
    assert cfg.kind == "grid" and cfg.n_actions == 2 and feat.n_features(cfg) == 2 * 15**2


def test_the_engine_trains_rls_and_its_replay_reads_the_saved_net(tmp_path):
    """`qran run` with approximator = "rls": the engine's own loop, metrics with the basis size
    as its neurons, and the saved net of a trajectory seed replays the run's episode."""
    from conftest import QUICK, TINY_RENDER

    from qran_jax.run import results
    from qran_jax.viz import replay

    out = tmp_path / "rls"
    args = ["run", QUICK, *TINY_RENDER, "--set", "qlearning.approximator='rls'", "--set",
            "qlearning.q_form='per_action'", "--out", str(out)]
    assert cli.main(args) == 0
    run = results.load_run(out)
    assert np.all(run.arrays["train_neurons"] == 6)  # D = 2 actions x [1, alpha, beta]
    assert np.all(run.arrays["train_examples"][..., -1] > 0)
    source = replay.load_source(out)
    checked = replay.replay_checked(source, replay.choose(source, "qran", 0, 0, 0), "saved")
    recorded = int(run.arrays["eval_qran_steps"][0, 0, 0])
    assert checked.episode.steps == recorded


def test_behaviour_after_switches_eq3_to_the_learners_greedy_action_from_that_episode():
    """The first ``behaviour_after`` episodes are the prior's (bit for bit those of a run that
    never switches); the episodes after act on the learned Q and go otherwise."""
    from conftest import QUICK

    from qran_jax.run import config as cfg_mod
    from qran_jax.run import engine

    sets = ["experiment.seeds=2", "experiment.train_episodes=4", "experiment.eval_poses=1",
            "experiment.trajectory_seeds=2", "env.t_max=80", "env.sensing='ideal'",
            "experiment.chunk_steps=320", "qlearning.approximator='rls'",
            "qlearning.q_form='per_action'", "qlearning.epsilon0=0.0"]

    def train(after: int):
        res = engine.run(cfg_mod.load(QUICK, [*sets, f"qlearning.behaviour_after={after}"]),
                         progress=False)
        return np.asarray(res.train.ret[0]), np.asarray(res.nets[0][0].rls.b)  # [S, E], [T, D]

    never, late, switched = train(0), train(4), train(2)
    for a, b in zip(never, late, strict=True):
        np.testing.assert_array_equal(a, b)  # no switch within the 4 episodes: the same bits
    np.testing.assert_array_equal(never[0][:, :2], switched[0][:, :2])  # the prior's two
    assert not np.array_equal(never[1], switched[1])  # then its own actions: other data


def test_learning_curves_evaluate_at_the_points_and_change_no_number(tmp_path, capsys):
    """``experiment.eval_at``: the learned controller evaluated after 2 and 4 episodes, every
    agent waiting there; training and the final evaluation equal a run without the points."""
    from conftest import QUICK

    from qran_jax.run import config as cfg_mod
    from qran_jax.run import engine, results
    from qran_jax.viz import curves

    sets = ["experiment.seeds=3", "experiment.train_episodes=6", "experiment.eval_poses=2",
            "experiment.trajectory_seeds=1", "env.t_max=120", "experiment.chunk_steps=100",
            "ran.capacity=32"]
    plain = engine.run(cfg_mod.load(QUICK, sets), progress=False)
    curved = engine.run(cfg_mod.load(QUICK, [*sets, "experiment.eval_at=[2, 4]"]),
                        progress=False)
    for a, b in zip(plain.train, curved.train, strict=True):
        np.testing.assert_array_equal(a, b)
    for c in plain.eval:
        for a, b in zip(plain.eval[c], curved.eval[c], strict=True):
            np.testing.assert_array_equal(a, b)
    assert plain.curves is None and set(curved.curves) == {"qran"}  # linear does not learn
    assert np.asarray(curved.curves["qran"].success).shape == (1, 3, 2, 2)
    # through the CLI: metrics.npz, the figure, and no checkpoints (said once)
    out = tmp_path / "curve"
    args = ["run", QUICK, "--out", str(out), *[x for s in sets for x in ("--set", s)],
            "--set", "experiment.eval_at=[2, 4]"]
    assert cli.main(args) == 0
    assert "this run writes no checkpoints" in capsys.readouterr().err
    run = results.load_run(out)
    np.testing.assert_array_equal(run.arrays["curve_qran_success"], curved.curves["qran"].success)
    fig = curves.draw(out)
    assert len(fig.axes) == 3 and fig.axes[0].lines[0].get_xdata().tolist() == [2, 4, 6]
    plain_dir = tmp_path / "plain"
    assert cli.main(["run", QUICK, "--out", str(plain_dir),
                     *[x for s in sets for x in ("--set", s)]]) == 0
    assert cli.main(["plot", str(plain_dir), "--figure", "curve"]) == 2
    assert "no learning curve: run it with experiment.eval_at" in capsys.readouterr().err


@pytest.mark.parametrize("value, says", [
    ("[4, 2]", "[experiment] eval_at = [4, 2]: not increasing"),
    ("[0]", "[experiment] eval_at = 0: out of range; allowed: 1..5"),
    ("[6]", "[experiment] eval_at = 6: out of range; allowed: 1..5"),
])
def test_eval_at_refuses_points_outside_training(value, says, capsys):
    args = ["run", "configs/quickstart.toml", "--set", "experiment.train_episodes=6",
            "--set", f"experiment.eval_at={value}"]
    assert cli.main(args) == 2
    assert says in capsys.readouterr().err


def test_export_training_carries_the_curve_points(tmp_path):
    """`qran export --training` of a run with eval_at: the curve's success and steps on the
    rows of the episodes it was evaluated after, equal to metrics.npz's; empty elsewhere."""
    import csv

    from conftest import QUICK

    from qran_jax.run import results

    out = tmp_path / "curve"
    sets = ["experiment.seeds=2", "experiment.train_episodes=4", "experiment.eval_poses=2",
            "experiment.trajectory_seeds=0", "env.t_max=120", "experiment.chunk_steps=100",
            "ran.capacity=32", "experiment.eval_at=[2]"]
    assert cli.main(["run", QUICK, "--out", str(out), *[x for s in sets for x in ("--set", s)]
                     ]) == 0
    assert cli.main(["export", str(out), "--training"]) == 0
    with open(out / "training.csv", newline="") as stream:
        rows = list(csv.DictReader(stream))
    a = results.load_run(out).arrays
    for r in rows:
        s, e = int(r["seed"]), int(r["episode"])
        if e + 1 == 2:
            want = a["curve_qran_success"][0, s, 0].mean()
        elif e + 1 == 4:
            want = a["eval_qran_success"][0, s].mean()
        else:
            assert r["curve_qran_success"] == "" and r["curve_qran_steps"] == ""
            continue
        assert float(r["curve_qran_success"]) == pytest.approx(want)


# Q-RAN with a global part (learn/ran_rls.py)
RR_Q = dataclasses.replace(RLS_Q, approximator="ran_rls")
RR_RAN = ran.RANConfig(capacity=4, input_dim=2, err_threshold=0.3, d_max=0.5, d_min=0.1)


def test_transition_learners_are_those_with_observe():
    assert set(qlearning.TRANSITION_LEARNERS) == {
        n for n, lrn in qlearning.LEARNERS.items() if lrn.observe is not None} == {
        "rls", "lms", "lstdq", "lspi", "mc", "bc", "ran_rls", "klspi", "bebf"}
    for name in qlearning.TRANSITION_LEARNERS:  # each refuses what does not apply to it
        with pytest.raises(ValueError, match=f"approximator = '{name}' has one weight vector"):
            qlearning.QConfig(approximator=name)


def test_ran_rls_without_units_is_rls_on_poly_degree_1():
    data = _transitions(60, seed=3, terminal=False)
    never = dataclasses.replace(RR_RAN, err_threshold=1e9)  # no unit is ever admitted
    net = qlearning.init_net(never, RR_Q, jax.random.key(0), 2)

    def step(net, row):
        s, a, r, d, s2 = row
        return qlearning.learn(never, RR_Q, net, s, a, r, s2, d == 0.0, discount=d)[0], None

    net = jax.lax.scan(step, net, (data.s, data.a, data.reward, data.discount, data.s_next))[0]
    assert int(net.units.count.sum()) == 0
    theta = (net.rls.inv @ net.rls.b).reshape(2, -1)  # per action [linear 3, units 4]
    np.testing.assert_allclose(theta[:, :3].ravel(), _through_learn(data, RLS_Q), rtol=1e-4,
                               atol=1e-5)
    np.testing.assert_array_equal(theta[:, 3:], 0.0)


def test_ran_rls_admits_a_unit_exactly_where_eq9_says():
    """|delta| > epsilon and the nearest unit of that action farther than d: a unit at s."""
    net = qlearning.init_net(RR_RAN, RR_Q, jax.random.key(0), 2)
    s0, far, near = jnp.asarray([0.2, 0.2]), jnp.asarray([0.9, 0.9]), jnp.asarray([0.25, 0.2])
    done = jnp.asarray(True)
    learn = lambda n, s, a, r: qlearning.learn(RR_RAN, RR_Q, n, s, jnp.asarray(a),  # noqa: E731
                                               jnp.asarray(r), s, done)
    net, info = learn(net, s0, 0, 0.2)  # |delta| = 0.2 < 0.3: no unit
    assert not bool(info.inserted) and int(net.units.count[0]) == 0
    net, info = learn(net, s0, 0, 1.0)  # |delta| ~ 0.99 and no unit yet: the first
    assert bool(info.inserted) and int(net.units.count[0]) == 1
    np.testing.assert_allclose(net.units.centers[0, 0], s0)
    np.testing.assert_allclose(net.units.widths[0, 0], RR_RAN.kappa * RR_RAN.d_max)
    net, info = learn(net, near, 0, -5.0)  # large error but 0.05 from the unit: not novel
    assert not bool(info.inserted) and int(net.units.count[0]) == 1
    ell = float(jnp.linalg.norm(far - s0))
    assert ell > float(net.units.d[0])
    net, info = learn(net, far, 0, -5.0)  # large and novel: the second, width kappa ell
    assert bool(info.inserted) and int(net.units.count[0]) == 2
    np.testing.assert_allclose(net.units.widths[0, 1], RR_RAN.kappa * ell, rtol=1e-6)
    assert int(net.units.count[1]) == 0  # the other action's units are its own


def test_ran_rls_over_a_growing_basis_is_the_ridge_solve_of_its_features():
    """With every s' terminal the recursion is ridge regression over the features each sample
    had when it came (a unit admitted later is 0 for the samples before it)."""
    data = _transitions(50, seed=4, terminal=True)
    net = qlearning.init_net(RR_RAN, RR_Q, jax.random.key(0), 2)
    rows = []
    for s, a, r in zip(data.s, data.a, data.reward, strict=True):
        net, _ = qlearning.learn(RR_RAN, RR_Q, net, s, a, r, s, jnp.asarray(True))
        rows.append(np.asarray(ran_rls.q_features(RR_RAN, net, s, a), np.float64))
    assert int(net.units.count.sum()) >= 2  # the basis grew
    phi = np.stack(rows)
    want = np.linalg.solve(phi.T @ phi + RR_Q.rls_ridge * np.eye(phi.shape[1]),
                           phi.T @ np.asarray(data.reward, np.float64))
    np.testing.assert_allclose(net.rls.inv @ net.rls.b, want, rtol=2e-3, atol=2e-4)


def test_ran_rls_with_lms_weights_takes_the_normalized_lms_step_a_numpy_loop_takes():
    """``ran_rls_weights = "lms"``: per transition w += lr delta phi / |phi|^2 over the
    features with the new unit active, delta against the greedy bootstrap before the step."""
    cfg = dataclasses.replace(RR_Q, ran_rls_weights="lms", lms_lr=0.5)
    data = _transitions(40, seed=5, terminal=False)
    net = qlearning.init_net(RR_RAN, cfg, jax.random.key(0), 2)
    w = np.zeros(np.asarray(net.rls.b).shape, np.float64)
    for s, a, r, d, s2 in zip(data.s, data.a, data.reward, data.discount, data.s_next,
                              strict=True):
        q_next = np.asarray(ran_rls.all_q_features(RR_RAN, net, s2), np.float64) @ w
        q_s = np.asarray(ran_rls.q_features(RR_RAN, net, s, a), np.float64) @ w
        delta = float(r) + float(d) * q_next.max() - q_s
        net, _ = qlearning.learn(RR_RAN, cfg, net, s, a, r, s2, d == 0.0, discount=d)
        x = np.asarray(ran_rls.q_features(RR_RAN, net, s, a), np.float64)
        w = w + 0.5 * delta * x / (x @ x)
        np.testing.assert_allclose(np.asarray(net.rls.theta), w, rtol=1e-4, atol=1e-5)
    assert int(net.units.count.sum()) >= 1  # units grew and took their share of the steps
