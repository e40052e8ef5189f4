"""The learnability ladder (issue 30): what a learner needs to recover the behaviour policy.

Q-RAN's behaviour (eq. 3 over the linear prior) does not depend on what it learns, so every
learner can be given the *same* transitions: per seed, E episodes of eq. (3)'s behaviour are
collected once (``collect``), and each cell of the ladder fits them with one estimator on one
feature set (``learn/batch.py``, ``learn/features.py``) at one decision period H: the
behaviour holds each of its choices H steps, and the learner sees option transitions (the
discounted reward sum and gamma^k). The online learners (``online_q``, ``rls_q``) take the
transitions in the order the robot saw them: the online run of the engine, on this data.

Each cell's greedy policy (holding its choice H steps) is evaluated from the engine's shared
evaluation poses of the root key (``agent.POSES``) beside the behaviour policy (the prior
discretized, each step) and the linear controller of eq. (15), with the same noise keys per seed
and pose (paired). Per cell: success and steps with intervals over seeds and poses, the paired
differences against the behaviour policy, the share of seeds that reach it, the learned gap's
sign against the prior's choice at states of the behaviour's own episodes, and for poly-1 the
angle between the learned switching line and the prior's.

``configs/studies/ladder.toml`` lists the cells; ``qran reproduce --only ladder`` runs them into
``DIR/runs/ladder-<cell>/ladder.json``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from qran_jax.base.stats import rate_diff, rate_stats, steps_diff, steps_stats
from qran_jax.learn import batch
from qran_jax.learn import features as feat
from qran_jax.learn.qlearning import behaviour_action
from qran_jax.run import cpu_tuning, sharding
from qran_jax.run.agent import POSES
from qran_jax.run.atomic import write_json
from qran_jax.study.value_probe import prior_action
from qran_jax.tasks import docking
from qran_jax.tasks.docking import EnvParams, controllers
from qran_jax.tasks.docking.controllers import ControllerParams

ESTIMATORS = ("online", "rls", "lstdq", "lspi", "mc", "bc")
CELL_KEYS = ("name", "features", "degree", "estimator", "episodes", "hold", "epsilon")
SPEC_KEYS = ("about", "config", "ridge", "lr", "lspi_iterations", "eval_poses", "in_claims",
             "probe_trajectories", "cells")
# fold_in tags of the ladder's streams
COLLECT, EVAL_NOISE, EXPLORE = 11, 12, 13
REACH = 0.95  # a seed "reaches the behaviour policy" at this share of its poses' successes
NO_FEATURES = feat.FeatureConfig()  # the reference controllers' (unused) feature map
CONTROLLERS = ("learned", "behaviour", "linear")  # what ``evaluate`` can run

LADDER_ID = "ladder"  # the name `qran reproduce --only` takes
SEEDS = 16  # seeds when `qran reproduce` is given none
BAR = 0.95  # "What it takes": the lower bound of the greedy success must reach this
FEATURE_COST = {"poly": 0, "dueling": 1, "grid": 2, "tiles": 3}  # simplest first
ESTIMATOR_COST = {"online": 0, "rls": 1, "bc": 2, "mc": 3, "lstdq": 4, "lspi": 5}


class LadderError(ValueError):
    """A malformed ladder file: one line, exit status 2."""


@dataclasses.dataclass(frozen=True)
class Cell:
    """One rung: features, estimator, data (episodes, epsilon) and the decision period."""

    name: str
    features: str = "poly"
    degree: int = 1
    estimator: str = "lstdq"
    episodes: int = 23
    hold: int = 1
    epsilon: float = 0.2

    def __post_init__(self) -> None:
        own = f"ladder cell {self.name!r}"
        if self.features not in feat.KINDS:
            raise LadderError(f"{own}: features {self.features!r}; allowed: "
                              f"{', '.join(feat.KINDS)}")
        if self.estimator not in ESTIMATORS:
            raise LadderError(f"{own}: estimator {self.estimator!r}; allowed: "
                              f"{', '.join(ESTIMATORS)}")
        for key, lo, hi in (("degree", 1, 3), ("episodes", 1, 10000), ("hold", 1, 100)):
            v = getattr(self, key)
            if not isinstance(v, int) or isinstance(v, bool) or not lo <= v <= hi:
                raise LadderError(f"{own}: {key} = {v!r}; allowed: an integer {lo} to {hi}")
        if not (isinstance(self.epsilon, (int, float)) and 0.0 <= self.epsilon <= 1.0):
            raise LadderError(f"{own}: epsilon = {self.epsilon!r}; allowed: 0 to 1")

    def feature_config(self) -> feat.FeatureConfig:
        return feat.FeatureConfig(kind=self.features, degree=self.degree)


@dataclasses.dataclass(frozen=True)
class LadderSpec:
    """A ladder file: the claim config the task comes from, the estimators' knobs, the cells."""

    config: str
    cells: tuple[Cell, ...]
    about: str = ""
    ridge: float = 1e-3
    lr: float = 0.1
    lspi_iterations: int = 10
    eval_poses: int = 16
    in_claims: tuple[str, ...] = ()
    probe_trajectories: int = 32  # episodes of the sign-agreement probe (9 states each)


