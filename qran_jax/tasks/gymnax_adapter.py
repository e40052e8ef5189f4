"""Any discrete-action gymnax environment as a ``protocol.Task``: ``[env] task = "gymnax:NAME"``.

A thin adapter over gymnax >= 1.0 (``gymnax.make``; none of an environment's code is copied):
``reset`` and ``step`` are the environment's own ``reset_env`` and ``step_env``, without
gymnax's auto-reset (the agent resets, as for every task); ``terminated`` ends the return and
``truncated`` (gymnax's ``is_truncated``, the time limit ``t_max``) bootstraps. The learner's
state is the whole observation scaled by its box to [0, 1] and clipped: the box is the
environment's observation space, with the bounds stated in ``SPECS`` (or the config's
``obs_low`` / ``obs_high``) where the space is unbounded, as for CartPole's velocities.

The ``[env]`` section of such a task is a frozen dataclass made for the environment
(``params_type``): ``task``, ``t_max`` (gymnax's ``max_steps_in_episode``), ``obs_low`` and
``obs_high``, and every scalar field of the environment's own ``EnvParams`` (settable and
sweepable like any section). A gymnax task has no prior controller: its learners explore
epsilon-greedily on their own Q (``qlearning.prior = "none"``, the task's default), and only
"qran" is evaluated. What counts as the goal and as a failure is the environment's (``SPECS``):
MountainCar and Acrobot reach a goal when they terminate; CartPole's termination is a failure
and its goal is to reach the time limit.

gymnax (with flax and gymnasium) is an optional extra, imported only when a gymnax task is named.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import importlib
import math
from collections.abc import Mapping
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from qran_jax.base.validate import check_int
from qran_jax.tasks import protocol

PREFIX = "gymnax:"
MAX_STATE_DIM = 8  # the learners' input boxes are meant for a few components
EXTRA_HINT = "pip install -e '.[gymnax]'"


class Spec(NamedTuple):
    """What gymnax does not say about an environment, stated here.

    Attributes:
      goal: "terminated" (termination is the goal) or "truncated" (reaching ``t_max`` without
        terminating is; termination is then a failure).
      bounds: {observation index: (low, high)} for the components whose space is unbounded.
      fields: names (with units) of the observation components, for trajectory rows.
      levels: the (goal, failure, step) rewards the returns are made of (``reward_levels``).
    """

    goal: str
    bounds: Mapping[int, tuple[float, float]]
    fields: tuple[str, ...]
    levels: tuple[float, float, float]


# MountainCar-v0: -1 per step, the goal's step included; CartPole-v1: +1 per step, the failing
# step included; velocity bounds of the tile-coding literature (about what any policy reaches).
# Acrobot-v1: -1 per step, 0 on the goal's.
SPECS: dict[str, Spec] = {
    "MountainCar-v0": Spec("terminated", {}, ("position", "velocity"), (-1.0, -1.0, -1.0)),
    "CartPole-v1": Spec("truncated", {1: (-3.0, 3.0), 3: (-3.5, 3.5)},
                        ("x_m", "x_dot_m_s", "theta_rad", "theta_dot_rad_s"), (1.0, 1.0, 1.0)),
    "Acrobot-v1": Spec("terminated", {}, ("cos_theta1", "sin_theta1", "cos_theta2",
                                          "sin_theta2", "theta1_dot_rad_s", "theta2_dot_rad_s"),
                       (0.0, -1.0, -1.0)),
}
UNKNOWN_LEVELS = (math.nan, math.nan, math.nan)  # no reachable-return range: no range flags


class GymnaxError(ValueError):
    """A gymnax task that cannot be had (no gymnax, an unknown or unfit environment)."""


def _gymnax():
    """The gymnax module, or a one-line error naming the extra that installs it."""
    try:
        return importlib.import_module("gymnax")
    except ImportError:
        raise GymnaxError(f"gymnax tasks need the optional extra gymnax: {EXTRA_HINT}") from None


@functools.cache
def environment(name: str) -> tuple[Any, Any]:
    """(gymnax environment, its default ``EnvParams``) of ``name`` (after ``gymnax:``).

    Raises:
      GymnaxError: gymnax is missing, the name is unknown, the actions are not discrete or the
        observation is not a flat vector of at most ``MAX_STATE_DIM`` components.
    """
    gymnax = _gymnax()
    if name not in gymnax.registered_envs:
        close = difflib.get_close_matches(name, gymnax.registered_envs, n=3)
        hint = (f"did you mean {', '.join(PREFIX + n for n in close)}? " if close else "")
        raise GymnaxError(f"[env] task = '{PREFIX}{name}': unknown; {hint}allowed: a gymnax "
                          f"environment ({len(gymnax.registered_envs)}: gymnax.registered_envs)")
    env, params = gymnax.make(name)
    space = env.action_space(params)
    if not hasattr(space, "n"):
        raise GymnaxError(f"[env] task = '{PREFIX}{name}': its actions are continuous; the "
                          "learners need a discrete action set")
    shape = env.observation_space(params).shape
    if len(shape) != 1 or not 1 <= shape[0] <= MAX_STATE_DIM:
        raise GymnaxError(f"[env] task = '{PREFIX}{name}': its observation has shape {shape}; "
                          f"allowed: a flat vector of 1 to {MAX_STATE_DIM} components")
    return env, params


def spec(name: str) -> Spec:
    """The stated ``Spec`` of ``name``, or one with no stated bounds, the goal at termination
    and unknown reward levels."""
    environment(name)  # checks the name
    return SPECS.get(name, Spec("terminated", {}, (), UNKNOWN_LEVELS))


def scalar_fields(name: str) -> dict[str, Any]:
    """The environment's ``EnvParams`` fields of one number (bool, int or float), with their
    defaults; ``max_steps_in_episode`` is the section's ``t_max``."""
    params = environment(name)[1]
    out = {}
    for f in dataclasses.fields(params):
        value = getattr(params, f.name)
        if f.name != "max_steps_in_episode" and isinstance(value, bool | int | float):
            out[f.name] = value
    return out


