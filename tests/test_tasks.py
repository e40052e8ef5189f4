"""The task protocol (qran_jax.tasks): the registry, the shared auto-reset pieces, the docking
task behind it, and an agent that learns a task the package has never heard of."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qran_jax import tasks
from qran_jax.learn import qlearning, ran
from qran_jax.run import agent
from qran_jax.run.config import SupervisedConfig
from qran_jax.tasks import docking, protocol
from qran_jax.tasks.docking import controllers
from qran_jax.tasks.docking import task as docking_task


def test_registry_names_the_tasks_and_refuses_others():
    assert tasks.get("docking") is docking_task.TASK
    with pytest.raises(ValueError, match="task = 'cartpole': unknown; allowed: docking"):
        tasks.get("cartpole")
    with pytest.raises(ValueError, match="allowed: docking"):
        docking.EnvParams(task="cartpole")


def test_reset_where_resets_only_where_done():
    def reset(key, params):
        return jnp.full((2,), 7.0), {"t": jnp.zeros((), jnp.int32), "x": jnp.ones(3)}

    obs, state = jnp.zeros(2), {"t": jnp.asarray(5, jnp.int32), "x": jnp.zeros(3)}
    kept = protocol.reset_where(reset, jnp.asarray(False), jax.random.key(0), obs, state, None)
    fresh = protocol.reset_where(reset, jnp.asarray(True), jax.random.key(0), obs, state, None)
    assert float(kept[0][0]) == 0.0 and int(kept[1]["t"]) == 5
    assert float(fresh[0][0]) == 7.0 and int(fresh[1]["t"]) == 0 and float(fresh[1]["x"][0]) == 1


def test_docking_task_is_todays_docking_functions():
    params = docking.EnvParams()
    t = tasks.get("docking")
    assert t.reset is docking.reset and t.step is docking.step
    assert t.reward_levels(params) == (1.0, -0.2, -0.001, 1000)
    acts = (-8.0, 8.0)
    assert float(t.action(acts, jnp.asarray(1))) == 8.0
    v = jnp.asarray([-3.0, 0.0, 2.5])
    np.testing.assert_array_equal(t.nearest(v, jnp.asarray(acts)), controllers.to_discrete(v, acts))
    obs = jnp.asarray([30.0, 12.0, -20.0])
    np.testing.assert_allclose(t.learner_state(obs, params, "alpha_beta"),
                               [(12 + 80) / 160, (-20 + 60) / 120], rtol=1e-6)
    assert t.priors == ("linear", "ran")
    obs2, _, _, _, _, info = t.step(jax.random.key(1), t.reset(jax.random.key(0), params)[1],
                                    jnp.asarray(8.0), params)
    row = t.trajectory_row(info, obs2, jnp.asarray(8.0))
    assert row.shape == (len(t.trajectory_fields),)
    np.testing.assert_allclose(row[:2], [info["x"] * 1e3, info["y"] * 1e3])


# A task that no module of the package knows: walk a line from 0 to 5 by steps of +-1; the goal
# is 5, falling off at -3 fails, every step costs 0.01. The learner sees (x, t / t_max): a state
# of two components, as the docking task's default (QConfig.state sets the net's input size, and
# QConfig.prior takes the docking priors' names: the prior is called "linear" here).
@dataclasses.dataclass(frozen=True)
class LineParams:
    task: str = "line"
    t_max: int = 40


jax.tree_util.register_dataclass(LineParams, data_fields=[], meta_fields=["task", "t_max"])


def _line_reset(key, params):
    del key, params
    return jnp.zeros(2), {"x": jnp.zeros(()), "t": jnp.zeros((), jnp.int32)}


def _line_step(key, state, action, params):
    del key
    x, t = state["x"] + action, state["t"] + 1
    goal, fell = x >= 5.0, x <= -3.0
    reward = jnp.where(goal, 1.0, jnp.where(fell, -0.2, -0.01))
    info = {"goal": goal, "failure": fell, "failure_reason": fell.astype(jnp.int32), "x": x}
    obs = jnp.stack([x, t.astype(x.dtype)])
    return obs, {"x": x, "t": t}, reward, goal | fell, (t >= params.t_max) & ~(goal | fell), info


LINE = protocol.Task(
    name="line", reset=_line_reset, step=_line_step,
    learner_state=lambda obs, params, form: jnp.stack([(obs[0] + 3.0) / 8.0,
                                                       obs[1] / params.t_max]),
    action=lambda actions, index: jnp.asarray(actions)[index],
    nearest=controllers.to_discrete, priors=("linear",),
    prior=lambda which, cond, prior_net, obs: jnp.ones(()),  # always step right
    demonstration=lambda key, reset_key, cond: (jnp.zeros((1, 1)), jnp.zeros((1,))),
    reward_levels=lambda params: (1.0, -0.2, -0.01, params.t_max),
    trajectory_fields=("x",), trajectory_row=lambda info, obs, action: obs[:1],
    params_type=LineParams, resolve_env=protocol.plain_env, states=("alpha_beta",), defaults=(),
    check_actions=lambda actions, params: None,
    health_obs=lambda params, form, n_grid: jnp.zeros((1, n_grid, 2)),
)


def test_the_agent_learns_and_evaluates_a_task_it_has_never_heard_of(monkeypatch):
    monkeypatch.setattr(tasks, "get", lambda name: {"line": LINE}[name])
    q = qlearning.QConfig(actions=(-1.0, 1.0), prior="linear", epsilon0=0.0)
    cfg = ran.RANConfig(capacity=32, input_dim=qlearning.input_dim(q))
    cond = agent.Condition(env=LineParams(), ran=cfg, q=q, supervised=SupervisedConfig(),
                           supervised_ran=ran.RANConfig(capacity=4, input_dim=1),
                           controller=None)
    setup = agent.Setup(cond, jax.random.key(3), jax.random.key(4))
    n_episodes = 5

    @jax.jit
    def train(setup):
        a = agent.init_agent(setup, n_episodes, needs_sup=False)
        return jax.lax.fori_loop(0, 200, lambda _, a: agent.train_step(setup, a, n_episodes), a)

    trained = train(setup)
    # the prior walks right: each episode reaches x = 5 in 5 steps
    assert int(trained.episode) == n_episodes
    np.testing.assert_array_equal(np.asarray(trained.log.steps), [5] * n_episodes)
    assert bool(np.asarray(trained.log.success).all())
    assert int(trained.net.count) >= 1  # the RAN grew on the task's transitions
    lo, hi = agent.return_bounds(cond)
    assert float(hi) == 1.0 and float(lo) < -0.2
    carry = agent.eval_start(setup, jnp.asarray(0))
    carry, row = agent.eval_step(setup, trained.net, trained.prior_net, carry, jnp.asarray(0),
                                 ("linear", "qran"), jnp.asarray(0))
    assert row.shape == (1,) and float(row[0]) == 1.0