def load_spec(path: str | Path) -> LadderSpec:
    """Reads and checks a ladder TOML (``configs/studies/ladder.toml``).

    Raises:
      LadderError: a missing file, bad TOML, an unknown key, a bad value.
    """
    path = Path(path)
    if not path.is_file():
        raise LadderError(f"ladder file {path} not found")
    try:
        table = tomllib.loads(path.read_text()).get("ladder")
    except tomllib.TOMLDecodeError as err:
        raise LadderError(f"{path}: not valid TOML ({err})") from None
    if not isinstance(table, dict):
        raise LadderError(f"{path}: no [ladder] table")
    unknown = sorted(set(table) - set(SPEC_KEYS))
    if unknown:
        raise LadderError(f"{path}: unknown key [ladder] {unknown[0]}; allowed: "
                          f"{', '.join(SPEC_KEYS)}")
    cells = []
    for raw in table.get("cells", []):
        bad = sorted(set(raw) - set(CELL_KEYS))
        if bad or "name" not in raw:
            raise LadderError(f"{path}: cell {raw.get('name', '?')!r}: "
                              + (f"unknown key {bad[0]}" if bad else "needs a name")
                              + f"; allowed: {', '.join(CELL_KEYS)}")
        cells.append(Cell(**raw))
    names = [c.name for c in cells]
    if not cells or len(set(names)) != len(names):
        raise LadderError(f"{path}: [ladder] cells must be a non-empty list of distinct names")
    rest = {k: v for k, v in table.items() if k not in ("cells",)}
    if "config" not in rest:
        raise LadderError(f"{path}: [ladder] needs config (the claim config of the task)")
    rest["in_claims"] = tuple(rest.get("in_claims", ()))
    bad = [n for n in rest["in_claims"] if n not in names]
    if bad:
        raise LadderError(f"{path}: [ladder] in_claims names no cell {bad[0]!r}; allowed: "
                          f"{', '.join(names)}")
    return LadderSpec(cells=tuple(cells), **rest)


def claim_spec(spec: LadderSpec, eval_poses: int) -> LadderSpec:
    """The cells ``in_claims`` names, evaluated from a claim's ``eval_poses`` shared poses."""
    return dataclasses.replace(spec, cells=tuple(c for c in spec.cells
                                                 if c.name in spec.in_claims),
                               eval_poses=eval_poses)


# ---------------------------------------------------------------------------------------------
# Data: eq. (3)'s behaviour, holding each choice H steps, as option transitions.


class _Step(NamedTuple):
    s: jax.Array  # learner state before the step
    a: jax.Array
    r: jax.Array
    s_next: jax.Array
    prior_next: jax.Array
    terminated: jax.Array
    live: jax.Array  # the step was taken (before the episode's end)
    decision: jax.Array  # a decision was taken at this step


