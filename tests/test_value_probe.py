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


def _reference_q(i: int, j: int, length: int) -> tuple[int, list[float]]:
    """Q^pi at state j of trajectory i by a plain loop over a jitted ``docking.step``."""
    step = jax.jit(lambda k, s, v: docking.step(k, s, v, ENV))
    pi = jax.jit(lambda obs: vp.prior_action(obs, CP, ACTIONS))
    reset_key, noise_key = vp.trajectory_keys(KEY, jax.numpy.int32(i))
    _, state = docking.reset(reset_key, ENV)
    t_j = (j * length) // S
    for k in range(t_j):  # replay the prior's episode up to the recorded step
        _, state, *_ = step(jax.random.fold_in(noise_key, k), state, ACTIONS[int(pi(state.obs))])
    values = []
    for a in range(len(ACTIONS)):
        s, ret, k, done = state, 0.0, 0, False
        bkey = vp.branch_key(KEY, jax.numpy.int32(i), jax.numpy.int32(j))
        while not done:
            act = a if k == 0 else int(pi(s.obs))
            _, s, r, term, trunc, _ = step(jax.random.fold_in(bkey, k), s, ACTIONS[act])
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


@pytest.mark.parametrize("sensing", ["ideal", "camera"])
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
    assert set(arrays.files) == {"q", "obs", "valid", "t", "prior_action", "length", "goal",
                                 "actions", "abs_gap", "gap"}
    assert arrays["q"].shape == (N, S, 2) and arrays["obs"].shape == (N, S, 3)
    assert "median |gap|" in capsys.readouterr().out
    assert cli.main(args) == 2  # exists, no --force
    assert "pass --force" in capsys.readouterr().err
    assert cli.main([*args, "--force"]) == 0
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp dirs left


@pytest.mark.parametrize("extra, message", [
    (["--trajectories", "0"], "--trajectories"),
    (["--states-per-trajectory", "0"], "--states-per-trajectory"),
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
