"""The study "beyond"'s analysis (study/beyond.py) and its REPORT.md section."""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qran_jax.learn import qlearning
from qran_jax.run import agent, engine, results
from qran_jax.run import config as C
from qran_jax.study import beyond, ladder, report
from qran_jax.tasks.docking import EnvParams
from qran_jax.tasks.docking.controllers import ControllerParams

TINY = """
[experiment]
name = "tiny-beyond"
seeds = 3
train_episodes = 3
eval_at = [1, 2]
eval_poses = 2
chunk_steps = 40
trajectory_seeds = 2
controllers = ["linear_discrete", "qran"]
[env]
dynamics = "kinematic"
sensing = "ideal"
[qlearning]
approximator = "rls"
q_form = "per_action"
"""


def test_gap_fit_leaves_exactly_the_part_no_line_can_take():
    """On a symmetric grid s0^2 - mean is orthogonal to 1, s0 and s1, so the fitted line is the
    linear part and the share off it is var(quadratic) / var(gap), by hand."""
    g = np.linspace(-1.0, 1.0, 9)
    s = np.array([(a, b) for a in g for b in g])
    quad = s[:, 0] ** 2 - np.mean(s[:, 0] ** 2)
    line = 0.5 + 2.0 * s[:, 0] - 3.0 * s[:, 1]
    coef, share = beyond.gap_fit(s, line + 0.7 * quad)
    np.testing.assert_allclose(coef, [2.0, -3.0], atol=1e-12)
    want = np.var(0.7 * quad) / (np.var(line) + np.var(0.7 * quad))
    assert share == pytest.approx(want, rel=1e-10)
    assert beyond.gap_fit(s, line)[1] == pytest.approx(0.0, abs=1e-20)
    assert beyond.gap_fit(s, np.full(len(s), 3.0))[1] == 0.0


def test_the_angle_of_a_normal_to_the_priors_line():
    cp, env = ControllerParams(), EnvParams()
    prior = np.array([cp.k_alpha * float(env.alpha_limit_deg), cp.k_beta * float(env.beta_limit_deg)])
    assert ladder.normal_angle_deg(prior, cp, env) == pytest.approx(0.0, abs=1e-6)
    assert ladder.normal_angle_deg(-3 * prior, cp, env) == pytest.approx(180.0, abs=1e-6)
    assert ladder.normal_angle_deg(np.array([-prior[1], prior[0]]), cp, env) == pytest.approx(90.0)
    theta = np.array([[0.1, 0.0, 0.0, 0.3, *prior]])  # Q(+8) - Q(-8) = 0.2 + prior . x
    assert ladder.line_angle_deg(theta, cp, env) == pytest.approx([0.0], abs=1e-6)


def test_gap_agreement_counts_like_a_loop():
    rng = np.random.default_rng(3)
    q = rng.normal(size=(4, 20, 3))
    sign = rng.choice([-1.0, 0.0, 1.0, np.nan], size=20)
    pi = rng.integers(0, 3, 20)
    hits = n = 0
    for t in range(4):
        for i in range(20):
            if not np.isfinite(sign[i]) or sign[i] == 0:
                continue
            other = max(q[t, i, j] for j in range(3) if j != pi[i])
            hits += np.sign(q[t, i, pi[i]] - other) == sign[i]
            n += 1
    assert ladder.gap_agreement(q, sign, pi) == pytest.approx(hits / n)


def _point(episodes, rate, lower, steps):
    return {"episodes": episodes, "rate": {"rate": rate, "ci": [lower, 1.0]},
            "steps": {"mean": steps, "n": 10, "ci": [steps - 1, steps + 1]}, "basis": 0.0}


def _part(name, learner, own_after, points):
    return beyond.Part(name, "", learner, own_after, points, [0.0] * points[-1]["episodes"])


def test_the_two_answers_follow_the_issues_bars():
    rls = _part("rls-own", "rls", 23, [_point(23, 0.99, 0.97, 333), _point(300, 0.995, 0.98, 319)])
    ran = _part("ran-rls-own", "ran_rls", 23, [_point(23, 0.99, 0.981, 332),
                                               _point(300, 0.5, 0.4, 300)])
    kl = _part("klspi-prior", "klspi", 0, [_point(23, 0.99, 0.97, 330), _point(300, 1.0, 0.99, 310)])
    sec = beyond.Section([rls, ran, kl], {}, [])
    assert beyond.matches(sec)["parts"] == ["ran-rls-own"]  # klspi's lower bound is 0.97
    assert beyond.past(sec)["parts"] == ["rls-own"]  # klspi-prior learns from the prior's data
    slow = _part("rls-own", "rls", 23, [_point(300, 0.995, 0.98, 321)])
    none = beyond.Section([slow, kl], {}, [])
    assert beyond.past(none)["parts"] == [] and beyond.past(none)["best"] == "rls-own"
    text = "\n".join(report.render_beyond(none))
    assert "**No** (the best at the end: rls-own, 0.995" in text
    assert "**No** (the best: klspi-prior" in text


