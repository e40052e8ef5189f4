"""The replay of `qran render`: the run's episode exactly, its saved nets, the fallbacks, bad input."""

from __future__ import annotations

import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import QUICK
from test_layout import import_graph

from qran_jax import cli
from qran_jax.learn import mlp_q, qlearning, ran
from qran_jax.run import config as cfg_mod
from qran_jax.run import engine, results
from qran_jax.viz import replay


def _one_line(err: str, prefix: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(prefix), err
    return lines[0]


def test_episode_agrees_with_the_saved_trajectory(tiny_run, episode):
    arrays = np.load(tiny_run / "metrics.npz")
    assert episode.steps == arrays["eval_qran_steps"][0, 0, 0]
    assert episode.success == arrays["eval_qran_success"][0, 0, 0]
    traj = arrays["traj_qran"][0, 0, 0, :episode.steps]
    np.testing.assert_array_equal(np.float32(1e3 * episode.pose[1:, 0]), traj[:, 0])
    np.testing.assert_array_equal(episode.v_rot, traj[:, 5])
    problems, checked = replay.compare_with_run(episode, arrays, replay.Choice("qran", 0, 0, 0))
    assert problems == [] and "x/y/theta" in checked
    moved = dict(arrays, traj_qran=arrays["traj_qran"] + 1.0)  # 1 mm off: noticed
    problems, _ = replay.compare_with_run(episode, moved, replay.Choice("qran", 0, 0, 0))
    assert len(problems) == 1 and "x/y/theta differ from step 1" in problems[0]


def test_a_replay_that_differs_is_one_warning(tiny_run, tmp_path, capsys):
    run = tmp_path / "changed"
    shutil.copytree(tiny_run, run)
    arrays = dict(np.load(run / "metrics.npz"))
    arrays["eval_qran_steps"] = arrays["eval_qran_steps"] + 3
    np.savez(run / "metrics.npz", **arrays)
    out = tmp_path / "x.gif"
    assert cli.main(["render", str(run), "--batch", "run", "--every", "30", "--out",
                     str(out)]) == 0
    err = capsys.readouterr().err.splitlines()
    (line,) = [x for x in err if x.startswith("qran: warning")]  # the rest: progress lines
    assert line.startswith("qran: warning: the replay differs")
    assert "steps" in line and "(run: " in line
    assert out.is_file()


def test_the_saved_nets_are_the_nets_of_the_runs_trajectories(tiny_run, episode):
    arrays = np.load(tiny_run / "metrics.npz")
    assert arrays["trajnet_q_weights"].shape == (1, 1, 32)  # [C, T, capacity]
    assert arrays["trajnet_prior_count"].shape == (1, 1)
    source = replay.load_source(tiny_run)
    choice = replay.choose(source, "qran", 0, 0)
    saved = replay.saved_nets(source, replay.training_plan(source.config, choice, "saved"), choice)
    trained = replay.trained_nets(replay.training_plan(source.config, choice, "run"), "qran")
    trained = [ran.resize(t, ran.slots(n)) for t, n in zip(trained, saved, strict=True)]
    for a, b in zip(jax.tree.leaves(saved), jax.tree.leaves(trained), strict=True):
        np.testing.assert_array_equal(a, b)  # the run's batch trained again: the same nets
    assert int(saved[0].count) > 0
    replayed = replay.replay(source, choice, "saved")  # the recorded episode, step by step
    np.testing.assert_array_equal(replayed.pose, episode.pose)
    assert replayed.steps == arrays["eval_qran_steps"][0, 0, 0]
    assert replay.compare_with_run(replayed, arrays, choice)[0] == []


def _no_training(monkeypatch) -> None:
    def refuse(*args, **kwargs):
        raise AssertionError("trained")

    monkeypatch.setattr(replay, "trained_nets", refuse)
    monkeypatch.setattr(engine.Program, "train", refuse)
    monkeypatch.setattr(engine.Program, "init", refuse)


def test_render_with_the_saved_nets_trains_nothing(tiny_run, tmp_path, capsys, monkeypatch):
    _no_training(monkeypatch)
    out = tmp_path / "saved.png"
    assert cli.main(["render", str(tiny_run), "--pose", "1", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert "replay matches" in captured.out and "(with the run's saved networks)" in captured.out
    assert captured.err == "" and out.read_bytes()[:4] == b"\x89PNG"


def test_a_saved_replay_that_differs_falls_back_to_training(tiny_run, tmp_path, capsys,
                                                            monkeypatch):
    run = tmp_path / "changed"
    shutil.copytree(tiny_run, run)
    arrays = dict(np.load(run / "metrics.npz"))
    good = replay.load_source(tiny_run)
    arrays["trajnet_q_weights"] = -arrays["trajnet_q_weights"]  # another greedy policy
    np.savez(run / "metrics.npz", **arrays)
    calls = []

    def saved_instead(plan, which, log=lambda _: None, again=True):  # the run's nets, untrained
        calls.append(plan.batch)
        choice = replay.Choice(which, 0, 0, 0)
        return replay.saved_nets(good, replay.training_plan(good.config, choice, "saved"), choice)

    monkeypatch.setattr(replay, "trained_nets", saved_instead)
    source = replay.load_source(run)
    checked = replay.replay_checked(source, replay.choose(source, "qran", 0, 0),
                                    log=lambda line: print(line))
    assert calls == ["seed"] and checked.problems == [] and checked.batch == "seed"
    (line,) = capsys.readouterr().out.splitlines()
    assert line.startswith("qran: the replay with the run's saved networks differs from the run")
    assert "trying --batch seed" in line


def test_a_run_without_saved_nets_is_trained_again(tiny_run, tmp_path, capsys, monkeypatch):
    old = tmp_path / "old"  # as runs were written before they saved nets
    shutil.copytree(tiny_run, old)
    arrays = {k: v for k, v in np.load(old / "metrics.npz").items()
              if not k.startswith("trajnet_")}
    np.savez(old / "metrics.npz", **arrays)
    source = replay.load_source(old)
    choice = replay.choose(source, "qran", 0, 1)
    assert "has no saved networks" in replay.missing_nets(source, choice)
    assert replay.attempts(source, choice, "auto") == ("seed", "run")
    new = replay.load_source(tiny_run)
    assert replay.attempts(new, choice, "auto") == ("saved", "seed", "run")
    assert replay.attempts(new, replay.choose(new, "qran", 1, 1), "auto") == ("seed", "run")
    out = tmp_path / "old.gif"
    assert cli.main(["render", str(old), "--pose", "1", "--batch", "run", "--every", "30",
                     "--out", str(out)]) == 0
    assert "replay matches" in capsys.readouterr().out and out.is_file()
    assert cli.main(["render", str(old), "--batch", "saved"]) == 2
    assert "--batch saved: " in _one_line(capsys.readouterr().err, "qran: error: ")


def test_saved_nets_of_other_shapes_and_structures_round_trip():
    """Conditions of a sweep may save nets of other capacities, action sets, Q forms or
    approximators: every one comes back as it was saved."""
    rng = np.random.default_rng(0)

    def filled(tree):  # a batch of T = 2 nets with every leaf random
        return jax.tree.map(lambda x: rng.normal(size=(2, *np.shape(x))).astype(np.asarray(
            x).dtype), tree)

    joint = ran.init(ran.RANConfig(capacity=8))
    per_action = qlearning.init_net(ran.RANConfig(capacity=16), qlearning.QConfig(
        q_form="per_action", actions=(-8.0, 0.0, 8.0)), jax.random.key(0))
    mlp = mlp_q.init(jax.random.key(1), 3, (4,), 2, "adam")
    nets = [(filled(q), filled(ran.init(ran.RANConfig(capacity=c, input_dim=2))))
            for q, c in ((joint, 4), (per_action, 8), (mlp, 4))]
    arrays = results.net_arrays(nets)
    assert arrays["trajnet_q_centers"].shape == (3, 2, 3, 16, 3)  # the largest of each axis
    for c, (q, prior) in enumerate(nets):
        for t in range(2):
            for prefix, net in zip(results.NET_PREFIXES, (q, prior), strict=True):
                like = jax.tree.map(lambda x, t=t: x[t], net)
                back = results.saved_net(arrays, prefix, like, c, t)
                for a, b in zip(jax.tree.leaves(back), jax.tree.leaves(like), strict=True):
                    np.testing.assert_array_equal(a, b)
    assert results.saved_net(arrays, "q", joint, 0, 2) is None  # past the trajectory seeds
    assert results.saved_net({}, "q", joint, 0, 0) is None  # a run without saved nets


def test_the_one_agent_batch_has_the_runs_keys_for_that_seed(tiny_run):
    source = replay.load_source(tiny_run)
    choice = replay.choose(source, "qran", 1, 0)
    one, batch = (replay.training_plan(source.config, choice, b) for b in ("seed", "run"))
    assert one.row == 0 and batch.row == 1 and one.group.needs_supervised == batch.group.needs_supervised
    for a, b in zip(jax.tree.leaves(one.setups), jax.tree.leaves(batch.setups), strict=True):
        np.testing.assert_array_equal(a[0], b[1])


def test_the_replays_of_a_runs_controllers_share_one_program(tiny_run, episode):
    """The controller is traced (``names[index]``): replaying "linear" and "qran" of one run
    takes the program that replayed ``episode`` (its "qran" episode), with nothing compiled
    again. Its "qran" replay is ``episode`` to the bit, and its "linear" one commands eq. (15)
    of the observation each step starts from."""
    source = replay.load_source(tiny_run)
    choice = replay.choose(source, "qran", 0, 0)
    plan = replay.training_plan(source.config, choice, "saved")
    nets = replay.placeholder_nets(plan.cond, *replay.saved_nets(source, plan, choice))
    row = jax.tree.map(lambda x: x[plan.row], plan.setups)
    names = replay.replay_names(source.config, plan.cond, "qran")
    compiled = replay._replay_arrays._jitted._cache_size
    before = compiled()
    first, rows = {}, {}
    for w in ("linear", "qran"):
        first[w], rows[w] = jax.device_get(replay._replay_arrays(
            row, *nets, jnp.int32(0), names, jnp.int32(names.index(w)), plan.cond.env.t_max))
    assert before >= 1 and compiled() == before
    n = episode.steps
    np.testing.assert_array_equal(rows["qran"]["v_rot"][:n], episode.v_rot)
    np.testing.assert_array_equal(rows["qran"]["pose"][:n], episode.pose[1:])
    obs = np.concatenate([first["linear"]["obs"][None], rows["linear"]["obs"]]).astype(float)
    live = np.asarray(rows["linear"]["live"], bool)
    gains = source.config.controller
    expected = gains.k_alpha * obs[:-1, 1] + gains.k_beta * obs[:-1, 2]
    assert live.sum() > 10
    np.testing.assert_allclose(rows["linear"]["v_rot"][live], expected[live], atol=1e-4)
    # the evaluation's program's names: the run's controllers, "qran", the prior's two
    names_of = lambda c: replay.replay_names(source.config, plan.cond, c)  # noqa: E731
    assert names == ("linear", "linear_discrete", "qran") == names_of("linear")


# a run and its replay at H = 3 (~20 s); the engine's hold (test_variants) and the replay's
# agreement with its run (test_episode_agrees_with_the_saved_trajectory) stay in the unit suite
@pytest.mark.slow
def test_a_replay_holds_the_q_controllers_choice_over_the_decision_period():
    """With ``qlearning.decision_period = 3`` the Q-based controllers hold each choice 3 steps
    in the engine's evaluation, and so does the replay of that episode. ``qran_fallback`` with a
    margin no Q reaches chooses the behaviour policy's action, which would change within the
    blocks if it were chosen every step."""
    sets = ["experiment.seeds=1", "experiment.train_episodes=1", "experiment.eval_poses=1",
            "experiment.trajectory_seeds=1", "experiment.chunk_steps=200",
            "experiment.controllers=['qran_fallback']", "env.sensing='ideal'", "env.t_max=100",
            "ran.capacity=32", "qlearning.decision_period=3", "qlearning.fallback_margin=1e6"]
    res = engine.run(cfg_mod.load(QUICK, sets), progress=False)
    traj, mask = res.trajectories["qran_fallback"]
    run_v = traj[0, 0][mask[0, 0], res.traj_fields.index("v_rot_deg_s")]
    source = replay.load_source(QUICK, sets)
    episode = replay.replay(source, replay.choose(source, "qran_fallback", 0, 0), batch="seed")
    assert episode.steps == len(run_v)
    np.testing.assert_array_equal(episode.v_rot, run_v)
    t = np.arange(episode.steps)
    np.testing.assert_array_equal(episode.v_rot, episode.v_rot[t - t % 3])  # held 3 steps
    gains = source.config.controller
    every_step = np.where(gains.k_alpha * episode.obs[:-1, 1] + gains.k_beta * episode.obs[:-1, 2]
                          > 0, 8.0, -8.0)  # eq. (15) to the nearest of {-8, 8}, each step
    assert np.sum(every_step != episode.v_rot) > 5


@pytest.mark.parametrize("args, message", [
    (["--seed", "2"], "--seed 2: out of range; allowed: 0 to 1"),
    (["--pose", "-1"], "--pose -1: out of range; allowed: 0 to 1"),
    (["--condition", "1"], "--condition 1: out of range; allowed: 0 to 0"),
    (["--controller", "linear"], "'linear': not evaluated by tiny; allowed: qran"),
    (["--controller", "pid"], "allowed: qran"),
    (["--out", "x.jpg"], "unknown format '.jpg'; allowed: .gif, .png, .mp4"),
    (["--set", "ran.eta0=0.1"], "--set changes a config"),
    (["--every", "0"], "--every 0: allowed: 1 or more"),
    (["--batch", "all"], "--batch 'all'; allowed: auto, saved, seed, run"),
    (["--batch", "saved", "--seed", "1"], "--batch saved: seed 1 has no saved networks (the "
     "run saved those of its 1 trajectory seeds)"),
])
def test_bad_input_exits_2_with_one_line(tiny_run, capsys, args, message):
    assert cli.main(["render", str(tiny_run), *args]) == 2
    assert message in _one_line(capsys.readouterr().err, "qran: error: ")


def test_missing_or_unusable_sources_and_outputs(tiny_run, tmp_path, capsys):
    cases = [
        ([str(tmp_path / "absent")], "not found; give a run directory"),
        ([str(tmp_path)], "metrics.npz not found"),
        ([str(tiny_run / "summary.json"), "--out", str(tmp_path / "a.gif")],
         "a config is a table of sections"),
        ([str(tiny_run / "metrics.npz")], "neither a run directory nor a config file"),
    ]
    blocker = tmp_path / "file"
    blocker.write_text("")
    cases.append(([str(tiny_run), "--out", str(blocker / "a.gif")], "cannot write there"))
    cases.append(([str(tiny_run), "--out", str(tmp_path)], "unknown format"))
    broken = tmp_path / "no-eval"
    shutil.copytree(tiny_run, broken)
    arrays = {k: v for k, v in np.load(broken / "metrics.npz").items() if "eval_qran" not in k}
    np.savez(broken / "metrics.npz", **arrays)
    cases.append(([str(broken)], "has no eval_qran_steps, eval_qran_success"))
    if not replay.mp4_available():
        cases.append(([str(tiny_run), "--out", str(tmp_path / "a.mp4")], "imageio"))
    for args, message in cases:
        assert cli.main(["render", *args]) == 2, args
        assert message in _one_line(capsys.readouterr().err, "qran: error: "), args
    assert not (tmp_path / "a.gif").exists()


def test_only_the_commands_and_render_import_replay():
    importers = {m for m, deps in import_graph().items() if "qran_jax.viz.replay" in deps}
    # the command line, the drawing and the report's strips (viz/report_figures)
    assert importers == {"qran_jax.cli", "qran_jax.viz.report_figures", "qran_jax.viz.render"}
