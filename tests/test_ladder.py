"""The learnability ladder (study/ladder.py): its data, its evaluation and its report section."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qran_jax import cli, reproduce_plan
from qran_jax.learn import features as feat
from qran_jax.study import ladder
from qran_jax.tasks.docking import EnvParams
from qran_jax.tasks.docking.controllers import ControllerParams

CP = ControllerParams()
ACTIONS = (-8.0, 8.0)
ENV = EnvParams(sensing="ideal", start_distance_m=0.3, heading_offset_range_deg=(-60.0, 60.0),
                t_max=300)
GAMMA = 0.99


def test_options_sum_the_held_steps_by_hand():
    # 7 steps, the episode ends (terminated) at step 4; hold 3: decisions at 0 and 3 (6 is past
    # the end).
    t = 7
    r = np.array([-1.0, -2.0, -3.0, -4.0, 10.0, 0.0, 0.0], np.float32)
    live = np.arange(t) <= 4
    steps = ladder._Step(
        s=jnp.arange(t, dtype=jnp.float32)[:, None] * jnp.ones((1, 2)),
        a=jnp.asarray([1, 1, 1, 0, 0, 0, 0], jnp.int32), r=jnp.asarray(r),
        s_next=(jnp.arange(t, dtype=jnp.float32)[:, None] + 1) * jnp.ones((1, 2)),
        prior_next=jnp.asarray([0, 1, 0, 1, 1, 0, 0], jnp.int32),
        terminated=jnp.asarray(np.arange(t) == 4), live=jnp.asarray(live),
        decision=jnp.asarray((np.arange(t) % 3 == 0) & live))
    g = 0.5
    opt = ladder.options(steps, g, 3)
    np.testing.assert_array_equal(np.asarray(opt.mask), [True, True, False])
    np.testing.assert_allclose(np.asarray(opt.reward)[:2], [-1 - 2 * g - 3 * g**2, -4 + 10 * g])
    np.testing.assert_allclose(np.asarray(opt.discount)[:2], [g**3, 0.0])  # the second ends
    np.testing.assert_allclose(np.asarray(opt.s_next)[:2, 0], [3.0, 5.0])
    np.testing.assert_array_equal(np.asarray(opt.prior_next)[:2], [0, 1])
    np.testing.assert_array_equal(np.asarray(opt.a)[:2], [1, 0])
    ret = [sum(g**i * r[k + i] for i in range(5 - k)) for k in (0, 3)]
    np.testing.assert_allclose(np.asarray(opt.ret)[:2], ret, rtol=1e-6)


def test_collected_data_follow_the_prior_without_exploration():
    data = ladder.collect(jax.random.key(0), ENV, CP, ACTIONS, jnp.float32(GAMMA),
                          jnp.float32(0.0), 1, 3)
    m = np.asarray(data.mask)
    assert m.sum() > 10 and data.mask.shape == (3 * ENV.t_max,)
    s, s_next = np.asarray(data.s), np.asarray(data.s_next)
    # the prior's action at s' is the next transition's action (epsilon 0: the behaviour is pi)
    rows = np.nonzero(m)[0]
    follow = rows[:-1][np.diff(rows) == 1]
    np.testing.assert_array_equal(np.asarray(data.prior_next)[follow],
                                  np.asarray(data.a)[follow + 1])
    np.testing.assert_allclose(s_next[follow], s[follow + 1], atol=1e-6)  # fused otherwise


def _prior_theta() -> np.ndarray:
    """poly-1 weights whose greedy policy is the prior's: Q(+8) - Q(-8) = K_a alpha + K_b beta
    (alpha = 80 x_alpha, beta = 60 x_beta)."""
    return np.array([0.0, 0.0, 0.0, 0.0, CP.k_alpha * 80.0, CP.k_beta * 60.0], np.float32)


def test_the_prior_written_as_poly1_weights_evaluates_as_the_behaviour_policy():
    root = jax.random.key(0)
    seeds = jax.vmap(lambda i: jax.random.fold_in(root, i))(jnp.arange(2))
    cfg = feat.FeatureConfig(kind="poly", degree=1)
    th = jnp.asarray(np.stack([_prior_theta()] * 2))
    compiled = ladder._evaluate._jitted._cache_size
    before = compiled()
    learned = ladder.evaluate(root, seeds, ENV, CP, ACTIONS, cfg, th, 1, 4, "learned")
    base = ladder.evaluate(root, seeds, ENV, CP, ACTIONS, cfg, th, 1, 4, "behaviour")
    linear = ladder.evaluate(root, seeds, ENV, CP, ACTIONS, cfg, th, 3, 4, "linear")
    assert compiled() == before + 1  # the controller and H are data
    assert np.asarray(base.goal).any()
    # the discretized prior and eq. (15) itself are different controllers
    assert not np.array_equal(np.asarray(linear.steps), np.asarray(base.steps))
    np.testing.assert_array_equal(np.asarray(learned.goal), np.asarray(base.goal))
    np.testing.assert_array_equal(np.asarray(learned.steps), np.asarray(base.steps))
    angles = ladder.line_angle_deg(np.stack([_prior_theta(), -_prior_theta()]), CP, ENV)
    np.testing.assert_allclose(angles, [0.0, 180.0], atol=1e-3)
    # the learned sign against the prior's own action is +1 wherever v != 0
    s = np.random.default_rng(0).uniform(size=(40, 2))
    x = 2 * s - 1
    pi = (CP.k_alpha * 80 * x[:, 0] + CP.k_beta * 60 * x[:, 1] > 0).astype(int)
    truth = np.where(np.arange(40) % 4 == 0, -1.0, 1.0)
    agree = ladder.sign_agreement(cfg, th[:1], s, truth, pi)
    assert agree == pytest.approx(30 / 40)


@pytest.mark.parametrize("text, message", [
    ('[ladder]\nconfig = "online-2m"\nnope = 1\n', "unknown key [ladder] nope"),
    ('[ladder]\nconfig = "online-2m"\n[[ladder.cells]]\nname = "a"\nestimator = "x"\n',
     "estimator 'x'; allowed: online, rls"),
    ('[ladder]\nconfig = "online-2m"\n[[ladder.cells]]\nname = "a"\nhold = 0\n',
     "hold = 0; allowed: an integer 1 to 100"),
    ('[ladder]\nconfig = "online-2m"\n[[ladder.cells]]\nname = "a"\nsize = 3\n',
     "unknown key size"),
    ('[ladder]\nconfig = "online-2m"\n', "non-empty list"),
    ("[ladder\n", "not valid TOML"),
])
def test_a_bad_ladder_file_is_one_clear_line(tmp_path, text, message):
    path = tmp_path / "l.toml"
    path.write_text(text)
    with pytest.raises(ladder.LadderError, match=message.replace("[", r"\[")):
        ladder.load_spec(path)


@pytest.mark.parametrize("args, message", [
    (["--only", "ladder", "--ladder-cells", "poly1-mc,nope"], "unknown cell 'nope'; allowed: "),
    (["--ladder-cells", "poly1-mc"], "--ladder-cells: only with --only ladder"),
])
def test_bad_ladder_cells_are_one_line(tmp_path, capsys, args, message):
    assert cli.main(["reproduce", "--out", str(tmp_path / "o"), "--no-compile-cache",
                     *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0] and not (tmp_path / "o").exists()


def test_a_broken_ladder_file_stops_a_reproduction_before_it_runs(tmp_path, monkeypatch,
                                                                  capsys):
    # the learners beside the claims read the ladder file: checked up front, one line, exit 2
    path = tmp_path / "ladder.toml"
    path.write_text('[ladder]\nconfig = "online-2m"\nin_claims = ["nope"]\n'
                    '[[ladder.cells]]\nname = "a"\n')
    monkeypatch.setattr(reproduce_plan, "LADDER_FILE", path)
    out = tmp_path / "o"
    assert cli.main(["reproduce", "--only", "online-2m", "--no-compile-cache", "--out",
                     str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "in_claims names no cell 'nope'; allowed: a" in err[0]
    assert not out.exists()


def test_the_shipped_ladder_file_loads():
    spec = ladder.load_spec(reproduce_plan.LADDER_FILE)
    assert len(spec.cells) > 50 and {c.estimator for c in spec.cells} == set(ladder.ESTIMATORS)
    assert {c.features for c in spec.cells} == set(feat.KINDS)


TINY = """
[ladder]
config = "online-2m"
eval_poses = 3
lspi_iterations = 2
probe_trajectories = 2
[[ladder.cells]]
name = "poly1-mc"
features = "poly"
estimator = "mc"
episodes = 2
[[ladder.cells]]
name = "poly1-lspi-h3"
features = "poly"
estimator = "lspi"
episodes = 3
hold = 3
"""


def test_reproduce_runs_the_ladder_into_its_report_section(tmp_path, monkeypatch, capsys):
    path = tmp_path / "ladder.toml"
    path.write_text(TINY)
    monkeypatch.setattr(reproduce_plan, "LADDER_FILE", path)
    out = tmp_path / "out"
    assert cli.main(["reproduce", "--only", "ladder", "--seeds", "2", "--profile", "plain",
                     "--no-compile-cache", "--set", "env.sensing=ideal", "--set",
                     "env.t_max=300", "--set", "env.start_distance_m=0.3", "--out",
                     str(out)]) == 0
    docs = [json.loads(p.read_text()) for p in sorted((out / "runs").glob("ladder-*/*.json"))]
    assert [d["cell"]["name"] for d in docs] == ["poly1-lspi-h3", "poly1-mc"]
    assert all(d["seeds"] == 2 and d["eval_poses"] == 3 for d in docs)
    text = (out / "REPORT.md").read_text()
    section = text.split("## What a learner needs: the learnability ladder")[1]
    assert "| poly1-mc | poly 1 | mc | 2 | 1 | 0.2 |" in section
    assert "(figures/ladder.png)" in section and (out / "figures" / "ladder.png").is_file()
    assert "[ladder poly1-mc] greedy" in capsys.readouterr().err
    assert json.loads((out / "report.json").read_text())["ladder"][0]["cell"]["name"] == \
        "poly1-mc"
