"""The engine's modes and paths that the other engine tests leave out.

The supervised-RAN path (demonstration, fit, ``prior = "ran"``, the "ran" controller), chunk-size
independence, ``decay_unit = "external"``, ``epsilon_unit = "step"``, ``timeout = "terminal"``,
``prior = "none"``, float64 under x64, evaluation outcomes against the recorded trajectories,
the statistics against scipy and hand-computed values, and (slow) a regression band on learning.
"""

from __future__ import annotations

import copy

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats

from qran_jax.base import stats
from qran_jax.learn import ran
from qran_jax.run import agent, engine
from qran_jax.run import config as C
from qran_jax.tasks import docking
from qran_jax.tasks.docking import controllers

# Tiny: kinematic base, ideal sensing, 3 seeds x 2 episodes. Fields that the tests change are
# traced (k_p, gains, epsilon0) where possible, so that most runs share one compiled program.
BASE = {
    "experiment": {"seeds": 3, "train_episodes": 2, "eval_poses": 3, "chunk_steps": 400,
                   "trajectory_seeds": 1, "controllers": ["linear", "qran"]},
    "env": {"dynamics": "kinematic", "sensing": "ideal"},
    "ran": {"capacity": 32},
}


def make(**changes: dict) -> C.Config:
    """BASE with ``section={key: value}`` changes."""
    raw = copy.deepcopy(BASE)
    for section, table in changes.items():
        raw.setdefault(section, {}).update(table)
    return C.from_dict(raw)


def train(cfg: C.Config):
    """(program, group, setups, agents) of a one-group config, trained."""
    program = engine.build(cfg)
    (group,) = program.groups
    setups = program.setups(group)
    with program.precision():
        agents = program.train(group, setups)
    return program, group, setups, agents


def train_arrays(res: engine.Results) -> dict[str, np.ndarray]:
    return {k: np.asarray(v) for k, v in res.train._asdict().items()}


def row(tree, i: int = 0):
    """Row ``i`` of a batched (possibly sharded) tree, as device arrays."""
    return jax.tree.map(lambda x: jnp.asarray(np.asarray(x)[i]), tree)


# ---------------------------------------------------------------------------------------------
# Supervised RAN (Section V-B)


def test_supervised_ran_path_demo_fit_prior_and_evaluation():
    cfg = make(experiment={"controllers": ["ran"]},
               qlearning={"prior": "ran", "epsilon0": 0.0}, supervised={"demo_steps": 1000})
    program, group, setups, agents = train(cfg)
    assert group.needs_supervised
    setup = engine.with_keys(row(setups))
    prior_net = row(agents.prior_net)
    # the demonstration under the linear controller, and the fit to it
    xs, ys = agent.collect_demo(setup)
    xs, ys = np.asarray(xs), np.asarray(ys)
    assert xs.shape == (1000, 2) and np.all((xs >= 0) & (xs <= 1))
    pred = np.asarray(ran.predict_batch(cfg.supervised_ran, prior_net, jnp.asarray(xs)))
    assert int(prior_net.count) > 1  # measured: 7 neurons, corr 0.92, RMSE 0.41 std(ys)
    assert np.corrcoef(pred, ys)[0, 1] > 0.8 and np.sqrt(np.mean((pred - ys) ** 2)) < 0.6 * ys.std()
    # prior = "ran" with epsilon 0: the first training episode is the discretized supervised RAN
    learner = agent.init_agent(setup, 1, True)
    first = _first_episode_steps(setup, learner)
    learner = jax.jit(lambda a: jax.lax.while_loop(
        lambda a: a.episode == 0, lambda a: agent.train_step(setup, a, 1), a))(learner)
    assert int(learner.log.steps[0]) == first > 50
    # the "ran" controller evaluated: v_rot follows the trained net from the previous observation
    outcomes, trajectories = program.evaluate(group, setups, agents)
    assert outcomes["ran"].success.shape == (3, 3)
    traj, mask = trajectories["ran"]
    rows = traj[0, 0][mask[0, 0]]
    obs = jnp.asarray(np.stack([np.zeros(len(rows) - 1), rows[:-1, 3], rows[:-1, 4]], axis=1))
    expected = jax.vmap(lambda o: controllers.supervised_ran(
        cfg.supervised_ran, prior_net, o, cfg.env, cfg.supervised.output_scale))(obs)
    np.testing.assert_allclose(rows[1:, 5], np.asarray(expected), rtol=1e-4, atol=1e-4)


