"""Prior-knowledge controllers for the docking task (paper eq. (15), Sections IV-B and V-B).

A controller maps an observation ``(P_hat, alpha_hat, beta_hat)`` (deg) to the robot's rotational
velocity in deg/s; the environment applies ``v_trans = K_P * P_hat`` itself. The Q-RAN learner
acts from a discrete set, so ``to_discrete`` maps a continuous command onto it. ``linear`` takes
its gains (``ControllerParams``, the ``[controller]`` config section); ``supervised_ran`` (Section
V-B: a RAN trained on the linear controller's (alpha, beta) -> v_rot) takes its trained network and
the env's input normalization instead, and can take the linear one's place as a prior.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from qran_jax.base.validate import check_range
from qran_jax.learn import ran
from qran_jax.tasks.docking import EnvParams, learner_input

BANG_BANG_ACTIONS = (-8.0, 8.0)  # deg/s, the paper's action set (Section IV-C)
FIVE_ACTIONS = (-8.0, -4.0, 0.0, 4.0, 8.0)  # deg/s, the larger set tried in Section V-A


@dataclasses.dataclass(frozen=True)
class ControllerParams:
    """Gains of the linear controller, eq. (15) (Section IV-B).

    Attributes:
      k_alpha: K_alpha, deg/s per deg of alpha (1/s); 0.25.
      k_beta: K_beta, deg/s per deg of beta (1/s); 0.35.
    """

    k_alpha: float = 0.25
    k_beta: float = 0.35

    def __post_init__(self) -> None:
        check_range("ControllerParams", "k_alpha", self.k_alpha)
        check_range("ControllerParams", "k_beta", self.k_beta)


jax.tree_util.register_dataclass(
    ControllerParams, data_fields=["k_alpha", "k_beta"], meta_fields=[]
)


def linear(obs: jax.Array, params: ControllerParams = ControllerParams()) -> jax.Array:
    """The linear docking controller's rotational velocity, eq. (15): ``K_a alpha + K_b beta``.

    Signs: alpha is the bearing of the goal relative to the heading (positive left) and
    ``beta = -beta_14``, where ``beta_14 = -theta - alpha`` is Siegwart's angle of eq. (14); it
    is the sign that the table-edge slope in image coordinates gives (docs/conventions.md). In
    Siegwart's form ``v_rot = k_alpha alpha + k_beta beta_14`` the paper's positive gains are
    therefore ``k_alpha = 0.25``, ``k_beta = -0.35``, and his stability conditions
    ``{k_P > 0, k_alpha - k_P > 0, -k_beta > 0}`` hold: ``-k_beta = 0.35 > 0``, and the
    effective ``k_P = v_trans / P_true`` (1/s) never exceeds about 0.15 1/s (its value at the goal,
    where ``P = 80 - a_tilt`` changes by about 0.15 tilt deg per mm; docs/simulation.md), below
    ``k_alpha = 0.25`` 1/s.

    Args:
      obs: [..., 3] (P_hat, alpha_hat, beta_hat), deg.
      params: the gains.

    Returns:
      [...] rotational velocity, deg/s (positive = counter-clockwise).
    """
    return params.k_alpha * obs[..., 1] + params.k_beta * obs[..., 2]


def to_discrete(v_rot: jax.Array, actions: jax.Array | tuple[float, ...]) -> jax.Array:
    """Index of the action nearest to ``v_rot`` (deg/s); a tie goes to the lower index.

    With ``BANG_BANG_ACTIONS`` this is bang-bang on the sign of ``v_rot`` (0 maps to -8, index
    0), the paper's mapping of a continuous prior onto A = {-8, 8} (paper-ambiguities item 12).

    Args:
      v_rot: [...] continuous rotational velocity, deg/s.
      actions: [A] the discrete action values, deg/s.

    Returns:
      [...] int32 index into ``actions``.
    """
    actions = jnp.asarray(actions, jnp.float32)
    dist = jnp.abs(jnp.asarray(v_rot, jnp.float32)[..., None] - actions)
    return jnp.argmin(dist, axis=-1).astype(jnp.int32)  # argmin returns the first minimum


def supervised_ran(
    config: ran.RANConfig, net: ran.RANState, obs: jax.Array, env_params: EnvParams,
    output_scale: float,
) -> jax.Array:
    """The supervised RAN controller of the layered architecture (Section V-B).

    A RAN trained offline on (alpha, beta) -> v_rot pairs recorded under the linear controller
    maps the normalized (alpha, beta) straight to a rotational velocity.

    Args:
      config, net: the trained network (two inputs, one output).
      obs: [3] (P_hat, alpha_hat, beta_hat), deg.
      env_params: the task's ``EnvParams`` (for the input normalization).
      output_scale: deg/s per unit of network output (the targets were v_rot / output_scale).

    Returns:
      Rotational velocity, deg/s.
    """
    return output_scale * ran.predict(config, net, learner_input(obs, env_params))
