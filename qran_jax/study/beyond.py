"""The study "beyond" analysed (issue 43, item 5): past the behaviour policy.

Each part of ``configs/studies/beyond.toml`` is one learner trained by the engine, on the
prior's behaviour or, after ``qlearning.behaviour_after`` episodes, on its own (eq. 3 with the
learner's greedy action in place of the prior's). Per part this module gives:

- greedy success [95 %] and the mean steps of the successful episodes at every learning-curve
  point (``experiment.eval_at``) and at the end of training;
- the basis size per training episode (``train_neurons``, mean over seeds: RAN units, kernel
  dictionary, Bellman-error units; 0 for fixed features);
- the measured reasons, from the nets the run saved (its trajectory seeds) at the end of
  training, read at the behaviour's own states with the true gap's sign (``ladder``'s probe):
  the sign agreement of the learned gap with the true one; the angle between the prior's
  switching line and the line fitted by least squares to the learned gap
  Q(s, last action) - Q(s, first action), the same number for every learner (exact for poly-1,
  whose gap is a line); and the share of that gap the line does not explain (1 - R^2), what a
  constructive learner's units add to the line.

And the issue's two questions: does a constructive learner match poly-1 RLS-TD at 23 episodes
(``MATCH``), and does a learner on its own episodes dock past the rollout step by 300
(``PAST``)? Those are the issue's bars from 2 m; from another start ``bars`` takes their steps
from the study's own references.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from qran_jax.base.stats import rate_stats, steps_stats
from qran_jax.learn import qlearning
from qran_jax.run import agent, results
from qran_jax.run import config as cfg_mod
from qran_jax.run.results import RunData
from qran_jax.study import ladder

STUDY = "beyond"
CONSTRUCTIVE = ("ran", "ran_rls", "klspi", "bebf")  # approximators that grow their basis
# Issue 43's bars, from 2 m: success lower bound and mean steps at 23 episodes (poly1-rls: 0.99
# in 332), and success and steps by 300 episodes on its own episodes (the rollout step H = 1:
# 329). From another start the steps are the study's own references (``bars``).
MATCH = {"episodes": 23, "lower": 0.98, "steps": 332.0}
PAST = {"episodes": 300, "rate": 0.99, "steps": 320.0}
ISSUE_START_M = 2.0
ROLLOUT_2M = 329.0  # the rollout step's steps at H = 1 from 2 m that PAST is 9 below
POLY1_RLS = "rls-prior"  # the part that is poly1-rls on the prior's data
REFERENCE_NAMES = {"linear": "linear controller", "linear_discrete": "behaviour policy"}
PROBE_TRAJECTORIES = 32  # episodes of the behaviour whose states the reasons are read at
Probe = tuple[np.ndarray, np.ndarray, np.ndarray]  # (states, true gap's sign, prior's action)


@dataclasses.dataclass
class Part:
    """One part: its learner, whether it learns from its own episodes, its outcome at each
    point ({"episodes", "rate", "steps", "basis"}), its basis size per episode and its
    measured reasons (None where the run saved no nets)."""

    name: str
    about: str
    learner: str
    own_after: int
    points: list[dict[str, Any]]
    basis: list[float]
    reasons: dict[str, Any] | None = None

    def at(self, episodes: int) -> dict[str, Any] | None:
        return next((p for p in self.points if p["episodes"] == episodes), None)


@dataclasses.dataclass
class Section:
    """The study's parts, its references (the behaviour policy and the linear controller on
    the same poses; the rollout step's ``improve.json`` documents) and the two answers."""

    parts: list[Part]
    references: dict[str, dict[str, Any]]
    rollout: list[dict[str, Any]]
    dynamics: str = ""
    figure: str | None = None
    start_m: float = ISSUE_START_M

    def to_dict(self) -> dict[str, Any]:
        return {"parts": [dataclasses.asdict(p) for p in self.parts], "start_m": self.start_m,
                "references": self.references, "match": matches(self), "past": past(self),
                "rollout": [{k: v for k, v in d.items() if k != "config"} for d in self.rollout],
                "dynamics": self.dynamics, "figure": self.figure}


