"""Positive controls: does the learner learn a textbook task? (issue 23, docs/controls.md).

A control is a study file in ``configs/controls/<id>.toml`` on a gymnax task: Table I's Q-RAN
(the faithful cell), its variants and the baselines (fixed RBF grid, tile coding, MLP), each
part one run. ``analyze_control`` measures every cell: greedy success and episode length over
seeds x shared start states with two-way bootstrap intervals, the last training episodes'
length, neurons, saturation and health flags, and the learning curves of the figure. The bar
(``ControlSpec``) says what "learns" means on the task; "what it takes" is the Q-RAN cell with
the fewest departures from Table I that clears it (baselines excluded: they are not Q-RAN).
Pure NumPy / SciPy over saved runs.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from qran_jax.base.stats import finite, mean_stats
from qran_jax.run.results import RunData
from qran_jax.study.studies import StudyCell, departures_text, study_cells

LAST = 25  # training episodes averaged for "last episodes" (the table)
BASELINE_FIELDS = ("qlearning.approximator", "ran.growth")


@dataclasses.dataclass(frozen=True)
class ControlSpec:
    """One positive control: its task, what counts as learning it, and the published anchor.

    Attributes:
      id: the file ``configs/controls/<id>.toml`` and the runs' prefix.
      title: the section's title.
      bar: "success" (the lower 95% bound of the greedy success rate) or "mean_steps" (the lower
        95% bound of the greedy episode length, every episode counted) at least ``level``.
      level: the bar's value.
      lower_is_better: whether fewer steps are better (MountainCar) or more (CartPole).
      anchor: the textbook reference the baselines are compared with.
      anchor_steps: the anchor's range of steps per training episode for tile coding, if it
        gives one.
    """

    id: str
    title: str
    bar: str
    level: float
    lower_is_better: bool
    anchor: str
    anchor_steps: tuple[float, float] | None = None


CONTROLS: tuple[ControlSpec, ...] = (
    ControlSpec("mountaincar", "MountainCar-v0", "success", 0.9, True,
                "Sutton & Barto (2nd ed.), Fig. 10.2: semi-gradient Sarsa with 8 tilings of "
                "tile coding reaches about 110-150 steps per episode by episode 500 (averaged "
                "over 100 runs).", (110.0, 150.0)),
    ControlSpec("cartpole", "CartPole-v1", "mean_steps", 195.0, False,
                "CartPole's classic bar: an average episode length of 195 steps (Gym's "
                "CartPole-v0 'solved' threshold; v1 allows 500); the uniform random policy "
                "lasts about 22 steps."),
)
CONTROL_IDS = tuple(c.id for c in CONTROLS)
CONTROL_BY_ID = {c.id: c for c in CONTROLS}
CONTROLS_ALIAS = "controls"  # --only controls: every control of CONTROL_IDS


@dataclasses.dataclass
class ControlCell:
    """One condition of a control's run: the study cell's measures and the control's own."""

    cell: StudyCell
    greedy_steps: dict[str, Any]  # mean over every greedy episode, two-way bootstrap interval
    last_steps: dict[str, Any]  # mean over seeds of the last ``LAST`` training episodes' length
    diverged: float  # share of seeds whose Q went non-finite
    curves: dict[str, np.ndarray] = dataclasses.field(repr=False, default_factory=dict)

    @property
    def is_qran(self) -> bool:
        """A Q-RAN cell (a growing RAN), not a baseline."""
        return not any(k in self.cell.departures for k in BASELINE_FIELDS)

    def to_dict(self) -> dict[str, Any]:
        return {**self.cell.to_dict(), "greedy_steps": self.greedy_steps,
                "last_steps": self.last_steps, "diverged": self.diverged,
                "qran": self.is_qran}