def behaviour_episode(key: jax.Array, env: EnvParams, cp: ControllerParams,
                      actions: tuple[float, ...], epsilon: jax.Array, hold: int) -> _Step:
    """One episode of eq. (3)'s behaviour from ``docking.reset(key)``, a choice every ``hold``
    steps, held in between; [t_max] steps (``live`` marks those taken)."""
    k_reset, k_noise = jax.random.split(key)
    obs, state = docking.reset(k_reset, env)
    acts = jnp.asarray(actions, jnp.float32)

    def body(c, t):
        obs, state, done, held = c
        k = jax.random.fold_in(k_noise, t)
        decide = (t % hold) == 0
        pick = behaviour_action(jax.random.fold_in(k, EXPLORE), prior_action(obs, cp, actions),
                                epsilon, len(actions))
        a = jnp.where(decide, pick, held)
        obs2, state2, r, term, trunc, _ = docking.step(k, state, acts[a], env)
        row = _Step(docking.learner_state(obs, env), a, r, docking.learner_state(obs2, env),
                    prior_action(obs2, cp, actions), term, ~done, decide & ~done)
        keep = lambda new, old: jnp.where(done, old, new)  # noqa: E731
        return (keep(obs2, obs), jax.tree.map(keep, state2, state), done | term | trunc, a), row

    init = (obs, state, jnp.bool_(False), jnp.int32(0))
    return jax.lax.scan(body, init, jnp.arange(env.t_max))[1]


def options(steps: _Step, gamma: float, hold: int) -> batch.Transitions:
    """The option transitions of one episode's steps: one per decision (held ``hold`` steps or
    until the episode ends), with the discounted reward sum, gamma^k (0 if it ended in a
    terminal state) and the Monte Carlo return from the decision to the episode's end."""
    t_max = steps.r.shape[0]
    live_r = jnp.where(steps.live, steps.r, 0.0)

    def back(g, x):  # G_t = r_t + gamma G_{t+1}
        g = x + gamma * g
        return g, g

    ret = jax.lax.scan(back, jnp.float32(0.0), live_r, reverse=True)[1]
    starts = jnp.arange(0, t_max, hold)
    offs = jnp.arange(hold)
    idx = jnp.clip(starts[:, None] + offs[None, :], 0, t_max - 1)  # [D, H]
    inside = (starts[:, None] + offs[None, :] < t_max) & steps.live[idx]
    reward = jnp.sum(jnp.where(inside, gamma ** offs[None, :] * steps.r[idx], 0.0), -1)
    n = jnp.sum(inside, -1)
    last = idx[jnp.arange(len(starts)), jnp.maximum(n - 1, 0)]
    disc = jnp.where(steps.terminated[last], 0.0, gamma ** n.astype(jnp.float32))
    first = starts
    return batch.Transitions(steps.s[first], steps.a[first], reward, disc, steps.s_next[last],
                             steps.prior_next[last], ret[first],
                             steps.live[first] & steps.decision[first])


def collect(key: jax.Array, env: EnvParams, cp: ControllerParams, actions: tuple[float, ...],
            gamma: jax.Array, epsilon: jax.Array, hold: int, episodes: int
            ) -> batch.Transitions:
    """One seed's data: ``episodes`` behaviour episodes as option transitions, in the order
    they were seen, flattened to [episodes * ceil(t_max / hold)]."""
    keys = jax.vmap(lambda e: jax.random.fold_in(jax.random.fold_in(key, COLLECT), e))(
        jnp.arange(episodes))
    per = jax.vmap(lambda k: options(behaviour_episode(k, env, cp, actions, epsilon, hold),
                                     gamma, hold))(keys)
    return jax.tree.map(lambda x: x.reshape(-1, *x.shape[2:]), per)


def collect_seeds(seed_keys: jax.Array, env: EnvParams, cp: ControllerParams,
                  actions: tuple[float, ...], gamma: jax.Array, epsilon: jax.Array, hold: int,
                  episodes: int) -> list[batch.Transitions]:
    """``collect`` of every seed key [S] in one program, each device its share of the seeds:
    the S seeds' data as host arrays."""
    n = seed_keys.shape[0]
    rows = sharding.spread(np.asarray(jax.random.key_data(seed_keys)))
    data = sharding.gather(_collect_seeds(rows, env, cp, actions, gamma, epsilon, hold,
                                          episodes))
    return [jax.tree.map(lambda x, i=i: x[i], data) for i in range(n)]


