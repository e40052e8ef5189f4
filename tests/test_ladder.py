"""The learnability ladder (study/ladder.py): its data, its evaluation and its report section."""

from __future__ import annotations

import json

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


ENGINE_TINY = """
[experiment]
name = "tiny"
seeds = 2
train_episodes = 2
eval_poses = 4
chunk_steps = 100
trajectory_seeds = 0
controllers = ["qran", "linear_discrete"]
[env]
profile = "plain"
dynamics = "kinematic"
sensing = "ideal"
start_distance_m = 0.3
t_max = 300
[qlearning]
approximator = "lstdq"
q_form = "per_action"
"""


def _trained(tmp_path, *sets: str):
    from qran_jax.run import config as C
    from qran_jax.run import engine

    path = tmp_path / "tiny.toml"
    path.write_text(ENGINE_TINY)
    prog = engine.build(C.load(path, list(sets)))
    group = prog.groups[0]
    setups = prog.setups(group)
    return prog, group, setups, prog.train(group, setups)


def _rows(agents, i: int) -> dict[str, np.ndarray]:
    r = agents.replay
    n = int(np.asarray(r.count)[i])
    return {k: np.asarray(getattr(r, k))[i, :n] for k in r._fields if k != "count"}


def test_option_rows_sum_the_held_steps_and_chain_within_episodes(tmp_path):
    *_, agents = _trained(tmp_path, "qlearning.decision_period=3", "qlearning.epsilon0=0")
    rows, g = _rows(agents, 0), 0.99
    inner = ~rows["last"]
    # every step but the goal's is rewarded r_s = -0.001 (Table I): a full option's sum
    np.testing.assert_allclose(rows["reward"][inner], -0.001 * (1 + g + g**2), rtol=1e-5)
    np.testing.assert_allclose(rows["discount"][inner], g**3, rtol=1e-5)
    follow = np.nonzero(inner[:-1])[0]
    np.testing.assert_allclose(rows["s_next"][follow], rows["s"][follow + 1], atol=1e-6)
    # epsilon 0: the behaviour is the prior, so the prior's action at s' is the next choice
    np.testing.assert_array_equal(rows["prior_next"][follow], rows["a"][follow + 1])
    assert rows["last"].sum() == 2


def _prior_theta() -> np.ndarray:
    """poly-1 weights whose greedy policy is the prior's: Q(+8) - Q(-8) = K_a alpha + K_b beta
    (alpha = 80 x_alpha, beta = 60 x_beta)."""
    return np.array([0.0, 0.0, 0.0, 0.0, CP.k_alpha * 80.0, CP.k_beta * 60.0], np.float32)


def test_the_prior_written_as_poly1_weights_evaluates_as_the_behaviour_policy(tmp_path):
    prog, group, setups, agents = _trained(tmp_path)
    theta = jnp.broadcast_to(jnp.asarray(_prior_theta()), agents.net.theta.shape)
    agents = agents._replace(net=agents.net._replace(theta=theta))
    outcomes, _ = prog.evaluate(group, setups, agents)
    learned, base = outcomes["qran"], outcomes["linear_discrete"]
    assert np.asarray(base.success).any()
    np.testing.assert_array_equal(np.asarray(learned.success), np.asarray(base.success))
    np.testing.assert_array_equal(np.asarray(learned.steps), np.asarray(base.steps))
    angles = ladder.line_angle_deg(np.stack([_prior_theta(), -_prior_theta()]), CP, ENV)
    np.testing.assert_allclose(angles, [0.0, 180.0], atol=1e-3)
    # the learned sign against the prior's own action is +1 wherever v != 0
    s = np.random.default_rng(0).uniform(size=(40, 2))
    x = 2 * s - 1
    pi = (CP.k_alpha * 80 * x[:, 0] + CP.k_beta * 60 * x[:, 1] > 0).astype(int)
    truth = np.where(np.arange(40) % 4 == 0, -1.0, 1.0)
    cfg = feat.FeatureConfig(kind="poly", degree=1)
    agree = ladder.sign_agreement(cfg, jnp.asarray(_prior_theta())[None], s, truth, pi)
    assert agree == pytest.approx(30 / 40)


def test_a_cell_is_the_claims_config_with_its_learner():
    from qran_jax.run import config as C

    spec = ladder.load_spec(reproduce_plan.LADDER_FILE)
    cell = next(c for c in spec.cells if c.name == "poly1-lspi-h5")
    base = C.load(reproduce_plan.CONFIG_DIR / f"{spec.config}.toml")
    cfg = ladder.cell_config(base, cell, spec, 4)
    q = cfg.qlearning
    assert (q.approximator, q.features, q.poly_degree, q.decision_period) == (
        "lspi", "poly", 1, 5)
    assert (q.lspi_iterations, q.rls_ridge, q.prior) == (spec.lspi_iterations, spec.ridge,
                                                         base.qlearning.prior)
    assert cfg.experiment.controllers == ("linear", "linear_discrete", "qran")
    assert cfg.experiment.seeds == cfg.experiment.trajectory_seeds == 4
    assert ladder.cell_config(base, cell, spec, 64).experiment.trajectory_seeds == 16
    assert cfg.env == base.env  # the claim's task as it is
    loaded = C.load(reproduce_plan.CONFIG_DIR / f"{spec.config}.toml",
                    [f"{k}={v!r}" for k, v in ladder.cell_sets(cell, spec).items()])
    assert loaded.qlearning == q  # the same run through `qran run --set`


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