def control_cells(run: RunData) -> list[ControlCell]:
    """The cells of one control part's run."""
    out = []
    for cell in study_cells(run):
        c = cell.condition
        steps = run.train("steps", c).astype(float)
        last = steps[:, -LAST:].mean(axis=1) if steps.shape[1] else np.zeros(0)
        diverged = run.train("diverged", c)
        out.append(ControlCell(
            cell, mean_stats(cell.steps_array.astype(float)), mean_stats(last),
            float(np.mean(diverged[:, -1])) if diverged.shape[1] else math.nan,
            {k: run.train(k, c) for k in ("success", "steps", "ret", "neurons", "examples")}))
    return out


def passes(spec: ControlSpec, c: ControlCell) -> bool:
    """Whether a cell clears the control's bar (``ControlSpec.bar``)."""
    lo = c.cell.lower if spec.bar == "success" else c.greedy_steps["ci"][0]
    return finite(lo) and lo >= spec.level


@dataclasses.dataclass
class ControlResult:
    """A control analysed: its cells, the chosen "what it takes" cell, notes and figures."""

    spec: ControlSpec
    runs: list[str]
    cells: list[ControlCell] = dataclasses.field(default_factory=list)
    chosen: ControlCell | None = None
    lines: list[str] = dataclasses.field(default_factory=list)
    figures: list[str] = dataclasses.field(default_factory=list)
    seeds: int = 0
    poses: int = 0

    def to_dict(self) -> dict[str, Any]:
        return {"control": self.spec.id, "title": self.spec.title, "bar": self.spec.bar,
                "level": self.spec.level, "runs": self.runs,
                "cells": [c.to_dict() for c in self.cells],
                "chosen": self.chosen.to_dict() if self.chosen else None, "lines": self.lines,
                "figures": self.figures, "seeds": self.seeds, "poses": self.poses}


def bar_text(spec: ControlSpec) -> str:
    """What clearing the control's bar means, in words."""
    what = ("the greedy success rate" if spec.bar == "success"
            else "the greedy episode length (every episode)")
    return f"the lower end of the 95% interval of {what} at {spec.level:g} or above"


def smallest_passing(spec: ControlSpec, cells: Sequence[ControlCell]) -> ControlCell | None:
    """The passing Q-RAN cell with the fewest departures from Table I (ties: the higher rate,
    then the better greedy episode length, then the name)."""
    sign = 1.0 if spec.lower_is_better else -1.0

    def key(c: ControlCell):
        steps = c.greedy_steps["mean"]
        return (c.cell.n_departures, -float(c.cell.rate.get("rate", 0.0)),
                sign * steps if finite(steps) else math.inf, c.cell.name)

    ok = sorted((c for c in cells if c.is_qran and passes(spec, c)), key=key)
    return ok[0] if ok else None


def analyze_control(control_id: str, runs: Sequence[RunData]) -> ControlResult:
    """A control from its parts' runs (in part order)."""
    spec = CONTROL_BY_ID[control_id]
    res = ControlResult(spec, [r.name for r in runs])
    for run in runs:
        res.cells += control_cells(run)
    if runs:
        res.seeds = runs[0].seeds
        res.poses = int(runs[0].arrays["eval_qran_success"].shape[2])
    res.chosen = smallest_passing(spec, res.cells)
    res.lines += _verdict_lines(res) + _anchor_lines(res)
    if runs and "health_return_bounds" in runs[0].arrays:
        lo, hi = (float(v) for v in np.asarray(runs[0].arrays["health_return_bounds"]).ravel()[:2])
        if not lo <= 0.0 <= hi:
            res.lines.append(
                f"Every return lies in [{lo:g}, {hi:g}], so the zero Q that every learner "
                "starts from (Section III) is outside it: here the 'Q range' health flag also "
                "counts states whose Q is still at its start, not only overshoot.")
    return res


