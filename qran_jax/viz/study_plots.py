"""The report's figures of studies over many runs (drawn from their analyses, not from one run
directory): a study's factor panels (``study_figure``), the switching-line probes
(``line_figure``) and the learnability ladder (``ladder_figure``). ``report_figures`` calls
them while writing REPORT.md; the figures of one run are ``plots``'.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import matplotlib
import numpy as np
from matplotlib.figure import Figure

from qran_jax.study import calibration
from qran_jax.viz.plots import CONTROLLER_NAME, CONTROLLER_STYLE


def study_figure(panels: Sequence[Mapping[str, Any]], linear: Mapping[str, Any] | None = None,
                 title: str = "Study", level: float = 0.95, ylabel: str = "success rate",
                 level_label: str = "what it takes") -> Figure:
    """Greedy Q-RAN's success rate (or another measure, ``ylabel``) against each factor of a
    study, with 95% intervals.

    Args:
      panels: ``studies.factor_panels``: per panel ``title``, ``x`` (numbers, or cell names if
        not ``numeric``), ``rate``, ``lo``, ``hi`` and ``default`` (the faithful point's index,
        drawn hollow, or None).
      linear: the linear controller's ``rate`` and ``ci`` (a band on every panel), or None.
      level: the success level of "What it takes" (a dotted line, ``level_label``); the y axis
        is [0, 1] where the level is at most 1, else from 0 to the largest interval.
    """
    panels = list(panels)
    n = max(len(panels), 1)
    numeric = all(p.get("numeric") for p in panels)
    cols = min(n, 3) if numeric else 1
    rows = -(-n // cols)
    width = 4.2 * cols if numeric else max(7.0, 0.75 * max((len(p["x"]) for p in panels),
                                                            default=1) + 2)
    fig = Figure(figsize=(width, 3.6 * rows + (1.2 if not numeric else 0)), layout="constrained")
    axes = fig.subplots(rows, cols, squeeze=False)
    colour = CONTROLLER_STYLE["qran"][0]
    for ax, p in zip(axes.ravel(), panels, strict=False):
        x = (np.asarray(p["x"], float) if p.get("numeric")
             else np.arange(len(p["x"]), dtype=float))
        y, lo, hi = (np.asarray(p[k], float) for k in ("rate", "lo", "hi"))
        ax.errorbar(x, y, yerr=[np.clip(y - lo, 0, None), np.clip(hi - y, 0, None)],
                    marker="o", capsize=4, color=colour, label="Q-RAN (greedy)",
                    linestyle="-" if p.get("numeric") else "none")
        d = p.get("default")
        if d is not None:
            ax.plot([x[d]], [y[d]], marker="o", markersize=11, markerfacecolor="none",
                    markeredgecolor="black", linestyle="none", label="faithful default")
        if linear is not None:
            lc, ls = CONTROLLER_STYLE["linear"]
            ax.axhspan(linear["ci"][0], linear["ci"][1], color=lc, alpha=0.15)
            ax.axhline(linear["rate"], color=lc, linestyle=ls, label=CONTROLLER_NAME["linear"])
        ax.axhline(level, color="grey", linestyle=":", label=f"{level:g} ({level_label})")
        if p.get("numeric"):
            xs = x[np.isfinite(x)]
            if xs.size and xs.min() > 0 and xs.max() / xs.min() >= 20:
                ax.set_xscale("log")
            ax.set_xlabel(calibration.axis_label(str(p["title"])))
        else:
            ax.set_xticks(x, [str(v) for v in p["x"]], rotation=35, ha="right")
            ax.set_title(str(p["title"]), fontsize="medium")
        top = 1.0 if level <= 1.0 else max(level, float(np.nanmax(hi, initial=level)))
        ax.set_ylim(-0.02 * top, 1.02 * top)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    for ax in axes.ravel()[len(panels):]:
        ax.set_visible(False)
    if panels:
        axes.ravel()[0].legend(fontsize="small")
    fig.suptitle(title)
    return fig


def line_figure(docs: Sequence[Mapping[str, Any]], title: str) -> Figure:
    """Where the gap is: by |v| bin, the share of states where another action is better and the
    share of exact ties (a line per decision period H; dashed: eq. (3)'s exploration), and
    beneath, where the behaviour's steps lie (the |v| histogram of the probes' episodes).

    Args:
      docs: ``line.json`` documents of one config, profile and sensing
        (``study.switching_line``), each with ``hold``, ``epsilon`` and ``summary``.
      title: the figure's title.
    """
    fig = Figure(figsize=(11.0, 6.4), layout="constrained")
    top, bottom = fig.subfigures(2, 1, height_ratios=(1.6, 1.0))
    axes = top.subplots(1, 2, sharey=True)
    hist = bottom.subplots(1, 1)
    ranges = [r["range"] for r in docs[0]["summary"]["by_abs_v"]]
    labels = [f"{lo:g}-{hi:g}" if hi is not None else f">{lo:g}" for lo, hi in ranges]
    x = np.arange(len(labels))
    holds = sorted({d["hold"] for d in docs})
    colours = matplotlib.colormaps["viridis"](np.linspace(0.0, 0.85, len(holds)))
    for d in docs:
        rows = d["summary"]["by_abs_v"]
        style = dict(color=colours[holds.index(d["hold"])], marker="o",
                     linestyle="--" if d["epsilon"] else "-",
                     label=f"H = {d['hold']}" + (f", epsilon {d['epsilon']:g}" if d["epsilon"]
                                                 else ""))
        for ax, key in zip(axes, ("other_better", "tie"), strict=True):
            y = [np.nan if r[key] is None else r[key] for r in rows]
            ax.plot(x, y, **style)
    for ax, what in zip(axes, ("another action better (mean of the rollouts)",
                               "an exact tie"), strict=True):
        ax.set_title(f"share of states where {what}", fontsize=10)
        ax.set_xticks(x, labels, fontsize=8)
        ax.set_xlabel("|v| = |K_alpha alpha_hat + K_beta beta_hat| (deg/s)")
        ax.set_ylim(-0.03, 1.03)
        ax.grid(alpha=0.3)
    axes[0].axhline(0.5, color="grey", linestyle=":", label="0.5 (a coin flip)")
    axes[0].legend(fontsize=8)
    width = 0.8 / max(len({d["epsilon"] for d in docs}), 1)
    for i, eps in enumerate(sorted({d["epsilon"] for d in docs})):
        d = next(d for d in docs if d["epsilon"] == eps)
        share = [v["share"] for v in d["summary"]["visits_by_abs_v"]]
        hist.bar(x + (i - 0.5 * (len({e["epsilon"] for e in docs}) - 1)) * width, share, width,
                 label=f"behaviour's steps, epsilon {eps:g}", alpha=0.8)
    hist.set_xticks(x, labels, fontsize=8)
    hist.set_ylabel("share of steps")
    hist.set_xlabel("|v| (deg/s)")
    hist.legend(fontsize=8)
    hist.grid(alpha=0.3, axis="y")
    fig.suptitle(title, fontsize=11)
    return fig


def _feature_label(cell: Mapping[str, Any]) -> str:
    return f"poly{cell['degree']}" if cell["features"] == "poly" else cell["features"]


def _ladder_line(ax, docs, x_key, key_of, colours, refs=True):
    """Success against ``x_key`` of the cells, a line per ``key_of(cell)``, 95 % intervals
    (an empty panel says so)."""
    if not docs:
        ax.text(0.5, 0.5, "no cells of this kind", ha="center", va="center",
                transform=ax.transAxes)
        return
    groups: dict[str, list[Mapping[str, Any]]] = {}
    for d in docs:
        groups.setdefault(key_of(d["cell"]), []).append(d)
    for i, (label, group) in enumerate(sorted(groups.items())):
        group = sorted(group, key=lambda d: d["cell"][x_key])
        x = np.array([d["cell"][x_key] for d in group], float)
        y, lo, hi = (np.array([v for v in vals]) for vals in zip(*[
            (d["learned"]["rate"]["rate"], *d["learned"]["rate"]["ci"]) for d in group],
            strict=True))
        ax.errorbar(x, y, yerr=[y - lo, hi - y], marker="o", capsize=3, label=label,
                    color=colours(i % 20))
    for key, name, colour in (("behaviour", "behaviour policy", "black"),
                              ("linear", "linear controller", "tab:green")):
        r = docs[0][key]["rate"]
        ax.axhspan(r["ci"][0], r["ci"][1], color=colour, alpha=0.12)
        ax.axhline(r["rate"], color=colour, linestyle="--", label=name if refs else None)
    ax.set_ylim(-0.03, 1.03)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)


def ladder_figure(docs: Sequence[Mapping[str, Any]], title: str) -> Figure:
    """The ladder in three panels: greedy success of every features x estimator cell at the
    paper's budget (23 episodes, H = 1, epsilon 0.2) as a table of colours; against the episodes
    of data (log x) for the cells run at several; and against the decision period H."""
    fig = Figure(figsize=(14.0, 4.8), layout="constrained")
    heat, eps_ax, hold_ax = fig.subplots(1, 3, width_ratios=(1.25, 1.0, 1.0))
    plain = [d for d in docs if d["cell"]["hold"] == 1 and d["cell"]["epsilon"] == 0.2]
    least = min((d["cell"]["episodes"] for d in plain), default=23)
    base = [d for d in plain if d["cell"]["episodes"] == least]
    rows = sorted({_feature_label(d["cell"]) for d in base},
                  key=lambda f: ("poly1", "poly2", "poly3", "dueling", "grid", "tiles").index(f))
    cols = [e for e in ("online", "rls", "lstdq", "lspi", "mc", "bc")
            if any(d["cell"]["estimator"] == e for d in base)]
    grid = np.full((len(rows), len(cols)), np.nan)
    for d in base:
        grid[rows.index(_feature_label(d["cell"])), cols.index(d["cell"]["estimator"])] = \
            d["learned"]["rate"]["rate"]
    heat.imshow(grid, vmin=0.0, vmax=1.0, cmap="viridis", aspect="auto")
    for (i, j), v in np.ndenumerate(grid):
        if np.isfinite(v):
            heat.text(j, i, f"{v:.2f}", ha="center", va="center", fontsize=9,
                      color="black" if v > 0.6 else "white")
    heat.set_xticks(range(len(cols)), cols)
    heat.set_yticks(range(len(rows)), rows)
    heat.set_title(f"greedy success after {least} episodes (H = 1, epsilon 0.2)", fontsize=9)
    cmap = matplotlib.colormaps["tab20"]
    multi = {(_feature_label(d["cell"]), d["cell"]["estimator"]) for d in docs
             if d["cell"]["episodes"] != least}
    _ladder_line(eps_ax, [d for d in docs if d["cell"]["hold"] == 1
                          and d["cell"]["epsilon"] == 0.2
                          and (_feature_label(d["cell"]), d["cell"]["estimator"]) in multi],
                 "episodes", lambda c: f"{_feature_label(c)} {c['estimator']}", cmap)
    eps_ax.set_xscale("log")
    eps_ax.set_xlabel("episodes of eq. (3)'s behaviour in the data")
    eps_ax.set_ylabel("greedy success rate")
    held = {(_feature_label(d["cell"]), d["cell"]["estimator"]) for d in docs
            if d["cell"]["hold"] != 1}
    _ladder_line(hold_ax, [d for d in docs if d["cell"]["episodes"] == least
                           and d["cell"]["epsilon"] == 0.2
                           and (_feature_label(d["cell"]), d["cell"]["estimator"]) in held],
                 "hold", lambda c: f"{_feature_label(c)} {c['estimator']}", cmap, refs=False)
    hold_ax.set_xlabel("decision period H (steps each choice is held)")
    fig.suptitle(title, fontsize=10)
    return fig


STEPS_FROM = 0.5  # the least success rate at which the beyond figure draws the steps


def beyond_figure(section: Mapping[str, Any], title: str) -> Figure:
    """The study "beyond" (``study.beyond.Section.to_dict()``) in three panels against training
    episodes: greedy success (95 % bands), the mean steps of the successful episodes, and the
    basis size (mean over seeds), a line per part; the behaviour policy and the rollout step at
    H = 1 (where run) as dashed references. Steps are drawn where at least ``STEPS_FROM`` of the
    episodes docked (a mean over a few lucky episodes says little)."""
    fig = Figure(figsize=(14.0, 4.4), layout="constrained")
    rate_ax, steps_ax, basis_ax = fig.subplots(1, 3)
    many = len(section["parts"]) > 10
    cmap = matplotlib.colormaps["tab20" if many else "tab10"]
    for i, part in enumerate(section["parts"]):
        colour = cmap(i % (20 if many else 10))
        pts = part["points"]
        e = [p["episodes"] for p in pts]
        rate_ax.plot(e, [p["rate"]["rate"] for p in pts], marker="o", color=colour,
                     label=part["name"])
        rate_ax.fill_between(e, [p["rate"]["ci"][0] for p in pts],
                             [p["rate"]["ci"][1] for p in pts], color=colour, alpha=0.12)
        steps_ax.plot(e, [p["steps"]["mean"] if p["rate"]["rate"] >= STEPS_FROM else np.nan
                          for p in pts], marker="o", color=colour)
        basis_ax.plot(np.arange(1, len(part["basis"]) + 1), part["basis"], color=colour)
    refs = [("behaviour policy", section["references"].get("linear_discrete"), "black")]
    refs += [(f"rollout step, H = {d['decision_period']}", d["improved"], "tab:red")
             for d in section.get("rollout", ()) if d.get("decision_period") == 1]
    for name, ref, colour in refs:
        if ref is not None:
            rate_ax.axhline(ref["rate"]["rate"], color=colour, ls="--", lw=1, label=name)
            steps_ax.axhline(ref["steps"]["mean"], color=colour, ls="--", lw=1)
    rate_ax.set(xlabel="training episodes", ylabel="greedy success", ylim=(-0.03, 1.03))
    steps_ax.set(xlabel="training episodes",
                 ylabel=f"steps of the successful episodes (success >= {STEPS_FROM})")
    basis_ax.set(xlabel="training episodes", ylabel="basis size (mean over seeds)")
    for ax in (rate_ax, steps_ax, basis_ax):
        ax.grid(alpha=0.3)
    rate_ax.legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    return fig
