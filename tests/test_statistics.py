"""Slow statistical checks over many seeds (``pytest -m slow``; not part of the default suite)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from qran_jax.run import config as C
from qran_jax.run import engine, results

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_linear_controller_docks_from_2m_with_camera_over_many_seeds():
    """Section V-A's prior controller: with camera sensing it docks from about 2 m.

    The poses are the default start distribution (2 m +- 0.1, position angle +-20 deg, heading
    offset +-10 deg); 128 seeds x 16 shared poses, each seed with its own image noise.
    """
    cfg = C.load(ROOT / "configs" / "quickstart.toml", [
        "experiment.seeds=128", "experiment.train_episodes=0", "experiment.eval_poses=16",
        "experiment.controllers=['linear']", "experiment.trajectory_seeds=0",
    ])
    summary = results.summarize(engine.run(cfg, progress=False))[0]["eval"]["linear"]
    assert summary["success_ci95"][0] > 0.95
    # Steps from ~2 m lie where the geometry puts them (docs/simulation.md: 400-550).
    assert 400 < summary["steps_mean"] < 550
    assert np.isfinite(summary["steps_std"])
