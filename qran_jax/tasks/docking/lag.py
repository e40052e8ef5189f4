"""First-order lag between a command and the motion it asks for (servo and drive dynamics).

The paper blames the linear controller's failures on "the dependent time lag and the momentum of
the robot and camera control" (Section IV-A). A first-order lag with time constant tau, driven by
a command held constant over each control period (zero-order hold), is the simplest model of it;
here it is solved exactly over the period, so it is stable for any dt / tau. ``tau = 0`` means no
lag, and returns the command itself (bit for bit, not ``prev + 1 * (command - prev)``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def _decay(dt: jax.Array, tau: jax.Array) -> jax.Array:
    """``exp(-dt / tau)``, the share of the old value left after one period; 0 where tau = 0."""
    safe = jnp.where(tau > 0, tau, 1.0)
    return jnp.where(tau > 0, jnp.exp(-dt / safe), 0.0)


def first_order(prev: jax.Array, command: jax.Array, dt: jax.Array, tau: jax.Array
                ) -> tuple[jax.Array, jax.Array]:
    """One period of ``tau y' = u - y`` with u = ``command`` held for ``dt`` seconds.

    Args:
      prev: y at the start of the period (any shape, any unit).
      command: u, same shape and unit.
      dt: the period, s.
      tau: the time constant, s (0 = no lag).

    Returns:
      (y at the end of the period, the mean of y over the period); both equal ``command`` where
      ``tau = 0``.
    """
    e = _decay(dt, tau)
    end = command + (prev - command) * e
    # mean of u + (y0 - u) exp(-t / tau) over [0, dt] = u + (y0 - u) (tau / dt) (1 - e)
    share = jnp.where(tau > 0, jnp.where(tau > 0, tau, 1.0) / dt * (1.0 - e), 0.0)
    mean = command + (prev - command) * share
    lagged = tau > 0
    return jnp.where(lagged, end, command), jnp.where(lagged, mean, command)
