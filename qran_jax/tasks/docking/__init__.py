"""Docking environments of Section IV: gymnax-style pure functions (see ``core``)."""

from qran_jax.tasks.docking.core import (
    FAIL_ALPHA,
    FAIL_BETA,
    FAIL_COLLISION,
    FAIL_LOST,
    FAIL_NONE,
    EnvState,
    auto_reset_step,
    dynamics_module,
    grasp_errors,
    learner_input,
    learner_state,
    polar_state,
    reset,
    reset_to,
    reset_where,
    reward_levels,
    sample_start_pose,
    split_step_key,
    start_pose,
    step,
)
from qran_jax.tasks.docking.params import DYNAMICS, SENSINGS, EnvParams

__all__ = [
    "DYNAMICS", "FAIL_ALPHA", "FAIL_BETA", "FAIL_COLLISION", "FAIL_LOST", "FAIL_NONE", "SENSINGS",
    "EnvParams", "EnvState", "auto_reset_step", "dynamics_module", "grasp_errors",
    "learner_input", "learner_state", "polar_state", "reset", "reset_to", "reset_where",
    "reward_levels", "sample_start_pose", "split_step_key", "start_pose", "step",
]