@cpu_tuning.jit(static_argnames=("actions", "hold", "episodes"))
def _collect_seeds(seed_data: jax.Array, env: EnvParams, cp: ControllerParams,
                   actions: tuple[float, ...], gamma: jax.Array, epsilon: jax.Array, hold: int,
                   episodes: int) -> batch.Transitions:
    """``collect_seeds`` of the seeds' raw key data [S, 2]."""
    return sharding.per_device(jax.vmap(lambda k: collect(
        jax.random.wrap_key_data(k), env, cp, actions, gamma, epsilon, hold, episodes)))(
            seed_data)


def compact(data: Sequence[batch.Transitions], rows: int) -> batch.Transitions:
    """[S, T] the real transitions among each seed's first ``rows`` rows, in order, padded
    (mask False) to one length T, the next power of two of the longest (few distinct shapes,
    so few compiles)."""
    kept = []
    for d in data:
        head = jax.tree.map(lambda x: np.asarray(x[:rows]), d)
        kept.append(jax.tree.map(lambda x, m=head.mask: x[m], head))
    t = 1 << max(max(len(k.mask) for k in kept) - 1, 1).bit_length()

    def pad(x: np.ndarray) -> np.ndarray:
        return np.concatenate([x, np.zeros((t - len(x), *x.shape[1:]), x.dtype)])

    return jax.tree.map(lambda *xs: jnp.asarray(np.stack([pad(x) for x in xs])), *kept)


class Knobs(NamedTuple):
    """What an estimator reads besides the data (static: hashable)."""

    features: feat.FeatureConfig
    estimator: str
    ridge: float
    lr: float
    lspi_iterations: int


def fit(knobs: Knobs, epsilon: jax.Array, data: batch.Transitions) -> jax.Array:
    """theta of the estimator on one seed's transitions (``epsilon``: the behaviour's, for the
    expectation of LSTDQ and LSPI's first solve)."""
    cfg, est = knobs.features, knobs.estimator
    if est == "online":
        return batch.online_q(cfg, data, knobs.lr)
    if est == "rls":
        return batch.rls_q(cfg, data, knobs.ridge)
    if est == "lstdq":
        return batch.behaviour_lstdq(cfg, data, knobs.ridge, epsilon)
    if est == "lspi":
        return batch.lspi(cfg, data, knobs.ridge, knobs.lspi_iterations, epsilon)
    if est == "mc":
        return batch.mc_regression(cfg, data, knobs.ridge)
    return batch.behaviour_cloning(cfg, data, knobs.ridge)


@cpu_tuning.jit(static_argnums=(0,))
def fit_seeds(knobs: Knobs, epsilon: jax.Array, data: batch.Transitions) -> jax.Array:
    """[S, D] ``fit`` of every seed's transitions [S, T] (one compile per knobs and T)."""
    return jax.vmap(lambda d: fit(knobs, epsilon, d))(data)


def knobs_of(cell: Cell, spec: LadderSpec) -> Knobs:
    return Knobs(cell.feature_config(), cell.estimator, spec.ridge, spec.lr,
                 spec.lspi_iterations)


# ---------------------------------------------------------------------------------------------
# Evaluation from the engine's shared poses, paired.


class Outcome(NamedTuple):
    goal: jax.Array  # [S, P] bool
    steps: jax.Array  # [S, P] int32


def _episode(pose_key, noise_key, env, act, hold):
    """Steps to the episode's end under ``act(obs) -> v_rot`` re-decided every ``hold`` steps:
    (goal, steps)."""
    obs, state = docking.reset(pose_key, env)

    def body(c):
        t, obs, state, done, goal, v = c
        v = jnp.where(t % hold == 0, act(obs), v)
        obs, state, _, term, trunc, info = docking.step(jax.random.fold_in(noise_key, t),
                                                        state, v, env)
        return t + 1, obs, state, term | trunc, info["goal"], v

    init = (jnp.int32(0), obs, state, jnp.bool_(False), jnp.bool_(False), jnp.float32(0.0))
    t, _, _, _, goal, _ = jax.lax.while_loop(lambda c: ~c[3], body, init)
    return goal, t


