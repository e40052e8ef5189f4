"""Calibration against the paper's linear-controller trials: intervals, scores, pairing, the CLI."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from qran_jax.run import config as C
from qran_jax.study import calibration as cal

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "experiments" / "calibrate.py"
SMOKE = ROOT / "configs" / "calibration" / "smoke.toml"
PAIR = "env.position_angle_range_deg"


def record(labels, d, p, mean, std=10.0, episodes=100):
    return {"labels": labels, "distance_m": d, "success_rate": p, "steps_mean": mean,
            "steps_std": std, "episodes": episodes, "successes": round(p * episodes)}


def by_d(row, d):
    return next(p for p in row["by_distance"] if p["distance_m"] == d)


def test_paper_numbers():
    assert {d: (r.successes, r.trials, r.steps_mean, r.steps_sd)
            for d, r in cal.PAPER_LINEAR.items()} == {2.0: (8, 10, 458, 14), 4.0: (7, 10, 685, 30)}
    assert (cal.PAPER_RAN[4.0].successes, cal.PAPER_RAN[4.0].steps_mean) == (9, 618)
    assert cal.PAPER_LINEAR[2.0].rate_se == pytest.approx(math.sqrt(0.016))


def test_z_scores_and_score_by_hand():
    rows = cal.score_rows([
        record({"env.dt": 0.1}, 2.0, 1.0, 472.0),   # z_s = 0.2 / sqrt(.016), z_t = +1
        record({"env.dt": 0.1}, 4.0, 0.7, 625.0),   # z_s = 0,                z_t = -2
    ])
    (row,) = rows
    two, four = by_d(row, 2.0), by_d(row, 4.0)
    assert two["z_success"] == pytest.approx(0.2 / math.sqrt(0.8 * 0.2 / 10))
    assert (two["z_steps"], four["z_success"], four["z_steps"]) == pytest.approx((1.0, 0.0, -2.0))
    assert row["score"] == pytest.approx(2.5 + 1.0 + 0.0 + 4.0)
    # 1.0 lies above the 8/10 interval; 0.7 inside 7/10's; |z_steps| <= 1 is "within +- sd"
    assert (two["success_inside_ci95"], two["steps_within_sd"]) == (False, True)
    assert (four["success_inside_ci95"], four["steps_within_sd"]) == (True, False)
    assert not row["all_inside"] and row["scored"] and row["rank"] == 1


def test_pick_is_the_least_score_and_unscored_rank_last():
    recs = [
        record({"env.dt": 0.1}, 2.0, 1.0, 472.0), record({"env.dt": 0.1}, 4.0, 0.7, 625.0),
        record({"env.dt": 0.3}, 2.0, 0.5, None), record({"env.dt": 0.3}, 4.0, 0.0, None),
        record({"env.dt": 0.2}, 2.0, 0.8, 458.0), record({"env.dt": 0.2}, 4.0, 0.7, 685.0),
        record({"env.dt": 0.15}, 2.0, 0.9, 465.0), record({"env.dt": 0.15}, 4.0, 0.6, 700.0),
    ]
    rows = cal.score_rows(recs)
    assert [r["labels"]["env.dt"] for r in rows] == [0.2, 0.15, 0.1, 0.3]
    assert [r["rank"] for r in rows] == [1, 2, 3, 4]
    assert rows[0]["score"] == 0.0 and rows[0]["all_inside"]
    assert rows[-1]["score"] == math.inf and not rows[-1]["scored"]
    assert by_d(rows[-1], 4.0)["z_steps"] is None
    assert [r["score"] for r in rows[:3]] == sorted(r["score"] for r in rows[:3])
    assert cal.pick(rows[::-1])["labels"] == {"env.dt": 0.2}
    # after a JSON round trip (inf -> null) the pick is the same
    from qran_jax.run.results import json_safe
    back = json.loads(json.dumps(json_safe(rows[::-1])))
    assert cal.pick(back)["labels"] == {"env.dt": 0.2}


def test_pairing_by_other_labels_with_a_pair_valued_field():
    a = {"env.dt": 0.1, PAIR: [-20.0, 20.0]}
    b = {"env.dt": 0.1, PAIR: [-30.0, 30.0]}
    summary = [  # as results.summarize writes it, 4 m conditions first
        {"labels": {"env.start_distance_m": 4.0, **b},
         "eval": {"linear": {"success_rate": 0.5, "steps_mean": 700.0, "steps_std": 5.0,
                             "episodes": 4, "successes": 2}}},
        {"labels": {"env.start_distance_m": 2.0, **a},
         "eval": {"linear": {"success_rate": 1.0, "steps_mean": 470.0, "steps_std": 5.0,
                             "episodes": 4, "successes": 4}}},
        {"labels": {"env.start_distance_m": 4.0, **a},
         "eval": {"linear": {"success_rate": 0.75, "steps_mean": 690.0, "steps_std": 5.0,
                             "episodes": 4, "successes": 3}}},
        {"labels": {"env.start_distance_m": 2, **b},   # an int label pairs too
         "eval": {"linear": {"success_rate": 0.25, "steps_mean": 480.0, "steps_std": 5.0,
                             "episodes": 4, "successes": 1}}},
    ]
    recs = cal.records_from_summary(summary)
    assert all("env.start_distance_m" not in r["labels"] for r in recs)
    points = cal.pair_records(recs)
    assert [labels for labels, _ in points] == [b, a]
    assert {d: r["success_rate"] for d, r in points[1][1].items()} == {2.0: 1.0, 4.0: 0.75}
    assert {d: r["success_rate"] for d, r in points[0][1].items()} == {2.0: 0.25, 4.0: 0.5}
    rows = cal.score_rows(recs)
    assert {r["label"] for r in rows} == {"dt=0.1, position_angle_range_deg=[-20, 20]",
                                          "dt=0.1, position_angle_range_deg=[-30, 30]"}
    with pytest.raises(cal.CalibrationError, match="lacks 4 m"):
        cal.pair_records(recs[1:2])
    with pytest.raises(cal.CalibrationError, match="twice"):
        cal.pair_records(recs + recs[:1])
    with pytest.raises(cal.CalibrationError, match="no paper result"):
        cal.pair_records([record(a, 3.0, 1.0, 500.0)])


def test_slice_rows_holds_the_other_labels():
    recs = [record({"env.dt": dt, PAIR: pr}, d, 0.8, 460.0)
            for dt in (0.1, 0.12) for pr in ([-20, 20], [-30, 30]) for d in (2.0, 4.0)]
    rows = cal.score_rows(recs)
    at = {"env.dt": 0.12, PAIR: [-30, 30]}
    got = cal.slice_rows(rows, PAIR, at, values=[[-20, 20], [-30, 30]])
    assert [r["labels"] for r in got] == [{"env.dt": 0.12, PAIR: [-20, 20]}, at]
    got = cal.slice_rows(rows, "env.dt", at, values=[0.12, 0.1])
    assert [r["labels"]["env.dt"] for r in got] == [0.12, 0.1]


def test_labels_and_units():
    assert cal.format_value([-20.0, 20.0]) == "[-20, 20]" and cal.format_value(0.12) == "0.12"
    assert [cal.unit_of(f"env.{n}") for n in
            ("dt", "latency_steps", "head_tau_s", "stripe_width_m", "position_angle_range_deg",
             "pixel_noise_px", "pan_rate_deg_s", "dropout_prob")] == [
        "seconds", "steps", "seconds", "metres", "degrees", "pixels", "degrees per second", ""]
    assert cal.axis_label("env.goal_lateral_tol_m") == "env.goal_lateral_tol_m (metres)"


def test_config_checks_and_pair_sweeps_load(tmp_path):
    cfg = C.load(SMOKE)
    cal.check_config(cfg.experiment, cfg.sweep)
    assert dict(cfg.sweep)[PAIR] == ([-20.0, 20.0], [-30.0, 30.0])
    envs = {c.env.position_angle_range_deg for _, c in C.conditions(cfg)}
    assert envs == {(-20.0, 20.0), (-30.0, 30.0)}
    assert cal.swept_fields(cfg.sweep) == ["env.dt", PAIR]
    for extra, match in [(["experiment.train_episodes=2"], "linear controller alone"),
                         (['experiment.controllers=["linear", "qran"]'], "linear controller"),
                         (["sweep.ran.eta0=[0.1, 0.3]"], "env.\\* fields only"),
                         (["sweep.env.start_distance_m=[2.0, 3.0]"], "expected \\[2, 4\\]")]:
        cfg = C.load(SMOKE, extra)
        with pytest.raises(cal.CalibrationError, match=match):
            cal.check_config(cfg.experiment, cfg.sweep)


def test_markdown_has_the_paper_row_on_top():
    rows = cal.score_rows([record({"env.dt": 0.1}, 2.0, 1.0, 472.0),
                           record({"env.dt": 0.1}, 4.0, 0.7, 625.0)])
    lines = cal.markdown_table(rows, ["env.dt"]).splitlines()
    assert lines[0].startswith("| rank | dt | success 2 m")
    assert lines[2].startswith("| paper (10 trials) |") and "8/10 [0.444, 0.975]" in lines[2]
    assert lines[3].startswith("| 1 | 0.1 | 1.000 ✗ | +1.58 | 472.0 ± 10.0 | +1.00 |")
    assert "| 7.50 | no |" in lines[3]


def calibrate(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True,
                          timeout=600, cwd=ROOT)


@pytest.mark.slow  # ~25 s: the script end to end; its pieces have unit tests above
def test_end_to_end_smoke_run_and_rerender(tmp_path):
    out = tmp_path / "cal"
    proc = calibrate(str(SMOKE), "--seeds", "1", "--poses", "2", "--set", "env.t_max=150",
                     "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in out.iterdir()) == ["calibration.json", "calibration.md",
                                                     "figures"]
    figs = sorted(p.name for p in (out / "figures").iterdir())
    assert figs == ["dt.png", "position_angle_range_deg.png"]
    assert all((out / "figures" / f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for f in figs)
    data = json.loads((out / "calibration.json").read_text())
    assert (data["seeds"], data["poses"], data["episodes_per_point"]) == (1, 2, 2)
    assert len(data["rows"]) == 4 and data["rule"] == cal.RULE
    assert data["picked"]["labels"] == data["rows"][0]["labels"]
    assert data["config"]["env"]["t_max"] == 150 and data["device"] and data["wall_s"] > 0
    assert all(by_d(r, d)["episodes"] == 2 for r in data["rows"] for d in (2.0, 4.0))
    md = (out / "calibration.md").read_text()
    assert "| paper (10 trials) |" in md and "[-30, 30]" in md
    assert "| rank | dt | position_angle_range_deg |" in proc.stdout
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]

    # an existing DIR is kept without --force
    again = calibrate(str(SMOKE), "--seeds", "1", "--poses", "2", "--out", str(out))
    assert again.returncode == 2 and "exists; pass --force" in again.stderr

    # --from re-renders the markdown and the figures from calibration.json alone
    (out / "calibration.md").write_text("stale")
    (out / "figures" / "dt.png").unlink()
    proc = calibrate("--from", str(out))
    assert proc.returncode == 0, proc.stderr
    assert (out / "calibration.md").read_text() == md
    assert (out / "figures" / "dt.png").is_file()
    assert json.loads((out / "calibration.json").read_text()) == data
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_config_without_distance_axis_exits_2_and_writes_nothing(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(SMOKE.read_text().replace('"env.start_distance_m" = [2.0, 4.0]\n', ""))
    out = tmp_path / "out"
    proc = calibrate(str(bad), "--seeds", "1", "--poses", "2", "--out", str(out))
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "env.start_distance_m" in lines[0], proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml"]
