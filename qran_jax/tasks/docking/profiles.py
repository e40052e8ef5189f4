"""Named simulation profiles: sets of ``EnvParams`` values that describe one robot.

A config picks one with ``[env] profile = "NAME"`` (or ``--set env.profile=NAME``); the keys of its
own ``[env]`` table override the profile's. ``plain`` is the simulation as first built: no latency,
no lag, a line-thin stripe (every ``EnvParams`` default). ``paper`` is fitted to the paper's
linear-controller numbers (docs/calibration.md says how, and which values the fit picked).
"""

from __future__ import annotations

from typing import Any

DEFAULT_PROFILE = "plain"
PROFILES: dict[str, dict[str, Any]] = {
    "plain": {},
    # Fitted on the linear controller alone (configs/calibration/paper-cpu.toml, 256 episodes a
    # point, least squared z-score against Sections V-A and V-B; docs/calibration.md). Fitted:
    # dt, the gripper's longitudinal tolerance and the vision latency. Not fitted: the drive lag
    # of the MJX base's actuators (docs/simulation-mjx.md).
    "paper": {
        "dt": 0.165,                      # s, a 6 Hz vision-and-control loop
        "goal_longitudinal_tol_m": 0.015,  # m, the can within 15 mm of the gripper centre
        "latency_steps": 3,               # frames (0.5 s at 6 Hz) from image to command
        "base_tau_s": 0.2,                # s, drive lag (kinematic base; MJX: its actuators)
    },
}
