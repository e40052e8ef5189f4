"""The studies beyond Section V and "What it takes" (configs/studies/<id>.toml; docs/studies.md).

A study is no claim of the paper and gets no verdict: each part of ``configs/studies/<id>.toml``
is one run, each condition of it a cell (``StudyCell``: greedy Q-RAN's success rate, steps,
neurons and health flags over seeds x shared poses, and its departures from the faithful
default, each of a kind: a reading of the paper, Table I, the training length or beyond it).
``analyze_study`` gives a study's cells, the linear reference and the points of its figure
(``factor_panels``); ``analyze_what_it_takes`` picks the passing cell with the fewest departures
(``select_smallest``) and compares it with the linear prior. Pure NumPy / SciPy over saved runs.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from qran_jax.base.stats import (
    finite,
    fisher_p,
    mannwhitney_p,
    mean_stats,
    per_seed_mean_steps,
    rate_diff,
    rate_stats,
    steps_diff,
    steps_stats,
)
from qran_jax.run.results import RunData, plain_value, section
from qran_jax.study.claims import PAPER_LINEAR_2M, PAPER_QRAN_2M, Row
from qran_jax.study.fmt import fmt, fmt_diff, fmt_p, fmt_paper_steps, fmt_rate, fmt_steps
from qran_jax.study.provenance import canonical_json
from qran_jax.study.verdicts import (
    FAILS,
    HOLDS,
    INCONCLUSIVE,
    MARGIN_RATE,
    MARGIN_STEPS,
    NO_VERDICT,
    verdict_effect,
)


@dataclasses.dataclass(frozen=True)
class StudySpec:
    """One study of ``configs/studies/<id>.toml`` (run by ``qran reproduce --only <id>``)."""

    id: str
    title: str
    statement: str
    numeric: bool  # its factors are numbers (a panel per factor) or named cells (one panel)


STUDIES: tuple[StudySpec, ...] = (
    StudySpec("readings", "The paper's literal readings, one at a time",
              "Each literal option of docs/paper-notes.md (items 1, 4, 5, 6, 7, 14) against the "
              "canonical default, and all of them at once (one cell per basis), on claim 1's "
              "run (calibrated profile, camera sensing, 2 m, 23 episodes).", False),
    StudySpec("sensitivity", "Sensitivity to Table I's numbers and the training length",
              "rho, kappa, eta0, err_threshold, d_min, tau, epsilon0, gamma (four values each "
              "around Table I) and 23 to 300 training episodes, one factor at a time, on claim "
              "1's run. A study, not tuning: the defaults stay Table I.", True),
    StudySpec("variants", "Variants beyond the paper and non-growing baselines",
              "Per-action nets, P_hat in the state, bounded or fixed centres and scaled rewards "
              "one at a time and all together, and the fixed-grid and MLP baselines, on claim "
              "1's run.", False),
    StudySpec("action-gap", "The behaviour policy and the variants for a small action gap",
              "The behaviour policy (the linear prior discretized to the action set) evaluated "
              "beside greedy Q-RAN and the Q-RAN that falls back on the prior, under the "
              "variants that target a small action gap (advantage learning, clipped targets, "
              "double Q-learning, a decision period) alone and with the controls' fix, and the "
              "rollout improvement over the behaviour policy as the upper reference, on claim "
              "1's run.", False),
    StudySpec("beyond", "Past the behaviour: learning from its own episodes",
              "After the prior's 23 episodes the behaviour becomes epsilon-greedy on the "
              "learner's own Q (plain, with a fallback on the prior, or SPIBB's), and training goes on "
              "to 300 episodes, for poly-1 RLS-TD, LSPI and Q-RAN with a global part, beside "
              "each trained on the prior's behaviour alone, and the constructive learners with "
              "a global part (kernel LSPI, Bellman-error basis functions) on the prior's data; "
              "learning curves at 23, 50, 100 and 200 episodes, on claim 1's run.", False),
)
STUDY_IDS = tuple(s.id for s in STUDIES)
STUDY_BY_ID = {s.id: s for s in STUDIES}
# Where a study cell's departures from the faithful default are counted (besides the sections of
# ``reproduce_plan.REFERENCE_SECTIONS``): the experiment's fields that change what is learned.
REFERENCE_EXPERIMENT = ("train_episodes",)
TAKES_LEVEL = 0.95  # "what it takes": the lower 95% bound of greedy Q-RAN's success rate
# The literal options of docs/paper-notes.md (a departure of this kind is a reading of the
# paper, not a change of it) and Table I's numbers; any other field is beyond the paper.
LITERAL_FIELDS = ("ran.width_form", "ran.novelty_test", "ran.center_update", "ran.decay",
                  "qlearning.epsilon_decay", "ran.basis", "ran.quadratic_form",
                  "qlearning.timeout")
TABLE_I_FIELDS = ("ran.rho", "ran.kappa", "ran.eta0", "ran.err_threshold", "ran.d_min",
                  "ran.d_max", "ran.tau", "qlearning.epsilon0", "qlearning.gamma")
HEALTH_FLAG_WORDS = {"centres_outside": "centres", "q_outside": "Q range",
                     "max_abs_q": "max |Q|", "no_failure_insertion": "no failure insertion",
                     "diverged": "non-finite Q"}


def departure_kind(key: str) -> str:
    """"reading" (a literal option of the paper), "Table I", "training length" or "beyond"."""
    if key in LITERAL_FIELDS:
        return "reading"
    if key in TABLE_I_FIELDS:
        return "Table I"
    if key == "experiment.train_episodes":
        return "training length"
    return "beyond"


def departures(config_dict: Mapping[str, Any], condition: int,
               reference: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """The fields of a run's condition that differ from ``reference`` (the faithful cell).

    Args:
      config_dict: the run's config.json.
      condition: the condition (its sweep labels apply).
      reference: section -> {field: value} (``reproduce_plan.reference_of``); only these sections
        and fields are compared.

    Returns:
      {"section.field": the condition's value}, in the reference's order.
    """
    out = {}
    for name, ref in reference.items():
        ours = section(config_dict, name, condition)
        for field, value in ref.items():
            got = ours.get(field)
            if json.dumps(plain_value(got)) != json.dumps(plain_value(value)):
                out[f"{name}.{field}"] = got
    return out


def departures_text(deps: Mapping[str, Any]) -> str:
    """``{"ran.rho": 4.0}`` -> ``"ran.rho = 4"``; "none (faithful)" for none."""
    if not deps:
        return "none (faithful)"
    return ", ".join(f"{k} = {_value_text(v)}" for k, v in deps.items())


def _value_text(v: Any) -> str:
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_value_text(x) for x in v) + "]"
    return f"{v:g}" if isinstance(v, float) else str(v)


@dataclasses.dataclass
class StudyCell:
    """One condition of a study's run: greedy Q-RAN's evaluation and training measures."""

    study: str
    part: str
    run: str
    condition: int
    name: str
    about: str
    departures: dict[str, Any]
    rate: dict[str, Any]
    steps: dict[str, Any]
    neurons: dict[str, Any] = dataclasses.field(default_factory=dict)
    health: dict[str, float] = dataclasses.field(default_factory=dict)
    success: np.ndarray | None = dataclasses.field(default=None, repr=False)
    steps_array: np.ndarray | None = dataclasses.field(default=None, repr=False)
    reference: dict[str, Any] = dataclasses.field(default_factory=dict, repr=False)
    saturated: float = math.nan  # share of seeds whose net refused an insertion at capacity
    fallback: dict[str, Any] = dataclasses.field(default_factory=dict)  # qran_fallback's rate
    agreement: float = math.nan  # greedy = behaviour action, share of visited states

    @property
    def n_departures(self) -> int:
        return len(self.departures)

    @property
    def lower(self) -> float:
        """The lower end of the success rate's 95% interval (NaN if undefined)."""
        lo = self.rate.get("ci", [math.nan])[0]
        return float(lo) if finite(lo) else math.nan

    def to_dict(self) -> dict[str, Any]:
        return {"study": self.study, "part": self.part, "run": self.run,
                "condition": self.condition, "name": self.name, "about": self.about,
                "departures": self.departures, "kinds": {k: departure_kind(k)
                                                         for k in self.departures},
                "rate": self.rate, "steps": self.steps, "neurons": self.neurons,
                "health": self.health, "saturated": self.saturated,
                "fallback": self.fallback, "agreement": self.agreement}


def _health_shares(run: RunData, c: int) -> dict[str, float]:
    """Share of seeds with each health flag (docs/outputs.md), with Q-values that went
    non-finite in training (``"diverged"``) and with any (``"any"``)."""
    flags = {n: np.asarray(run.arrays[f"health_flag_{n}"][c], bool) for n in HEALTH_FLAG_WORDS
             if f"health_flag_{n}" in run.arrays}
    diverged = run.train("diverged", c) if "train_diverged" in run.arrays else None
    if flags and diverged is not None and diverged.shape[1]:
        flags["diverged"] = np.asarray(diverged[:, -1], bool)
    if not flags:
        return {}
    out = {n: float(f.mean()) for n, f in flags.items()}
    out["any"] = float(np.any(np.stack(list(flags.values())), axis=0).mean())
    return out


def study_cells(run: RunData) -> list[StudyCell]:
    """The cells (conditions) of one study part's run, greedy Q-RAN measured in each."""
    meta = run.meta
    reference = meta.get("reference") or {}
    labels = run.labels
    cells = []
    for c in range(run.arrays["train_success"].shape[0]):
        success, steps, _ = run.eval("qran", c)
        neurons = run.train("neurons", c)
        saturated = (float(np.mean(run.train("saturated", c)[:, -1]))
                     if "train_saturated" in run.arrays and neurons.shape[1] else math.nan)
        name = meta.get("part", run.name)
        if len(labels) > 1 or labels[c]:
            name += ": " + ", ".join(f"{k.partition('.')[2]}={_value_text(v)}"
                                     for k, v in labels[c].items())
        cells.append(StudyCell(
            meta.get("study", "?"), meta.get("part", run.name), run.name, c, name,
            meta.get("about", ""), departures(run.config, c, reference),
            rate_stats(success), steps_stats(success, steps),
            mean_stats(neurons[:, -1].astype(float)) if neurons.shape[1] else {},
            _health_shares(run, c), success, steps, reference, saturated,
            _fallback(run, c), _agreement(run, c)))
    return cells


def _fallback(run: RunData, c: int) -> dict[str, Any]:
    """Success and steps of "qran_fallback" in condition ``c``, if the run evaluated it."""
    if "qran_fallback" not in run.controllers:
        return {}
    s, t, _ = run.eval("qran_fallback", c)
    return {"rate": rate_stats(s), "steps": steps_stats(s, t)}


def _agreement(run: RunData, c: int) -> float:
    """Mean over the trajectory seeds of the share of visited states where greedy Q-RAN's
    action is the behaviour policy's (``policy_agreement``); NaN where undefined."""
    a = np.asarray(run.arrays.get("policy_agreement", np.zeros((c + 1, 0))), float)
    a = a[c][np.isfinite(a[c])] if a.shape[0] > c else np.zeros(0)
    return float(a.mean()) if a.size else math.nan


@dataclasses.dataclass
class StudyResult:
    """A study analysed on one dynamics: its cells, the linear reference, notes, figures."""

    spec: StudySpec
    dynamics: str
    runs: list[str]
    cells: list[StudyCell] = dataclasses.field(default_factory=list)
    linear: dict[str, Any] | None = None  # rate and steps of the linear controller
    linear_run: str | None = None
    behaviour: dict[str, Any] | None = None  # rate and steps of the behaviour policy
    headroom: list[dict[str, Any]] = dataclasses.field(default_factory=list)  # improve.json
    notes: list[str] = dataclasses.field(default_factory=list)
    figures: list[str] = dataclasses.field(default_factory=list)
    seeds: int = 0
    poses: int = 0
    _linear_arrays: tuple[np.ndarray, np.ndarray] | None = dataclasses.field(default=None,
                                                                             repr=False)

    def to_dict(self) -> dict[str, Any]:
        return {"study": self.spec.id, "dynamics": self.dynamics, "runs": self.runs,
                "cells": [c.to_dict() for c in self.cells], "linear": self.linear,
                "behaviour": self.behaviour, "headroom": self.headroom,
                "linear_run": self.linear_run, "notes": self.notes, "figures": self.figures,
                "seeds": self.seeds, "poses": self.poses}


def analyze_study(study_id: str, runs: Sequence[RunData], dynamics: str = "") -> StudyResult:
    """A study from its parts' runs (in part order): every cell, and the linear controller from
    the first part that evaluated it (the same seeds and shared poses as every part)."""
    res = StudyResult(STUDY_BY_ID[study_id], dynamics, [r.name for r in runs])
    for run in runs:
        if "qran" in run.controllers:
            res.cells += study_cells(run)
        if res.linear is None and "linear" in run.controllers:
            s, t, _ = run.eval("linear", 0)
            res.linear = {"rate": rate_stats(s), "steps": steps_stats(s, t)}
            res.linear_run = run.name
            res._linear_arrays = (s, t)
        if res.behaviour is None and "linear_discrete" in run.controllers:
            s, t, _ = run.eval("linear_discrete", 0)
            res.behaviour = {"rate": rate_stats(s), "steps": steps_stats(s, t), "run": run.name}
    if runs:
        a = runs[0].arrays["eval_qran_success"] if "qran" in runs[0].controllers else None
        res.seeds = runs[0].seeds
        res.poses = int(a.shape[2]) if a is not None else 0
    res.notes += [n for n in (_study_health_note(res), _study_growth_note(res),
                              _identical_note(res)) if n]
    return res


def _same_outcomes(a: StudyCell, b: StudyCell) -> bool:
    """Whether two cells gave every seed and pose the same outcome and steps."""
    return (a.success is not None and b.success is not None and a.success.shape ==
            b.success.shape and np.array_equal(a.success, b.success)
            and np.array_equal(a.steps_array, b.steps_array))


def _identical_note(res: StudyResult) -> str | None:
    """Cells whose every evaluation episode equals the faithful cell's, said rather than left
    to be guessed; for ``ran.tau``, why (the novelty distance's decay)."""
    faithful = next((c for c in res.cells if not c.departures), None)
    same = [c for c in res.cells if c.departures and faithful is not None
            and _same_outcomes(c, faithful)]
    if not same:
        return None
    text = (f"Identical to the faithful cell in every seed's and pose's outcome and steps: "
            f"{', '.join(c.name for c in same)}.")
    taus = [float(c.departures["ran.tau"]) for c in same if set(c.departures) == {"ran.tau"}]
    ref = faithful.reference.get("ran") or {}
    if taus and ref.get("d_max") and ref.get("d_min"):
        n = [t * math.log(float(ref["d_max"]) / float(ref["d_min"])) for t in taus]
        text += (f" For ran.tau: the novelty distance d = max(d_max e^(-n/tau), d_min) (eq. 11) "
                 f"reaches d_min after n = tau ln(d_max / d_min) updates (one an agent step), "
                 f"{min(n):.0f} to {max(n):.0f} here, a fraction of the first training episode; "
                 "from then on tau changes nothing (eta is constant in the canonical decay), "
                 "and identical outcomes say that no insertion came before it.")
    return text


def _study_health_note(res: StudyResult) -> str | None:
    flagged = [(c.name, c.health) for c in res.cells if c.health.get("any", 0) > 0]
    if not flagged:
        return None
    return (f"Health flags (docs/outputs.md) raised on some seeds in {len(flagged)} of "
            f"{len(res.cells)} cells; the table gives the share of seeds with any flag and the "
            "flags behind it (centres: a centre outside the input box; Q range: a Q-value "
            "outside the reachable return range; max |Q|: beyond it or not finite; no failure "
            "insertion: a growing RAN met failures without inserting a neuron; non-finite Q: "
            "the Q-values went non-finite in training, the cell's numbers are those of the "
            "diverged learners as they stand).")


def _study_growth_note(res: StudyResult) -> str | None:
    sat = [f"{c.name} ({fmt(c.saturated, '.2f')})" for c in res.cells
           if finite(c.saturated) and c.saturated > 0]
    return ("Cells in which some seeds' nets reached `ran.capacity` and refused an insertion "
            f"(share of seeds): {', '.join(sat)}." if sat else None)


def factor_panels(res: StudyResult) -> list[dict[str, Any]]:
    """The points of a study's figure: greedy Q-RAN's success rate with its 95% interval.

    Numeric studies give one panel per factor (the cells that change that one field, with the
    faithful cell as the default point); the others one panel of every cell.

    Returns:
      [{"title", "x" (values or names), "rate", "lo", "hi", "default" (index or None),
        "numeric"}]; ``linear`` rate and interval are in the figure function's arguments.
    """
    def point(c: StudyCell) -> tuple[float, float, float]:
        return c.rate["rate"], c.rate["ci"][0], c.rate["ci"][1]

    faithful = next((c for c in res.cells if not c.departures), None)
    if not res.spec.numeric:
        pts = [point(c) for c in res.cells]
        return [{"title": res.spec.title, "x": [c.name for c in res.cells],
                 "rate": [p[0] for p in pts], "lo": [p[1] for p in pts],
                 "hi": [p[2] for p in pts],
                 "default": next((i for i, c in enumerate(res.cells) if not c.departures), None),
                 "numeric": False}]
    by_field: dict[str, list[tuple[float, StudyCell]]] = {}
    for c in res.cells:
        if len(c.departures) == 1:
            (key, value), = c.departures.items()
            if isinstance(value, int | float) and not isinstance(value, bool):
                by_field.setdefault(key, []).append((float(value), c))
    panels = []
    for key, pts in by_field.items():
        default = None
        if faithful is not None:
            ref = _reference_value(faithful, key)
            if ref is not None:
                pts = [*pts, (ref, faithful)]
        pts.sort(key=lambda p: p[0])
        if faithful is not None:
            default = next((i for i, (_, c) in enumerate(pts) if c is faithful), None)
        panels.append({"title": key, "x": [p[0] for p in pts],
                       "rate": [point(c)[0] for _, c in pts], "lo": [point(c)[1] for _, c in pts],
                       "hi": [point(c)[2] for _, c in pts], "default": default, "numeric": True})
    return panels


def _reference_value(faithful: StudyCell, key: str) -> float | None:
    """The faithful cell's value of ``key`` (its run's reference), if a number."""
    name, _, field = key.partition(".")
    value = (faithful.reference.get(name) or {}).get(field)
    return float(value) if isinstance(value, int | float) and not isinstance(value, bool) \
        else None


def select_smallest(cells: Sequence[StudyCell], level: float = TAKES_LEVEL
                    ) -> tuple[StudyCell | None, list[StudyCell]]:
    """"What it takes": the passing cell with the fewest departures from the faithful default.

    A cell passes if the lower end of its success rate's 95% interval (the union of the
    Clopper-Pearson and two-way bootstrap intervals, as every rate of the report) is at least
    ``level``. Among the passing cells the fewest departures (changed fields) win; ties go to the
    higher lower bound, then the higher rate, then the fewer mean steps, then the name.

    Returns:
      (the chosen cell or None, every passing cell in that order).
    """
    def key(c: StudyCell):
        steps = c.steps.get("mean", math.nan)
        return (c.n_departures, -c.lower, -float(c.rate.get("rate", 0.0)),
                steps if finite(steps) else math.inf, c.name)

    passing = sorted((c for c in cells if finite(c.lower) and c.lower >= level), key=key)
    return (passing[0] if passing else None), passing


def best_cells(cells: Sequence[StudyCell], n: int = 5) -> list[StudyCell]:
    """The ``n`` cells with the highest lower bound of the success rate (then rate, fewer
    departures); of cells with the same departures (the faithful cell of each study) the
    first."""
    out, seen = [], set()
    for c in sorted((c for c in cells if finite(c.lower)),
                    key=lambda c: (-c.lower, -c.rate["rate"], c.n_departures, c.name)):
        key = canonical_json(plain_value(c.departures))
        if key not in seen:
            seen.add(key)
            out.append(c)
    return out[:n]


@dataclasses.dataclass
class TakesResult:
    """The "What it takes" section: the chosen cell (or none) and the evidence."""

    dynamics: str
    n_cells: int
    studies: list[str]
    chosen: StudyCell | None
    passing: list[StudyCell]
    best: list[StudyCell]
    lines: list[str] = dataclasses.field(default_factory=list)
    rows: list[Row] = dataclasses.field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {"dynamics": self.dynamics, "n_cells": self.n_cells, "studies": self.studies,
                "level": TAKES_LEVEL,
                "chosen": self.chosen.to_dict() if self.chosen else None,
                "passing": [c.to_dict() for c in self.passing],
                "best": [c.to_dict() for c in self.best], "lines": self.lines,
                "rows": [dataclasses.asdict(r) for r in self.rows]}


def analyze_what_it_takes(studies: Sequence[StudyResult], dynamics: str = "") -> TakesResult:
    """"What it takes", from every cell of the studies run on ``dynamics``.

    The chosen cell (``select_smallest``) is then compared with the linear prior evaluated from
    the same seeds and shared poses: the differences of success rate and of steps to the goal
    with their paired two-way bootstrap intervals (verdict rule (a), Q-RAN the better), Fisher's
    exact test and Mann-Whitney on the per-seed mean steps.
    """
    cells = [c for s in studies for c in s.cells]
    chosen, passing = select_smallest(cells)
    res = TakesResult(dynamics, len(cells), [s.spec.id for s in studies], chosen, passing,
                      best_cells(cells))
    if not cells:
        res.lines.append("No study cell was run.")
        return res
    if chosen is None:
        res.lines.append(
            f"**No tested cell reaches the bar**: of the {len(cells)} cells run "
            f"({', '.join(res.studies)}), none has greedy Q-RAN docking with the lower end of "
            f"its 95% interval at {TAKES_LEVEL:.2f} or above. The cells with the highest lower "
            "bounds are in the table below. Untested combinations of departures may do better; "
            "this is a statement about the cells run, not a proof that none exists.")
        return res
    kinds = sorted({departure_kind(k) for k in chosen.departures})
    res.lines.append(
        f"The smallest tested set of departures under which greedy Q-RAN docks with the lower "
        f"end of its 95% interval at or above {TAKES_LEVEL:.2f}: **{chosen.name}** "
        f"({chosen.n_departures} changed field{'s' if chosen.n_departures != 1 else ''}: "
        f"{departures_text(chosen.departures)}; kind: {', '.join(kinds) or 'none'}), "
        f"success {fmt_rate(chosen.rate)}. {len(passing)} of the {len(cells)} cells "
        f"pass{'es' if len(passing) == 1 else ''}.")
    lin = next((s for s in studies if s.linear is not None and s.spec.id == chosen.study), None)
    lin = lin or next((s for s in studies if s.linear is not None), None)
    if lin is None or lin._linear_arrays is None:
        res.lines.append("No study run evaluated the linear controller, so the steps cannot be "
                         "compared with the prior's.")
        return res
    sl, tl = lin._linear_arrays
    sq, tq = chosen.success, chosen.steps_array
    paired = sq is not None and sq.shape == sl.shape
    rl, stl = lin.linear["rate"], lin.linear["steps"]
    mw = mannwhitney_p(per_seed_mean_steps(sq, tq), per_seed_mean_steps(sl, tl))
    if paired:
        d_rate, d_steps = rate_diff(sq, sl), steps_diff(sq, tq, sl, tl)
        v_steps = verdict_effect(*d_steps["ci"], MARGIN_STEPS, -1)
    else:
        d_rate = d_steps = {"diff": math.nan, "ci": [math.nan, math.nan]}
        v_steps = INCONCLUSIVE
    res.rows += [
        Row("Q-RAN − linear: success rate", "+0.20 (10/10 vs 8/10)", fmt_diff(d_rate),
            f"Fisher {fmt_p(fisher_p(chosen.rate['k'], chosen.rate['n'], rl['k'], rl['n']))}",
            verdict_effect(*d_rate["ci"], MARGIN_RATE, +1) if paired else INCONCLUSIVE),
        Row("Q-RAN − linear: steps to the goal", "-53 (405 vs 458)", fmt_diff(d_steps, "+.1f"),
            f"Mann-Whitney (per-seed means) {fmt_p(mw)}", v_steps),
        Row("Q-RAN: steps to the goal", fmt_paper_steps(PAPER_QRAN_2M), fmt_steps(chosen.steps),
            "-", NO_VERDICT),
        Row("linear: steps to the goal", fmt_paper_steps(PAPER_LINEAR_2M), fmt_steps(stl), "-",
            NO_VERDICT),
    ]
    beats = {HOLDS: "greedy Q-RAN **beats** the linear prior's steps",
             FAILS: "greedy Q-RAN does **not** beat the linear prior's steps",
             INCONCLUSIVE: "whether greedy Q-RAN beats the linear prior's steps is "
                           "**inconclusive**"}
    res.lines.append(f"In that cell {beats[v_steps]} (rule (a), margin {MARGIN_STEPS:.0f} steps; "
                     f"linear from `runs/{lin.linear_run}`, the same seeds and poses"
                     f"{'' if paired else ', not paired: other shapes'}).")
    return res
