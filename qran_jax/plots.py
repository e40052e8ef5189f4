"""Figures of a finished run, drawn from its files (metrics.npz arrays and config.json's dict).

Figure functions take arrays and return a ``matplotlib.figure.Figure``; ``save`` writes one
atomically. Nothing here runs the engine: a figure reads what ``qran run`` wrote
(docs/outputs.md names the arrays).
"""

from __future__ import annotations

import itertools
import os
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # headless; figures are built as ``Figure`` objects, never through pyplot

import numpy as np  # noqa: E402
from matplotlib.colors import ListedColormap  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

POLICY_ARRAYS = ("policy_q_grid", "policy_grid_alpha_deg", "policy_grid_beta_deg",
                 "policy_agreement")
DEFAULT_GAINS = (0.25, 0.35)  # K_alpha, K_beta of eq. (15), 1/s, where config.json has none
MAX_SEEDS = 4  # rows of the policy figure


def condition_labels(config_dict: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Each condition's sweep values, in the order of metrics.npz (the sweep's cartesian product
    in config.json's key order, as ``config.conditions`` builds it)."""
    sweep = config_dict.get("sweep") or {}
    keys = list(sweep)
    return [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*sweep.values())]


def controller_gains(config_dict: Mapping[str, Any], condition: int = 0) -> tuple[float, float]:
    """(K_alpha, K_beta) of the linear prior (eq. 15, 1/s) for ``condition``: config.json's
    ``controller`` section, overridden by swept values; 0.25 and 0.35 if absent."""
    section = dict(config_dict.get("controller") or {})
    labels = condition_labels(config_dict)
    if condition < len(labels):
        section.update({k.partition(".")[2]: v for k, v in labels[condition].items()
                        if k.startswith("controller.")})
    return (float(section.get("k_alpha", DEFAULT_GAINS[0])),
            float(section.get("k_beta", DEFAULT_GAINS[1])))


def _action_names(config_dict: Mapping[str, Any], condition: int, n_actions: int) -> list[str]:
    """The condition's actions as "+8 deg/s" (config.json's qlearning section, swept values
    first), or "action i" where config.json does not say."""
    actions = (config_dict.get("qlearning") or {}).get("actions")
    labels = condition_labels(config_dict)
    if condition < len(labels) and "qlearning.actions" in labels[condition]:
        actions = labels[condition]["qlearning.actions"]
    if actions is None or len(actions) != n_actions:
        return [f"action {i}" for i in range(n_actions)]
    return [f"{float(a):+g} deg/s" for a in actions]


def _grid_axis(arrays: Mapping[str, np.ndarray], name: str, condition: int) -> np.ndarray:
    grid = np.asarray(arrays[name])
    return grid if grid.ndim == 1 else grid[condition]


def switching_line(ax, k_alpha: float, k_beta: float, alpha_lim: float, beta_lim: float):
    """Draws the prior's switching line ``k_alpha alpha + k_beta beta = 0`` (deg) on ``ax``.

    Returns:
      The ``Line2D``, or None when both gains are zero (no line).
    """
    if k_beta != 0.0:
        a = np.array([-alpha_lim, alpha_lim])
        b = -k_alpha * a / k_beta
    elif k_alpha != 0.0:
        a, b = np.zeros(2), np.array([-beta_lim, beta_lim])
    else:
        return None
    (line,) = ax.plot(a, b, color="black", lw=1.5, ls="--",
                      label=rf"prior switch: {k_alpha:g}$\alpha$ + {k_beta:g}$\beta$ = 0")
    return line