def _outcome(goal: np.ndarray, steps: np.ndarray) -> dict[str, Any]:
    return {"rate": rate_stats(goal), "steps": steps_stats(goal, steps.astype(float))}


def part_points(run: RunData, controller: str = "qran") -> list[dict[str, Any]]:
    """A learned controller's outcome at each curve point and at the end of training."""
    a, exp = run.arrays, run.experiment
    curve = f"curve_{controller}_success" in a  # [C, S, K, P]: K curve points
    goal = list(np.moveaxis(a[f"curve_{controller}_success"][0], 1, 0)) if curve else []
    steps = list(np.moveaxis(a[f"curve_{controller}_steps"][0], 1, 0)) if curve else []
    episodes = [*exp.get("eval_at", ())][:len(goal)] + [int(exp["train_episodes"])]
    basis = run.train("neurons").mean(0)
    g, st, _ = run.eval(controller)
    goal.append(g)
    steps.append(st)
    return [{"episodes": int(e), **_outcome(np.asarray(g, bool), s),
             "basis": float(basis[e - 1])} for e, g, s in zip(episodes, goal, steps, strict=True)]


def gap_fit(s: np.ndarray, gap: np.ndarray) -> tuple[np.ndarray, float]:
    """The least-squares line gap ~ c0 + c . s over states s [n, 2] and the share of the gap's
    variance it leaves (1 - R^2; 0 where the gap is constant). Returns (c [2], share)."""
    x = np.column_stack([np.ones(len(s)), s])
    coef, *_ = np.linalg.lstsq(x, gap, rcond=None)
    var = float(np.var(gap))
    share = float(np.mean((gap - x @ coef) ** 2) / var) if var > 0 else 0.0
    return coef[1:], share


def reasons(qs: np.ndarray, probe: Probe, cfg: cfg_mod.Config) -> dict[str, Any]:
    """The measured reasons from Q [T, n, A] of T saved nets at the probe's n states: the sign
    agreement (``ladder.gap_agreement``), the learned line's angle to the prior's (degrees,
    ``ladder.normal_angle_deg``; median and quartiles over the nets) and the gap's share off
    that line (median)."""
    s, sign, pi = probe
    fits = [gap_fit(s, q[:, -1] - q[:, 0]) for q in qs]
    angles = [ladder.normal_angle_deg(c, cfg.controller, cfg.env) for c, _ in fits]
    return {"nets": len(qs), "agreement": ladder.gap_agreement(qs, sign, pi),
            "angle_deg": float(np.median(angles)),
            "angle_iqr": [float(np.percentile(angles, 25)), float(np.percentile(angles, 75))],
            "off_line": float(np.median([sh for _, sh in fits]))}


def saved_q(run: RunData, states: np.ndarray) -> np.ndarray | None:
    """Q [T, n, A] of the run's T saved nets (its trajectory seeds, condition 0) at the learner
    states [n, m]; None where it saved none."""
    cfg = cfg_mod.from_dict(run.config)
    cond = agent.condition_of(cfg)
    like = agent.net_shapes(cond)[0]
    saved = [v for k, v in run.arrays.items() if k.startswith("trajnet_q_")]
    nets = [results.saved_net(run.arrays, "q", like, 0, t)
            for t in range(saved[0].shape[1] if saved else 0)]
    nets = [x for x in nets if x is not None]
    if not nets:
        return None
    q_of: Callable = jax.jit(jax.vmap(lambda net, s: jax.vmap(
        lambda x: qlearning.q_values(cond.ran, net, cond.q, x))(s), in_axes=(0, None)))
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *nets)
    return np.asarray(q_of(stacked, jnp.asarray(states, jnp.float32)))


