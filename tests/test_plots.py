"""Figures of a finished run: `qran plot` on a tiny run, the policy figure's content, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import AxesImage
from matplotlib.lines import Line2D

from qran_jax import cli
from qran_jax.viz import plots

ROOT = Path(__file__).resolve().parents[1]
QUICK = str(ROOT / "configs" / "quickstart.toml")
TINY = ["--seeds", "2", "--set", "experiment.train_episodes=1", "--set", "experiment.eval_poses=2",
        "--set", "experiment.trajectory_seeds=1", "--set", "env.sensing=ideal",
        "--set", "ran.capacity=32", "--quiet"]
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("plots") / "tiny"
    assert cli.main(["run", QUICK, *TINY, "--out", str(out)]) == 0
    return out


def test_plot_writes_a_png(run_dir, capsys):
    assert cli.main(["plot", str(run_dir), "--figure", "policy"]) == 0
    png = run_dir / "figures" / "policy.png"
    assert png.stat().st_size > 1000 and png.read_bytes()[:8] == PNG
    assert str(png) in capsys.readouterr().out
    other = run_dir / "elsewhere" / "p.png"
    assert cli.main(["plot", str(run_dir), "--figure", "policy", "--condition", "0",
                     "--out", str(other)]) == 0
    assert other.read_bytes()[:8] == PNG
    assert not [p for p in other.parent.iterdir() if p.name.startswith(".")]  # no temp file


def _switching_lines(ax) -> list[Line2D]:
    return [ln for ln in ax.get_lines() if "prior switch" in ln.get_label()]


def test_policy_figure_labels_and_switching_line(run_dir):
    with np.load(run_dir / "metrics.npz") as npz:
        arrays = dict(npz)
    config_dict = json.loads((run_dir / "config.json").read_text())
    fig = plots.policy_figure(arrays, config_dict, 0)
    axes = fig.axes[:2]  # the rest are colorbars
    for ax in axes:
        assert ax.get_xlabel() == "alpha_hat (deg)" and ax.get_ylabel() == "beta_hat (deg)"
        assert ax.images and isinstance(ax.images[0], AxesImage)
    assert "seed 0" in axes[0].get_title() and "agreement" in axes[0].get_title()
    assert "quickstart" in fig.get_suptitle() and "condition 0" in fig.get_suptitle()
    assert "+8 deg/s" in fig.axes[1].get_title()
    (line,) = _switching_lines(axes[0])
    a, b = line.get_xdata(), line.get_ydata()
    np.testing.assert_allclose(0.25 * a + 0.35 * b, 0.0, atol=1e-9)
    assert np.ptp(a) > 0  # a line, not a point
    greedy = axes[0].images[0].get_array()
    assert greedy.shape == (plots_grid(arrays), plots_grid(arrays))


def plots_grid(arrays) -> int:
    return int(np.asarray(arrays["policy_grid_alpha_deg"]).shape[-1])


def synthetic(n_cond=2, n_seeds=3, n_grid=7, n_act=2) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    return {"policy_q_grid": rng.normal(size=(n_cond, n_seeds, n_grid, n_grid, n_act)),
            "policy_grid_alpha_deg": np.linspace(-80, 80, n_grid),
            "policy_grid_beta_deg": np.linspace(-60, 60, n_grid),
            "policy_agreement": np.full((n_cond, n_seeds), np.nan)}


def test_policy_figure_reads_swept_gains_and_defaults():
    sweep = {"controller": {"k_alpha": 0.25, "k_beta": 0.35}, "experiment": {"name": "s"},
             "sweep": {"controller.k_alpha": [0.25, 0.6]}}
    assert plots.controller_gains(sweep, 1) == (0.6, 0.35)
    assert plots.controller_gains({}, 0) == (0.25, 0.35)  # no controller section: eq. (15)'s
    fig = plots.policy_figure(synthetic(), sweep, 1, seeds=[2])
    (line,) = _switching_lines(fig.axes[0])
    np.testing.assert_allclose(0.6 * line.get_xdata() + 0.35 * line.get_ydata(), 0.0, atol=1e-9)
    assert "controller.k_alpha=0.6" in fig.get_suptitle()
    assert "n/a" in fig.axes[0].get_title()  # NaN agreement
    assert len(plots.policy_figure(synthetic(n_seeds=6), {}, 0).axes) == 4 * 3  # 4 rows + bars
    # a smaller action set padded with NaN (a sweep over the action set)
    five = synthetic(n_act=5)
    five["policy_q_grid"][1, ..., 2:] = np.nan
    plots.policy_figure(five, {"sweep": {"qlearning.actions": [[-8, -4, 0, 4, 8], [-8, 8]]}}, 1)
    with pytest.raises(IndexError):
        plots.policy_figure(synthetic(), {}, 2)


def test_bad_input_is_one_line_and_status_2(run_dir, tmp_path, capsys):
    no_policy = tmp_path / "old"
    no_policy.mkdir()
    np.savez(no_policy / "metrics.npz", train_success=np.zeros((1, 2, 1), bool))
    (no_policy / "config.json").write_text("{}")
    no_metrics = tmp_path / "empty"
    no_metrics.mkdir()
    cases = [
        ([str(tmp_path / "absent")], "not found"),
        ([str(no_metrics)], "metrics.npz not found"),
        ([str(no_policy)], "no policy arrays"),
        ([str(run_dir), "--condition", "1"], "--condition 1 out of range"),
    ]
    for args, message in cases:
        assert cli.main(["plot", *args, "--figure", "policy"]) == 2, args
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("qran: error: ") and message in lines[0]
    with pytest.raises(SystemExit) as exit_info:  # argparse: not among the choices
        cli.main(["plot", str(run_dir), "--figure", "nope"])
    assert exit_info.value.code == 2