def policy_figure(arrays: Mapping[str, np.ndarray], config_dict: Mapping[str, Any],
                  condition: int = 0, seeds: Sequence[int] | None = None,
                  run_name: str | None = None) -> Figure:
    """The greedy policy (eq. 4) of trained Q-RAN nets over (alpha_hat, beta_hat), one row a seed.

    Left: the greedy action on the probe grid (discrete colours, legend in deg/s) with the linear
    prior's switching line (eq. 15) over it. Right: Q(s, a_last) - Q(s, a_first), diverging.

    Args:
      arrays: metrics.npz's arrays (``policy_*``; docs/outputs.md).
      config_dict: config.json's content (gains, action set, sweep labels, run name).
      condition: index into the leading condition axis.
      seeds: trajectory-seed indices to draw (default: the first ``MAX_SEEDS``).
      run_name: the suptitle's run name (default: config.json's ``experiment.name``).

    Raises:
      KeyError: a policy array is missing; IndexError: ``condition`` or a seed is out of range.
    """
    missing = [n for n in POLICY_ARRAYS if n not in arrays]
    if missing:
        raise KeyError(f"no {', '.join(missing)} in the arrays")
    q_all = np.asarray(arrays["policy_q_grid"])
    if not 0 <= condition < q_all.shape[0]:
        raise IndexError(f"condition {condition} out of range [0, {q_all.shape[0]})")
    seeds = list(range(min(MAX_SEEDS, q_all.shape[1]))) if seeds is None else list(seeds)
    if not seeds or not all(0 <= s < q_all.shape[1] for s in seeds):
        raise IndexError(f"seeds {seeds} not among the {q_all.shape[1]} with a saved Q grid")
    alpha = _grid_axis(arrays, "policy_grid_alpha_deg", condition)
    beta = _grid_axis(arrays, "policy_grid_beta_deg", condition)
    agree = np.asarray(arrays["policy_agreement"])[condition]
    k_alpha, k_beta = controller_gains(config_dict, condition)
    q_cond = q_all[condition]
    n_act = int(np.sum(np.isfinite(q_cond[0, 0, 0])))  # NaN pads a smaller action set
    actions = _action_names(config_dict, condition, n_act)
    cmap = ListedColormap(matplotlib.colormaps["coolwarm" if n_act == 2 else "viridis"](
        np.linspace(0.0, 1.0, n_act)))
    extent = (alpha[0], alpha[-1], beta[0], beta[-1])

    fig = Figure(figsize=(11.0, 3.9 * len(seeds) + 0.9), layout="constrained")
    axes = fig.subplots(len(seeds), 2, squeeze=False)
    for row, seed in zip(axes, seeds, strict=True):
        q = q_cond[seed][..., :n_act]  # [G alpha, G beta, A]
        greedy = np.argmax(q, axis=-1)
        left, right = row
        left.imshow(greedy.T, origin="lower", extent=extent, aspect="auto", cmap=cmap,
                    vmin=-0.5, vmax=n_act - 0.5, interpolation="nearest")
        line = switching_line(left, k_alpha, k_beta, abs(alpha[0]), abs(beta[0]))
        left.set_xlim(extent[:2])
        left.set_ylim(extent[2:])
        share = agree[seed] if seed < agree.shape[0] else np.nan
        agreement = f"{share:.2f}" if np.isfinite(share) else "n/a (no visited states)"
        left.set_title(f"seed {seed}: greedy action (agreement with prior {agreement})",
                       fontsize="medium")

        diff = q[..., -1] - q[..., 0]
        vmax = float(np.nanmax(np.abs(diff))) if np.isfinite(diff).any() else 0.0
        vmax = vmax if vmax > 0 else 1.0
        img = right.imshow(diff.T, origin="lower", extent=extent, aspect="auto", cmap="RdBu_r",
                           vmin=-vmax, vmax=vmax, interpolation="nearest")
        fig.colorbar(img, ax=right, label="Q difference")
        right.set_title(f"seed {seed}: Q(s, {actions[-1]}) - Q(s, {actions[0]})",
                        fontsize="medium")
        for ax in row:
            ax.set_xlabel("alpha_hat (deg)")
            ax.set_ylabel("beta_hat (deg)")
    handles = [Patch(color=cmap(i), label=f"greedy {a}") for i, a in enumerate(actions)]
    fig.legend(handles=handles + ([line] if line is not None else []), loc="outside lower center",
               ncols=len(handles) + 1, fontsize="small", frameon=False)
    name = run_name or (config_dict.get("experiment") or {}).get("name", "run")
    labels = condition_labels(config_dict)
    what = ", ".join(f"{k}={v}" for k, v in labels[condition].items()) if condition < len(
        labels) else ""
    fig.suptitle(f"Run {name!r}, condition {condition}{': ' + what if what else ''}: "
                 "greedy Q-RAN policy (eq. 4) vs the linear prior (eq. 15)")
    return fig


def save(fig: Figure, path: str | os.PathLike) -> Path:
    """Writes ``fig`` to ``path`` atomically (a temporary sibling, then ``os.replace``).

    The format follows the suffix (png if none). Returns the path written.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fmt = path.suffix.lstrip(".") or "png"
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.tmp-", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            fig.savefig(f, format=fmt, dpi=110)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
