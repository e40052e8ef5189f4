"""Rollout policy improvement over the behaviour policy (study.headroom, `qran probe --improve`):
the policy improvement theorem on a deterministic task, the common random numbers, the period."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from qran_jax.study import headroom
from qran_jax.tasks import docking
from qran_jax.tasks.docking.controllers import ControllerParams

# ideal sensing, no latency or lag (the plain profile's defaults): every step is deterministic
ENV = docking.EnvParams(sensing="ideal", start_distance_m=0.8, t_max=300)
KEY = jax.random.key(3)


@pytest.fixture(scope="module")
def runs():
    return {h: headroom.headroom(ENV, ControllerParams(), (-8.0, 8.0), 0.99, KEY, 6, period=h)
            for h in (1, 10)}


def test_the_improved_policy_is_never_worse_on_a_deterministic_task(runs):
    """V^pi'(s0) >= V^pi(s0) at every start (policy improvement: the rollouts are exact Q^pi
    when nothing is random), for each decision period (pi' improves on pi over options)."""
    for h, (imp, base) in runs.items():
        ri, rb = np.asarray(imp.ret), np.asarray(base.ret)
        assert np.all(ri >= rb - 1e-5), (h, ri - rb)
    imp, base = runs[1]
    assert np.asarray(imp.departures).sum() > 0 and np.asarray(base.goal).all()


def test_decisions_come_every_period_and_departures_are_counted(runs):
    imp, _ = runs[10]
    steps, dec = np.asarray(imp.steps), np.asarray(imp.decisions)
    np.testing.assert_array_equal(dec, -(-steps // 10))
    gaps = np.asarray(imp.gaps)
    assert np.isfinite(gaps).sum() == dec.sum() and np.nanmin(gaps) >= 0
    s = headroom.summarize(*runs[1])
    assert s["poses"] == 6 and 0 < s["share_departing"] < 1
    assert s["steps_diff"]["diff"] <= 0  # fewer steps to the goal here, paired by pose


def test_with_one_action_twice_the_rollouts_tie_and_nothing_departs():
    """Common random numbers: two copies of one action get the same rollout returns, so pi'
    keeps pi's action and replays pi's episode step for step, under camera noise too."""
    env = docking.EnvParams(sensing="camera", start_distance_m=0.8, t_max=120)
    imp, base = headroom.headroom(env, ControllerParams(), (8.0, 8.0), 0.99, KEY, 3, rollouts=2)
    assert int(np.asarray(imp.departures).sum()) == 0
    np.testing.assert_array_equal(imp.steps, base.steps)
    np.testing.assert_array_equal(np.nanmax(np.asarray(imp.gaps)), 0.0)
    with pytest.raises(ValueError, match="period = 0: must be at least 1"):
        headroom.headroom(env, ControllerParams(), (8.0, -8.0), 0.99, KEY, 3, period=0)


def test_the_poses_are_the_engines_shared_evaluation_poses():
    """With the root key of a run, pose i is that run's evaluation pose i: on a deterministic
    task the behaviour policy's episodes here are the run's linear_discrete ones, step for step."""
    from qran_jax.run import config as C
    from qran_jax.run import engine

    cfg = C.from_dict({"experiment": {"seeds": 1, "eval_poses": 3, "root_seed": 5,
                                      "controllers": ["linear_discrete"], "train_episodes": 0},
                       "env": {"sensing": "ideal", "start_distance_m": 0.8, "t_max": 300}})
    _, base = headroom.headroom(cfg.env, cfg.controller, cfg.qlearning.actions, 0.99,
                                jax.random.key(5), 3)
    res = engine.run(cfg, progress=False)
    np.testing.assert_array_equal(res.eval["linear_discrete"].steps[0, 0], base.steps)
    np.testing.assert_array_equal(res.eval["linear_discrete"].success[0, 0], base.goal)
    assert len(set(np.asarray(base.steps).tolist())) > 1  # three different starts


def test_the_improvement_takes_the_higher_score_and_keeps_an_optimal_base(monkeypatch):
    """Constructed scores in place of the rollouts: an action scoring higher is always taken;
    scores that make the base policy optimal leave pi' equal to pi, step for step."""
    from qran_jax.study import value_probe

    env = docking.EnvParams(start_distance_m=0.8, t_max=200)
    ctrl, acts = ControllerParams(), (-8.0, 8.0)

    def second_best(key, state, first, *rest):  # action 1 scores higher everywhere
        return jax.numpy.where(first == 1, 1.0, 0.0)

    monkeypatch.setattr(value_probe, "branch_return", second_best)
    imp, base = headroom.headroom(env, ctrl, acts, 0.99, KEY, 5)  # n_poses 5: a fresh trace
    v_base = np.asarray(base.decisions)  # pi decides every step
    assert (np.asarray(imp.decisions) == np.asarray(imp.steps)).all()
    # always +8 deg/s: pi' departs wherever pi's action is -8, which it is somewhere
    assert 0 < int(np.asarray(imp.departures).sum()) < int(np.asarray(imp.decisions).sum())
    assert v_base.sum() > 0

    def base_is_best(key, state, first, *rest):
        return jax.numpy.where(first == value_probe.prior_action(state.obs, ctrl, acts), 1.0, 0.0)

    monkeypatch.setattr(value_probe, "branch_return", base_is_best)
    imp, base = headroom.headroom(env, ctrl, acts, 0.99, KEY, 4)
    assert int(np.asarray(imp.departures).sum()) == 0
    np.testing.assert_array_equal(imp.steps, base.steps)
    np.testing.assert_array_equal(imp.ret, base.ret)
