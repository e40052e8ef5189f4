"""Positive controls (study.controls, `qran reproduce --only controls`): the bars, what it takes,
the control files, and a tiny reproduction end to end."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from qran_jax import reproduce, reproduce_plan
from qran_jax.run import config as C
from qran_jax.study import controls
from qran_jax.study.studies import StudyCell

ROOT = Path(__file__).resolve().parents[1]


def _cell(name: str, deps: dict, success: np.ndarray, steps: np.ndarray) -> controls.ControlCell:
    from qran_jax.base.stats import mean_stats, rate_stats, steps_stats

    cell = StudyCell("mountaincar", name, name, 0, name, "", deps, rate_stats(success),
                     steps_stats(success, steps), success=success, steps_array=steps)
    return controls.ControlCell(cell, mean_stats(steps.astype(float)), mean_stats(steps[:, 0]),
                                0.0)


def test_the_bars_and_what_it_takes_pick_the_fewest_departures_of_q_ran():
    spec = controls.CONTROL_BY_ID["mountaincar"]
    ok, bad = np.ones((16, 8), bool), np.zeros((16, 8), bool)
    steps = np.full((16, 8), 130)
    cells = [_cell("table-i", {}, bad, np.full((16, 8), 200)),
             _cell("tiles", {"qlearning.approximator": "tiles"}, ok, steps),
             _cell("two", {"ran.eta0": 0.05, "ran.center_step": "none"}, ok, steps),
             _cell("one", {"ran.center_step": "none"}, ok, steps + 10)]
    assert [controls.passes(spec, c) for c in cells] == [False, True, True, True]
    assert not cells[1].is_qran and cells[3].is_qran
    chosen = controls.smallest_passing(spec, cells)
    assert chosen is cells[3]  # one departure beats two; the tiles are no Q-RAN
    # CartPole's bar is the greedy episode length, more being better
    cart = controls.CONTROL_BY_ID["cartpole"]
    long, short = _cell("a", {"x.y": 1}, ok, np.full((16, 8), 500)), _cell(
        "b", {"x.y": 2}, bad, np.full((16, 8), 150))
    assert controls.passes(cart, long) and not controls.passes(cart, short)
    assert controls.smallest_passing(cart, [short]) is None


def test_control_files_load_as_studies_with_one_faithful_part():
    for cid in controls.CONTROL_IDS:
        exps = reproduce.plan_controls([cid], seeds=2, root_seed=None)
        assert exps and all(e.config.env.task.startswith("gymnax:") for e in exps)
        assert all(not any(o.startswith("env.dynamics") for o in e.overrides) for e in exps)
        assert exps[0].study["part"] == "table-i" and exps[0].name == f"{cid}-table-i"
        faithful = exps[0].config
        assert faithful.ran == C.from_dict({"env": {"task": faithful.env.task},
                                            "ran": {"capacity": faithful.ran.capacity}}).ran
        names = {e.study["part"] for e in exps}
        assert {"tiles", "fixed-grid", "mlp", "per-action", "centre-fixed"} <= names
        assert all(math.isfinite(e.cost) and e.cost > 0 for e in exps)


def test_only_names_controls_and_lists_them_when_wrong():
    assert reproduce.parse_controls("controls") == list(controls.CONTROL_IDS)
    assert reproduce.parse_controls("cartpole,online-2m") == ["cartpole"]
    assert reproduce.parse_controls(None) == []
    assert reproduce.parse_claims("controls") == [] and reproduce.parse_studies("cartpole") == []
    with pytest.raises(reproduce.ReproduceError, match="controls: mountaincar, cartpole or "
                                                       "controls"):
        reproduce.parse_controls("cartpol")


def _tiny_control(directory: Path, name: str, task: str, parts: str, env: str = "") -> None:
    """A control file of 2 seeds x 2 episodes x 2 starts on ``task`` with ``parts`` (and
    ``env``, more lines of its [env] table)."""
    (directory / f"{name}.toml").write_text(f"""
[experiment]
seeds = 2
train_episodes = 2
eval_poses = 2
trajectory_seeds = 0
chunk_steps = 100
[env]
task = "{task}"
{env}
[ran]
capacity = 16
[study]
title = "tiny"
{parts}""")


def test_a_tiny_control_reproduces_into_its_report_section(tmp_path, monkeypatch, capsys):
    _tiny_control(tmp_path, "mountaincar", "gymnax:MountainCar-v0", env="t_max = 30", parts="""
[[study.parts]]
name = "table-i"
[[study.parts]]
name = "tiles"
set = { "qlearning.approximator" = "tiles" }
""")
    monkeypatch.setattr(reproduce_plan, "CONTROL_DIR", tmp_path)
    from qran_jax import cli

    out = tmp_path / "out"
    assert cli.main(["reproduce", "--only", "mountaincar", "--no-compile-cache",
                     "--out", str(out)]) == 0
    text = (out / "REPORT.md").read_text()
    assert "## Does the learner learn? Positive controls" in text
    assert "| table-i | none (faithful) |" in text and "| tiles | qlearning.approximator" in text
    assert "No Q-RAN cell clears the bar" in text  # 2 episodes of 30 steps learn nothing
    assert (out / "figures" / "control-mountaincar-learning.png").is_file()
    assert (out / "figures" / "control-mountaincar-greedy.png").is_file()
    import json

    report = json.loads((out / "report.json").read_text())
    assert [c["part"] for c in report["controls"][0]["cells"]] == ["table-i", "tiles"]


@pytest.mark.slow  # two reproductions of a control; the report's health column is unit-tested in test_report
def test_a_diverging_part_is_reported_and_exits_0_unless_strict(tmp_path, monkeypatch, capsys):
    _tiny_control(tmp_path, "cartpole", "gymnax:CartPole-v1", parts="""
[[study.parts]]
name = "table-i"
[[study.parts]]
name = "blow-up"
set = { "ran.eta0" = 1000.0, "experiment.train_episodes" = 6 }
""")
    monkeypatch.setattr(reproduce_plan, "CONTROL_DIR", tmp_path)
    from qran_jax import cli

    args = ["reproduce", "--only", "cartpole", "--no-compile-cache", "--out", str(tmp_path / "o")]
    assert cli.main(args) == 0
    err = capsys.readouterr().err
    assert "qran: warning: Q-values became non-finite in study parts (cartpole-blow-up" in err
    text = (tmp_path / "o" / "REPORT.md").read_text()
    row = next(line for line in text.splitlines() if line.startswith("| blow-up"))
    assert "non-finite Q 1.00" in row and "diverged 1.00" in row
    assert cli.main([*args, "--force", "--strict"]) == 3
    assert "qran: error: Q-values became non-finite in study parts" in capsys.readouterr().err
