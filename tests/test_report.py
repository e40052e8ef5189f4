"""REPORT.md (study/report.py) and the reproduce figures on synthetic run directories (no engine,
seconds): every claim rendered once, the episode strips, the figures' axes, and `qran plot` on a
fixture run directory for every figure, bad input included.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from fake_runs import claim_runs, make_run

from qran_jax import cli
from qran_jax.run import results
from qran_jax.study import claim_analyses, claims, provenance, report, verdicts
from qran_jax.viz import plots

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def fixture_runs(tmp_path_factory):
    return claim_runs(tmp_path_factory.mktemp("runs"))


# ---------------------------------------------------------------------------------------------
# REPORT.md and the episode strips.

def _runs(fixture_runs):
    return {k: results.load_run(v) for k, v in fixture_runs.items()}


def test_report_renders_every_claim_once(fixture_runs):
    runs = _runs(fixture_runs)
    claim_results = [claim_analyses.analyze(c, runs, "kinematic") for c in claims.CLAIM_IDS]
    claim_results[3] = claim_analyses.analyze("action-set", {}, "kinematic")  # one claim not run
    metas = [{"run": r.name, "claim": r.name, "dynamics": "kinematic", "profile": "plain",
              "config_hash": provenance.config_hash(r.config), "seeds": r.seeds, "root_seed": 0,
              "eval_poses": 6, "wall_s": 1.5, "device_kind": "cpu"} for r in runs.values()]
    prov = {"git": {"commit": "abc123", "dirty": True}, "versions": provenance.package_versions(),
            "device": {"device_kind": "cpu", "platform": "cpu", "device_count": 1,
                       "xla_flags": "--foo"}, "wall_s": 3.0, "profile": "plain"}
    text = report.render(claim_results, prov, metas, "qran reproduce --out x")
    table = text.split("## Verdicts")[1].split("## The rule")[0]
    for claim in claims.CLAIMS:
        assert table.count(f"| {claim.id}: ") == 1, claim.id
        assert f"({claim.id}, Section {claim.section}" in text
    assert "**not run**" in table and "Not run in this reproduction" in text
    assert text.count(verdicts.RULE) == 1
    for needle in ("abc123", "dirty", "jaxlib", "scipy", "matplotlib", "XLA_FLAGS=`--foo`",
                   metas[0]["config_hash"][:16], "root_seed 0: seeds 0..11", "## Provenance",
                   "## Where the results differ from the paper"):
        assert needle in text, needle
    json.dumps([r.to_dict() for r in claim_results])  # report.json is JSON


def test_strips_are_the_first_success_and_failure_of_the_trajectory_seeds(fixture_runs,
                                                                           tmp_path):
    run = results.load_run(fixture_runs["online-2m"])
    strips = claims.strip_episodes(run)
    assert [(s.controller, s.outcome) for s in strips] == [
        ("linear", "success"), ("linear", "failure"), ("qran", "success"), ("qran", "failure")]
    for s in strips:
        success = run.arrays[f"eval_{s.controller}_success"][:, :2]  # the 2 trajectory seeds
        hits = success if s.outcome == "success" else ~success
        found = [tuple(int(i) for i in x) for x in np.argwhere(hits)]  # condition, seed, pose
        assert s.episode == (found[0] if found else None)
    every = results.load_run(make_run(tmp_path / "all", "all",
                                     rates=[{"linear": 1.0, "qran": 0.0}]))
    linear_ok, linear_failed, qran_ok, _ = claims.strip_episodes(every)
    assert linear_failed.episode is None
    assert linear_failed.text == "none failed (12 episodes of the trajectory seeds)"
    assert qran_ok.episode is None and qran_ok.text.startswith("none succeeded")
    drawn = dataclasses.replace(linear_ok, path="figures/all-strip-linear-success.png",
                                text="seed 0, pose 0, goal at step 450")
    res = claims.ClaimResult(claims.CLAIMS[0], "kinematic", "all", strips=[drawn, linear_failed],
                             strip_note="Episode strips of Q-RAN not drawn: no saved networks.")
    text = "\n".join(report.render_strips(res))
    assert text.startswith("Episode strips: linear success, linear failure (")
    assert ("**linear success**: seed 0, pose 0, goal at step 450.\n\n"
            "![all-strip-linear-success](figures/all-strip-linear-success.png)") in text
    assert "**linear failure**: none failed (12 episodes" in text
    assert text.rstrip().endswith("Q-RAN not drawn: no saved networks.")
    assert report.render_strips(claims.ClaimResult(claims.CLAIMS[0], "kinematic", "all")) == []
    json.dumps(res.to_dict())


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
    from qran_jax.viz import curves

    assert (*plots.FIGURES, curves.FIGURE) == cli.FIGURES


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
