"""report.py and the reproduce figures on synthetic run directories (no engine, seconds).

The verdict rule on inputs with known answers, the statistics against scipy or hand-computed
values, the claims' analyses and REPORT.md, the figures' axes, and `qran plot` on a fixture run
directory for every figure, bad input included.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pytest
import scipy.stats

from qran_jax import cli
from qran_jax.study import report
from qran_jax.study.report import FAILS, HOLDS, INCONCLUSIVE
from qran_jax.viz import plots

PNG = b"\x89PNG\r\n\x1a\n"
TRAJ_L = 60


# ---------------------------------------------------------------------------------------------
# Synthetic run directories in the layout of docs/outputs.md.

def make_run(path: Path, name: str = "run", controllers=("linear", "qran"), rates=None,
             steps=None, n_cond: int = 1, sweep: dict | None = None, seeds: int = 12,
             poses: int = 6, episodes: int = 23, traj_seeds: int = 2, prior: str = "linear",
             first_goal_p: float = 0.9, timing: list | None = None, seed: int = 0) -> Path:
    """Writes config.json, metrics.npz and summary.json of a fake run.

    ``rates[c][ctrl]`` and ``steps[c][ctrl]`` set each condition's success probability and mean
    steps (default 0.5 and 450).
    """
    rng = np.random.default_rng(seed)
    rates = rates or [{c: 0.5 for c in controllers}] * n_cond
    steps = steps or [{c: 450.0 for c in controllers}] * n_cond
    c_, s_, e_ = n_cond, seeds, episodes
    arrays = {
        "train_success": rng.random((c_, s_, e_)) < first_goal_p,
        "train_steps": rng.integers(100, 600, (c_, s_, e_)).astype(np.int32),
        "train_ret": rng.normal(-0.3, 0.2, (c_, s_, e_)).astype(np.float32),
        "train_neurons": np.cumsum(rng.integers(0, 3, (c_, s_, e_)), -1).astype(np.int32),
        "train_examples": np.cumsum(rng.integers(300, 600, (c_, s_, e_)), -1).astype(np.int32),
        "train_saturated": np.zeros((c_, s_, e_), bool),
        "train_diverged": np.zeros((c_, s_, e_), bool),
        "traj_fields": np.asarray(("x_mm", "y_mm", "theta_deg", "alpha_deg", "beta_deg",
                                   "v_rot_deg_s")),
    }
    for ctrl in controllers:
        success = np.stack([rng.random((s_, poses)) < rates[c][ctrl] for c in range(c_)])
        st = np.stack([rng.normal(steps[c][ctrl], 10.0, (s_, poses)) for c in range(c_)])
        arrays[f"eval_{ctrl}_success"] = success
        arrays[f"eval_{ctrl}_steps"] = np.clip(st, 1, None).astype(np.int32)
        arrays[f"eval_{ctrl}_failure"] = np.where(success, 0, 3).astype(np.int32)
        t = np.linspace(0, 1, TRAJ_L)
        traj = np.zeros((c_, traj_seeds, poses, TRAJ_L, 6), np.float32)
        traj[..., 0] = -2000 + 1700 * t
        traj[..., 1] = 100 * (1 - t) * rng.normal(size=(c_, traj_seeds, poses, 1))
        traj[..., 3] = 20 * (1 - t)
        traj[..., 4] = 5 * np.sin(9 * t)
        traj[..., 5] = np.where(rng.random((c_, traj_seeds, poses, TRAJ_L)) < 0.5, -8.0, 8.0)
        mask = np.ones((c_, traj_seeds, poses, TRAJ_L), bool)
        mask[..., -5:] = False
        arrays[f"traj_{ctrl}"], arrays[f"traj_{ctrl}_mask"] = traj, mask
    g = 7
    arrays.update({"policy_q_grid": rng.normal(size=(c_, traj_seeds, g, g, 2)).astype(np.float32),
                   "policy_grid_alpha_deg": np.linspace(-80, 80, g).astype(np.float32),
                   "policy_grid_beta_deg": np.linspace(-60, 60, g).astype(np.float32),
                   "policy_agreement": np.full((c_, traj_seeds), 0.5, np.float32),
                   "policy_centres_outside": np.zeros((c_, s_), np.float32)})
    config = {"experiment": {"name": name, "seeds": s_, "eval_poses": poses, "root_seed": 0,
                             "train_episodes": e_},
              "env": {"profile": "plain", "dynamics": "kinematic", "can_to_edge_m": 0.06},
              "qlearning": {"prior": prior, "actions": [-8.0, 8.0]},
              "controller": {"k_alpha": 0.25, "k_beta": 0.35}, "sweep": sweep or {}}
    if timing is not None:
        config["reproduce"] = {"groups": timing, "config_hash": "0" * 64, "wall_s": 1.0,
                               "dynamics": "kinematic", "profile": "plain"}
    path.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path / "metrics.npz", **arrays)
    (path / "config.json").write_text(json.dumps(config))
    (path / "summary.json").write_text(json.dumps(
        [{"condition": c, "train": {"policy_agreement_mean": 0.5}} for c in range(c_)]))
    return path


@pytest.fixture(scope="module")
def fixture_runs(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("runs")
    timing = [{"conditions": [0], "train_s": 2.0, "agent_steps": 1000, "steady_s_per_step": 1e-3,
               "chunk_s": [1.0, 1.1, 0.9, 1.0]},
              {"conditions": [1], "train_s": 1.0, "agent_steps": 1000, "steady_s_per_step": 5e-4,
               "chunk_s": [0.5, 0.55, 0.45, 0.5]}]
    return {
        "online-2m": make_run(root / "online-2m", "online-2m",
                              rates=[{"linear": 0.8, "qran": 1.0}],
                              steps=[{"linear": 458.0, "qran": 405.0}]),
        "no-bootstrap": make_run(root / "no-bootstrap", "no-bootstrap", ("qran",), prior="none",
                                 first_goal_p=0.03),
        "layered-4m": make_run(root / "layered-4m", "layered-4m", ("linear", "ran", "qran"),
                               rates=[{"linear": 0.7, "ran": 0.9, "qran": 1.0}],
                               steps=[{"linear": 685.0, "ran": 618.0, "qran": 518.0}],
                               seeds=40),
        "action-set": make_run(root / "action-set", "action-set", ("qran",), n_cond=2,
                               sweep={"qlearning.actions": [[-8.0, 8.0],
                                                            [-8.0, -4.0, 0.0, 4.0, 8.0]]}),
        "basis": make_run(root / "basis", "basis", ("qran",), n_cond=2,
                          sweep={"ran.basis": ["gaussian", "quadratic"]}, timing=timing),
    }


# ---------------------------------------------------------------------------------------------
# The verdict rule.

@pytest.mark.parametrize("ci, margin, direction, want", [
    ((0.10, 0.30), 0.05, +1, HOLDS),          # the whole interval on the claimed side
    ((-0.30, -0.10), 0.05, -1, HOLDS),        # fewer steps claimed and found
    ((-0.10, 0.04), 0.05, +1, FAILS),         # cannot reach the margin
    ((0.01, 0.04), 0.05, +1, FAILS),          # real but negligible
    ((5.0, 20.0), 10.0, -1, FAILS),           # reversed: more steps
    ((-0.10, 0.20), 0.05, +1, INCONCLUSIVE),  # straddles zero
    ((0.0, 0.20), 0.05, +1, INCONCLUSIVE),    # touches zero
    ((math.nan, 0.2), 0.05, +1, INCONCLUSIVE),
])
def test_verdict_effect(ci, margin, direction, want):
    assert report.verdict_effect(*ci, margin, direction) == want


@pytest.mark.parametrize("ci, direction, want", [
    ((-0.10, 0.03), +1, HOLDS), ((0.06, 0.20), +1, FAILS), ((0.00, 0.10), +1, INCONCLUSIVE),
    ((-0.20, -0.06), -1, FAILS), ((math.nan, math.nan), +1, INCONCLUSIVE),
])
def test_verdict_no_gain(ci, direction, want):
    assert report.verdict_no_gain(*ci, 0.05, direction) == want


@pytest.mark.parametrize("ours, paper, want", [
    ((0.60, 0.80), (0.444, 0.975), HOLDS), ((0.999, 1.0), (0.444, 0.975), FAILS),
    ((0.90, 1.00), (0.444, 0.975), INCONCLUSIVE), ((0.0, 0.1), (0.692, 1.0), FAILS),
    ((0.444, 0.975), (0.444, 0.975), HOLDS), ((math.nan, 1.0), (0.4, 0.9), INCONCLUSIVE),
])
def test_verdict_match(ours, paper, want):
    assert report.verdict_match(ours, paper) == want


@pytest.mark.parametrize("x, q_lo, q_hi, limit, want", [
    (263, 200.0, 300.0, None, HOLDS), (263, 20.0, 60.0, None, FAILS),
    (263, 300.0, 400.0, None, FAILS), (30, 5.0, 20.0, 23, FAILS),  # ours reach it sooner
    (30, None, None, 23, INCONCLUSIVE),  # censored at 23 < 30: unknown
    (10, None, None, 23, FAILS),         # < 2.5% of seeds by 23 episodes, the paper's at 10
    (30, 10.0, None, 23, INCONCLUSIVE), (20, 10.0, None, 23, HOLDS),
    (5, 10.0, None, 23, FAILS), (263, None, None, None, INCONCLUSIVE),
])
def test_verdict_within(x, q_lo, q_hi, limit, want):
    assert report.verdict_within(x, q_lo, q_hi, limit) == want


def test_combine():
    assert report.combine([HOLDS, HOLDS]) == HOLDS
    assert report.combine([HOLDS, INCONCLUSIVE]) == INCONCLUSIVE
    assert report.combine([INCONCLUSIVE, FAILS, HOLDS]) == FAILS
    assert report.combine([]) == INCONCLUSIVE
    assert report.RULE.count("holds if") >= 4  # the rule's text names each case


# ---------------------------------------------------------------------------------------------
# Statistics against scipy and hand-computed values.

def test_rate_stats_clopper_pearson_and_bootstrap():
    success = np.zeros((10, 4), bool)
    success[:8] = True  # 32 / 40
    r = report.rate_stats(success)
    assert (r["k"], r["n"], r["rate"]) == (32, 40, 0.8)
    ci = scipy.stats.binomtest(32, 40).proportion_ci(0.95, method="exact")
    np.testing.assert_allclose(r["cp"], [ci.low, ci.high])
    assert r["ci"][0] <= min(r["cp"][0], r["boot"][0]) and r["ci"][1] >= max(r["cp"][1],
                                                                           r["boot"][1])
    assert report.rate_stats(success) == r  # fixed bootstrap seed: the same table twice


def test_two_way_bootstrap_counts_pose_variation():
    """Success that depends on the pose only: resampling seeds alone sees no spread."""
    success = np.tile(np.array([True, True, False, True, False, True]), (20, 1))
    est, reps = report.two_way_bootstrap([(success, np.ones_like(success, float))])
    assert est[0] == pytest.approx(4 / 6)
    lo, hi = np.quantile(reps[:, 0], [0.025, 0.975])
    seed_only = report.stats.bootstrap_ratio_ci(success.sum(1), np.full(20, 6))
    assert seed_only[1] == seed_only[2] == pytest.approx(4 / 6)
    assert hi - lo > 0.2
    const = np.full((5, 3), 7.0)
    m = report.mean_stats(const)
    assert m["mean"] == 7.0 and m["ci"] == [7.0, 7.0]


def test_steps_and_differences_hand_computed():
    success = np.array([[True, False], [True, True]])
    steps = np.array([[400, 999], [410, 420]])
    s = report.steps_stats(success, steps)
    assert s["n"] == 3 and s["mean"] == pytest.approx(410.0)
    assert s["std"] == pytest.approx(np.std([400, 410, 420]))
    d = report.steps_diff(success, steps, success, steps + 50)
    assert d["diff"] == pytest.approx(-50.0) and d["ci"] == [pytest.approx(-50.0)] * 2
    r = report.rate_diff(np.ones((4, 3), bool), np.zeros((4, 3), bool))
    assert r["diff"] == 1.0 and r["ci"] == [1.0, 1.0]
    np.testing.assert_allclose(report.per_seed_mean_steps(success, steps), [400.0, 415.0])


def test_tests_match_scipy_and_hand_values():
    assert report.fisher_p(10, 10, 8, 10) == pytest.approx(0.4736842, rel=1e-6)  # 9/19
    assert report.fisher_p(3, 7, 8, 10) == pytest.approx(
        scipy.stats.fisher_exact([[3, 4], [8, 2]]).pvalue)
    assert report.mannwhitney_p([1, 2, 3], [4, 5, 6]) == pytest.approx(0.1)  # 2 / C(6, 3)
    assert math.isnan(report.mannwhitney_p([], [1.0]))
    # Welch's t from summary statistics, by hand
    paper = report.PAPER_LINEAR_2M
    m, sd, n = 495.0, 9.0, 500
    se = math.sqrt(sd**2 / n + paper.steps_sd**2 / paper.successes)
    t = (m - paper.steps_mean) / se
    df = se**4 / ((sd**2 / n) ** 2 / (n - 1) + (paper.steps_sd**2 / 8) ** 2 / 7)
    assert report.welch_p(m, sd, n, paper) == pytest.approx(2 * scipy.stats.t.sf(abs(t), df))
    lo, hi = report.paper_steps_ci(paper)
    half = scipy.stats.t.ppf(0.975, 7) * 14 / math.sqrt(8)
    assert (lo, hi) == (pytest.approx(458 - half), pytest.approx(458 + half))
    assert half == pytest.approx(11.70, abs=0.01)
    assert math.isnan(report.wilcoxon_p(np.zeros(5)))


def test_p_to_the_tenth_in_the_match_row():
    r = report.rate_stats(np.r_[np.ones(90, bool), np.zeros(10, bool)][:, None])
    row = report._match_rate_row("Q-RAN", r, report.PAPER_QRAN_2M)
    assert f"p^10 = {0.9 ** 10:.3g}" in row.test and "Fisher" in row.test
    assert row.verdict == HOLDS  # CP of 90/100 is [0.824, 0.951], inside 10/10's [0.692, 1]
    low = report.rate_stats(np.r_[np.ones(10, bool), np.zeros(90, bool)][:, None])
    assert report._match_rate_row("Q-RAN", low, report.PAPER_QRAN_2M).verdict == FAILS


def test_first_goal_kaplan_meier_hand_computed():
    success = np.zeros((7, 10), bool)
    for s, e in enumerate([3, 5, 5, 7]):
        success[s, e - 1] = True
    times, reached = report.first_goal(success)
    np.testing.assert_array_equal(times, [3, 5, 5, 7, 10, 10, 10])
    np.testing.assert_array_equal(reached, [1, 1, 1, 1, 0, 0, 0])
    # F(3) = 1/7, F(5) = 3/7, F(7) = 4/7, then censored at 10
    assert report.km_quantile(times, reached, 0.1) == 3
    assert report.km_quantile(times, reached, 0.4) == 5
    assert report.km_quantile(times, reached, 0.5) == 7
    assert report.km_quantile(times, reached, 0.6) is None
    assert report.km_quantile(times, np.zeros(7, bool), 0.5) is None
    p = report.logrank_p((times, reached), (np.ones(7), np.ones(7, bool)))
    assert 0 < p < 0.05


def test_sign_changes_and_path_length():
    v = np.array([[8, -8, 8, 8, -8, 0], [4, 0, -4, 0, 0, 0], [1, 2, 3, 4, 5, 6]], float)
    mask = np.array([[1, 1, 1, 1, 1, 0], [1, 1, 1, 0, 0, 0], [1, 1, 1, 1, 1, 1]], bool)
    np.testing.assert_array_equal(report.sign_changes(v, mask, window=35), [3, 1, 0])
    np.testing.assert_array_equal(report.sign_changes(v, mask, window=2), [1, 0, 0])  # 0, -4
    traj = np.zeros((1, 4, 6))
    traj[0, :, 0] = [0.0, 10.0, 20.0, 30.0]
    assert report.path_length_mm(traj, np.array([[1, 1, 1, 0]], bool))[0] == pytest.approx(20.0)


# ---------------------------------------------------------------------------------------------
# Claims and REPORT.md.

def _runs(fixture_runs):
    return {k: report.load_run(v) for k, v in fixture_runs.items()}


def test_claim_verdicts_on_synthetic_runs_with_known_answers(fixture_runs, tmp_path):
    runs = _runs(fixture_runs)
    online = report.analyze("online-2m", runs, "kinematic")
    assert online.verdict == HOLDS  # Q-RAN 1.0 at 405 against linear 0.8 at 458: the paper
    (rate_row, steps_row) = [r for r in online.rows if r.primary]
    assert rate_row.verdict == HOLDS and steps_row.verdict == HOLDS
    assert "Fisher" in rate_row.test and "Mann-Whitney" in steps_row.test
    layered = report.analyze("layered-4m", runs, "kinematic")
    assert layered.verdict == HOLDS
    # the reverse: Q-RAN worse than linear
    worse = report.load_run(make_run(tmp_path / "worse", "worse",
                                     rates=[{"linear": 1.0, "qran": 0.1}],
                                     steps=[{"linear": 495.0, "qran": 500.0}]))
    bad = report.analyze("online-2m", {"online-2m": worse})
    assert bad.verdict == FAILS
    assert any(r.what == "Q-RAN: success rate" and r.verdict == FAILS for r in bad.rows)
    # no bootstrapping: few seeds reach the goal in 23 episodes, the paper's 30 lies beyond
    nob = report.analyze("no-bootstrap", runs, "kinematic")
    first, versus = [r for r in nob.rows if r.primary]
    assert first.verdict in (INCONCLUSIVE, FAILS) and "Kaplan-Meier" in first.ours
    assert versus.verdict == HOLDS and "log-rank" in versus.test
    assert report.analyze("no-bootstrap", {"no-bootstrap": runs["no-bootstrap"]}).rows[
        1].verdict == INCONCLUSIVE  # without the online run
    acts = report.analyze("action-set", runs, "kinematic")
    assert any("cannot happen with A = {-8, 8}" in n for n in acts.notes)
    basis = report.analyze("basis", runs, "kinematic")
    speed = basis.rows[0]
    assert speed.primary and speed.verdict == HOLDS and "+50.0%" in speed.ours


def test_report_renders_every_claim_once(fixture_runs):
    runs = _runs(fixture_runs)
    results = [report.analyze(c, runs, "kinematic") for c in report.CLAIM_IDS]
    results[3] = report.analyze("action-set", {}, "kinematic")  # one claim not run
    metas = [{"run": r.name, "claim": r.name, "dynamics": "kinematic", "profile": "plain",
              "config_hash": report.config_hash(r.config), "seeds": r.seeds, "root_seed": 0,
              "eval_poses": 6, "wall_s": 1.5, "device_kind": "cpu"} for r in runs.values()]
    prov = {"git": {"commit": "abc123", "dirty": True}, "versions": report.package_versions(),
            "device": {"device_kind": "cpu", "platform": "cpu", "device_count": 1,
                       "xla_flags": "--foo"}, "wall_s": 3.0, "profile": "plain"}
    text = report.render(results, prov, metas, "qran reproduce --out x")
    table = text.split("## Verdicts")[1].split("## The rule")[0]
    for claim in report.CLAIMS:
        assert table.count(f"| {claim.id}: ") == 1, claim.id
        assert f"({claim.id}, Section {claim.section}" in text
    assert "**not run**" in table and "Not run in this reproduction" in text
    assert text.count(report.RULE) == 1
    for needle in ("abc123", "dirty", "jaxlib", "scipy", "matplotlib", "XLA_FLAGS=`--foo`",
                   metas[0]["config_hash"][:16], "root_seed 0: seeds 0..11", "## Provenance",
                   "## Where the results differ from the paper"):
        assert needle in text, needle
    json.dumps([r.to_dict() for r in results])  # report.json is JSON


def test_strips_are_the_first_success_and_failure_of_the_trajectory_seeds(fixture_runs,
                                                                           tmp_path):
    run = report.load_run(fixture_runs["online-2m"])
    strips = report.strip_episodes(run)
    assert [(s.controller, s.outcome) for s in strips] == [
        ("linear", "success"), ("linear", "failure"), ("qran", "success"), ("qran", "failure")]
    for s in strips:
        success = run.arrays[f"eval_{s.controller}_success"][:, :2]  # the 2 trajectory seeds
        hits = success if s.outcome == "success" else ~success
        found = [tuple(int(i) for i in x) for x in np.argwhere(hits)]  # condition, seed, pose
        assert s.episode == (found[0] if found else None)
    every = report.load_run(make_run(tmp_path / "all", "all",
                                     rates=[{"linear": 1.0, "qran": 0.0}]))
    linear_ok, linear_failed, qran_ok, _ = report.strip_episodes(every)
    assert linear_failed.episode is None
    assert linear_failed.text == "none failed (12 episodes of the trajectory seeds)"
    assert qran_ok.episode is None and qran_ok.text.startswith("none succeeded")
    drawn = dataclasses.replace(linear_ok, path="figures/all-strip-linear-success.png",
                                text="seed 0, pose 0, goal at step 450")
    res = report.ClaimResult(report.CLAIMS[0], "kinematic", "all", strips=[drawn, linear_failed],
                             strip_note="Episode strips of Q-RAN not drawn: no saved networks.")
    text = "\n".join(report.render_strips(res))
    assert text.startswith("Episode strips: linear success, linear failure (")
    assert ("**linear success**: seed 0, pose 0, goal at step 450.\n\n"
            "![all-strip-linear-success](figures/all-strip-linear-success.png)") in text
    assert "**linear failure**: none failed (12 episodes" in text
    assert text.rstrip().endswith("Q-RAN not drawn: no saved networks.")
    assert report.render_strips(report.ClaimResult(report.CLAIMS[0], "kinematic", "all")) == []
    json.dumps(res.to_dict())


def test_provenance_helpers(tmp_path, monkeypatch):
    d = {"b": [1, 2], "a": {"y": 1.5, "x": "s"}}
    want = hashlib.sha256(b'{"a":{"x":"s","y":1.5},"b":[1,2]}').hexdigest()
    assert report.config_hash(d) == want == report.config_hash(dict(reversed(d.items())))
    assert set(report.package_versions()) == set(report.VERSION_PACKAGES)
    assert report.git_info(tmp_path) == {"commit": None, "dirty": None}  # not a repository

    def no_git(*args, **kwargs):
        raise FileNotFoundError("git")

    monkeypatch.setattr(report.subprocess, "run", no_git)
    assert report.git_info() == {"commit": None, "dirty": None}
    assert report.seed_list(3, 64) == "root_seed 3: seeds 0..63 (key_i = fold_in(key(3), i))"


def test_load_run_bad_input(tmp_path):
    with pytest.raises(report.ReportError, match="not found"):
        report.load_run(tmp_path / "absent")
    (tmp_path / "empty").mkdir()
    with pytest.raises(report.ReportError, match="metrics.npz not found"):
        report.load_run(tmp_path / "empty")


# ---------------------------------------------------------------------------------------------
# Figures and `qran plot`.

def _labels(fig):
    return [(ax.get_xlabel(), ax.get_ylabel()) for ax in fig.axes]


def test_figure_functions_label_their_axes(fixture_runs):
    runs = _runs(fixture_runs)
    on = runs["online-2m"]
    series = plots.learning_series("a", on.arrays, on.config)
    fig = plots.learning_figure(series, plots.paper_marks(on.config))
    labels = _labels(fig)
    assert ("training episode", "success rate (mean over seeds)") in labels
    assert ("training episode", "episode length (IQM, steps)") in labels
    assert any("23 episodes" in ln.get_label() for ln in fig.axes[0].get_lines())
    assert "12 seeds" in fig.get_suptitle()
    fig = plots.neurons_figure(series)
    assert ("training episode", "hidden neurons (count)") in _labels(fig)
    marks = [ln for ln in fig.axes[0].get_lines() if "263" in ln.get_label()]
    assert marks and marks[0].get_xdata()[0] == 23
    fig = plots.trajectories_figure(on.arrays, on.config)
    assert _labels(fig)[0] == ("x (mm)", "y (mm)") and len(fig.axes) == 2
    assert any("table edge" in ln.get_label() for ln in fig.axes[0].get_lines())
    fig = plots.profiles_figure(on.arrays, on.config)
    labels = _labels(fig)
    for want in ("alpha (deg)", "beta (deg)", "v_rot (deg/s)", "episodes (count)"):
        assert any(y == want for _, y in labels), want
    assert ("sign changes over the last 35 steps (count)", "episodes (count)") in labels
    acts = runs["action-set"]
    fig = plots.sweep_figure(acts.arrays, acts.config)
    assert _labels(fig)[0] == ("qlearning.actions", "success rate")
    assert [t.get_text() for t in fig.axes[0].get_xticklabels()] == ["[-8, 8]",
                                                                     "[-8, -4, 0, 4, 8]"]
    with pytest.raises(KeyError):
        plots.sweep_figure(on.arrays, on.config)
    with pytest.raises(IndexError):
        plots.trajectories_figure(on.arrays, on.config, condition=3)


def test_cli_figures_are_the_plot_functions():
    assert cli.FIGURES == plots.FIGURES


@pytest.mark.parametrize("figure", plots.FIGURES)
def test_qran_plot_on_a_fixture_run(fixture_runs, figure, tmp_path, capsys):
    run = fixture_runs["action-set" if figure == "sweep" else "online-2m"]
    out = tmp_path / f"{figure}.png"
    assert cli.main(["plot", str(run), "--figure", figure, "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == PNG and out.stat().st_size > 5000
    assert str(out) in capsys.readouterr().out
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp file


def test_qran_plot_bad_input(fixture_runs, tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    no_traj = make_run(tmp_path / "no-traj", traj_seeds=0)
    cases = [
        ([str(tmp_path / "empty"), "--figure", "learning"], "metrics.npz not found"),
        ([str(tmp_path / "absent"), "--figure", "sweep"], "not found"),
        ([str(fixture_runs["online-2m"]), "--figure", "sweep"], "not a sweep run"),
        ([str(no_traj), "--figure", "trajectories"], "saved no trajectories"),
        ([str(fixture_runs["online-2m"]), "--figure", "learning", "--condition", "2"],
         "--condition 2 out of range"),
    ]
    for args, message in cases:
        assert cli.main(["plot", *args]) == 2, args
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("qran: error: ") and message in lines[0]
