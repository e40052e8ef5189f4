"""Variants beyond the paper: one RAN per action, P in the state, a bounded centre step, reward
scaling. Each default is the paper's reading (tests/test_engine.py pins the default run)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qran_jax.learn import qlearning, ran, tiles
from qran_jax.run import config as C
from qran_jax.run import engine, policy_probe
from qran_jax.tasks import docking
from qran_jax.tasks.docking import task as docking_task

ROOT = Path(__file__).resolve().parents[1]
ENV = docking.EnvParams()
RAN = ran.RANConfig(capacity=16)
KEY = jax.random.key(0)


def learn_many(ran_cfg, q_cfg, net, samples):
    """Non-terminal transitions (s, a, r, s') learned in turn (terminal ones where r = 1)."""
    step = jax.jit(lambda n, s, a, r, s2: qlearning.learn(ran_cfg, q_cfg, n, s, a, r, s2,
                                                          r == 1.0))
    infos = []
    for s, a, r, s2 in samples:
        net, info = step(net, jnp.asarray(s, jnp.float32), jnp.int32(a), jnp.float32(r),
                         jnp.asarray(s2, jnp.float32))
        infos.append(info)
    return net, infos


def random_samples(n, action, seed, dim=2):
    rng = np.random.default_rng(seed)
    return [(rng.uniform(0, 1, dim), action, rng.choice([1.0, -0.2, -0.001]),
             rng.uniform(0, 1, dim)) for _ in range(n)]


def test_per_action_net_u_minus8_sample_never_moves_a_u_plus8_neuron():
    q = qlearning.QConfig(q_form="per_action")
    net = qlearning.init_net(RAN, q, KEY)
    assert net.centers.shape == (2, 16, 2)  # input [alpha, beta], one net per action
    net, _ = learn_many(RAN, q, net, random_samples(30, 1, seed=1))  # u = +8 samples
    assert int(net.count[1]) > 1 and int(net.count[0]) == 0
    plus8 = jax.tree.map(lambda x: np.asarray(x[1]), net)
    net, infos = learn_many(RAN, q, net, random_samples(60, 0, seed=2))  # u = -8 samples
    assert int(net.count[0]) > 1 and any(bool(i.inserted) for i in infos)
    for name, before, after in zip(plus8._fields, plus8, jax.tree.map(lambda x: x[1], net),
                                   strict=True):
        np.testing.assert_array_equal(np.asarray(after), before, err_msg=name)
    # Q(s, u) of each action is its own net's output
    s = jnp.array([0.3, 0.7])
    expected = [ran.predict(RAN, jax.tree.map(lambda x, i=i: x[i], net), s) for i in range(2)]
    np.testing.assert_allclose(qlearning.q_values(RAN, net, q, s), expected, rtol=1e-6)
    assert qlearning.net_stats(q, net).neurons == int(net.count.sum())


def test_joint_net_lets_a_u_minus8_sample_move_a_u_plus8_neuron():
    """The contrast: in the paper's joint net the action is one more input dimension."""
    q = qlearning.QConfig()
    net = qlearning.init_net(RAN, q, KEY)
    net, _ = learn_many(RAN, q, net, random_samples(30, 1, seed=1))
    before = np.asarray(net.weights[: int(net.count)])
    lms_only = ran.RANConfig(capacity=16, err_threshold=100.0)  # this sample cannot insert
    net, _ = learn_many(lms_only, q, net,
                        [(np.array([0.5, 0.5]), 0, -0.001, np.array([0.5, 0.5]))])
    assert not np.array_equal(np.asarray(net.weights[: len(before)]), before)


def test_state_with_p_hat_and_input_dims():
    obs = jnp.array([[30.0, 0.0, 0.0], [60.0, 80.0, -60.0], [75.0, -80.0, 60.0], [0.0, 8, 6]])
    default = docking.learner_state(obs, ENV, qlearning.QConfig().state)
    np.testing.assert_array_equal(default, docking.learner_input(obs, ENV))  # the paper's state
    q = qlearning.QConfig(state="alpha_beta_p")
    s = docking.learner_state(obs, ENV, q.state)
    np.testing.assert_allclose(s[:, :2], default)
    np.testing.assert_allclose(s[:, 2], [0.5, 1.0, 1.0, 0.0])  # P_hat / 60 deg, clipped
    assert qlearning.input_dim(q) == 4
    assert qlearning.init_net(RAN, q, KEY).centers.shape == (16, 4)
    per = qlearning.QConfig(state="alpha_beta_p", q_form="per_action")
    assert qlearning.init_net(RAN, per, KEY).centers.shape == (2, 16, 3)
    net, _ = learn_many(RAN, q, qlearning.init_net(RAN, q, KEY), random_samples(5, 1, 3, dim=3))
    assert int(net.count) >= 1 and qlearning.q_values(RAN, net, q, s[0]).shape == (2,)
    # the health grid takes P slices, the Q grid stays (G, G, A)
    qg, _, _ = policy_probe.q_grid(RAN, net, q, ENV, 5)
    assert qg.shape == (5, 5, 2)
    assert docking_task.health_obs(ENV, q.state, 5).shape == (docking_task.P_SLICES * 5, 5, 3)


def _lms_case(cfg, seed=0, scale=1.0):
    """A net with 5 neurons and a sample whose LMS branch runs (no insertion)."""
    rng = np.random.default_rng(seed)
    state = ran.init(cfg)._replace(
        centers=ran.init(cfg).centers.at[:5].set(rng.uniform(0.3, 0.7, (5, 3))),
        widths=ran.init(cfg).widths.at[:5].set(rng.uniform(0.05, 0.3, 5)),
        weights=ran.init(cfg).weights.at[:5].set(scale * rng.normal(size=5)),
        count=jnp.int32(5))
    x = jnp.asarray(rng.uniform(0.3, 0.7, 3), jnp.float32)
    return state, x


@pytest.mark.parametrize("seed", range(6))
def test_clipped_centre_step_never_exceeds_its_bound(seed):
    base = ran.RANConfig(capacity=8, err_threshold=100.0)  # LMS branch only
    state, x = _lms_case(base, seed, scale=20.0)  # large weights: large gradient steps
    target = 5.0
    for clip in (1.0, 0.1):
        cfg = ran.RANConfig(capacity=8, err_threshold=100.0, center_step="clipped",
                            center_clip=clip)
        new, info = ran.update(cfg, state, x, target)
        assert not bool(info.inserted)
        move = np.linalg.norm(np.asarray(new.centers - state.centers), axis=-1)[:5]
        bound = clip * np.asarray(state.widths[:5])
        assert (move <= bound * (1 + 1e-5)).all()
        # weights and bias take the same LMS step as the unbounded update
        free, _ = ran.update(base, state, x, target)
        np.testing.assert_array_equal(new.weights, free.weights)
        free_move = np.asarray(free.centers - state.centers)[:5]
        cut = np.linalg.norm(free_move, axis=-1) > bound
        assert cut.any() or clip == 1.0
        np.testing.assert_allclose(move[cut], bound[cut], rtol=1e-5)  # cut to the bound ...
        got = np.asarray(new.centers - state.centers)[:5]
        np.testing.assert_allclose(got[~cut], free_move[~cut], rtol=1e-6)  # ... or untouched
        cos = np.sum(got * free_move, -1) / np.maximum(move * np.linalg.norm(free_move, axis=-1),
                                                        1e-30)
        np.testing.assert_allclose(cos[move > 0], 1.0, atol=1e-5)  # direction kept
    none = ran.RANConfig(capacity=8, err_threshold=100.0, center_step="none")
    np.testing.assert_array_equal(ran.update(none, state, x, target)[0].centers, state.centers)


def test_default_centre_step_is_the_gradient_update():
    """"unbounded" (the default) is eq. (10)'s gradient step, mu += eta delta w dphi/dmu."""
    cfg = ran.RANConfig(capacity=8, err_threshold=100.0)
    assert cfg.center_step == "unbounded"
    state, x = _lms_case(cfg, 3, scale=2.0)
    new, info = ran.update(cfg, state, x, 1.0)
    dphi = jax.jacobian(lambda mu: ran.features(cfg, state._replace(centers=mu), x))(
        state.centers)  # [K, K, D]
    grad = jnp.einsum("kkd->kd", dphi)
    expected = state.centers + state.eta * info.error * state.weights[:, None] * grad
    np.testing.assert_allclose(new.centers, expected, rtol=1e-5, atol=1e-7)
    huge = ran.RANConfig(capacity=8, err_threshold=100.0, center_step="clipped", center_clip=1e9)
    np.testing.assert_array_equal(ran.update(huge, state, x, 1.0)[0].centers, new.centers)


def test_reward_scale_multiplies_the_learners_rewards_only():
    s, s2 = jnp.array([0.2, 0.4]), jnp.array([0.3, 0.5])
    net = qlearning.init_net(RAN, qlearning.QConfig(), KEY)
    for k in (1.0, 3.0):
        q = qlearning.QConfig(reward_scale=k)
        _, info = qlearning.learn(RAN, q, net, s, jnp.int32(1), jnp.float32(-0.2), s2,
                                  jnp.bool_(True))
        assert float(info.target) == pytest.approx(-0.2 * k)
    one = qlearning.learn(RAN, qlearning.QConfig(reward_scale=1.0), net, s, 1, -0.2, s2, False)
    default = qlearning.learn(RAN, qlearning.QConfig(), net, s, 1, -0.2, s2, False)
    for a, b in zip(jax.tree.leaves(one), jax.tree.leaves(default), strict=True):
        np.testing.assert_array_equal(a, b)


def test_variant_fields_load_and_are_checked():
    cfg = C.load(ROOT / "configs" / "quickstart.toml", [
        "qlearning.q_form='per_action'", "qlearning.state='alpha_beta_p'",
        "qlearning.reward_scale=10", "ran.center_step='clipped'", "ran.center_clip=0.5"])
    assert (cfg.qlearning.q_form, cfg.qlearning.state, cfg.qlearning.reward_scale) == (
        "per_action", "alpha_beta_p", 10.0)
    assert (cfg.ran.center_step, cfg.ran.center_clip) == ("clipped", 0.5)
    for bad, key in (("qlearning.q_form='both'", "q_form"),
                     ("qlearning.reward_scale=0", "reward_scale"),
                     ("ran.center_step='small'", "center_step"),
                     ("ran.center_clip=-1", "center_clip")):
        with pytest.raises(C.ConfigError, match=key):
            C.load(ROOT / "configs" / "quickstart.toml", [bad])


def test_variants_run_through_the_engine():
    sets = ["experiment.train_episodes=2", "experiment.eval_poses=1", "experiment.chunk_steps=300",
            "experiment.trajectory_seeds=0", "experiment.controllers=['qran']",
            "env.sensing='ideal'", "env.dynamics='kinematic'",
            "ran.capacity=32", "experiment.seeds=2", "env.t_max=150",
            "qlearning.q_form='per_action'", "qlearning.state='alpha_beta_p'",
            "ran.center_step='clipped'", "qlearning.reward_scale=2.0"]
    res = engine.run(C.load(ROOT / "configs" / "quickstart.toml", sets), progress=False)
    assert (res.train.neurons[0, :, -1] >= 2).all()  # at least one neuron per action's net
    np.testing.assert_array_equal(res.train.examples[0, :, -1], res.train.steps[0].sum(1))
    assert np.isfinite(res.probe["health_max_abs_q"]).all()
    np.testing.assert_allclose(res.probe["return_bounds"][0], 2 * np.array(
        [-0.2 - 0.199 / (1 - 0.99**150), 1.0]), rtol=1e-5)


# ---------------------------------------------------------------------------------------------
# Variants that target a small action gap (issue 24): advantage learning, clipped targets,
# double Q-learning, the conservative greedy that falls back on the prior.

GRID = ran.RANConfig(capacity=32, growth="fixed_grid", grid_per_dim=3, eta0=0.5)


def _trained(q, n=40, seed=0):
    """A fixed-grid Q-net after ``n`` random transitions (so its Q-values differ)."""
    net = qlearning.init_net(GRID, q, KEY)
    net, _ = learn_many(GRID, dataclasses.replace(q, advantage=0.0, clip_targets=False),
                        net, random_samples(n, 1, seed) + random_samples(n, 0, seed + 1))
    return net


@pytest.mark.parametrize("alpha", [0.0, 0.5, 0.9])
def test_advantage_learning_target_widens_the_gap_by_alpha(alpha):
    q = qlearning.QConfig(q_form="per_action", advantage=alpha)
    net = _trained(q)
    s, s2 = jnp.array([0.3, 0.7]), jnp.array([0.6, 0.2])
    qs = np.asarray(qlearning.q_values(GRID, net, q, s), np.float64)
    q2 = np.asarray(qlearning.q_values(GRID, net, q, s2), np.float64)
    a = int(np.argmin(qs))  # not the greedy action: its target is lowered by alpha x the gap
    _, info = qlearning.learn(GRID, q, net, s, a, -0.001, s2, False)
    expected = -0.001 + 0.99 * q2.max() - alpha * (qs.max() - qs[a])  # Bellemare et al. (2016)
    assert float(info.target) == pytest.approx(expected, abs=1e-6)
    assert qs.max() - qs[a] > 1e-3  # the test has a gap to widen


def test_clipped_targets_stay_in_the_return_range():
    q = qlearning.QConfig(q_form="per_action", clip_targets=True)
    net = _trained(q)
    s = jnp.array([0.5, 0.5])
    bounds = (jnp.float32(-0.4), jnp.float32(1.0))
    _, hi = qlearning.learn(GRID, q, net, s, 1, 5.0, s, True, bounds)
    _, lo = qlearning.learn(GRID, q, net, s, 1, -5.0, s, True, bounds)
    _, mid = qlearning.learn(GRID, q, net, s, 1, 0.3, s, True, bounds)
    assert [float(hi.target), float(lo.target), float(mid.target)] == pytest.approx(
        [1.0, -0.4, 0.3])
    with pytest.raises(ValueError, match="needs the return bounds"):
        qlearning.learn(GRID, q, net, s, 1, 5.0, s, True)


def test_double_q_updates_one_net_toward_the_others_value_of_its_greedy_action():
    q = qlearning.QConfig(q_form="per_action", double=True)
    net = qlearning.init_net(GRID, q, KEY)
    assert net.weights.shape[0] == 2  # two nets stacked
    one = dataclasses.replace(q, double=False)
    a = _trained(one, seed=3)
    b = _trained(one, seed=5)
    net = jax.tree.map(lambda x, y: jnp.stack([x, y]), a, b)
    s, s2 = jnp.array([0.2, 0.4]), jnp.array([0.8, 0.5])
    np.testing.assert_allclose(qlearning.q_values(GRID, net, q, s),
                               (qlearning.q_values(GRID, a, one, s)
                                + qlearning.q_values(GRID, b, one, s)) / 2, rtol=1e-6)
    coins = {}
    for k in range(8):
        key = jax.random.key(k)
        new, info = qlearning.learn(GRID, q, net, s, 1, -0.001, s2, False, key=key)
        i = int(jax.random.bernoulli(key))
        mine, other = (a, b) if i == 0 else (b, a)
        greedy = int(np.argmax(qlearning.q_values(GRID, mine, one, s2)))
        expected = -0.001 + 0.99 * float(qlearning.q_values(GRID, other, one, s2)[greedy])
        assert float(info.target) == pytest.approx(expected, abs=1e-6)
        np.testing.assert_array_equal(new.weights[1 - i], net.weights[1 - i])  # untouched
        assert not np.array_equal(new.weights[i], net.weights[i])
        coins[i] = True
    assert coins == {0: True, 1: True}  # the coin takes both sides
    assert int(qlearning.net_stats(q, net).neurons) == 2 * 2 * 9  # nets x actions x grid


@pytest.mark.slow  # an engine run of three controllers (~35 s); the updates' unit tests stay in the suite
def test_double_q_and_advantage_learning_run_through_the_engine():
    sets = ["experiment.train_episodes=2", "experiment.eval_poses=2", "experiment.seeds=2",
            "experiment.chunk_steps=300", "experiment.trajectory_seeds=0", "env.t_max=150",
            "env.sensing='ideal'", "ran.capacity=32",
            "experiment.controllers=['linear_discrete', 'qran', 'qran_fallback']",
            "sweep.qlearning.double=[false, true]"]
    res = engine.run(C.load(ROOT / "configs" / "quickstart.toml",
                            sets + ["qlearning.advantage=0.5", "qlearning.clip_targets=true",
                                    "qlearning.fallback_margin=1e6"]), progress=False)
    assert np.isfinite(res.probe["health_max_abs_q"]).all()
    # a margin no Q can reach: the fallback is the behaviour policy, episode for episode
    for name in ("success", "steps", "failure"):
        np.testing.assert_array_equal(getattr(res.eval["qran_fallback"], name),
                                      getattr(res.eval["linear_discrete"], name))


def test_the_fallback_needs_a_prior():
    with pytest.raises(C.ConfigError, match="controllers = 'qran_fallback': falls back on the prior"):
        C.load(ROOT / "configs" / "quickstart.toml",
               ["qlearning.prior='none'", "experiment.controllers=['qran_fallback']"])


def test_a_decision_period_learns_one_option_transition_with_gamma_to_the_k():
    """K = 3: the first step decides, the next two hold; at the third the transition (s0, a,
    r0 + g r1 + g^2 r2, s') is learned with g^3 in the target, and not before."""
    from qran_jax.run import agent

    cfg = C.load(ROOT / "configs" / "quickstart.toml", [
        "qlearning.decision_period=3", "ran.growth='fixed_grid'", "ran.grid_per_dim=3",
        "ran.capacity=32", "qlearning.q_form='per_action'"])
    c = agent.condition_of(cfg)
    net = _trained(c.q)
    opt = agent.init_option(c)
    s0, s_next = jnp.array([0.3, 0.6]), jnp.array([0.4, 0.5])
    obs_next = jnp.array([10.0, (0.4 * 160) - 80, (0.5 * 120) - 60])  # learner state s_next
    rewards, nets = [-0.001, -0.002, -0.004], []
    for t, r in enumerate(rewards):
        a, opt = agent.option_action(c, opt, jnp.int32(1 if t == 0 else 0), s0 + 0.1 * t)
        assert int(a) == 1  # chosen at the decision, then held
        new, info, opt = agent.option_learn(c, net, opt, jnp.float32(r), obs_next,
                                            jnp.bool_(False), jnp.bool_(False), KEY)
        nets.append(new)
    np.testing.assert_array_equal(nets[0].weights, net.weights)  # nothing learned mid-option
    np.testing.assert_array_equal(nets[1].weights, net.weights)
    g = 0.99
    q_next = np.asarray(qlearning.q_values(c.ran, net, c.q, s_next), np.float64)
    expected = rewards[0] + g * rewards[1] + g**2 * rewards[2] + g**3 * q_next.max()
    assert float(info.target) == pytest.approx(expected, abs=1e-6)
    assert not np.array_equal(nets[2].weights, net.weights) and int(opt.left) == 0


def test_greedy_evaluation_holds_its_choice_for_the_decision_period():
    sets = ["experiment.train_episodes=3", "experiment.eval_poses=2", "experiment.seeds=1",
            "experiment.chunk_steps=500", "experiment.trajectory_seeds=1", "env.t_max=200",
            "env.sensing='ideal'", "ran.capacity=32", "qlearning.decision_period=5",
            "experiment.controllers=['linear', 'qran']"]
    res = engine.run(C.load(ROOT / "configs" / "quickstart.toml", sets), progress=False)
    traj, mask = res.trajectories["qran"]
    v = traj[0, 0, ..., res.traj_fields.index("v_rot_deg_s")]
    for pose in range(v.shape[0]):
        n = int(mask[0, 0, pose].sum())
        blocks = v[pose, :n - n % 5].reshape(-1, 5)
        assert (blocks == blocks[:, :1]).all()  # constant within each block of 5 steps
    lin = res.trajectories["linear"][0][0, 0, ..., res.traj_fields.index("v_rot_deg_s")]
    assert not (lin[:, :20].reshape(-1, 5) == lin[:, :20].reshape(-1, 5)[:, :1]).all()


def test_advantage_learning_on_a_tiny_table_matches_a_numpy_loop():
    """One tiling of 3 x 3 tiles is a table: Q[cell, a] += lr (target - Q[cell, a]) with
    Bellemare et al.'s target r + gamma max Q(s', .) - alpha (max Q(s, .) - Q(s, a))."""
    q = qlearning.QConfig(approximator="tiles", q_form="per_action", state="observation",
                          actions=(0.0, 1.0), tile_tilings=1, tile_per_dim=3, tile_lr=0.5,
                          advantage=0.7, gamma=0.9)
    net = qlearning.init_net(RAN, q, KEY, m=2)
    table = np.zeros((2, 16))  # (T + 1)^2 cells per action, as the dense tile index
    cfg = qlearning.tile_config(q, 2)
    cell = lambda x: int(tiles.active_tiles(cfg, jnp.asarray(x, jnp.float32))[0])  # noqa: E731
    rng = np.random.default_rng(4)
    for _ in range(300):
        s, s2 = rng.uniform(0, 1, 2), rng.uniform(0, 1, 2)
        a, r, term = int(rng.integers(0, 2)), float(rng.normal()), bool(rng.random() < 0.1)
        qs, q2 = table[:, cell(s)], table[:, cell(s2)]
        target = r + (0.0 if term else 0.9 * q2.max()) - 0.7 * (qs.max() - qs[a])
        table[a, cell(s)] += 0.5 * (target - qs[a])
        net, info = qlearning.learn(RAN, q, net, jnp.asarray(s, jnp.float32), a, r,
                                    jnp.asarray(s2, jnp.float32), term)
        assert float(info.target) == pytest.approx(target, abs=1e-4)
    np.testing.assert_allclose(np.asarray(net.weights), table, atol=1e-4)
