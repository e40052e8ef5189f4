"""The value-signal probe: Q^pi by paired rollouts with common random numbers (CRN).

The probes share static shapes (N = 4 trajectories, S = 3 states, t_max = 300, kinematic base) so
that most tests reuse one compiled program.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import numpy as np
import pytest

from qran_jax import cli
from qran_jax.study import value_probe as vp
from qran_jax.tasks import docking
from qran_jax.tasks.docking import EnvParams
from qran_jax.tasks.docking.controllers import ControllerParams

CP = ControllerParams()
ACTIONS = (-8.0, 8.0)
GAMMA = 0.99
N, S = 4, 3
# Close starts with wide heading offsets: short episodes, some of them with a large gap.
ENV = EnvParams(start_distance_m=0.3, heading_offset_range_deg=(-60.0, 60.0), t_max=300)
KEY = jax.random.key(0)


@pytest.fixture(scope="module")
def probe() -> vp.GapProbe:
    return vp.action_gaps(ENV, CP, ACTIONS, GAMMA, KEY, N, S)


_STEP = jax.jit(lambda k, s, v: docking.step(k, s, v, ENV))
_PI = jax.jit(lambda obs: vp.prior_action(obs, CP, ACTIONS))


def _prior_episode(i: int) -> list:
    """The states of trajectory i's prior episode, step by step (a plain loop)."""
    reset_key, noise_key = vp.trajectory_keys(KEY, jax.numpy.int32(i))
    _, state = docking.reset(reset_key, ENV)
    states, done, k = [state], False, 0
    while not done:
        _, state, _, term, trunc, _ = _STEP(jax.random.fold_in(noise_key, k), state,
                                            ACTIONS[int(_PI(state.obs))])
        states.append(state)
        done, k = bool(term | trunc), k + 1
    return states[:-1]  # the states stepped from


def _reference_q(i: int, j: int, length: int, hold: int = 1) -> tuple[int, list[float]]:
    """Q^pi at state j of trajectory i, the first action held ``hold`` steps, by a plain loop
    over a jitted ``docking.step``."""
    t_j = (j * length) // S
    state = _prior_episode(i)[t_j]
    values = []
    for a in range(len(ACTIONS)):
        s, ret, k, done = state, 0.0, 0, False
        bkey = vp.branch_key(KEY, jax.numpy.int32(i), jax.numpy.int32(j))
        while not done:
            act = a if k < hold else int(_PI(s.obs))
            _, s, r, term, trunc, _ = _STEP(jax.random.fold_in(bkey, k), s, ACTIONS[act])
            ret += GAMMA**k * float(r)
            done, k = bool(term | trunc), k + 1
        values.append(ret)
    return t_j, values


def test_q_matches_a_step_by_step_reference(probe):
    length = np.asarray(probe.length)
    assert probe.valid.all() and (length > S).all()
    gap = vp.abs_gap(probe)
    i_big, j_big = np.unravel_index(np.argmax(gap), gap.shape)  # the largest gap, and a late state
    assert gap[i_big, j_big] > 0.01
    for i, j in ((int(i_big), int(j_big)), (0, S - 1)):
        t_j, values = _reference_q(i, j, int(length[i]))
        assert int(probe.t[i, j]) == t_j
        np.testing.assert_allclose(np.asarray(probe.q[i, j]), values, rtol=0, atol=1e-5)


# camera: another compile (~14 s) of what the ideal case checks; the CRN under camera noise
# stays in the unit suite through test_headroom (its rollouts are this module's branches)
@pytest.mark.parametrize("sensing", ["ideal", pytest.param("camera", marks=pytest.mark.slow)])
def test_identical_actions_give_exactly_zero_gap(sensing):
    env = EnvParams(sensing=sensing, start_distance_m=0.3, t_max=300)
    probe = vp.action_gaps(env, CP, (8.0, 8.0), GAMMA, KEY, 2, S)
    q = np.asarray(probe.q)[np.asarray(probe.valid)]
    assert q.size and np.isfinite(q).all()
    assert np.array_equal(q[:, 0], q[:, 1])
    summary = vp.summarize(probe, 0.2)
    assert summary["max_abs_gap"] == 0.0 and summary["share_abs_gap_above_step_cost"] == 0.0


