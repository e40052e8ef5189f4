"""The learner's health: the range a discounted return can reach, and the training counters.

``return_bounds`` gives the range [lo, hi] the Q-values of a learner estimate (from the task's
reward levels, eq. 5's discount and the time-out's reading); ``HealthLog`` counts, per agent,
what the health measures need (transitions, failures, insertions on failures, Q outside the
range). Neither changes any other number of a run (docs/outputs.md, "health").
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

# Q values this share of the return range's width beyond either end count as outside it
# (LMS may overshoot a target by a little without anything being wrong).
RANGE_TOL = 0.01


def _geometric_sum(r: jax.Array, q: jax.Array) -> jax.Array:
    """``r / (1 - q)``, the sum of ``r q^j`` over j >= 0, for 0 <= q <= 1 (+-inf or 0 at q = 1)."""
    return jnp.where(q < 1.0, r / jnp.maximum(1.0 - q, 1e-30),
                     jnp.where(r == 0.0, 0.0, jnp.sign(r) * jnp.inf))


def return_bounds(config: Any, levels: tuple[Any, Any, Any, Any]
                  ) -> tuple[jax.Array, jax.Array]:
    """The range [lo, hi] of the discounted returns the learner's Q-values estimate.

    The learner sees k r with k = ``reward_scale`` and r in {r_g (goal, terminal), r_f (failure,
    terminal; also the time-out step), r_s (every other step)}, Table I: +1, -0.2, -0.001 and
    gamma = 0.99. An episode whose L-th step (L >= 1) ends it with r_L has

        G = sum_{t < L-1} gamma^t r_s + gamma^(L-1) r_L = (1 - w) c + w r_L,
        c = r_s / (1 - gamma),  w = gamma^(L-1) in (0, 1],

    a convex combination of c and r_L (an episode that never ends gives c). So

        G in [min(c, r_g, r_f), max(c, r_g, r_f)]          (time-out ends the return).

    Defaults: c = -0.1, G in [-0.2, 1] (not -0.2 - 0.001 / (1 - gamma) = -0.3: a long episode's
    failure reward is discounted by the same w), the range with ``timeout = "terminal"`` and the
    env's own (``value_probe``). With ``timeout = "bootstrap"`` a time-out gives r_f and the
    return goes on from the last state. Time-outs are at least t_max steps apart, so writing
    each one's reward as r_s + (r_f - r_s) adds at most (r_f - r_s) sum_j gamma^(j t_max) =
    (r_f - r_s) / (1 - gamma^t_max) below (if r_f < r_s; above if not), the first at once:

        lo = min(c, r_g, r_f) + min(0, r_f - r_s) / (1 - gamma^t_max),  hi likewise with max.

    Defaults (t_max = 1000): [-0.3990, 1]; a time-out then a failure, -0.2 - 0.99 * 0.2 = -0.398,
    comes close. All of it times k. At gamma = 1 the geometric sums are infinite (bounds +-inf).

    A task whose levels are unknown (NaN; a gymnax environment without a stated ``Spec``) has
    no range: (-inf, inf), so no Q-value counts as outside it.

    Args:
      config: the learner's discount, reward scale and time-out reading.
      levels: the task's (r_g, r_f, r_s, t_max): goal, failure and step rewards and the time
        limit in steps (the docking task's: ``docking.reward_levels``).

    Returns:
      (lo, hi), float32 scalars, in the learner's (scaled) reward units.
    """
    k = config.reward_scale
    goal, failure, step, t_max = levels
    r_g, r_f, r_s = (k * jnp.asarray(r, jnp.float32) for r in (goal, failure, step))
    gamma = jnp.asarray(config.gamma, jnp.float32)
    c = _geometric_sum(r_s, gamma)
    lo, hi = jnp.minimum(jnp.minimum(c, r_g), r_f), jnp.maximum(jnp.maximum(c, r_g), r_f)
    if config.timeout == "bootstrap":
        repeat = gamma ** t_max
        lo = lo + _geometric_sum(jnp.minimum(0.0, r_f - r_s), repeat)
        hi = hi + _geometric_sum(jnp.maximum(0.0, r_f - r_s), repeat)
    unknown = jnp.isnan(r_g) | jnp.isnan(r_f) | jnp.isnan(r_s)
    return jnp.where(unknown, -jnp.inf, lo), jnp.where(unknown, jnp.inf, hi)


def outside_range(q: jax.Array, lo: jax.Array, hi: jax.Array) -> jax.Array:
    """[...] bool: Q values more than ``RANGE_TOL * (hi - lo)`` outside [lo, hi]; NaN is not."""
    tol = RANGE_TOL * (hi - lo)
    return (q < lo - tol) | (q > hi + tol)


class HealthLog(NamedTuple):
    """Per-agent training counters of the learner's health (int32 unless noted).

    Attributes:
      steps: transitions learned from.
      failures: of them, failure transitions (terminated, not the goal; time-outs excluded).
      failure_insertions: neurons inserted on a failure transition (eq. 9).
      q_outside: steps at which some Q(s, u) of the current state lay outside ``return_bounds``
        (``outside_range``).
      max_abs_q: float32, the largest finite |Q(s, u)| over those states.
    """

    steps: jax.Array
    failures: jax.Array
    failure_insertions: jax.Array
    q_outside: jax.Array
    max_abs_q: jax.Array


def init_health() -> HealthLog:
    """All counters at zero."""
    zero = jnp.zeros((), jnp.int32)
    return HealthLog(zero, zero, zero, zero, jnp.zeros((), jnp.float32))


def update_health(health: HealthLog, q: jax.Array, failure: jax.Array, inserted: jax.Array,
                  bounds: tuple[jax.Array, jax.Array]) -> HealthLog:
    """The counters after one transition.

    Args:
      health: the counters so far.
      q: [A] Q(s, u) of the transition's state, before the update.
      failure: the transition ended in a failure state.
      inserted: the update inserted a neuron.
      bounds: (lo, hi) of ``return_bounds``.
    """
    one = lambda b: b.astype(jnp.int32)  # noqa: E731
    finite_abs = jnp.where(jnp.isfinite(q), jnp.abs(q), 0.0)
    return HealthLog(
        steps=health.steps + 1,
        failures=health.failures + one(failure),
        failure_insertions=health.failure_insertions + one(failure & inserted),
        q_outside=health.q_outside + one(jnp.any(outside_range(q, *bounds))),
        max_abs_q=jnp.maximum(health.max_abs_q, jnp.max(finite_abs).astype(jnp.float32)),
    )
