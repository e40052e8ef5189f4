"""The learnability ladder (issue 30): what a learner needs to recover the behaviour policy.

Each cell of the ladder is one learner of the engine (``qlearning.LEARNERS``: an estimator of
``learn/batch.py`` or an online one, on one feature set of ``learn/features.py``) trained by
the engine on the claim's task for E episodes of eq. (3)'s behaviour at one decision period H
(the behaviour holds each choice H steps; the learner sees option transitions: the discounted
reward sum and gamma^k). Eq. (3)'s behaviour does not depend on Q, so every cell of one
(epsilon, H) sees the same transitions, by the seeds' own training streams (common random
numbers), and a cell of E episodes the first E of a longer one's.

Each cell's greedy policy (holding its choice H steps) is evaluated by the engine from the
shared evaluation poses beside the behaviour policy (the prior discretized, each step) and the
linear controller of eq. (15), with the same noise keys per seed and pose (paired). Per cell:
success and steps with intervals over seeds and poses, the paired differences against the
behaviour policy, the share of seeds that reach it, the learned gap's sign against the prior's
choice at states of the behaviour's own episodes, and for poly-1 the angle between the learned
switching line and the prior's.

``configs/studies/ladder.toml`` lists the cells; ``qran reproduce --only ladder`` runs them into
``DIR/runs/ladder-<cell>/ladder.json``, each with the ``qran run`` settings that make it
(``engine_sets``).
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
from qran_jax.learn import features as feat
from qran_jax.run import engine
from qran_jax.run.atomic import write_json
from qran_jax.run.config import DISCRETE
from qran_jax.tasks import docking
from qran_jax.tasks.docking import EnvParams
from qran_jax.tasks.docking.controllers import ControllerParams

ESTIMATORS = ("online", "rls", "lstdq", "lspi", "mc", "bc")
CELL_KEYS = ("name", "features", "degree", "estimator", "episodes", "hold", "epsilon")
SPEC_KEYS = ("about", "config", "ridge", "lr", "lspi_iterations", "eval_poses", "in_claims",
             "probe_trajectories", "cells")
REACH = 0.95  # a seed "reaches the behaviour policy" at this share of its poses' successes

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
# A cell as an engine run: the claim's config with the cell's learner, data and time scale.

# The engine's learner of each ladder estimator (``qlearning.LEARNERS``).
LEARNER_OF = {"online": "lms", "rls": "rls", "lstdq": "lstdq", "lspi": "lspi", "mc": "mc",
              "bc": "bc"}


# Seeds whose learned weights the sign agreement and the line's angle read: the engine keeps
# the nets of its trajectory seeds, and trajectories of 1024 seeds would not fit in memory.
NET_SEEDS = 16


class Outcome(NamedTuple):
    goal: np.ndarray  # [S, P] bool
    steps: np.ndarray  # [S, P] int32


def cell_sets(cell: Cell, spec: LadderSpec) -> dict[str, Any]:
    """The cell's ``[qlearning]`` and ``[experiment]`` values on the claim's config: the same
    run through ``qran run CLAIM.toml --set KEY=VALUE ...``."""
    return {"experiment.train_episodes": cell.episodes,
            "qlearning.approximator": LEARNER_OF[cell.estimator],
            "qlearning.q_form": "per_action", "qlearning.features": cell.features,
            "qlearning.poly_degree": cell.degree, "qlearning.decision_period": cell.hold,
            "qlearning.epsilon0": cell.epsilon, "qlearning.rls_ridge": spec.ridge,
            "qlearning.lms_lr": spec.lr, "qlearning.lspi_iterations": spec.lspi_iterations}


def cell_config(cfg: Any, cell: Cell, spec: LadderSpec, seeds: int) -> Any:
    """The engine config of one cell: ``cell_sets`` on the claim's ``cfg``, ``seeds`` seeds
    (the nets of the first ``NET_SEEDS`` kept, for the sign agreement and the line's angle),
    evaluated from ``spec.eval_poses`` shared poses beside the linear controller and the
    behaviour policy (the claim's prior discretized)."""
    sets = cell_sets(cell, spec)
    q = dataclasses.replace(cfg.qlearning, **{k.split(".", 1)[1]: v for k, v in sets.items()
                                              if k.startswith("qlearning.")})
    controllers = ("linear", behaviour_name(cfg), "qran")
    exp = dataclasses.replace(cfg.experiment, seeds=seeds, train_episodes=cell.episodes,
                              eval_poses=spec.eval_poses, controllers=controllers,
                              trajectory_seeds=min(seeds, NET_SEEDS), eval_at=(),
                              name=f"ladder {cell.name}")
    return dataclasses.replace(cfg, experiment=exp, qlearning=q, sweep=())


def behaviour_name(cfg: Any) -> str:
    """The evaluated controller that is the behaviour policy: eq. (3)'s prior discretized."""
    return f"{cfg.qlearning.prior}{DISCRETE}"


def run_cell(cfg: Any, cell: Cell, spec: LadderSpec, seeds: int
             ) -> tuple[Outcome, Outcome, Outcome, np.ndarray]:
    """One cell trained and evaluated by the engine: the (learned, behaviour, linear) outcomes
    [S, P] and the learned weights [min(S, NET_SEEDS), D]."""
    run_cfg = cell_config(cfg, cell, spec, seeds)
    res = engine.run(run_cfg, progress=False)

    def out(which: str) -> Outcome:
        o = res.eval[which]
        return Outcome(np.asarray(o.success)[0], np.asarray(o.steps)[0])

    return out("qran"), out(behaviour_name(cfg)), out("linear"), np.asarray(res.nets[0][0].theta)


def sign_agreement(cfg: feat.FeatureConfig, thetas: jax.Array, probe_s: np.ndarray,
                   probe_sign: np.ndarray, probe_pi: np.ndarray) -> float | None:
    """``gap_agreement`` of the linear Q's theta [S, D] on features ``cfg`` at the probe."""
    s = jnp.asarray(probe_s, jnp.float32)
    q = np.asarray(jax.vmap(lambda th: jax.vmap(lambda x: feat.all_q_features(cfg, x) @ th)(s))(
        thetas))  # [S, n, A]
    return gap_agreement(q, probe_sign, probe_pi)


def gap_agreement(q: np.ndarray, probe_sign: np.ndarray, probe_pi: np.ndarray) -> float | None:
    """Share of (seed, state) where the learned gap's sign against the prior's action (Q [S, n,
    A] at the probe's n states) equals the true one (``value_probe.resolved_sign``'s, ties and
    unresolved states left out)."""
    keep = np.isfinite(probe_sign) & (probe_sign != 0)
    if not keep.any():
        return None
    q, pi = np.asarray(q)[:, keep], probe_pi[keep]
    own = np.take_along_axis(q, pi[None, :, None], -1)[..., 0]
    others = np.where(np.arange(q.shape[-1])[None, None] == pi[None, :, None], -np.inf, q)
    learned = np.sign(own - others.max(-1))
    return float(np.mean(learned == probe_sign[keep][None, :]))


def line_angle_deg(thetas: np.ndarray, cp: ControllerParams, env: EnvParams) -> list[float]:
    """Per seed, ``normal_angle_deg`` of poly-1's learned switching line, Q(s, +8) - Q(s, -8)
    = 0 in x = 2 s - 1, from its weights theta [S, 6]."""
    return [normal_angle_deg(th[4:6] - th[1:3], cp, env) for th in np.asarray(thetas, np.float64)]


def normal_angle_deg(normal: np.ndarray, cp: ControllerParams, env: EnvParams) -> float:
    """The angle (deg, 0 to 180) between a learned switching line's normal [x_alpha, x_beta]
    (of the gap Q(s, +8) - Q(s, -8)) and the prior's (K_alpha alpha + K_beta beta = 0, alpha =
    limit_alpha x_alpha, beta = limit_beta x_beta): 0 the same line and side, 180 the same line
    with the actions swapped."""
    prior = np.array([cp.k_alpha * float(env.alpha_limit_deg),
                      cp.k_beta * float(env.beta_limit_deg)])
    n = np.asarray(normal, np.float64)
    cos = n @ prior / max(np.linalg.norm(n) * np.linalg.norm(prior), 1e-300)
    return math.degrees(math.acos(float(np.clip(cos, -1.0, 1.0))))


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


def probe_states(cfg: Any, trajectories: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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
    """Every cell of ``spec`` on ``seeds`` seeds of ``cfg`` (the claim config, resolved), each
    an engine run (``run_cell``): ``runs_dir/<prefix><cell>/ladder.json``. Eq. (3)'s behaviour
    does not read Q, so cells of one (epsilon, H) see the same transitions (the seeds' training
    streams), their first E episodes."""
    stream = stream or sys.stderr
    probe = probe_states(cfg, spec.probe_trajectories)
    for cell in spec.cells:
        t1 = time.perf_counter()
        learned, base, linear, thetas = run_cell(cfg, cell, spec, seeds)
        fcfg = cell.feature_config()
        angles = (line_angle_deg(thetas, cfg.controller, cfg.env)
                  if cell.features == "poly" and cell.degree == 1 else None)
        doc = {**cell_result(cell, learned, base, linear, sign_agreement(fcfg, thetas, *probe),
                             angles),
               "description": describe(dataclasses.asdict(cell)),
               "departures": departures(dataclasses.asdict(cell)),
               "engine_sets": cell_sets(cell, spec), "behaviour_controller": behaviour_name(cfg),
               "seeds": seeds, "eval_poses": spec.eval_poses, "profile": cfg.env_profile,
               "sensing": cfg.env.sensing, "dynamics": cfg.env.dynamics,
               "start_distance_m": cfg.env.start_distance_m,
               "wall_s": round(time.perf_counter() - t1, 2)}
        write_json(runs_dir / f"{prefix}{cell.name}" / "ladder.json", doc, default=float)
        r = doc["learned"]["rate"]
        print(f"[ladder {cell.name}] greedy {r['rate']:.3f} [{r['ci'][0]:.3f}, "
              f"{r['ci'][1]:.3f}] (behaviour {doc['behaviour']['rate']['rate']:.3f}, "
              f"linear {doc['linear']['rate']['rate']:.3f}; {doc['wall_s']:.0f} s)",
              file=stream, flush=True)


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