def test_record_times():
    times, valid = vp.record_times(jax.numpy.int32(10), 3)
    assert times.tolist() == [0, 3, 6] and valid.all()
    times, valid = vp.record_times(jax.numpy.int32(2), 3)  # shorter than S: each step once
    assert times.tolist() == [0, 1, 2] and valid.tolist() == [True, True, False]


def test_short_episodes_are_masked_and_left_out_of_the_summary():
    env = EnvParams(start_distance_m=0.3, heading_offset_range_deg=(50.0, 89.0), t_max=300)
    probe = vp.action_gaps(env, CP, ACTIONS, GAMMA, KEY, N, S)
    length, valid = np.asarray(probe.length), np.asarray(probe.valid)
    assert (length < S).any() and (length >= S).any()  # a mix of failing at once and not
    np.testing.assert_array_equal(valid, np.arange(S)[None] < length[:, None])
    assert np.isnan(np.asarray(probe.q)[~valid]).all()
    assert np.isnan(np.asarray(probe.obs)[~valid]).all()
    assert np.isfinite(np.asarray(probe.q)[valid]).all()
    summary = vp.summarize(probe, 0.2)
    assert summary["valid_states"] == valid.sum() and summary["states"] == N * S
    doctored = probe._replace(q=np.where(valid[..., None], probe.q, 1e6),
                              obs=np.where(valid[..., None], probe.obs, 1e6))
    assert vp.summarize(doctored, 0.2) == summary
    assert sum(b["n"] for b in summary["median_abs_gap_by_p_hat"]) == valid.sum()


TINY_CONFIG = """
[experiment]
name = "tiny"
[env]
sensing = "ideal"
t_max = 300
start_distance_m = 0.3
heading_offset_range_deg = [-60.0, 60.0]
"""


def _write_config(tmp_path: Path) -> str:
    path = tmp_path / "tiny.toml"
    path.write_text(TINY_CONFIG)
    return str(path)


def test_cli_probe_writes_json_and_npz(tmp_path, capsys):
    out = tmp_path / "p"
    args = ["probe", _write_config(tmp_path), "--trajectories", str(N),
            "--states-per-trajectory", str(S), "--out", str(out)]
    assert cli.main(args) == 0
    assert sorted(p.name for p in out.iterdir()) == ["probe.json", "probe.npz"]
    doc = json.loads((out / "probe.json").read_text())
    assert set(doc) == {"summary", "config", "probe"}
    assert doc["probe"]["trajectories"] == N and doc["probe"]["states_per_trajectory"] == S
    assert doc["config"]["env"]["t_max"] == 300 and doc["summary"]["states"] == N * S
    for key in ("median_abs_gap", "q90_abs_gap", "max_abs_gap", "share_abs_gap_above_step_cost",
                "share_abs_gap_above_err_threshold", "median_abs_gap_by_p_hat",
                "median_abs_gap_by_abs_alpha_hat"):
        assert key in doc["summary"]
    arrays = np.load(out / "probe.npz")
    assert set(arrays.files) == {"q", "q_rollouts", "obs", "v", "valid", "t", "prior_action",
                                 "visits", "length", "goal", "actions", "abs_gap", "prior_gap",
                                 "gap"}
    assert set(doc["summary"]["sign"]) == {"prior_better", "tie", "other_better"}
    assert len(doc["summary"]["by_abs_v"]) == len(vp.V_EDGES) - 1
    assert arrays["q"].shape == (N, S, 2) and arrays["obs"].shape == (N, S, 3)
    assert "median |gap|" in capsys.readouterr().out
    assert cli.main(args) == 2  # exists, no --force
    assert "pass --force" in capsys.readouterr().err
    assert cli.main([*args, "--force"]) == 0
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp dirs left


