"""Prior controllers: the linear controller of eq. (15) and the discrete-action mapping."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qran_jax.tasks.docking import controllers
from qran_jax.tasks.docking.controllers import BANG_BANG_ACTIONS, FIVE_ACTIONS, ControllerParams


def test_linear_controller_values_and_signs():
    obs = jnp.array([[30.0, 10.0, 20.0], [0.0, -8.0, 0.0], [5.0, 0.0, -4.0], [60.0, 0.0, 0.0]])
    np.testing.assert_allclose(controllers.linear(obs), [9.5, -2.0, -1.4, 0.0], rtol=1e-6)
    # Goal to the left of the heading (alpha > 0): turn left (counter-clockwise, positive).
    assert float(controllers.linear(jnp.array([10.0, 5.0, 0.0]))) > 0
    gains = ControllerParams(k_alpha=1.0, k_beta=-2.0)
    np.testing.assert_allclose(controllers.linear(jnp.array([0.0, 3.0, 1.0]), gains), 1.0)


def test_linear_controller_gains_are_traced_under_jit_and_vmap():
    obs = jnp.array([1.0, 2.0, 3.0])
    gains = ControllerParams(k_alpha=jnp.array([0.25, 0.5]), k_beta=jnp.array([0.35, 0.0]))
    out = jax.jit(jax.vmap(controllers.linear, in_axes=(None, 0)))(obs, gains)
    np.testing.assert_allclose(out, [0.25 * 2 + 0.35 * 3, 1.0], rtol=1e-6)


def test_controller_params_validation():
    with pytest.raises(ValueError, match="^k_alpha = nan: not a finite number"):
        ControllerParams(k_alpha=float("nan"))


@pytest.mark.parametrize("v_rot, index", [
    (3.0, 1), (-0.1, 0), (0.0, 0), (1e-6, 1), (-100.0, 0), (100.0, 1),
])
def test_to_discrete_bang_bang(v_rot, index):
    assert int(controllers.to_discrete(v_rot, BANG_BANG_ACTIONS)) == index


@pytest.mark.parametrize("v_rot, index", [
    (-6.0, 0),  # tie between -8 and -4: the lower index
    (-5.9, 1), (2.0, 2), (2.1, 3), (3.0, 3), (6.0, 3), (6.1, 4), (100.0, 4), (-0.5, 2),
])
def test_to_discrete_five_actions_nearest_with_ties_low(v_rot, index):
    assert int(controllers.to_discrete(v_rot, FIVE_ACTIONS)) == index


def test_to_discrete_batches_and_returns_int32():
    v = jnp.array([[-9.0, 9.0], [0.5, -0.5]])
    idx = jax.jit(controllers.to_discrete)(v, jnp.asarray(FIVE_ACTIONS))
    assert idx.dtype == jnp.int32 and idx.shape == (2, 2)
    np.testing.assert_array_equal(idx, [[0, 4], [2, 2]])


@pytest.mark.slow  # an engine run (~40 s); the mapping on random observations stays in the suite
def test_the_behaviour_policy_evaluates_as_the_linear_prior_mapped_to_the_action_set():
    """``linear_discrete``: every command is the action of A nearest eq. (15) at the sensed
    angles the step started from (the trajectory rows hold the angles after each step)."""
    from pathlib import Path

    from qran_jax.run import config, engine

    sets = ["experiment.seeds=2", "experiment.train_episodes=1", "experiment.eval_poses=3",
            "experiment.trajectory_seeds=1", "experiment.chunk_steps=500",
            "experiment.controllers=['linear', 'linear_discrete']", "env.t_max=300",
            "qlearning.actions=[-8.0, -4.0, 0.0, 4.0, 8.0]"]
    cfg = config.load(Path(__file__).resolve().parents[1] / "configs" / "quickstart.toml", sets)
    res = engine.run(cfg, progress=False)
    traj, mask = res.trajectories["linear_discrete"]
    fields = res.traj_fields
    v = traj[0, 0, ..., fields.index("v_rot_deg_s")]
    alpha, beta = (traj[0, 0, ..., fields.index(f"{k}_deg")] for k in ("alpha", "beta"))
    gains = cfg.controller
    expected = gains.k_alpha * alpha[:, :-1] + gains.k_beta * beta[:, :-1]  # eq. (15), float64
    acts = np.array(cfg.qlearning.actions)
    nearest = acts[np.argmin(np.abs(expected[..., None] - acts), axis=-1)]
    both = mask[0, 0, :, 1:]
    assert both.sum() > 100
    np.testing.assert_array_equal(v[:, 1:][both], nearest[both])
    assert set(np.unique(v[mask[0, 0]])) <= set(acts)
    assert not np.array_equal(res.trajectories["linear"][0][..., fields.index("v_rot_deg_s")],
                              traj[..., fields.index("v_rot_deg_s")])


@pytest.mark.parametrize("actions", [BANG_BANG_ACTIONS, FIVE_ACTIONS])
def test_discretized_controllers_are_to_discrete_of_the_continuous_ones(actions):
    """``linear_discrete`` / ``ran_discrete`` (agent.controller_action) on random observations
    equal ``controllers.to_discrete`` of ``linear`` / ``supervised_ran``'s commands."""
    from qran_jax.learn import ran
    from qran_jax.run import agent, config

    cfg = config.from_dict({"qlearning": {"actions": list(actions)}})
    cond = agent.condition_of(cfg)
    setup = agent.Setup(cond, jax.random.key(0), jax.random.key(1))
    rng = np.random.default_rng(0)
    xs = jnp.asarray(rng.uniform(0, 1, (64, 2)), jnp.float32)
    net, _ = ran.fit(cond.supervised_ran, xs, jnp.sin(4 * xs[:, 0]) - xs[:, 1], epochs=2)
    obs = jnp.asarray(np.stack([rng.uniform(0, 60, 200), rng.uniform(-80, 80, 200),
                                rng.uniform(-60, 60, 200)], -1), jnp.float32)
    acts = np.asarray(actions)
    for which, base in (("linear", lambda o: controllers.linear(o, cond.controller)),
                        ("ran", lambda o: controllers.supervised_ran(
                            cond.supervised_ran, net, o, cond.env,
                            cond.supervised.output_scale))):
        got = jax.vmap(lambda o, w=which: agent.controller_action(
            setup, None, net, o, f"{w}_discrete"))(obs)
        want = acts[np.asarray(controllers.to_discrete(jax.vmap(base)(obs), actions))]
        np.testing.assert_array_equal(np.asarray(got), want)
        assert len(np.unique(want)) > 1, which  # the observations span the switching line
