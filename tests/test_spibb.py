"""SPIBB (learn/spibb.py, issue 43): the grid of visit counts against hand-computed cells and a
NumPy loop, the choice against a NumPy Pi_b-SPIBB, and through the engine: a threshold no count
reaches is the prior, a threshold of 0 is the learner's greedy behaviour, the counts are the
learned transitions, "qran_spibb" evaluates, and checkpoints carry the counts."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_checkpoint import resumed_after_crash

from qran_jax.learn import spibb
from qran_jax.run import agent, engine, results
from qran_jax.run import config as C
from qran_jax.viz import replay

# Kinematic base, ideal sensing, short episodes: the behaviour switches after 2 of 4 episodes.
TINY = """
[experiment]
name = "tiny-spibb"
seeds = 2
train_episodes = 4
eval_poses = 2
chunk_steps = 60
trajectory_seeds = 0
controllers = ["qran"]
[env]
dynamics = "kinematic"
sensing = "ideal"
t_max = 100
[ran]
capacity = 16
"""
SPIBB_SETS = ["qlearning.behaviour_after=2", "qlearning.behaviour_spibb=true",
              "qlearning.spibb_bins=4", "sweep.qlearning.spibb_threshold=[0, 3, 1e9]",
              "experiment.controllers=['qran', 'qran_spibb', 'linear_discrete']"]


def _tiny(tmp_path: Path, *sets: str) -> C.Config:
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    return C.load(path, list(sets))


def _cond(res: engine.Results, c: int) -> agent.EpisodeLog:
    return jax.tree.map(lambda x: np.asarray(x)[c], res.train)


def _same(a, b) -> None:
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


# ---------------------------------------------------------------------------------------------
# The pure functions


def test_cell_is_the_hand_computed_grid_and_clips_at_the_box_edges():
    s = jnp.array([[0.0, 0.0], [0.249, 0.25], [0.5, 0.74], [0.999, 1.0], [-0.3, 1.7]])
    got = np.stack([np.asarray(spibb.cell(x, 4)) for x in s])
    np.testing.assert_array_equal(got, [[0, 0], [0, 1], [2, 2], [3, 3], [0, 3]])
    # another box: [-80, 80] deg in 8 cells of 20 deg
    alpha = jnp.array([-80.0, -60.5, -60.0, 0.0, 79.9, 80.0, 95.0])
    got = [int(spibb.cell(a[None], 8, -80.0, 80.0)[0]) for a in alpha]
    assert got == [0, 0, 1, 4, 7, 7, 7]


def test_update_counts_like_a_numpy_loop():
    rng = np.random.default_rng(0)
    n, bins, actions = 300, 5, 3
    s = rng.uniform(-0.1, 1.1, (n, 2))
    a = rng.integers(0, actions, n)
    live = rng.uniform(size=n) < 0.8
    counts = spibb.init(bins, 2, actions)
    assert counts.shape == (5, 5, 3) and counts.dtype == jnp.float32
    step = jax.jit(spibb.update)
    for i in range(n):
        counts = step(counts, jnp.asarray(s[i]), jnp.int32(a[i]), jnp.bool_(live[i]))
    want = np.zeros((bins, bins, actions))
    for i in np.flatnonzero(live):
        idx = np.clip(np.floor(s[i] * bins).astype(int), 0, bins - 1)
        want[idx[0], idx[1], a[i]] += 1
    np.testing.assert_array_equal(np.asarray(counts), want)
    assert spibb.init(0, 3, 2).size == 0  # nothing to count: zero size


def _numpy_spibb(q, prior, counts, threshold):
    """Pi_b-SPIBB of a deterministic baseline, written out: the baseline's mass stays on its
    rarely seen pair, else it all goes to the best well-seen action."""
    if counts[prior] < threshold:
        return prior
    seen = [a for a in range(len(q)) if counts[a] >= threshold]
    return max(seen, key=lambda a: (q[a], -a))  # ties: the lowest index, as argmax


def test_choice_is_the_prior_exactly_where_its_pair_is_rare():
    rng = np.random.default_rng(1)
    choose = jax.jit(spibb.choice)
    for _ in range(400):
        n_actions = int(rng.integers(2, 6))
        q = rng.normal(size=n_actions).astype(np.float32)
        counts = rng.integers(0, 12, n_actions).astype(np.float32)
        prior, threshold = int(rng.integers(n_actions)), float(rng.integers(0, 12))
        got = int(choose(jnp.asarray(q), jnp.int32(prior), jnp.asarray(counts),
                         jnp.float32(threshold)))
        assert got == _numpy_spibb(q, prior, counts, threshold)
        assert (got == prior) or counts[prior] >= threshold  # the prior wherever it is rare
    q = jnp.array([0.1, 0.5, 0.3])  # threshold 0: greedy on Q whatever the counts
    assert int(spibb.choice(q, jnp.int32(2), jnp.zeros(3), 0.0)) == 1


# ---------------------------------------------------------------------------------------------
# Through the engine


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The prior's behaviour, behaviour_after alone, and SPIBB at thresholds 0, 3 and 1e9."""
    tmp = tmp_path_factory.mktemp("spibb")
    return {"prior": engine.run(_tiny(tmp), progress=False),
            "after": engine.run(_tiny(tmp, "qlearning.behaviour_after=2"), progress=False),
            "spibb": engine.run(_tiny(tmp, *SPIBB_SETS), progress=False)}


