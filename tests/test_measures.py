"""Trajectory measures (study/measures.py): chattering and path length, hand-computed."""

from __future__ import annotations

import numpy as np
import pytest

from qran_jax.study import measures


def test_sign_changes_and_path_length():
    v = np.array([[8, -8, 8, 8, -8, 0], [4, 0, -4, 0, 0, 0], [1, 2, 3, 4, 5, 6]], float)
    mask = np.array([[1, 1, 1, 1, 1, 0], [1, 1, 1, 0, 0, 0], [1, 1, 1, 1, 1, 1]], bool)
    np.testing.assert_array_equal(measures.sign_changes(v, mask, window=35), [3, 1, 0])
    np.testing.assert_array_equal(measures.sign_changes(v, mask, window=2), [1, 0, 0])  # 0, -4
    traj = np.zeros((1, 4, 6))
    traj[0, :, 0] = [0.0, 10.0, 20.0, 30.0]
    assert measures.path_length_mm(traj, np.array([[1, 1, 1, 0]], bool))[0] == pytest.approx(20.0)