def _first_episode_steps(setup, learner: agent.Agent) -> int:
    """Steps of an episode driven by to_discrete(supervised RAN) from the learner's start."""
    c = setup.cond
    actions = jnp.asarray(c.q.actions)

    def step(carry):
        obs, state, _, t = carry
        v = controllers.supervised_ran(c.supervised_ran, learner.prior_net, obs, c.env,
                                       c.supervised.output_scale)
        v = actions[controllers.to_discrete(v, actions)]
        obs, state, _, term, trunc, _ = docking.step(jax.random.key(0), state, v, c.env)
        return obs, state, term | trunc, t + 1

    init = (learner.obs, learner.env_state, jnp.zeros((), bool), jnp.zeros((), jnp.int32))
    return int(jax.jit(lambda x: jax.lax.while_loop(lambda c: ~c[2], step, x))(init)[3])


# ---------------------------------------------------------------------------------------------
# Chunking, x64


# two chunk sizes, two compiles (~18 s); test_checkpoint's resume at a chunk boundary keeps
# the cut in the unit suite
@pytest.mark.slow
def test_chunk_size_does_not_change_any_number():
    a = engine.run(make(experiment={"chunk_steps": 400, "controllers": ["qran"]}), progress=False)
    b = engine.run(make(experiment={"chunk_steps": 97, "controllers": ["qran"]}), progress=False)
    for k, v in train_arrays(a).items():
        np.testing.assert_array_equal(v, train_arrays(b)[k], err_msg=k)
    for c in a.eval:
        np.testing.assert_array_equal(np.asarray(a.eval[c].steps), np.asarray(b.eval[c].steps))
    np.testing.assert_array_equal(a.trajectories["qran"][0], b.trajectories["qran"][0])


FLOAT64 = {"ran": {"dtype": "float64"},
           "experiment": {"controllers": ["qran"], "trajectory_seeds": 0}}


def test_float32_refuses_to_pretend_to_train_float64_buffers():
    program = engine.build(make(**FLOAT64))
    assert program.needs_x64
    (group,) = program.groups
    with pytest.raises(C.ConfigError, match="64-bit mode"):
        program.train(group, program.setups(group))  # outside precision(): silently float32


@pytest.mark.slow  # ~25 s of compiling; the float64 reference episode of test_engine stays
def test_float64_runs_the_scan_under_x64():
    cfg = make(**FLOAT64)
    _, _, _, agents = train(cfg)
    assert agents.net.centers.dtype == jnp.float64 and agents.net.weights.dtype == jnp.float64
    res = engine.run(cfg, progress=False)
    assert not jax.config.jax_enable_x64  # scoped to the run
    assert np.all(np.asarray(res.train.steps) > 0) and not np.asarray(res.train.diverged).any()
    assert np.isfinite(np.asarray(res.train.ret)).all()


# ---------------------------------------------------------------------------------------------
# Modes


def test_decay_unit_external_ticks_once_per_episode():
    _, _, _, ext = train(make(ran={"decay_unit": "external"}))
    assert np.all(np.asarray(ext.net.n_decay) == 2)  # two episodes, two ticks
    assert np.all(np.asarray(ext.net.n_updates) > 100)
    _, _, _, upd = train(make())
    np.testing.assert_array_equal(np.asarray(upd.net.n_decay), np.asarray(upd.net.n_updates))
    assert np.isfinite(np.asarray(ext.net.weights)).all()


def test_epsilon_unit_step_decays_with_agent_steps():
    """epsilon0 = 1 decaying per step with tau = 1e-3: only the first step explores, so a seed's
    training equals the epsilon0 = 0 run's exactly when its random first action is the prior's
    (about half the seeds); with the decay per episode the whole first episode would explore."""
    q = {"epsilon_decay": "exponential", "epsilon_tau": 1e-3, "epsilon_unit": "step"}
    sets = {"experiment": {"seeds": 8, "controllers": ["qran"], "trajectory_seeds": 0}}
    explore = engine.run(make(**sets, qlearning={**q, "epsilon0": 1.0}), progress=False)
    greedy = engine.run(make(**sets, qlearning={**q, "epsilon0": 0.0}), progress=False)
    a, b = train_arrays(explore), train_arrays(greedy)
    same = np.all([np.all(a[k][0] == b[k][0], axis=-1) for k in a], axis=0)  # [seeds]
    assert 0 < same.sum() < 8, same
    assert np.isfinite(a["ret"]).all()