def test_a_threshold_no_count_reaches_is_the_prior_and_zero_is_the_greedy_behaviour(runs):
    spibb_run = runs["spibb"]
    _same(_cond(spibb_run, 2), _cond(runs["prior"], 0))  # threshold 1e9: the prior's episodes
    _same(_cond(spibb_run, 0), _cond(runs["after"], 0))  # threshold 0: behaviour_after alone
    steps = np.asarray(spibb_run.train.steps)
    assert not np.array_equal(steps[0, :, 2:], steps[2, :, 2:])  # the switch changed episodes
    np.testing.assert_array_equal(steps[0, :, :2], steps[2, :, :2])  # not before it


def test_qran_spibb_evaluates_between_the_greedy_and_the_prior(runs):
    ev = runs["spibb"].eval
    for name in ("success", "steps", "failure"):
        # threshold 0 sees every action: greedy Q-RAN; 1e9 none: the prior's discrete action
        np.testing.assert_array_equal(np.asarray(getattr(ev["qran_spibb"], name))[0],
                                      np.asarray(getattr(ev["qran"], name))[0])
        np.testing.assert_array_equal(np.asarray(getattr(ev["qran_spibb"], name))[2],
                                      np.asarray(getattr(ev["linear_discrete"], name))[2])
    assert np.asarray(ev["qran_spibb"].steps).shape == (3, 2, 2)


@pytest.mark.parametrize("period", [1, 3])
def test_the_counts_are_the_learned_transitions(tmp_path, period):
    prog = engine.build(_tiny(tmp_path, *SPIBB_SETS, f"qlearning.decision_period={period}"))
    group = prog.groups[0]
    assert group.needs_visits
    agents = prog.train(group, prog.setups(group))
    visits = np.asarray(agents.visits)[:6]
    assert visits.shape == (6, 4, 4, 2)
    steps = np.asarray(agents.log.steps)[:6]
    learned = (-(-steps // period)).sum(-1)  # one transition per option (per step for K = 1)
    np.testing.assert_array_equal(visits.sum(axis=(1, 2, 3)), learned)
    # an agent that needs no counts keeps a zero-size grid
    plain = engine.build(_tiny(tmp_path))
    assert not plain.groups[0].needs_visits
    shapes = jax.eval_shape(lambda s: plain.init(plain.groups[0], s),
                            plain.setups(plain.groups[0]))
    assert shapes.visits.size == 0


def test_a_spibb_run_resumed_from_a_checkpoint_is_bit_identical(tmp_path, runs):
    cfg = _tiny(tmp_path, *SPIBB_SETS)
    reference = results.metrics_arrays(runs["spibb"])
    got = results.metrics_arrays(resumed_after_crash(cfg, tmp_path / "run.ckpt", 4))
    for k in reference:
        np.testing.assert_array_equal(reference[k], got[k], err_msg=k)


# ---------------------------------------------------------------------------------------------
# Configs and replays


def test_spibb_configs_are_checked(tmp_path):
    with pytest.raises(C.ConfigError, match=r"behaviour_spibb = True: .*behaviour_after >= 1"):
        _tiny(tmp_path, "qlearning.behaviour_spibb=true")
    with pytest.raises(C.ConfigError, match="behaviour_fallback = True, behaviour_spibb = True: "
                                            "two rules"):
        _tiny(tmp_path, "qlearning.behaviour_after=1", "qlearning.behaviour_spibb=true",
              "qlearning.behaviour_fallback=true")
    with pytest.raises(C.ConfigError, match="spibb_bins = 0: out of range"):
        _tiny(tmp_path, "qlearning.spibb_bins=0")
    with pytest.raises(C.ConfigError, match="spibb_threshold = -1.0: out of range"):
        _tiny(tmp_path, "qlearning.spibb_threshold=-1")
    with pytest.raises(C.ConfigError, match="controllers = 'qran_spibb': falls back on the prior"):
        _tiny(tmp_path, "qlearning.prior='none'", "experiment.controllers=['qran_spibb']")


def test_qran_spibb_is_not_replayed_and_leaves_the_other_replays_alone(tmp_path):
    cfg = _tiny(tmp_path, "experiment.controllers=['qran', 'qran_spibb']")
    source = replay.Source(cfg, "tiny", None, None)
    with pytest.raises(replay.RenderError, match="'qran_spibb': not replayed"):
        replay.choose(source, "qran_spibb", 0, 0)
    assert "qran_spibb" not in replay.replay_names(cfg, agent.condition_of(cfg), "qran")
    assert "qran_spibb" in agent.program_names(cfg.experiment.controllers, "linear")