@functools.cache
def _box(name: str, low: tuple[float, ...], high: tuple[float, ...]
         ) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """The learner's observation box: the config's bounds if given, else the space's with the
    stated ones where it is unbounded. Raises ValueError if some bound is still unbounded."""
    env, params = environment(name)
    space = env.observation_space(params)
    m = space.shape[0]
    if low or high:
        if len(low) != m or len(high) != m:
            raise ValueError(f"obs_low, obs_high = {list(low)}, {list(high)}: expected {m} "
                             f"values each ({PREFIX}{name}'s observation)")
        box = list(zip(low, high, strict=True))
    else:
        lo, hi = jnp.broadcast_to(space.low, (m,)), jnp.broadcast_to(space.high, (m,))
        box = [spec(name).bounds.get(i, (float(lo[i]), float(hi[i]))) for i in range(m)]
    for i, (a, b) in enumerate(box):
        if not (math.isfinite(a) and math.isfinite(b) and abs(a) < 1e30 and abs(b) < 1e30
                and a < b):
            raise ValueError(f"obs_low/obs_high: component {i} of {PREFIX}{name}'s observation "
                             f"has the box [{a:g}, {b:g}]; allowed: finite low < high (state "
                             "the bounds of an unbounded component with obs_low and obs_high)")
    return tuple(float(a) for a, _ in box), tuple(float(b) for _, b in box)


def _check(self: Any) -> None:
    """``__post_init__`` of a gymnax task's ``[env]`` section."""
    name = self.task[len(PREFIX):]
    if self.task != type(self).task_name:
        raise ValueError(f"task = {self.task!r}: this section is {type(self).task_name!r}'s")
    check_int("GymnaxParams", "t_max", self.t_max, 1)
    _box(name, self.obs_low, self.obs_high)


@functools.cache
def params_type(name: str) -> type:
    """The frozen ``[env]`` dataclass of gymnax environment ``name`` (module docstring).

    ``task``, ``t_max``, ``obs_low`` and ``obs_high`` are static (they set shapes and loop
    lengths); the environment's own numbers are data, so a sweep of them shares one program.
    """
    env, params = environment(name)
    own = scalar_fields(name)
    fields = [("task", str, dataclasses.field(default=PREFIX + name)),
              ("t_max", int, dataclasses.field(default=int(params.max_steps_in_episode))),
              ("obs_low", tuple[float, ...], dataclasses.field(default=())),
              ("obs_high", tuple[float, ...], dataclasses.field(default=()))]
    fields += [(k, type(v), dataclasses.field(default=v)) for k, v in own.items()]
    cls = dataclasses.make_dataclass(
        "GymnaxParams_" + "".join(c if c.isalnum() else "_" for c in name), fields, frozen=True,
        namespace={"__post_init__": _check, "task_name": PREFIX + name,
                   "__doc__": f"The [env] section of {PREFIX}{name} (gymnax_adapter)."})
    jax.tree_util.register_dataclass(cls, data_fields=list(own),
                                     meta_fields=["task", "t_max", "obs_low", "obs_high"])
    return cls


