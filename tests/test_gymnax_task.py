"""gymnax environments as tasks (tasks.gymnax_adapter): the adapter against gymnax's own step,
the config layer's checks for a task without priors, and an end-to-end run."""

from __future__ import annotations

import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

gymnax = pytest.importorskip("gymnax")  # the [gymnax] extra; `[test]` installs it

from qran_jax import tasks  # noqa: E402
from qran_jax.run import agent, engine  # noqa: E402
from qran_jax.run import config as C  # noqa: E402
from qran_jax.tasks import gymnax_adapter  # noqa: E402


def _config(name: str, **sections) -> C.Config:
    raw = {"env": {"task": f"gymnax:{name}", **sections.pop("env", {})}, **sections}
    return C.from_dict(raw)


def test_step_is_gymnaxs_own_step_without_its_auto_reset():
    task = tasks.get("gymnax:CartPole-v1")
    env, gp = gymnax.make("CartPole-v1")
    params = task.params_type()
    obs, state = task.reset(jax.random.key(0), params)
    ref_obs, ref_state = env.reset_env(jax.random.key(0), gp)
    np.testing.assert_array_equal(obs, ref_obs)
    for t in range(60):  # always push right: the pole falls within 60 steps
        key = jax.random.key(100 + t)
        obs, state, r, term, trunc, info = task.step(key, state, jnp.asarray(1), params)
        ref_obs, ref_state, ref_r, ref_done, _ = env.step_env(key, ref_state, 1, gp)
        np.testing.assert_array_equal(obs, ref_obs)
        assert float(r) == float(ref_r) == 1.0 and bool(term) == bool(ref_done)
        if bool(term):
            break
    assert bool(term) and not bool(trunc)
    # CartPole: falling is a failure, not the goal; the terminal observation is kept (no reset)
    assert bool(info["failure"]) and not bool(info["goal"]) and int(info["failure_reason"]) == 1
    assert abs(float(obs[2])) > 0.2  # the pole angle past gymnax's threshold, not a fresh start


def test_time_limit_truncates_and_is_cartpoles_goal_but_not_mountaincars():
    for name, goal_at_limit in (("CartPole-v1", True), ("MountainCar-v0", False)):
        task = tasks.get(f"gymnax:{name}")
        params = task.params_type(t_max=5)
        _, state = task.reset(jax.random.key(1), params)
        for t in range(5):
            _, state, _, term, trunc, info = task.step(jax.random.key(t), state, jnp.asarray(0)
                                                       if name == "CartPole-v1" else 1, params)
            assert bool(trunc) == (t == 4) and not bool(term)
        assert bool(info["goal"]) == goal_at_limit and not bool(info["failure"])


def test_learner_state_is_the_box_of_the_space_or_the_stated_bounds():
    task = tasks.get("gymnax:MountainCar-v0")
    p = task.params_type()
    np.testing.assert_allclose(task.learner_state(jnp.asarray([-1.2, 0.07]), p, "observation"),
                               [0.0, 1.0], atol=1e-6)
    np.testing.assert_allclose(task.learner_state(jnp.asarray([-0.3, 0.0]), p, "observation"),
                               [0.5, 0.5], atol=1e-6)
    cart = tasks.get("gymnax:CartPole-v1")
    s = cart.learner_state(jnp.asarray([0.0, 6.0, 0.0, -1.75]), cart.params_type(), "observation")
    np.testing.assert_allclose(s, [0.5, 1.0, 0.5, 0.25], atol=1e-6)  # velocities: +-3, +-3.5
    own = cart.params_type(obs_low=(-1.0, -1.0, -1.0, -1.0), obs_high=(1.0, 1.0, 1.0, 1.0))
    np.testing.assert_allclose(cart.learner_state(jnp.asarray([0.5, 0, 0, 0]), own, "x"),
                               [0.75, 0.5, 0.5, 0.5])
    grid = cart.health_obs(cart.params_type(), "observation", 41)
    assert grid.shape[-1] == 4 and float(grid[..., 1].max()) == pytest.approx(3.0)


def test_env_params_are_set_and_swept_like_any_section():
    cfg = _config("CartPole-v1", env={"gravity": 20.0, "t_max": 50})
    assert cfg.env.gravity == 20.0 and cfg.env.t_max == 50
    assert gymnax_adapter._gymnax_params("CartPole-v1", cfg.env).max_steps_in_episode == 50
    assert cfg.qlearning.prior == "none" and cfg.qlearning.state == "observation"
    assert cfg.qlearning.actions == (0.0, 1.0) and cfg.experiment.controllers == ("qran",)
    assert "profile" not in cfg.to_dict()["env"]
    assert C.from_dict(cfg.to_dict()) == cfg  # config.json reloads
    swept = _config("CartPole-v1", sweep={"env.gravity": [9.8, 20.0]})
    assert [c.env.gravity for _, c in C.conditions(swept)] == [9.8, 20.0]