def evaluate(root: jax.Array, seed_keys: jax.Array, env: EnvParams, cp: ControllerParams,
             actions: tuple[float, ...], cfg: feat.FeatureConfig, thetas: jax.Array, hold: int,
             n_poses: int, which: str) -> Outcome:
    """[S, P] outcomes of ``which`` ("learned": greedy on thetas [S, D], holding H steps;
    "behaviour": the prior discretized; "linear": eq. (15)) from the shared poses of ``root``,
    with seed s's noise keys (the same for every controller: paired). Each device runs its
    share of the seeds (``sharding.per_device``). The controller and H are data: the three
    controllers of one feature map share one compiled program."""
    n = seed_keys.shape[0]
    if np.shape(thetas) != (n, feat.n_features(cfg)):
        raise ValueError(f"ladder.evaluate: thetas of shape {np.shape(thetas)}; the feature map "
                         f"needs ({n}, {feat.n_features(cfg)})")
    rows = sharding.spread((np.asarray(jax.random.key_data(seed_keys)), np.asarray(thetas)))
    hold = hold if which == "learned" else 1
    out = _evaluate(root, *rows, env, cp, actions, cfg, jnp.int32(hold), n_poses,
                    jnp.int32(CONTROLLERS.index(which)))
    return sharding.first_rows(out, n)


@cpu_tuning.jit(static_argnames=("actions", "n_poses"))
def _evaluate(root: jax.Array, seed_data: jax.Array, thetas: jax.Array, env: EnvParams,
              cp: ControllerParams, actions: tuple[float, ...], cfg: feat.FeatureConfig,
              hold: jax.Array, n_poses: int, which: jax.Array) -> Outcome:
    """``evaluate`` of the seeds' raw key data ``seed_data`` [S, 2] and ``thetas``; ``which``
    indexes ``CONTROLLERS``."""
    acts = jnp.asarray(actions, jnp.float32)

    def one(seed_key, theta, i):
        pose_key = jax.random.fold_in(jax.random.fold_in(root, POSES), i)
        noise = jax.random.fold_in(jax.random.fold_in(seed_key, EVAL_NOISE), i)
        act = lambda o: jax.lax.switch(which, (  # noqa: E731
            lambda: acts[batch.greedy(cfg, theta, docking.learner_state(o, env))],
            lambda: acts[prior_action(o, cp, actions)],
            lambda: controllers.linear(o, cp)))
        return _episode(pose_key, noise, env, act, hold)

    def local(seed_data, thetas):
        keys = jax.random.wrap_key_data(seed_data)
        return Outcome(*jax.vmap(lambda k, th: jax.vmap(lambda i: one(k, th, i))(
            jnp.arange(n_poses)))(keys, thetas))

    return sharding.per_device(local)(seed_data, thetas)


def sign_agreement(cfg: feat.FeatureConfig, thetas: jax.Array, probe_s: np.ndarray,
                   probe_sign: np.ndarray, probe_pi: np.ndarray) -> float | None:
    """Share of (seed, state) where the learned gap's sign against the prior's action equals
    the true one (``value_probe.resolved_sign``'s, ties and unresolved states left out)."""
    keep = np.isfinite(probe_sign) & (probe_sign != 0)
    if not keep.any():
        return None
    s = jnp.asarray(probe_s[keep], jnp.float32)
    pi = probe_pi[keep]
    q = np.asarray(jax.vmap(lambda th: jax.vmap(lambda x: feat.all_q_features(cfg, x) @ th)(s))(
        thetas))  # [S, n, A]
    own = np.take_along_axis(q, pi[None, :, None], -1)[..., 0]
    others = np.where(np.arange(q.shape[-1])[None, None] == pi[None, :, None], -np.inf, q)
    learned = np.sign(own - others.max(-1))
    return float(np.mean(learned == probe_sign[keep][None, :]))


