"""What a learner needs from a task, and nothing of any one task (issue 22, docs/architecture.md).

A task is a ``Task``: pure, vmappable functions over the task's own parameter pytree (its
``params``, the ``[env]`` section of a config, whose fields a config may set and sweep), in the
gymnax 1.x shape:

- ``reset(key, params) -> (obs, state)`` and
  ``step(key, state, action, params) -> (obs, state, reward, terminated, truncated, info)``:
  ``terminated`` ends the return (no bootstrap), ``truncated`` is a time limit; ``info`` holds at
  least ``goal`` (the step reached the task's success), ``failure`` (it ended in a failure state)
  and ``failure_reason`` (an int32 code, 0 for none);
- ``learner_state(obs, params, form) -> s``: the observation box that normalizes the learner's
  input to [0, 1]^m (``form`` is ``QConfig.state``: which observation components it sees);
- ``action(actions, index)``: the task's action for index ``index`` of the discrete set
  ``actions`` (``QConfig.actions``), and ``nearest(value, actions)``: the index whose action is
  nearest a continuous one (how a prior controller's command becomes a discrete behaviour);
- ``priors`` and ``prior(which, cond, prior_net, obs)``: the task's prior controllers by name,
  each a continuous action from an observation (``cond`` is the agent's ``Condition``: the task
  reads its own sections of it, such as the controller gains); ``demonstration(key, reset_key,
  cond)``: the (input, target) samples a supervised prior is fitted on, if the task has one;
- ``reward_levels(params) -> (goal, failure, step, t_max)``: what the returns are made of, for
  the reachable return range of the health measures (``learner_health.return_bounds``);
- ``trajectory_fields`` and ``trajectory_row(info, obs, action)``: one row of an evaluation
  episode's trajectory, as the runs store it;
- for the config layer: ``params_type`` (the ``[env]`` section's frozen dataclass),
  ``resolve_env(table) -> (table, profile)`` (a raw ``[env]`` table with what the task fills in,
  such as the docking task's simulation profile, and that profile's name or ""), ``states`` (the
  ``QConfig.state`` forms it reads; the first is its default), ``defaults`` (("section.key",
  value) pairs: the config defaults it needs that differ from the dataclasses', e.g. no prior)
  and ``check_actions(actions, params)`` (raises ValueError if ``QConfig.actions`` is no valid
  action set of it);
- for the probes: ``health_obs(params, form, n_grid) -> [R, G, obs]`` observations spanning
  the learner's state box, where the health measures evaluate Q, and ``policy_grid``: whether
  the (alpha, beta) policy probe of ``run.policy_probe`` applies (docking's).

``reset_where`` and ``split_step_key`` are the auto-reset pieces every task shares.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp


class Task(NamedTuple):
    """A task as the agent and the engine use it (module docstring); static and hashable."""

    name: str
    reset: Callable[..., tuple[jax.Array, Any]]
    step: Callable[..., tuple[jax.Array, Any, jax.Array, jax.Array, jax.Array, dict]]
    learner_state: Callable[[jax.Array, Any, str], jax.Array]
    action: Callable[[Any, jax.Array], jax.Array]
    nearest: Callable[[jax.Array, Any], jax.Array]
    priors: tuple[str, ...]
    prior: Callable[[str, Any, Any, jax.Array], jax.Array]
    demonstration: Callable[[jax.Array, jax.Array, Any], tuple[jax.Array, jax.Array]]
    reward_levels: Callable[[Any], tuple[Any, Any, Any, Any]]
    trajectory_fields: tuple[str, ...]
    trajectory_row: Callable[[dict, jax.Array, jax.Array], jax.Array]
    params_type: type
    resolve_env: Callable[[Mapping[str, Any]], tuple[dict[str, Any], str]]
    states: tuple[str, ...]
    defaults: tuple[tuple[str, Any], ...]
    check_actions: Callable[[tuple[float, ...], Any], None]
    health_obs: Callable[[Any, str, int], jax.Array]
    policy_grid: bool = False


def split_step_key(key: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(step key, reset key) of an auto-reset step's key: the step's noise and the next start."""
    k_step, k_reset = jax.random.split(key)
    return k_step, k_reset


def reset_where(reset: Callable[..., tuple[jax.Array, Any]], done: jax.Array, key: jax.Array,
                obs: jax.Array, state: Any, params: Any) -> tuple[jax.Array, Any]:
    """(obs, state) of a fresh ``reset(key, params)`` if ``done``, else the ones given; selected
    leaf by leaf with ``jnp.where``, so it batches (never a cached start state)."""
    obs0, fresh = reset(key, params)
    return (jnp.where(done, obs0, obs),
            jax.tree.map(lambda a, b: jnp.where(done, a, b), fresh, state))


def plain_env(table: Mapping[str, Any]) -> tuple[dict[str, Any], str]:
    """``resolve_env`` of a task without profiles: the table as it is, no profile name."""
    return dict(table), ""


def nearest_index(value: jax.Array, actions: Any) -> jax.Array:
    """[...] int32 index of the action of ``actions`` nearest ``value`` (ties low)."""
    acts = jnp.asarray(actions, jnp.result_type(float))
    return jnp.argmin(jnp.abs(jnp.asarray(value)[..., None] - acts), axis=-1).astype(jnp.int32)


def unit_lattice(m: int, n_grid: int) -> jax.Array:
    """[R, G, m] points of a regular lattice of the unit box [0, 1]^m, about ``n_grid``^2 of
    them (``n_grid`` per axis in one or two dimensions, fewer per axis in more); for
    ``health_obs`` of tasks whose box is not docking's."""
    k = n_grid if m <= 2 else max(3, round(n_grid ** (2.0 / m)))
    axis = jnp.linspace(0.0, 1.0, k)
    return jnp.stack(jnp.meshgrid(*([axis] * m), indexing="ij"), axis=-1).reshape(-1, k, m)