def test_timeout_terminal_changes_only_the_target_at_the_time_limit():
    """At k_p = 0.1 episodes time out. The behaviour (linear prior, exploration) does not
    read Q, so both settings drive the same episodes; only the learned values differ."""
    slow = {"k_p": 0.1}
    _, _, _, boot = train(make(env=slow))
    _, _, _, term = train(make(env=slow, qlearning={"timeout": "terminal"}))
    steps = np.asarray(boot.log.steps)
    assert (steps == 1000).any() and not np.asarray(boot.log.success).any()
    for k in ("steps", "ret", "success"):
        np.testing.assert_array_equal(np.asarray(getattr(boot.log, k)),
                                      np.asarray(getattr(term.log, k)))
    assert not np.array_equal(np.asarray(boot.net.weights), np.asarray(term.net.weights))
    assert np.isfinite(np.asarray(term.net.weights)).all()


def test_prior_none_explores_without_the_linear_controller():
    """Without a prior the behaviour is greedy on Q (plus exploration): the linear controller's
    gains change nothing in training, while with the linear prior they do."""
    def logs(prior: str, k_alpha: float) -> dict[str, np.ndarray]:
        cfg = make(qlearning={"prior": prior}, controller={"k_alpha": k_alpha},
                   experiment={"controllers": ["qran"], "trajectory_seeds": 0})
        return train_arrays(engine.run(cfg, progress=False))

    a, b = logs("none", 0.25), logs("none", 0.6)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert np.isfinite(a["ret"]).all() and (a["steps"] > 0).all()
    assert not np.array_equal(logs("linear", 0.25)["steps"], logs("linear", 0.6)["steps"])


# ---------------------------------------------------------------------------------------------
# Evaluation outcomes against the recorded trajectories


def test_outcomes_agree_with_trajectories_and_masks():
    cfg = make(experiment={"trajectory_seeds": 3})
    res = engine.run(cfg, progress=False)
    p = cfg.env
    n_success = n_failure = 0
    for name, (traj, mask) in res.trajectories.items():
        out = res.eval[name]
        steps, success = np.asarray(out.steps)[:, :3], np.asarray(out.success)[:, :3]
        failure = np.asarray(out.failure)[:, :3]
        np.testing.assert_array_equal(steps, mask.sum(-1))  # while_loop and scan agree
        assert np.all(mask[..., 1:] <= mask[..., :-1])  # the mask is a prefix
        assert np.all((steps >= 1) & (steps <= p.t_max))
        last = np.take_along_axis(traj, (steps - 1)[..., None, None], axis=-2)[..., 0, :]
        in_box, front = _goal_box(p, traj)
        last_box = np.take_along_axis(in_box, (steps - 1)[..., None], axis=-1)[..., 0]
        # success iff the last recorded step is a goal; never a goal before it
        assert np.all(last_box[success] >= -1e-4)
        before = mask & (np.arange(p.t_max) < (steps - 1)[..., None])
        assert np.all(in_box[before] < 1e-4)
        # failures: their code matches the last recorded state; no code and no goal: a time-out
        assert np.all(failure[success] == 0)
        assert np.all(np.abs(last[..., 3])[failure == 3] > p.alpha_limit_deg - 1e-3)
        assert np.all(np.abs(last[..., 4])[failure == 4] > p.beta_limit_deg - 1e-3)
        assert np.all(np.take_along_axis(front, (steps - 1)[..., None], -1)[..., 0][failure == 1]
                      > -p.can_to_edge_m - 1e-4)
        assert np.all(steps[~success & (failure == 0)] == p.t_max)
        n_success += success.sum()
        n_failure += (~success).sum()
    assert n_success > 0 and n_failure > 0