def line_angle_deg(thetas: np.ndarray, cp: ControllerParams, env: EnvParams) -> list[float]:
    """Per seed, the angle (deg, 0 to 180) between the normal of poly-1's learned switching line
    (Q(s, +8) - Q(s, -8) = 0 in x = 2 s - 1) and the prior's (K_alpha alpha + K_beta beta = 0,
    alpha = limit_alpha x_alpha, beta = limit_beta x_beta): 0 the same line and side, 180 the
    same line with the actions swapped."""
    prior = np.array([cp.k_alpha * float(env.alpha_limit_deg),
                      cp.k_beta * float(env.beta_limit_deg)])
    out = []
    for th in np.asarray(thetas, np.float64):
        diff = th[3:6] - th[0:3]  # [bias, x_alpha, x_beta] of Q(+8) - Q(-8)
        n = diff[1:]
        cos = n @ prior / max(np.linalg.norm(n) * np.linalg.norm(prior), 1e-300)
        out.append(math.degrees(math.acos(float(np.clip(cos, -1.0, 1.0)))))
    return out


def _stats(goal: np.ndarray, steps: np.ndarray) -> dict[str, Any]:
    return {"rate": rate_stats(goal), "steps": steps_stats(goal, steps.astype(float))}


def cell_result(cell: Cell, learned: Outcome, base: Outcome, linear: Outcome,
                agreement: float | None, angles: list[float] | None) -> dict[str, Any]:
    """The JSON of one cell: its outcomes against the behaviour policy and the linear
    controller, paired, and the share of seeds at the behaviour policy's rate."""
    g, st = np.asarray(learned.goal), np.asarray(learned.steps)
    gb, sb = np.asarray(base.goal), np.asarray(base.steps)
    gl, sl = np.asarray(linear.goal), np.asarray(linear.steps)
    return {
        "cell": dataclasses.asdict(cell), "learned": _stats(g, st),
        "behaviour": _stats(gb, sb), "linear": _stats(gl, sl),
        "vs_behaviour": {"rate": rate_diff(g, gb), "steps": steps_diff(g, st, gb, sb)},
        "vs_linear": {"rate": rate_diff(g, gl), "steps": steps_diff(g, st, gl, sl)},
        "share_seeds_reaching_behaviour": float(np.mean(
            g.mean(1) >= np.minimum(REACH, gb.mean(1)))),
        "sign_agreement": agreement, "line_angle_deg": angles,
    }


