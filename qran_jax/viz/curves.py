"""Learning curves of a run with ``experiment.eval_at`` (``qran plot --figure curve``): the
learned controllers' greedy success and steps on the shared poses against training episodes,
with 95% bootstrap bands over seeds, the run's other controllers as references (they do not
learn), and the basis size per episode (the neuron curve of Fig. 4b, for any learner).
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from qran_jax.run.agent import LEARNED
from qran_jax.viz.plots import (
    CONTROLLER_NAME,
    CONTROLLER_STYLE,
    PlotError,
    load_arrays,
    seed_band,
)

FIGURE = "curve"  # `qran plot --figure curve`


def curve_points(arrays: Mapping[str, np.ndarray], config_dict: Mapping[str, Any],
                 controller: str, condition: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(episodes [K + 1], success [S, K + 1, P], steps [S, K + 1, P]) of a learned controller:
    the ``eval_at`` points, then the end of training (the run's own evaluation)."""
    exp = config_dict.get("experiment") or {}
    episodes = np.asarray([*exp.get("eval_at", ()), exp.get("train_episodes", 0)])
    success = np.concatenate([arrays[f"curve_{controller}_success"][condition],
                              arrays[f"eval_{controller}_success"][condition][:, None]], axis=1)
    steps = np.concatenate([arrays[f"curve_{controller}_steps"][condition],
                            arrays[f"eval_{controller}_steps"][condition][:, None]], axis=1)
    return episodes, success.astype(float), steps.astype(float)


def _references(ax_rate, ax_steps, arrays, controllers, condition) -> None:
    """The run's controllers that do not learn, as horizontal lines at their evaluation."""
    for c in controllers:
        success = np.asarray(arrays[f"eval_{c}_success"][condition], float)
        steps = np.where(success > 0, arrays[f"eval_{c}_steps"][condition], np.nan)
        colour, style = CONTROLLER_STYLE.get(c, ("tab:gray", "--"))
        label = CONTROLLER_NAME.get(c, c)
        ax_rate.axhline(success.mean(), color=colour, ls=style, lw=1, label=label)
        if np.isfinite(steps).any():
            ax_steps.axhline(np.nanmean(steps), color=colour, ls=style, lw=1, label=label)


def _learned_name(controller: str, config_dict: Mapping[str, Any]) -> str:
    """A learned controller's legend name, with its learner where it is not the RAN."""
    approximator = (config_dict.get("qlearning") or {}).get("approximator", "ran")
    name = CONTROLLER_NAME.get(controller, controller)
    return name if approximator == "ran" else f"{name} ({approximator} learner)"


def curve_figure(arrays: Mapping[str, np.ndarray], config_dict: Mapping[str, Any],
                 condition: int = 0, title: str = "") -> Figure:
    """Success and steps of the learned controllers against training episodes, with the
    references, and the basis size per training episode.

    Raises:
      PlotError: the run has no learning-curve arrays (no ``experiment.eval_at``).
    """
    learned = [c for c in LEARNED if f"curve_{c}_success" in arrays]
    if not learned:
        raise PlotError("the run has no learning curve: run it with experiment.eval_at = "
                        "[episodes, ...] (docs/outputs.md, 'Learning curves')")
    fig = Figure(figsize=(13, 3.8))
    ax_rate, ax_steps, ax_size = fig.subplots(1, 3)
    for c in learned:
        episodes, success, steps = curve_points(arrays, config_dict, c, condition)
        colour, style = CONTROLLER_STYLE.get(c, ("tab:red", "-"))
        centre, lo, hi = seed_band(success.mean(axis=2))
        ax_rate.plot(episodes, centre, color=colour, ls=style, marker="o",
                     label=_learned_name(c, config_dict))
        ax_rate.fill_between(episodes, lo, hi, color=colour, alpha=0.2)
        per_seed = np.where(success > 0, steps, np.nan)
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # a seed with no success there
            per_seed = np.nanmean(per_seed, axis=2)
        centre, lo, hi = seed_band(per_seed, "nanmean")
        ax_steps.plot(episodes, centre, color=colour, ls=style, marker="o")
        ax_steps.fill_between(episodes, lo, hi, color=colour, alpha=0.2)
    others = [k[len("eval_"):-len("_success")] for k in arrays
              if k.startswith("eval_") and k.endswith("_success")]
    _references(ax_rate, ax_steps, arrays, [c for c in others if c not in learned], condition)
    size = np.asarray(arrays["train_neurons"][condition], float)
    centre, lo, hi = seed_band(size)
    x = np.arange(1, size.shape[1] + 1)
    ax_size.plot(x, centre, color="tab:red")
    ax_size.fill_between(x, lo, hi, color="tab:red", alpha=0.2)
    ax_rate.set(xlabel="training episodes", ylabel="greedy success rate", ylim=(-0.02, 1.02))
    ax_steps.set(xlabel="training episodes", ylabel="steps to the goal (successes)")
    ax_size.set(xlabel="training episode", ylabel="neurons / basis functions in use")
    ax_rate.legend(fontsize=7, loc="best")
    fig.suptitle(title or "Learning curves (95% bands over seeds)")
    fig.tight_layout()
    return fig


def draw(run_dir: str | os.PathLike, condition: int = 0) -> Figure:
    """``qran plot RUN_DIR --figure curve``.

    Raises:
      PlotError: no such run, a condition out of range, or no learning curve.
    """
    arrays, config_dict = load_arrays(run_dir)
    n_cond = np.asarray(arrays["train_success"]).shape[0]
    if not 0 <= condition < n_cond:
        raise PlotError(f"--condition {condition} out of range; allowed: 0..{n_cond - 1}")
    return curve_figure(arrays, config_dict, condition, f"Run {Path(run_dir).name!r}: learning "
                        "curves (95% bands over seeds)")
