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
}