def best_qran(spec: ControlSpec, cells: Sequence[ControlCell]) -> ControlCell | None:
    """The Q-RAN cell with the highest lower bound of the bar's measure (None if none)."""
    def lower(c: ControlCell) -> float:
        lo = c.cell.lower if spec.bar == "success" else c.greedy_steps["ci"][0]
        return lo if finite(lo) else -math.inf

    qran = [c for c in cells if c.is_qran]
    return max(qran, key=lower) if qran else None


def _anchor_lines(res: ControlResult) -> list[str]:
    """Where the tile coder stands against the anchor's range (if the spec gives one)."""
    rng = res.spec.anchor_steps
    tiles = [c for c in res.cells if c.cell.departures.get("qlearning.approximator") == "tiles"]
    if rng is None or not tiles:
        return []
    c = tiles[0]

    def where(x: float) -> str:
        return "within" if rng[0] <= x <= rng[1] else "above" if x > rng[1] else "below"

    n = c.curves["steps"].shape[1] if "steps" in c.curves else 0
    return [f"Against the anchor ({rng[0]:.0f}-{rng[1]:.0f} steps): tile coding here takes "
            f"{fmt_mean(c.last_steps)} steps over its last {LAST} of {n} training episodes "
            f"({where(c.last_steps['mean'])} it; they explore with epsilon 0.1, the anchor's "
            f"Sarsa by optimistic values) and {fmt_mean(c.greedy_steps)} greedily "
            f"({where(c.greedy_steps['mean'])} it)."]


def _verdict_lines(res: ControlResult) -> list[str]:
    """The section's findings: the faithful cell, the baselines, what it takes."""
    spec, out = res.spec, []
    faithful = next((c for c in res.cells if not c.cell.departures), None)
    base = [c for c in res.cells if not c.is_qran]
    learned = [c.cell.name for c in base if passes(spec, c)]
    if faithful is not None:
        out.append(f"Table I's Q-RAN {'clears' if passes(spec, faithful) else 'does **not** clear'}"
                   f" the bar ({bar_text(spec)}): greedy success "
                   f"{fmt_rate(faithful)}, greedy episode length {fmt_mean(faithful.greedy_steps)}.")
    if base:
        out.append(f"Baselines that clear it: {', '.join(learned) or 'none'} (of "
                   f"{', '.join(c.cell.name for c in base)}); a baseline that learns shows the "
                   "task, the budget and the exploration suffice, so a Q-RAN that does not is "
                   "failed by its learner.")
    c = res.chosen
    if c is None:
        best = best_qran(spec, res.cells)
        out.append(f"**No Q-RAN cell clears the bar.** Of the {sum(x.is_qran for x in res.cells)}"
                   " Q-RAN cells run none does; untested combinations may."
                   + (f" The closest: {best.cell.name} ({departures_text(best.cell.departures)}"
                      f"), greedy success {fmt_rate(best)}, greedy episode length "
                      f"{fmt_mean(best.greedy_steps)}." if best is not None else ""))
    else:
        out.append(f"What it takes: the smallest tested change of Table I's Q-RAN that clears "
                   f"the bar is **{c.cell.name}** ({c.cell.n_departures} changed field"
                   f"{'s' if c.cell.n_departures != 1 else ''}: "
                   f"{departures_text(c.cell.departures)}), greedy success {fmt_rate(c)}, "
                   f"greedy episode length {fmt_mean(c.greedy_steps)}.")
    return out


def fmt_rate(c: ControlCell) -> str:
    """The cell's greedy success rate and its interval, three decimals."""
    r = c.cell.rate
    return f"{r['rate']:.3f} [{r['ci'][0]:.3f}, {r['ci'][1]:.3f}]" if finite(r.get("rate")) \
        else "-"


def fmt_mean(m: dict[str, Any]) -> str:
    """A mean and its interval, one decimal ("-" if undefined)."""
    return f"{m['mean']:.1f} [{m['ci'][0]:.1f}, {m['ci'][1]:.1f}]" if finite(m.get("mean")) \
        else "-"