def _probe_states(cfg: Any, trajectories: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """States of the behaviour's own episodes with the true gap's resolved sign (issue 29's
    probe: H = 1, epsilon 0, 4 rollouts, 9 states per episode), for the sign agreement."""
    from qran_jax.study import value_probe as vp  # its probe: the sign agreement's reference

    probe = vp.action_gaps(cfg.env, cfg.controller, cfg.qlearning.actions, cfg.qlearning.gamma,
                           jax.random.key(cfg.experiment.root_seed), trajectories, 9, 1, 0.0, 4)
    valid = np.asarray(probe.valid)
    s = np.asarray(docking.learner_state(jnp.asarray(np.nan_to_num(probe.obs)), cfg.env))
    return s[valid], vp.resolved_sign(probe)[valid], np.asarray(probe.prior_action)[valid]


def run(spec: LadderSpec, cfg: Any, runs_dir: Path, seeds: int, stream=None,
        prefix: str = "ladder-") -> None:
    """Every cell of ``spec`` on ``seeds`` seeds of ``cfg`` (the claim config, resolved):
    ``runs_dir/<prefix><cell>/ladder.json``. The data are collected once per (epsilon, H) at
    the largest episode count asked for and shared by the cells (their first E episodes)."""
    stream = stream or sys.stderr
    root = jax.random.key(cfg.experiment.root_seed)
    seed_keys = jax.vmap(lambda i: jax.random.fold_in(root, i))(jnp.arange(seeds))
    acts = tuple(float(a) for a in cfg.qlearning.actions)

    # The references take the first cell's feature map (unused by them): one program for all
    # three controllers of that map.
    first = spec.cells[0].feature_config() if spec.cells else NO_FEATURES

    def outcome(which, fcfg=first, thetas=None, hold=1):
        thetas = jnp.zeros((seeds, feat.n_features(fcfg))) if thetas is None else thetas
        return evaluate(root, seed_keys, cfg.env, cfg.controller, acts, fcfg, thetas, hold,
                        spec.eval_poses, which)

    probe = _probe_states(cfg, spec.probe_trajectories)
    linear, base = outcome("linear"), outcome("behaviour")
    for (eps, hold), cells in _by_data(spec.cells).items():
        t0 = time.perf_counter()
        most = max(c.episodes for c in cells)
        data = collect_seeds(seed_keys, cfg.env, cfg.controller, acts,
                             jnp.float32(cfg.qlearning.gamma), jnp.float32(eps), hold, most)
        per_episode = data[0].mask.shape[0] // most
        print(f"[ladder] data: epsilon {eps:g}, H = {hold}, {seeds} seeds x {most} episodes "
              f"({time.perf_counter() - t0:.0f} s)", file=stream, flush=True)
        for cell in cells:
            t1 = time.perf_counter()
            fcfg = cell.feature_config()
            thetas = fit_seeds(knobs_of(cell, spec), jnp.float32(cell.epsilon),
                               compact(data, cell.episodes * per_episode))
            angles = (line_angle_deg(np.asarray(thetas), cfg.controller, cfg.env)
                      if cell.features == "poly" and cell.degree == 1 else None)
            doc = {**cell_result(cell, outcome("learned", fcfg, thetas, cell.hold), base,
                                 linear, sign_agreement(fcfg, thetas, *probe), angles),
                   "description": describe(dataclasses.asdict(cell)),
                   "departures": departures(dataclasses.asdict(cell)),
                   "seeds": seeds, "eval_poses": spec.eval_poses, "profile": cfg.env_profile,
                   "sensing": cfg.env.sensing, "start_distance_m": cfg.env.start_distance_m,
                   "wall_s": round(time.perf_counter() - t1, 2)}
            write_json(runs_dir / f"{prefix}{cell.name}" / "ladder.json", doc, default=float)
            r = doc["learned"]["rate"]
            print(f"[ladder {cell.name}] greedy {r['rate']:.3f} [{r['ci'][0]:.3f}, "
                  f"{r['ci'][1]:.3f}] (behaviour {doc['behaviour']['rate']['rate']:.3f}, "
                  f"linear {doc['linear']['rate']['rate']:.3f}; {doc['wall_s']:.0f} s)",
                  file=stream, flush=True)


def _by_data(cells: Sequence[Cell]) -> dict[tuple[float, int], list[Cell]]:
    """The cells grouped by the data they share: (epsilon, H)."""
    groups: dict[tuple[float, int], list[Cell]] = {}
    for c in cells:
        groups.setdefault((float(c.epsilon), c.hold), []).append(c)
    return groups


def load(runs_dir: Path, order: Sequence[str] = (), prefix: str = "ladder-"
         ) -> list[dict[str, Any]]:
    """The ``ladder.json`` documents of ``runs_dir/<prefix>*`` (in ``order`` of cell names
    first)."""
    docs = [json.loads(p.read_text())
            for p in sorted(runs_dir.glob(f"{prefix}*/ladder.json"))]
    rank = {n: i for i, n in enumerate(order)}
    return sorted(docs, key=lambda d: (rank.get(d["cell"]["name"], len(rank)),
                                       d["cell"]["name"]))


def beats_linear(doc: Mapping[str, Any]) -> bool:
    """The paper's claim in shape: more successes than the linear controller and fewer steps
    (both paired intervals on the right side of 0)."""
    vs = doc["vs_linear"]
    return vs["rate"]["ci"][0] > 0 and vs["steps"]["ci"][1] < 0



class LadderResult(NamedTuple):
    """The ladder for REPORT.md: its cells' documents, the cheapest cell that reaches the bar
    (or None) and the cells that beat the linear controller after the paper's 23 episodes."""

    docs: list[dict[str, Any]]
    cheapest: dict[str, Any] | None
    beats_linear_23: list[dict[str, Any]]


def _cost(doc: Mapping[str, Any]) -> tuple:
    c = doc["cell"]
    return (c["episodes"], FEATURE_COST[c["features"]], c["degree"],
            ESTIMATOR_COST[c["estimator"]], c["hold"], c["epsilon"])


def analyze(docs: Sequence[Mapping[str, Any]]) -> LadderResult:
    """What it takes over the ladder: the cell of fewest episodes (then simplest features and
    estimator) whose greedy success has a lower 95 % bound of at least ``BAR``; and every cell
    of at most 23 episodes that beats the linear controller in success and steps (paired)."""
    docs = [dict(d) for d in docs]
    reach = [d for d in docs if d["learned"]["rate"]["ci"][0] >= BAR]
    beat = [d for d in docs if d["cell"]["episodes"] <= 23 and beats_linear(d)]
    return LadderResult(docs, min(reach, key=_cost) if reach else None,
                        sorted(beat, key=_cost))


def summary(res: LadderResult) -> str:
    """One or two sentences: what a learner needs, with the numbers."""
    if not res.docs:
        return ""
    d0 = res.docs[0]
    best = max(res.docs, key=lambda d: (d["learned"]["rate"]["ci"][0], -_cost(d)[0]))
    text = (f"Over {len(res.docs)} cells ({d0['seeds']} seeds x {d0['eval_poses']} poses, "
            f"{d0['profile']} profile, {d0['sensing']} sensing, "
            f"{d0['start_distance_m']:g} m; the behaviour policy docks "
            f"{d0['behaviour']['rate']['rate']:.3f}, the linear controller "
            f"{d0['linear']['rate']['rate']:.3f}), ")
    if res.cheapest is not None:
        c = res.cheapest
        text += (f"the cheapest learner whose greedy success reaches {BAR:g} (lower bound) is "
                 f"**{c['cell']['name']}** ({describe(c['cell'])}): "
                 f"{c['learned']['rate']['rate']:.3f} {_ci(c['learned']['rate']['ci'])}.")
    else:
        text += (f"no learner's greedy success reaches {BAR:g} (lower bound); the best is "
                 f"{best['cell']['name']} at {best['learned']['rate']['rate']:.3f} "
                 f"{_ci(best['learned']['rate']['ci'])}.")
    if res.beats_linear_23:
        names = ", ".join(d["cell"]["name"] for d in res.beats_linear_23[:6])
        more = len(res.beats_linear_23) - 6
        text += (f" After the paper's 23 episodes {len(res.beats_linear_23)} cells beat the "
                 f"linear controller in both success and steps (the paper's claim in shape): "
                 f"{names}{f' and {more} more' if more > 0 else ''}.")
    else:
        text += (" No cell of at most 23 episodes beats the linear controller in both success "
                 "and steps.")
    return text


def _ci(ci: Sequence[float]) -> str:
    return f"[{ci[0]:.3f}, {ci[1]:.3f}]"


def describe(cell: Mapping[str, Any]) -> str:
    feats = (f"poly degree {cell['degree']}" if cell["features"] == "poly" else
             "grid V + poly-1 A" if cell["features"] == "dueling" else cell["features"])
    return (f"{feats} features, {cell['estimator']}, {cell['episodes']} episodes, "
            f"H = {cell['hold']}, epsilon {cell['epsilon']:g}")


def departures(cell: Mapping[str, Any]) -> str:
    """What a ladder cell departs from the paper's Q-RAN in, as text."""
    feats = {"poly": f"a linear Q on polynomial features of degree {cell['degree']} (global) "
             "instead of the RAN", "grid": "a fixed RBF grid instead of the growing RAN",
             "tiles": "tile coding instead of the RAN",
             "dueling": "a dueling grid-plus-poly Q instead of the RAN"}[cell["features"]]
    est = {"online": "online Q-learning by normalized LMS instead of the RAN's update",
           "rls": "recursive least-squares TD instead of the RAN's update",
           "lstdq": "a closed-form LSTDQ fit of the behaviour's Q instead of online TD steps",
           "lspi": "LSPI (least-squares policy iteration) instead of online TD steps",
           "mc": "a least-squares fit of Monte Carlo returns instead of TD targets",
           "bc": "imitation of the behaviour's actions instead of Q-learning"}[cell["estimator"]]
    out = [feats, est]
    if cell["hold"] != 1:
        out.append(f"decisions held {cell['hold']} steps")
    return "; ".join(out)