def _gymnax_params(name: str, p: Any) -> Any:
    """The environment's own ``EnvParams`` with the section's values in it."""
    base = environment(name)[1]
    return base.replace(max_steps_in_episode=p.t_max,
                        **{k: getattr(p, k) for k in scalar_fields(name)})


@functools.cache
def make_task(name: str) -> protocol.Task:
    """The ``Task`` of gymnax environment ``name`` (after ``gymnax:``); see the module docstring.

    Raises:
      GymnaxError: as ``environment``.
    """
    env, _ = environment(name)
    sp = spec(name)
    m = env.observation_space(environment(name)[1]).shape[0]
    fields = sp.fields or tuple(f"obs{i}" for i in range(m))

    def reset(key: jax.Array, p: Any) -> tuple[jax.Array, Any]:
        obs, state = env.reset_env(key, _gymnax_params(name, p))
        return jnp.asarray(obs, jnp.float32), state

    def step(key: jax.Array, state: Any, action: jax.Array, p: Any):
        gp = _gymnax_params(name, p)
        obs, state, reward, term, _ = env.step_env(key, state, action, gp)
        trunc = env.is_truncated(state, gp)
        term = jnp.asarray(term, bool)
        goal = term if sp.goal == "terminated" else trunc & ~term
        failure = term & ~goal
        info = {"goal": goal, "failure": failure, "failure_reason": failure.astype(jnp.int32)}
        return (jnp.asarray(obs, jnp.float32), state, jnp.asarray(reward, jnp.float32), term,
                jnp.asarray(trunc, bool), info)

    def learner_state(obs: jax.Array, p: Any, form: str) -> jax.Array:
        del form  # "observation", the only form (``states``)
        lo, hi = (jnp.asarray(b, obs.dtype) for b in _box(name, p.obs_low, p.obs_high))
        return jnp.clip((obs - lo) / (hi - lo), 0.0, 1.0)

    def health_obs(p: Any, form: str, n_grid: int) -> jax.Array:
        del form
        lo, hi = (jnp.asarray(b, jnp.float32) for b in _box(name, p.obs_low, p.obs_high))
        return lo + protocol.unit_lattice(m, n_grid) * (hi - lo)

    def check_actions(actions: tuple[float, ...], p: Any) -> None:
        del p
        n = int(env.action_space(environment(name)[1]).n)
        bad = [a for a in actions if a != int(a) or not 0 <= a < n]
        if bad:
            raise ValueError(f"[qlearning] actions = {list(actions)}: {PREFIX}{name}'s actions "
                             f"are the indices 0 to {n - 1}; allowed: distinct integers in "
                             f"[0, {n - 1}]")

    return protocol.Task(
        name=PREFIX + name, reset=reset, step=step, learner_state=learner_state,
        action=lambda actions, index: jnp.asarray(actions, jnp.int32)[index],
        nearest=protocol.nearest_index, priors=(), prior=_no_prior, demonstration=_no_prior,
        reward_levels=lambda p: (*sp.levels, p.t_max),
        trajectory_fields=(*fields, "action"),
        trajectory_row=lambda info, obs, action: jnp.concatenate(
            [obs, jnp.asarray(action, obs.dtype)[None]]),
        params_type=params_type(name), resolve_env=protocol.plain_env, states=("observation",),
        defaults=(("qlearning.prior", "none"), ("qlearning.state", "observation"),
                  ("qlearning.actions", tuple(float(a) for a in range(
                      int(env.action_space(environment(name)[1]).n)))),
                  ("experiment.controllers", ("qran",))),
        check_actions=check_actions, health_obs=health_obs,
    )


def _no_prior(*_: Any) -> jax.Array:
    """A gymnax task has no prior controller (config validation never lets one be asked)."""
    raise ValueError("gymnax tasks have no prior controller; allowed: qlearning.prior = 'none'")