@pytest.mark.parametrize("extra, message", [
    (["--trajectories", "0"], "--trajectories"),
    (["--states-per-trajectory", "0"], "--states-per-trajectory"),
    (["--decision-period", "0"], "--decision-period"),
    (["--rollouts", "0"], "--rollouts"),
    (["--epsilon", "1.5"], "allowed: 0 to 1"),
    (["--epsilon", "nan"], "allowed: 0 to 1"),
    (["--epsilon", "0.2", "--improve"], "not with --improve"),
    (["--set", "env.t_max=0"], "t_max"),
    (["--set", "nonsense"], "expected section.key=value"),
])
def test_cli_probe_bad_input_is_one_line_and_status_2(tmp_path, capsys, extra, message):
    out = tmp_path / "p"
    assert cli.main(["probe", _write_config(tmp_path), *extra, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("qran: error:") and message in err[0], err
    assert not out.exists()


def test_cli_probe_missing_config(tmp_path, capsys):
    out = tmp_path / "p"
    assert cli.main(["probe", str(tmp_path / "absent.toml"), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not found" in err[0]
    assert not out.exists()


@pytest.mark.parametrize("hold", [3, 10])
def test_held_first_action_matches_a_step_by_step_reference(probe, hold):
    held = vp.action_gaps(ENV, CP, ACTIONS, GAMMA, KEY, N, S, hold=hold)
    np.testing.assert_array_equal(np.asarray(held.length), np.asarray(probe.length))
    length = np.asarray(held.length)
    for i, j in ((0, S - 1), (1, 1)):
        _, values = _reference_q(i, j, int(length[i]), hold)
        np.testing.assert_allclose(np.asarray(held.q[i, j]), values, rtol=0, atol=1e-5)


def test_switching_variable_and_visits_match_a_numpy_count(probe):
    obs = np.asarray(probe.obs, np.float64)
    v = CP.k_alpha * obs[..., 1] + CP.k_beta * obs[..., 2]
    np.testing.assert_allclose(np.asarray(probe.v), v, rtol=1e-6, atol=1e-5)
    visits = np.asarray(probe.visits)
    np.testing.assert_array_equal(visits.sum(-1), np.asarray(probe.length))
    for i in (0, 2):  # every step of the episode, binned by |v| in float64
        ep = np.array([np.asarray(s.obs, np.float64) for s in _prior_episode(i)])
        absv = np.abs(CP.k_alpha * ep[:, 1] + CP.k_beta * ep[:, 2])
        ref = np.histogram(absv, bins=np.asarray(vp.V_EDGES))[0]
        np.testing.assert_array_equal(visits[i], ref)


def _constructed(q_rollouts: np.ndarray, pi: np.ndarray, v: np.ndarray) -> vp.GapProbe:
    """A ``GapProbe`` of given returns [N, S, A, R], pi's actions and v; all states valid."""
    n, s = pi.shape
    return vp.GapProbe(
        q=q_rollouts.mean(-1), q_rollouts=q_rollouts, obs=np.zeros((n, s, 3)), v=v,
        valid=np.ones((n, s), bool), t=np.zeros((n, s), np.int32), prior_action=pi,
        visits=np.zeros((n, len(vp.V_EDGES) - 1), np.int32), length=np.full(n, s),
        goal=np.ones(n, bool), actions=np.asarray((-8.0, 0.0, 8.0)))


def test_three_way_sign_and_v_bins_are_exact_on_constructed_gaps():
    # 8 states of 3 actions: pi's action strictly best, tied (exactly) with another, or beaten.
    q = np.array([[[0.5, 0.2, 0.1], [0.3, 0.3, 0.1], [0.1, 0.2, 0.4], [0.2, 0.2, 0.2],
                   [0.0, -0.1, -0.1], [0.7, 0.7, 0.7 + 1e-7], [1.0, 0.0, 0.0], [0.1, 0.3, 0.2]]])
    pi = np.array([[0, 1, 1, 2, 0, 0, 2, 1]])
    v = np.array([[0.1, -0.49, 0.5, -0.7, 1.0, 3.9, 20.0, -0.25]])  # |v| bins 0 0 1 1 2 3 6 0
    probe = _constructed(q[..., None], pi, v)
    sign = vp.gap_sign(probe)
    np.testing.assert_array_equal(sign, [[1, 0, -1, 0, 1, -1, -1, 1]])
    np.testing.assert_allclose(vp.prior_gap(probe)[0, :3], [0.3, 0.0, -0.2], atol=1e-15)
    rows = vp.by_abs_v(probe)
    assert [r["states"] for r in rows] == [3, 2, 1, 1, 0, 0, 1]
    assert (rows[0]["prior_better"], rows[0]["tie"], rows[0]["other_better"]) == (2 / 3, 1 / 3, 0)
    assert (rows[1]["prior_better"], rows[1]["tie"], rows[1]["other_better"]) == (0, 0.5, 0.5)
    assert rows[3]["other_better"] == 1.0  # 0.7 against 0.7 + 1e-7 is no tie: a[2] is better
    assert rows[4]["tie"] is None and rows[6]["other_better"] == 1.0
    assert rows[6]["range"] == [16.0, None] and "resolved_prior_better" not in rows[0]
    summary = vp.summarize(probe, 0.2)
    assert summary["sign"] == {"prior_better": 3 / 8, "tie": 2 / 8, "other_better": 3 / 8}


def test_resolved_sign_needs_the_interval_to_exclude_zero():
    # two actions, 4 rollouts: a consistent gain, a coin flip around 0, a consistent loss.
    q = np.zeros((1, 3, 2, 4))
    q[0, 0, 0] = [1.0, 1.1, 0.9, 1.0]
    q[0, 1, 0] = [1.0, -1.0, 0.5, -0.4]
    q[0, 2, 1] = [0.2, 0.3, 0.25, 0.2]
    probe = _constructed(q, np.zeros((1, 3), np.int64), np.zeros((1, 3)))
    probe = probe._replace(actions=np.asarray((-8.0, 8.0)))
    np.testing.assert_array_equal(vp.gap_sign(probe), [[1, 1, -1]])
    np.testing.assert_array_equal(vp.resolved_sign(probe), [[1, 0, -1]])
    row = vp.by_abs_v(probe)[0]
    assert row["resolved_prior_better"] == 1 / 3 and row["resolved_other_better"] == 1 / 3


@pytest.mark.parametrize("hold, epsilon, rollouts", [(1, 0.0, 1), (5, 0.0, 1), (1, 0.2, 3)])
def test_every_gap_is_an_exact_tie_when_no_deviation_changes_the_return(hold, epsilon, rollouts):
    # From 2 m no episode reaches the goal or fails within t_max = 300 steps, whatever the
    # actions: every return is the same 300 rewards, so each gap is a tie, exactly.
    env = EnvParams(start_distance_m=2.0, t_max=300)
    probe = vp.action_gaps(env, CP, ACTIONS, GAMMA, KEY, N, S, hold, epsilon, rollouts)
    assert (np.asarray(probe.length) == 300).all() and not np.asarray(probe.goal).any()
    qr = np.asarray(probe.q_rollouts)
    assert qr.shape == (N, S, 2, rollouts) and np.isfinite(qr).all()
    assert (qr == qr[:, :, :1, :1]).all()  # every action and rollout of a state alike
    summary = vp.summarize(probe, 0.2)
    assert summary["sign"] == {"prior_better": 0.0, "tie": 1.0, "other_better": 0.0}
    assert sum(r["states"] for r in summary["by_abs_v"]) == N * S
    assert sum(r["steps"] for r in summary["visits_by_abs_v"]) == N * 300


def test_exploration_is_shared_by_every_action_of_a_branch():
    # Two entries of the same velocity (and a third that exploration may draw): with eq. (3)'s
    # random actions in the branches (common random numbers) their returns agree rollout by
    # rollout, while the rollouts differ.
    probe = vp.action_gaps(ENV, CP, (8.0, 8.0, -8.0), GAMMA, KEY, N, S, 1, 0.5, 3)
    qr = np.asarray(probe.q_rollouts)[np.asarray(probe.valid)]
    assert qr.size and np.array_equal(qr[:, 0], qr[:, 1])
    assert (qr[:, 0, 0] != qr[:, 0, 1]).any()
