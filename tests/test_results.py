"""Run directories read back (run/results.py): bad input in one line."""

from __future__ import annotations

import pytest

from qran_jax.run import results


def test_load_run_bad_input(tmp_path):
    with pytest.raises(results.RunDirError, match="not found"):
        results.load_run(tmp_path / "absent")
    (tmp_path / "empty").mkdir()
    with pytest.raises(results.RunDirError, match="metrics.npz not found"):
        results.load_run(tmp_path / "empty")