def _run_dir(tmp_path: Path) -> tuple[results.RunData, engine.Results, C.Config]:
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    cfg = C.load(path)
    res = engine.run(cfg, progress=False)
    meta = {"reproduce": {"study": "beyond", "part": "rls-prior", "part_index": 0,
                          "about": "poly-1 RLS-TD"}}
    results.write_run(tmp_path / "runs" / "beyond-rls-prior", cfg.to_dict(), res, False, meta)
    return results.load_run(tmp_path / "runs" / "beyond-rls-prior"), res, cfg


def test_a_parts_points_and_saved_q_are_the_engines(tmp_path):
    run, res, cfg = _run_dir(tmp_path)
    points = beyond.part_points(run)
    assert [p["episodes"] for p in points] == [1, 2, 3]
    goal = np.asarray(res.eval["qran"].success)[0]
    assert points[-1]["rate"]["k"] == int(goal.sum())
    curve = np.asarray(res.curves["qran"].success)[0]  # [S, K, P]
    assert [p["rate"]["k"] for p in points[:2]] == [int(curve[:, k].sum()) for k in range(2)]
    states = np.random.default_rng(0).uniform(size=(7, 2)).astype(np.float32)
    got = beyond.saved_q(run, states)
    cond = agent.condition_of(cfg)
    nets = res.nets[0][0]
    want = np.stack([np.asarray(jax.vmap(lambda x, t=t: qlearning.q_values(
        cond.ran, jax.tree.map(lambda leaf: leaf[t], nets), cond.q, x))(jnp.asarray(states)))
        for t in range(2)])
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6)


def test_the_section_renders_from_a_run_and_a_probe(tmp_path):
    run, _, _ = _run_dir(tmp_path)
    rng = np.random.default_rng(1)
    probe = (rng.uniform(size=(12, 2)), rng.choice([-1.0, 1.0], 12), rng.integers(0, 2, 12))
    sec = beyond.analyze([run], [{"decision_period": 1, "poses": 4, "improved":
                                  {"rate": {"rate": 1.0, "ci": [0.9, 1.0]},
                                   "steps": {"mean": 329.0, "n": 4, "ci": [320, 335]}}}], probe)
    part = sec.parts[0]
    assert part.name == "rls-prior" and part.learner == "rls" and part.own_after == 0
    assert part.reasons["nets"] == 2 and 0.0 <= part.reasons["agreement"] <= 1.0
    assert "linear_discrete" in sec.references
    text = "\n".join(report.render_beyond(sec))
    assert "| rls-prior | rls | prior's |" in text
    assert "rollout step H = 1 (reference, 4 poses)" in text
    json.dumps(sec.to_dict(), default=float)  # report.json can hold it


def test_from_another_start_the_bars_are_the_studys_own_references():
    """From 4 m: poly1-rls's own steps at 23 episodes, and the rollout step's less the issue's
    9-step margin (329 against 320 from 2 m)."""
    rls = _part("rls-prior", "rls", 0, [_point(23, 0.99, 0.98, 535), _point(300, 1.0, 0.99, 532)])
    ran = _part("ran-rls-own", "ran_rls", 23, [_point(23, 0.99, 0.985, 534),
                                               _point(300, 0.995, 0.99, 523)])
    roll = [{"decision_period": 1, "poses": 32, "improved": {"rate": {"rate": 1.0, "ci": [0.9, 1]},
                                                             "steps": {"mean": 532.0}}}]
    sec = beyond.Section([rls, ran], {}, roll, start_m=4.0)
    match, past = beyond.bars(sec)
    assert match["steps"] == 535 and past["steps"] == 523
    assert beyond.matches(sec)["parts"] == ["ran-rls-own"]
    assert beyond.past(sec)["parts"] == ["ran-rls-own"]
    assert beyond.bars(beyond.Section([rls], {}, roll)) == (beyond.MATCH, beyond.PAST)
    assert "its own steps from this start" in "\n".join(report.render_beyond(sec))
