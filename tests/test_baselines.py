"""Non-growing baselines: Q-learning on a fixed uniform RBF grid, an MLP trained online and tile
coding; the grid and the tiles learn MountainCar (a positive control, issue 23)."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qran_jax.learn import mlp_q, qlearning, ran, tiles
from qran_jax.run import config as C
from qran_jax.run import engine

ROOT = Path(__file__).resolve().parents[1]
KEY = jax.random.key(0)
GRID = ran.RANConfig(capacity=64, growth="fixed_grid", grid_per_dim=4)


def run_transitions(ran_cfg, q_cfg, net, n, seed=0, dim=2):
    """``n`` random transitions learned in one scan (actions, rewards and ends at random)."""
    rng = np.random.default_rng(seed)
    s, s2 = (jnp.asarray(rng.uniform(0, 1, (n, dim)), jnp.float32) for _ in range(2))
    a = jnp.asarray(rng.integers(0, len(q_cfg.actions), n), jnp.int32)
    r = jnp.asarray(rng.choice([1.0, -0.2, -0.001], n), jnp.float32)

    def body(net, xs):
        terminal = xs[2] != -0.001
        return qlearning.learn(ran_cfg, q_cfg, net, xs[0], xs[1], xs[2], xs[3], terminal)

    return jax.lax.scan(body, net, (s, a, r, s2))


@pytest.mark.parametrize("q_form", ["joint", "per_action"])
def test_fixed_grid_never_grows_and_learns_weights_only(q_form):
    q = qlearning.QConfig(q_form=q_form)
    net0 = qlearning.init_net(GRID, q, KEY)
    n = 16 if q_form == "per_action" else 32  # 4^2 nodes, per action or at both actions
    assert np.all(np.asarray(net0.count) == n) and qlearning.grid_size(GRID, q) == n
    centres, width = qlearning.grid_centres(GRID, q)
    assert centres.shape == (n, qlearning.input_dim(q))
    assert float(width) == pytest.approx(0.87 / 3)
    net, infos = run_transitions(GRID, q, net0, 300)
    assert not bool(infos.inserted.any()) and not bool(infos.refused.any())
    np.testing.assert_array_equal(net.count, net0.count)
    np.testing.assert_array_equal(net.centers, net0.centers)
    np.testing.assert_array_equal(net.widths, net0.widths)
    np.testing.assert_array_equal(net.n_inserted, 0)
    assert float(jnp.abs(net.weights).sum()) > 0  # LMS moved the weights
    assert bool(jnp.all(jnp.isfinite(net.weights)))
    stats = qlearning.net_stats(q, net)
    assert int(stats.neurons) == 32 and int(stats.examples) == 300
    # the same data grows the paper's RAN
    grown, _ = run_transitions(ran.RANConfig(capacity=64), q, qlearning.init_net(
        ran.RANConfig(capacity=64), q, KEY), 300)
    assert int(np.sum(grown.count)) > 1


def test_fixed_grid_joint_centres_sit_at_the_action_features():
    q = qlearning.QConfig(actions=(-8.0, 0.0, 8.0))
    centres, _ = qlearning.grid_centres(GRID, q)
    assert centres.shape == (48, 3)
    np.testing.assert_allclose(np.unique(np.asarray(centres[:, 2])), [0.0, 0.5, 1.0])
    np.testing.assert_allclose(np.unique(np.asarray(centres[:, 0])), [0, 1 / 3, 2 / 3, 1],
                               atol=1e-6)


def test_fixed_grid_larger_than_capacity_is_refused():
    with pytest.raises(ValueError, match="ran.capacity = 16 is too small"):
        qlearning.init_net(ran.RANConfig(capacity=16, growth="fixed_grid", grid_per_dim=4),
                           qlearning.QConfig(), KEY)


def test_mlp_loss_falls_on_a_fixed_regression_target():
    rng = np.random.default_rng(0)
    xs = jnp.asarray(rng.uniform(0, 1, (256, 2)), jnp.float32)
    ys = jnp.sin(2 * jnp.pi * xs[:, 0]) + xs[:, 1]
    state = mlp_q.init(KEY, 2, (32, 32), 1, "adam")

    def loss(params):
        pred = jax.vmap(lambda x: mlp_q.apply(params, x)[0])(xs)
        return float(jnp.mean((pred - ys) ** 2))

    def epoch(state, _):
        def body(st, xy):
            return mlp_q.update(st, xy[0], xy[1], 0, "adam", 3e-3)

        return jax.lax.scan(body, state, (xs, ys))[0], None

    start = loss(state.params)
    np.testing.assert_array_equal(mlp_q.apply(state.params, xs[0]), 0.0)  # Q = 0 at the start
    state, _ = jax.lax.scan(epoch, state, None, length=40)
    assert loss(state.params) < 0.05 * start
    assert int(state.n_updates) == 40 * 256
    sgd = mlp_q.init(KEY, 2, (32,), 1, "sgd")
    sgd2, err = mlp_q.update(sgd, xs[0], ys[0], 0, "sgd", 0.1)
    assert float(err) == pytest.approx(float(ys[0]))
    assert abs(float(mlp_q.apply(sgd2.params, xs[0])[0] - ys[0])) < abs(float(ys[0]))


@pytest.mark.parametrize("q_form", ["joint", "per_action"])
def test_mlp_q_network_fits_its_td_targets(q_form):
    """Terminal transitions of one state and action: Q(s, a) goes to r, the other action stays."""
    q = qlearning.QConfig(approximator="mlp", q_form=q_form, mlp_hidden=(16,), mlp_lr=1e-2)
    net = qlearning.init_net(ran.RANConfig(), q, KEY)
    s = jnp.array([0.3, 0.6])
    np.testing.assert_array_equal(qlearning.q_values(ran.RANConfig(), net, q, s), [0.0, 0.0])

    def body(net, _):
        net, info = qlearning.learn(ran.RANConfig(), q, net, s, 1, 0.5, s, True)
        return net, info.td_error

    net, errors = jax.lax.scan(body, net, None, length=300)
    assert float(errors[0]) == pytest.approx(0.5) and abs(float(errors[-1])) < 0.01
    values = qlearning.q_values(ran.RANConfig(), net, q, s)
    assert float(values[1]) == pytest.approx(0.5, abs=0.01)
    stats = qlearning.net_stats(q, net)
    assert int(stats.neurons) == 0 and int(stats.examples) == 300 and not bool(stats.saturated)
    if q_form == "per_action":
        assert float(values[0]) == pytest.approx(0.0, abs=0.1)


def test_baselines_run_through_the_engine():
    """Fixed grid and MLP in one run (two compile groups); RAN-only diagnostics are 0 / NaN."""
    sets = ["experiment.train_episodes=2", "experiment.eval_poses=1", "experiment.chunk_steps=300",
            "experiment.trajectory_seeds=0", "experiment.controllers=['qran']",
            "env.sensing='ideal'", "env.dynamics='kinematic'",
            "ran.capacity=32", "experiment.seeds=2", "env.t_max=150", "ran.growth='fixed_grid'",
            "ran.grid_per_dim=4", "qlearning.mlp_hidden=[16]",
            "sweep.qlearning.approximator=['ran', 'mlp', 'tiles']"]
    res = engine.run(C.load(ROOT / "configs" / "quickstart.toml", sets), progress=False)
    np.testing.assert_array_equal(res.train.neurons[0], 32)  # the grid, all along
    np.testing.assert_array_equal(res.train.neurons[1:], 0)  # the MLP and tiles have none
    np.testing.assert_array_equal(res.train.examples[:, :, -1], res.train.steps.sum(-1))
    assert (res.probe["centres_outside"][0] == 0).all()
    assert np.isnan(res.probe["centres_outside"][1:]).all()
    assert np.isfinite(res.probe["health_max_abs_q"]).all()
    assert not res.probe["health_flag_no_failure_insertion"].any()
    assert not res.train.saturated.any() and not res.train.diverged.any()


@pytest.mark.parametrize("q_form", ["joint", "per_action"])
def test_tiles_q_learning_is_the_lms_step_on_the_td_target(q_form):
    """qlearning.learn with tiles against a float64 NumPy loop of the same rule: Q(s, a) moves
    by tile_lr (target - Q(s, a)), target = r + gamma max_u Q(s', u), spread over the tilings."""
    q = qlearning.QConfig(approximator="tiles", q_form=q_form, actions=(0.0, 1.0, 2.0),
                          state="observation", tile_tilings=4, tile_per_dim=5, tile_lr=0.3)
    net = qlearning.init_net(ran.RANConfig(), q, KEY, m=2)
    dim = 2 + (q_form == "joint")
    cfg = qlearning.tile_config(q, dim)
    w = np.zeros(np.shape(net.weights), np.float64)
    rng = np.random.default_rng(1)
    u = np.array([0.0, 0.5, 1.0])

    def feats(s, a):
        x = np.append(s, u[a]) if q_form == "joint" else s
        return np.asarray(tiles.active_tiles(cfg, jnp.asarray(x, jnp.float32)))

    def q_np(s, a):
        return w[0 if q_form == "joint" else a, feats(s, a)].sum()

    for _ in range(200):
        s, s2 = rng.uniform(0, 1, 2), rng.uniform(0, 1, 2)
        a, r, term = int(rng.integers(0, 3)), float(rng.normal()), bool(rng.random() < 0.2)
        target = r + (0.0 if term else q.gamma * max(q_np(s2, b) for b in range(3)))
        err = target - q_np(s, a)
        w[0 if q_form == "joint" else a, feats(s, a)] += q.tile_lr / 4 * err
        net, info = qlearning.learn(ran.RANConfig(), q, net, jnp.asarray(s, jnp.float32), a, r,
                                    jnp.asarray(s2, jnp.float32), term)
        assert float(info.td_error) == pytest.approx(err, abs=1e-4)
    np.testing.assert_allclose(np.asarray(net.weights), w, atol=1e-4)
    assert int(qlearning.net_stats(q, net).examples) == 200


@pytest.mark.parametrize("q_form", ["joint", "per_action"])
def test_poly_q_learning_is_the_normalized_lms_step_on_the_td_target(q_form):
    """qlearning.learn with poly features against a float64 NumPy loop of the same rule:
    w_a += poly_lr (target - Q(s, a)) phi / |phi|^2, phi the monomials of 2 s - 1 (degree 2)."""
    q = qlearning.QConfig(approximator="poly", q_form=q_form, actions=(0.0, 1.0, 2.0),
                          state="observation", poly_degree=2, poly_lr=0.4)
    net = qlearning.init_net(ran.RANConfig(), q, KEY, m=2)
    w = np.zeros(np.shape(net.weights), np.float64)
    rng = np.random.default_rng(2)
    u = np.array([0.0, 0.5, 1.0])

    def phi(s, a):  # by hand: 1, x0, x1(, x2), then the degree-2 monomials
        x = 2 * (np.append(s, u[a]) if q_form == "joint" else s) - 1
        exps = [e for d in range(3) for e in sorted(
            (e for e in np.ndindex(*(3,) * len(x)) if sum(e) == d), reverse=True)]
        return np.array([np.prod(x ** np.array(e)) for e in exps])

    def q_np(s, a):
        return w[0 if q_form == "joint" else a] @ phi(s, a)

    for _ in range(100):
        s, s2 = rng.uniform(0, 1, 2), rng.uniform(0, 1, 2)
        a, r, term = int(rng.integers(0, 3)), float(rng.normal()), bool(rng.random() < 0.2)
        target = r + (0.0 if term else q.gamma * max(q_np(s2, b) for b in range(3)))
        x = phi(s, a)
        err = target - q_np(s, a)
        w[0 if q_form == "joint" else a] += q.poly_lr * err * x / (x @ x)
        net, info = qlearning.learn(ran.RANConfig(), q, net, jnp.asarray(s, jnp.float32), a, r,
                                    jnp.asarray(s2, jnp.float32), term)
        assert float(info.td_error) == pytest.approx(err, abs=1e-4)
    np.testing.assert_allclose(np.asarray(net.weights), w, atol=1e-4)
    assert int(qlearning.net_stats(q, net).examples) == 100


# fixed grid: a second 150-episode training (~12 s) of what tiles checks; the grid's unit tests
# and test_baselines_run_through_the_engine keep it in the unit suite
@pytest.mark.parametrize("sets", [
    ["qlearning.approximator='tiles'"],
    pytest.param(["qlearning.q_form='per_action'", "ran.growth='fixed_grid'",
                  "ran.grid_per_dim=9", "ran.capacity=81", "ran.eta0=0.05"],
                 marks=pytest.mark.slow),
], ids=["tiles", "fixed-grid"])
def test_tiles_and_the_fixed_grid_learn_mountain_car(sets):
    """The positive control of configs/controls: Sutton & Barto's Fig. 10.2 reaches about
    110-150 steps by episode 500 with 8 tilings; 150 episodes already reach the goal greedily."""
    pytest.importorskip("gymnax")
    raw = {"experiment": {"seeds": 3, "train_episodes": 150, "eval_poses": 8,
                          "trajectory_seeds": 0, "chunk_steps": 10000},
           "env": {"task": "gymnax:MountainCar-v0"}, "qlearning": {"epsilon0": 0.1}}
    res = engine.run(C.from_dict(C.apply_overrides(raw, sets)), progress=False)
    success = np.asarray(res.eval["qran"].success[0])
    steps = np.asarray(res.eval["qran"].steps[0])
    assert success.mean() >= 0.75, success.mean()
    assert steps[success].mean() < 170
    # learning, not luck: the last training episodes are far shorter than the first (200)
    assert np.asarray(res.train.steps[0])[:, -20:].mean() < 180