def analyze_parts(run: RunData, probe: Probe | None) -> list[Part]:
    """One part's outcomes, basis curve and (with a probe and saved nets) reasons: a Part per
    learned controller it evaluated ("qran", then "qran_fallback" or "qran_spibb" named
    "<part> (<controller>)")."""
    meta, q = run.meta, run.config.get("qlearning") or {}
    qs = saved_q(run, probe[0]) if probe is not None else None
    why = None if qs is None else reasons(qs, probe, cfg_mod.from_dict(run.config))
    name = str(meta.get("part", run.name))
    return [Part(name if c == "qran" else f"{name} ({c})", str(meta.get("about", "")),
                 str(q.get("approximator", "ran")), int(q.get("behaviour_after", 0)),
                 part_points(run, c), [float(x) for x in run.train("neurons").mean(0)],
                 why if c == "qran" else None)
            for c in agent.LEARNED if c in run.controllers]


def analyze(runs: Sequence[RunData], rollout: Sequence[Mapping[str, Any]] = (),
            probe: Probe | None = None, dynamics: str = "") -> Section:
    """The study from its runs (part order), the rollout step's documents and the probe."""
    parts = [p for r in runs for p in analyze_parts(r, probe)]
    refs = {}
    for run in runs:
        for c in run.controllers:
            if c not in agent.LEARNED and c not in refs:
                g, st, _ = run.eval(c)
                refs[c] = _outcome(g, st)
    start = float((runs[0].config.get("env") or {}).get("start_distance_m", ISSUE_START_M)) \
        if runs else ISSUE_START_M
    return Section(parts, refs, [dict(d) for d in rollout], dynamics, start_m=start)


def bars(section: Section) -> tuple[dict[str, Any], dict[str, Any]]:
    """(``MATCH``, ``PAST``) as the section applies them. From the issue's 2 m they are the
    issue's; from another start their steps are poly1-rls's own at 23 episodes (the rls-prior
    part) and the rollout step's at H = 1 less the issue's margin below it (329 - 320 steps),
    where the study has them: "past" means as far below one step of policy iteration as the
    issue asks from 2 m."""
    if section.start_m == ISSUE_START_M:
        return dict(MATCH), dict(PAST)
    rls = next((p for p in section.parts if p.name == POLY1_RLS), None)
    at = rls.at(MATCH["episodes"]) if rls else None
    roll = next((d for d in section.rollout if d.get("decision_period") == 1), None)
    match = {**MATCH, "steps": at["steps"]["mean"] if at else math.nan}
    margin = ROLLOUT_2M - PAST["steps"]
    past = {**PAST, "steps": roll["improved"]["steps"]["mean"] - margin if roll else math.nan}
    return match, past


def matches(section: Section) -> dict[str, Any]:
    """Which constructive parts match poly-1 RLS-TD at 23 episodes (``bars``), and the best."""
    bar = bars(section)[0]
    rows = [(p, p.at(bar["episodes"])) for p in section.parts if p.learner in CONSTRUCTIVE]
    rows = [(p, q) for p, q in rows if q is not None]
    ok = [p.name for p, q in rows if q["rate"]["ci"][0] >= bar["lower"]
          and q["steps"]["mean"] <= bar["steps"]]
    best = max(rows, key=lambda r: r[1]["rate"]["rate"], default=(None, None))
    return {"bar": bar, "parts": ok, "best": best[0].name if best[0] else None,
            "best_point": best[1]}


def past(section: Section) -> dict[str, Any]:
    """Which own-episode parts dock past the rollout step (``bars``) at a point by 300
    episodes, and the own-episode part whose final point docks most often, then fastest."""
    bar = bars(section)[1]
    own = [p for p in section.parts if p.own_after > 0]
    ok = [p.name for p in own for q in p.points if q["episodes"] <= bar["episodes"]
          and q["rate"]["rate"] >= bar["rate"] and q["steps"]["mean"] <= bar["steps"]]
    best = max(own, key=lambda p: (p.points[-1]["rate"]["rate"],
                                   -p.points[-1]["steps"]["mean"]), default=None)
    return {"bar": bar, "parts": sorted(set(ok)), "best": best.name if best else None,
            "best_point": best.points[-1] if best else None}