def _goal_box(p: docking.EnvParams, traj: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per recorded step: the grasp margin (>= 0 inside the goal box) and the body's front x, m."""
    x, y = traj[..., 0] / 1e3, traj[..., 1] / 1e3
    th = np.deg2rad(traj[..., 2])
    gx, gy = x + p.gripper_reach_m * np.cos(th), y + p.gripper_reach_m * np.sin(th)
    e_lon, e_lat = -gx * np.cos(th) - gy * np.sin(th), gx * np.sin(th) - gy * np.cos(th)
    margin = np.minimum.reduce([p.goal_longitudinal_tol_m - np.abs(e_lon),
                                p.goal_lateral_tol_m - np.abs(e_lat),
                                np.deg2rad(p.goal_heading_tol_deg - np.abs(traj[..., 2]))])
    front = x + p.front_offset_m * np.cos(th)
    return np.where(front > -p.can_to_edge_m, -1.0, margin), front


# ---------------------------------------------------------------------------------------------
# Statistics


@pytest.mark.parametrize("k, n", [(0, 10), (3, 10), (10, 10), (7, 640), (1, 1)])
def test_wilson_interval_equals_scipy(k, n):
    ci = scipy.stats.binomtest(k, n).proportion_ci(0.95, method="wilson")
    np.testing.assert_allclose(stats.wilson_interval(k, n), (ci.low, ci.high), atol=1e-6)
    assert np.isnan(stats.wilson_interval(0, 0)).all()


def test_bootstrap_ratio_by_hand():
    est, lo, hi = stats.bootstrap_ratio_ci(np.array([1, 2, 3]), np.array([2, 2, 2]))
    assert est == pytest.approx(1.0) and lo <= est <= hi
    assert lo >= 0.5 and hi <= 1.5  # a resample's ratio lies between the seeds' extremes
    assert stats.bootstrap_ratio_ci(np.full(5, 3.0), np.full(5, 4.0)) == (0.75, 0.75, 0.75)
    assert np.isnan(stats.bootstrap_ratio_ci(np.zeros(3), np.zeros(3))).all()
    # seeds with no successes count in the denominator's resamples only through their zeros
    est, _, _ = stats.bootstrap_ratio_ci(np.array([10, 0, 20]), np.array([2, 0, 3]))
    assert est == pytest.approx(30 / 5)


def test_bootstrap_mean_ci_matches_scipy_percentile_bootstrap():
    values = np.random.default_rng(0).normal(3.0, 2.0, 200)
    est, lo, hi = stats.bootstrap_mean_ci(values)
    ref = scipy.stats.bootstrap((values,), np.mean, n_resamples=20000, method="percentile",
                                random_state=1).confidence_interval
    assert est == pytest.approx(values.mean())
    assert lo == pytest.approx(ref.low, abs=0.1 * (hi - lo))
    assert hi == pytest.approx(ref.high, abs=0.1 * (hi - lo))
    half = 1.959964 * values.std(ddof=1) / np.sqrt(values.size)  # the normal approximation
    assert (hi - lo) / 2 == pytest.approx(half, rel=0.1)


# ---------------------------------------------------------------------------------------------
# Regression of learning (slow)

# The README's main job (configs/quickstart.toml, copied here so that edits of the shipped config
# do not move the band): the linear prior vs Q-RAN bootstrapped by it, 64 seeds x 10 shared poses,
# camera sensing, 25 episodes from about 2 m. Measured on the 2-core CPU when this test was
# written: Q-RAN success 0.083 with these 64 seeds (53 of 640) and 0.073 with 256 seeds, linear
# 1.000, final neurons 37.5 (64 seeds) and 35.7 (256). The bands are the 0.05% and 99.95%
# quantiles of the 64-seed mean over 20000 resamples of the 256 seeds (success [0.008, 0.180],
# neurons [30.2, 42.3]), rounded outward: a run outside them is a change in learning, not noise.
MAIN_JOB = {
    "experiment": {"name": "quickstart", "seeds": 64, "train_episodes": 25, "eval_poses": 10,
                   "controllers": ["linear", "qran"], "chunk_steps": 2500,
                   "trajectory_seeds": 0},
    "env": {"dynamics": "kinematic", "sensing": "camera", "start_distance_m": 2.0},
    "ran": {"capacity": 512}, "qlearning": {"prior": "linear"},
}
QRAN_SUCCESS_BAND = (0.008, 0.18)
NEURONS_BAND = (30.0, 43.0)


@pytest.mark.slow
def test_qran_learning_on_the_main_job_stays_in_its_band():
    res = engine.run(C.from_dict(MAIN_JOB), progress=False)
    qran_rate = float(np.asarray(res.eval["qran"].success).mean())
    assert QRAN_SUCCESS_BAND[0] <= qran_rate <= QRAN_SUCCESS_BAND[1], qran_rate
    assert float(np.asarray(res.eval["linear"].success).mean()) >= 0.98
    neurons = float(np.asarray(res.train.neurons)[0, :, -1].mean())
    assert NEURONS_BAND[0] <= neurons <= NEURONS_BAND[1], neurons
    assert not np.asarray(res.train.diverged).any()