@pytest.mark.parametrize("raw, message", [
    ({"env": {"task": "gymnax:CartPole-v9"}}, "task = 'gymnax:CartPole-v9': unknown; did you "
     "mean gymnax:CartPole-v1? allowed: a gymnax environment ("),
    ({"env": {"task": "gymnax:Pendulum-v1"}}, "continuous"),
    ({"env": {"task": "gymnax:Breakout-MinAtar"}}, "allowed: a flat vector of 1 to 8"),
    ({"env": {"task": "gymnax:CartPole-v1", "gravityy": 1.0}},
     "[env] gravityy: unknown key; did you mean gravity? (all keys: qran run --keys env "
     "--set env.task=gymnax:CartPole-v1)"),
    ({"env": {"task": "gymnax:CartPole-v1", "profile": "paper"}}, "[env] profile: unknown key"),
    ({"env": {"task": "gymnax:CartPole-v1"}, "qlearning": {"prior": "linear"}},
     "prior = 'linear': not a prior of task 'gymnax:CartPole-v1'; allowed: none"),
    ({"env": {"task": "gymnax:CartPole-v1"}, "experiment": {"controllers": ["linear", "qran"]}},
     "controllers = 'linear': not a controller of task 'gymnax:CartPole-v1'; allowed: qran"),
    ({"env": {"task": "gymnax:CartPole-v1"}, "qlearning": {"state": "alpha_beta"}},
     "allowed: observation"),
    ({"env": {"task": "gymnax:CartPole-v1"}, "qlearning": {"actions": [0, 2]}},
     "actions are the indices 0 to 1"),
    ({"env": {"task": "gymnax:CartPole-v1", "obs_low": [0, 0], "obs_high": [1, 1]}},
     "expected 4 values each"),
    ({"env": {"task": "gymnax:CartPole-v1"}, "sweep": {"env.task": ["docking"]}},
     "env.task: not swept"),
    ({"env": {"task": "docking"}, "qlearning": {"state": "observation"}},
     "allowed: alpha_beta, alpha_beta_p"),
])
def test_bad_gymnax_configs_get_one_line(raw, message):
    with pytest.raises(C.ConfigError) as err:
        C.from_dict(raw)
    assert message in str(err.value) and "\n" not in str(err.value)


def test_a_missing_extra_is_named(monkeypatch):
    monkeypatch.setitem(sys.modules, "gymnax", None)  # import gymnax now raises ImportError
    with pytest.raises(gymnax_adapter.GymnaxError, match=r"pip install -e '\.\[gymnax\]'"):
        gymnax_adapter._gymnax()


def test_an_unbounded_component_needs_stated_bounds(monkeypatch):
    monkeypatch.setitem(gymnax_adapter.SPECS, "CartPole-v1", gymnax_adapter.Spec(
        "truncated", {}, (), (1.0, 1.0, 1.0)))
    gymnax_adapter._box.cache_clear()
    try:
        with pytest.raises(ValueError, match="component 1 .*state the bounds"):
            gymnax_adapter.params_type("CartPole-v1")()
    finally:
        gymnax_adapter._box.cache_clear()


def test_engine_trains_and_evaluates_a_gymnax_task():
    cfg = _config("MountainCar-v0", experiment={"seeds": 3, "train_episodes": 2,
                                                "eval_poses": 2, "chunk_steps": 200},
                  ran={"capacity": 32})
    res = engine.build(cfg).run(progress=False)
    steps = np.asarray(res.train.steps)
    assert steps.shape == (1, 3, 2) and np.all(steps == 200)  # Q = 0 never reaches the goal
    out = res.eval["qran"]
    assert out.success.shape == (1, 3, 2) and not np.asarray(out.success).any()
    assert res.traj_fields == ("position", "velocity", "action")
    assert "q_grid" not in res.probe and "health_max_abs_q" in res.probe
    lo, hi = res.probe["return_bounds"][0]
    assert lo == pytest.approx(-100.0) and hi == pytest.approx(-1.0)
    assert agent.state_dim(agent.condition_of(cfg)) == 2
