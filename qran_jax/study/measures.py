"""Measures of recorded trajectories: chattering and path length (Section V-A, Figs. 4a and 5).

Pure NumPy over the ``traj_<controller>`` arrays of metrics.npz (``traj_fields``, the task's
``trajectory_fields``; x and y in mm, angles in degrees, v_rot in deg/s) and their masks: the
sign changes of a signal over the last ``CHATTER_WINDOW`` steps of each episode (the linear
controller's terminal chattering of Fig. 5a), the values there, and the length of each path in
the (x, y) plane.
"""

from __future__ import annotations

import numpy as np

CHATTER_WINDOW = 35  # steps; Fig. 5(a)'s chattering runs over steps 415-450


def sign_changes(values: np.ndarray, mask: np.ndarray, window: int = CHATTER_WINDOW
                 ) -> np.ndarray:
    """Sign changes of a signal over the last ``window`` steps of each recorded episode.

    A change is a step from a strictly positive to a strictly negative value or back, zeros
    skipped (so +4, 0, -4 is one change). An episode shorter than the window counts all of it.

    Args:
      values: [..., L] the signal per step (e.g. v_rot deg/s or beta deg).
      mask: [..., L] the steps before the episode ended.

    Returns:
      [...] int counts.
    """
    values, mask = np.asarray(values, float), np.asarray(mask, bool)
    flat_v = values.reshape(-1, values.shape[-1])
    flat_m = mask.reshape(-1, mask.shape[-1])
    out = np.zeros(flat_v.shape[0], np.int64)
    for i, (v, m) in enumerate(zip(flat_v, flat_m, strict=True)):
        s = np.sign(v[m][-window:])
        s = s[s != 0]
        out[i] = np.count_nonzero(s[1:] != s[:-1])
    return out.reshape(values.shape[:-1])


def window_values(values: np.ndarray, mask: np.ndarray, window: int = CHATTER_WINDOW
                  ) -> list[np.ndarray]:
    """The last ``window`` recorded values of each episode, flattened episode order."""
    flat_v = np.asarray(values, float).reshape(-1, np.shape(values)[-1])
    flat_m = np.asarray(mask, bool).reshape(-1, np.shape(mask)[-1])
    return [v[m][-window:] for v, m in zip(flat_v, flat_m, strict=True)]


def path_length_mm(traj: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """[...] length of each recorded path in the (x, y) plane, mm (traj [..., L, F] of
    ``traj_fields``, the task's ``trajectory_fields``, x and y in mm in the first two columns)."""
    xy = np.asarray(traj, float)[..., :2]
    mask = np.asarray(mask, bool)
    step = np.hypot(*np.moveaxis(np.diff(xy, axis=-2), -1, 0))
    return np.where(mask[..., 1:] & mask[..., :-1], step, 0.0).sum(-1)
