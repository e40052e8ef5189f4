"""Figures of a finished run, drawn from its files (metrics.npz arrays and config.json's dict).

Figure functions take arrays and return a ``matplotlib.figure.Figure``; ``save`` writes one
atomically. Nothing here runs the engine: a figure reads what ``qran run`` wrote
(docs/outputs.md names the arrays). ``draw(run_dir, figure)`` is ``qran plot``: it loads a run
directory and draws one of ``FIGURES`` (learning curves, neurons and examples, trajectories,
alpha / beta / v_rot profiles with chattering, the policy, success against swept fields).
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # headless; figures are built as ``Figure`` objects, never through pyplot

import numpy as np  # noqa: E402
from matplotlib.colors import ListedColormap  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Circle, Patch, Rectangle  # noqa: E402

from qran_jax.base import stats  # noqa: E402
from qran_jax.run import results  # noqa: E402
from qran_jax.run.atomic import atomic_file  # noqa: E402
from qran_jax.study import calibration, claims, measures

POLICY_ARRAYS = ("policy_q_grid", "policy_grid_alpha_deg", "policy_grid_beta_deg",
                 "policy_agreement")
DEFAULT_GAINS = (0.25, 0.35)  # K_alpha, K_beta of eq. (15), 1/s, where config.json has none
MAX_SEEDS = 4  # rows of the policy figure


def controller_gains(config_dict: Mapping[str, Any], condition: int = 0) -> tuple[float, float]:
    """(K_alpha, K_beta) of the linear prior (eq. 15, 1/s) for ``condition``: config.json's
    ``controller`` section, overridden by swept values; 0.25 and 0.35 if absent."""
    section = dict(config_dict.get("controller") or {})
    labels = results.condition_labels(config_dict)
    if condition < len(labels):
        section.update({k.partition(".")[2]: v for k, v in labels[condition].items()
                        if k.startswith("controller.")})
    return (float(section.get("k_alpha", DEFAULT_GAINS[0])),
            float(section.get("k_beta", DEFAULT_GAINS[1])))


def _action_names(config_dict: Mapping[str, Any], condition: int, n_actions: int) -> list[str]:
    """The condition's actions as "+8 deg/s" (config.json's qlearning section, swept values
    first), or "action i" where config.json does not say."""
    actions = (config_dict.get("qlearning") or {}).get("actions")
    labels = results.condition_labels(config_dict)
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
    labels = results.condition_labels(config_dict)
    what = ", ".join(f"{k}={v}" for k, v in labels[condition].items()) if condition < len(
        labels) else ""
    fig.suptitle(f"Run {name!r}, condition {condition}{': ' + what if what else ''}: "
                 "greedy Q-RAN policy (eq. 4) vs the linear prior (eq. 15)")
    return fig


def save(fig: Figure, path: str | os.PathLike) -> Path:
    """Writes ``fig`` to ``path`` atomically (``atomic.atomic_file``).

    The format follows the suffix (png if none). Returns the path written.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fmt = path.suffix.lstrip(".") or "png"
    with atomic_file(path) as tmp:
        fig.savefig(tmp, format=fmt, dpi=110)
    return path


# ---------------------------------------------------------------------------------------------
# Figures of ``qran reproduce`` (and of any ``qran run`` directory).

FIGURES = ("learning", "neurons", "trajectories", "profiles", "policy", "sweep")
FIG_BOOT = 500  # bootstrap resamples of the learning-curve bands
CONTROLLER_STYLE = {"linear": ("tab:green", "-."), "ran": ("black", "--"),
                    "qran": ("tab:red", "-"), "linear_discrete": ("tab:olive", ":"),
                    "ran_discrete": ("tab:gray", ":"), "qran_fallback": ("tab:purple", "-"),
                    "qran_spibb": ("tab:brown", "-")}
CONTROLLER_NAME = {"linear": "linear (eq. 15)", "ran": "RAN (supervised)", "qran": "Q-RAN",
                   "linear_discrete": "linear, discretized (behaviour)",
                   "ran_discrete": "RAN, discretized (behaviour)",
                   "qran_fallback": "Q-RAN falling back on the prior",
                   "qran_spibb": "Q-RAN with SPIBB (the prior where data are few)"}


class PlotError(ValueError):
    """Bad input to ``draw`` (missing files or arrays, a condition out of range): one line."""


def iqm(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """Interquartile mean (the mean of the middle 50%, as rliable's aggregate)."""
    from scipy.stats import trim_mean

    return trim_mean(x, 0.25, axis=axis)


def seed_band(values: np.ndarray, stat: str = "mean", level: float = 0.95,
              n_boot: int = FIG_BOOT) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-episode statistic over seeds with a percentile-bootstrap band (resampling seeds).

    Args:
      values: [S, E] one value per seed and episode.
      stat: "mean", "iqm", or "nanmean" (seeds with NaN at an episode, e.g. no successful
        episode to count steps of, left out there; NaN where no seed has a value).

    Returns:
      (centre, low, high), [E] each.
    """
    values = np.asarray(values, float)
    f = {"mean": lambda x, axis: np.mean(x, axis=axis), "iqm": iqm,
         "nanmean": lambda x, axis: np.nanmean(x, axis=axis)}[stat]
    quantile = np.nanquantile if stat == "nanmean" else np.quantile
    rng = np.random.default_rng(0)
    idx = rng.integers(0, values.shape[0], (n_boot, values.shape[0]))
    with warnings.catch_warnings():
        if stat == "nanmean":  # an episode where no resampled seed has a value: NaN, quietly
            warnings.simplefilter("ignore", RuntimeWarning)
        centre = f(values, 0)
        lo, hi = np.empty(values.shape[1]), np.empty(values.shape[1])
        for e in range(values.shape[1]):
            boots = f(values[idx, e], 1)
            lo[e], hi[e] = quantile(boots, [(1 - level) / 2, (1 + level) / 2])
    return centre, lo, hi


def condition_text(config_dict: Mapping[str, Any], condition: int) -> str:
    """"key=value, ..." of a condition's sweep labels ("" without a sweep)."""
    labels = results.condition_labels(config_dict)
    if condition >= len(labels):
        return ""
    return calibration.label_text(labels[condition])


def _n_conditions(arrays: Mapping[str, np.ndarray]) -> int:
    return int(np.asarray(arrays["train_success"]).shape[0])


def _check_condition(arrays: Mapping[str, np.ndarray], condition: int) -> None:
    n = _n_conditions(arrays)
    if not 0 <= condition < n:
        raise IndexError(f"condition {condition} out of range [0, {n})")


def learning_series(name: str, arrays: Mapping[str, np.ndarray],
                    config_dict: Mapping[str, Any]) -> list[tuple[str, dict[str, np.ndarray]]]:
    """One (label, train arrays [S, E]) per condition of a run, for the learning figures."""
    out = []
    n = _n_conditions(arrays)
    for c in range(n):
        what = condition_text(config_dict, c)
        label = f"{name}: {what}" if what and n > 1 else name
        out.append((label, {k: np.asarray(arrays[f"train_{k}"][c])
                            for k in ("success", "steps", "ret", "neurons", "examples")}))
    return out


def paper_marks(config_dict: Mapping[str, Any]) -> list[tuple[float, str]]:
    """The paper's episode counts to mark on a run's learning curves."""
    prior = (config_dict.get("qlearning") or {}).get("prior", "linear")
    if prior == "none":
        return [(claims.PAPER_FIRST_GOAL, "paper: first goal without a prior (30)")]
    return [(claims.PAPER_EPISODES, "paper: docking learned after 23 episodes")]


def learning_figure(series: Sequence[tuple[str, Mapping[str, np.ndarray]]],
                    marks: Sequence[tuple[float, str]] = (), title: str | None = None) -> Figure:
    """Learning curves, rliable style: per training episode, over seeds with 95% bootstrap bands.

    Panels: success rate (mean), steps (IQM), undiscounted return (IQM), and the share of seeds
    that have reached the goal at least once (mean).

    Args:
      series: (label, {"success", "steps", "ret"} [S, E] arrays) per curve.
      marks: (episode, label) vertical lines (the paper's numbers).
    """
    fig = Figure(figsize=(13.0, 8.0), layout="constrained")
    axes = fig.subplots(2, 2).ravel()
    panels = (("success", "mean", "success rate (mean over seeds)"),
              ("steps", "iqm", "episode length (IQM, steps)"),
              ("ret", "iqm", "undiscounted return (IQM)"),
              ("reached", "mean", "seeds that have reached the goal (share)"))
    colours = matplotlib.colormaps["tab10"]
    n_seeds = sorted({np.asarray(d["success"]).shape[0] for _, d in series})
    for i, (label, data) in enumerate(series):
        success = np.asarray(data["success"], bool)
        values = {"success": success.astype(float), "steps": np.asarray(data["steps"], float),
                  "ret": np.asarray(data["ret"], float),
                  "reached": np.maximum.accumulate(success, axis=1).astype(float)}
        episodes = np.arange(1, success.shape[1] + 1)
        for ax, (key, stat, _) in zip(axes, panels, strict=True):
            if success.shape[1] == 0:
                continue
            centre, lo, hi = seed_band(values[key], stat)
            ax.plot(episodes, centre, color=colours(i % 10), label=label, lw=1.6)
            ax.fill_between(episodes, lo, hi, color=colours(i % 10), alpha=0.2, lw=0)
    for ax, (_, _, ylabel) in zip(axes, panels, strict=True):
        ax.set_xlabel("training episode")
        ax.set_ylabel(ylabel)
        for j, (x, text) in enumerate(marks):
            ax.axvline(x, color=("black", "tab:purple", "tab:brown")[j % 3], ls=":", lw=1.2,
                       label=text)
        ax.grid(alpha=0.3)
    axes[0].set_ylim(-0.02, 1.02)
    axes[3].set_ylim(-0.02, 1.02)
    axes[0].legend(fontsize="small")
    fig.suptitle((title or "Learning curves") + f" ({'/'.join(map(str, n_seeds))} seeds, "
                 "95% bootstrap bands over seeds)")
    return fig


def neurons_figure(series: Sequence[tuple[str, Mapping[str, np.ndarray]]],
                   title: str | None = None) -> Figure:
    """Q-RAN neurons and training examples against episode (Fig. 4b), mean over seeds with 95%
    bootstrap bands; the paper's 263 neurons from about 10000 examples after 23 episodes marked."""
    fig = Figure(figsize=(12.0, 4.6), layout="constrained")
    axes = fig.subplots(1, 2)
    colours = matplotlib.colormaps["tab10"]
    n_seeds = sorted({np.asarray(d["neurons"]).shape[0] for _, d in series})
    for i, (label, data) in enumerate(series):
        for ax, key in zip(axes, ("neurons", "examples"), strict=True):
            values = np.asarray(data[key], float)
            if values.shape[1] == 0:
                continue
            episodes = np.arange(1, values.shape[1] + 1)
            centre, lo, hi = seed_band(values)
            ax.plot(episodes, centre, color=colours(i % 10), label=label, lw=1.6)
            ax.fill_between(episodes, lo, hi, color=colours(i % 10), alpha=0.2, lw=0)
    for ax, key, value, unit in ((axes[0], "neurons", claims.PAPER_NEURONS, "neurons"),
                                 (axes[1], "examples", claims.PAPER_EXAMPLES, "examples")):
        ax.plot([claims.PAPER_EPISODES], [value], marker="s", color="black", ls="none",
                label=f"paper: {value} {unit} after {claims.PAPER_EPISODES} episodes")
        ax.set_xlabel("training episode")
        ax.set_ylabel(f"{'hidden neurons' if key == 'neurons' else 'training examples'} "
                      f"(count)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small")
    fig.suptitle((title or "Q-RAN growth (Fig. 4b)") + f" ({'/'.join(map(str, n_seeds))} seeds,"
                 " mean with 95% bootstrap bands)")
    return fig


def trajectory_controllers(arrays: Mapping[str, np.ndarray]) -> list[str]:
    names = [k[len("traj_"):] for k in arrays
             if k.startswith("traj_") and not k.endswith("_mask") and k != "traj_fields"]
    order = [c for c in ("linear", "ran", "qran") if c in names]
    return order + sorted(set(names) - set(order))


def _draw_table(ax, env: Mapping[str, Any]) -> list:
    """The table (top shaded, edge line), the can and the goal point, mm (docs/conventions.md)."""
    edge = -1e3 * float(env.get("can_to_edge_m", 0.06))
    half = 500.0 * float(env.get("stripe_length_m", 1.2))
    radius = 500.0 * float(env.get("can_diameter_m", 0.066))
    goal = -1e3 * float(env.get("gripper_reach_m", 0.30))
    ax.add_patch(Rectangle((edge, -half), 400.0, 2 * half, color="0.85", zorder=0))
    (edge_line,) = ax.plot([edge, edge], [-half, half], color="tab:red", lw=2.5,
                           label="table edge (red stripe)")
    ax.add_patch(Circle((0.0, 0.0), radius, color="tab:green", zorder=3))
    can = Patch(color="tab:green", label="can")
    (goal_mark,) = ax.plot([goal], [0.0], marker="+", color="black", ms=10, ls="none",
                           label="goal (axle centre)")
    return [edge_line, can, goal_mark]


def trajectories_figure(arrays: Mapping[str, np.ndarray], config_dict: Mapping[str, Any],
                        condition: int = 0, seed: int = 0,
                        controllers: Sequence[str] | None = None,
                        title: str | None = None) -> Figure:
    """Evaluation trajectories (x, y in mm) of each controller from every shared start pose of
    one trajectory seed (Figs. 4a, 7, 8), with the table edge, the can and the goal point.

    Raises:
      KeyError: no trajectories were saved; IndexError: condition or seed out of range.
    """
    _check_condition(arrays, condition)
    controllers = list(controllers or trajectory_controllers(arrays))
    if not controllers:
        raise KeyError("no traj_* arrays")
    n_traj = np.asarray(arrays[f"traj_{controllers[0]}"]).shape[1]
    if not 0 <= seed < n_traj:
        raise IndexError(f"seed {seed} not among the {n_traj} trajectory seeds")
    env = results.section(config_dict, "env", condition)
    xy = np.concatenate([np.asarray(arrays[f"traj_{n}"][condition, seed])[..., :2][
        np.asarray(arrays[f"traj_{n}_mask"][condition, seed], bool)] for n in controllers]
        + [np.array([[-1e3 * float(env.get("can_to_edge_m", 0.06)) + 400.0,
                      500.0 * float(env.get("stripe_length_m", 1.2))], [0.0, -600.0]])])
    span = np.ptp(xy, axis=0) + 1.0
    height = float(np.clip(5.0 * span[1] / span[0], 2.5, 6.0)) + 1.6  # equal aspect, no gaps
    fig = Figure(figsize=(5.2 * len(controllers), height), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, len(controllers), sharex=True, sharey=True))
    colours = matplotlib.colormaps["viridis"]
    handles = []
    for ax, name in zip(axes, controllers, strict=True):
        traj = np.asarray(arrays[f"traj_{name}"][condition, seed])
        mask = np.asarray(arrays[f"traj_{name}_mask"][condition, seed], bool)
        success = np.asarray(arrays[f"eval_{name}_success"][condition, seed], bool)
        n_pose = traj.shape[0]
        handles = _draw_table(ax, env)
        for p in range(n_pose):
            xy = traj[p][mask[p], :2]
            if not len(xy):
                continue
            colour = colours(p / max(n_pose - 1, 1))
            ax.plot(xy[:, 0], xy[:, 1], color=colour, lw=1.0, ls="-" if success[p] else "--")
            ax.plot(xy[-1, 0], xy[-1, 1], marker="o" if success[p] else "x", color=colour,
                    ms=5, ls="none")
        ax.set_title(f"{CONTROLLER_NAME.get(name, name)}: {int(success.sum())}/{n_pose} docked",
                     fontsize="medium")
        ax.set_xlabel("x (mm)")
        ax.set_aspect("equal", adjustable="box")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("y (mm)")
    marks = [matplotlib.lines.Line2D([], [], color="0.3", marker="o", ls="-", label="docked"),
             matplotlib.lines.Line2D([], [], color="0.3", marker="x", ls="--", label="failed")]
    fig.legend(handles=handles + marks, loc="outside lower center", ncols=5, fontsize="small",
               frameon=False)
    what = condition_text(config_dict, condition)
    n_seeds = np.asarray(arrays["train_success"]).shape[1]
    fig.suptitle((title or "Evaluation trajectories") + f": trajectory seed {seed} of "
                 f"{n_seeds} seeds, {n_traj} recorded{', ' + what if what else ''}")
    return fig


def _pick_pose(arrays, controllers, condition, seed) -> int:
    ok = np.ones(np.asarray(arrays[f"eval_{controllers[0]}_success"]).shape[-1], bool)
    for name in controllers:
        ok &= np.asarray(arrays[f"eval_{name}_success"][condition, seed], bool)
    return int(np.argmax(ok)) if ok.any() else 0


def profiles_figure(arrays: Mapping[str, np.ndarray], config_dict: Mapping[str, Any],
                    condition: int = 0, seed: int = 0, pose: int | None = None,
                    window: int = measures.CHATTER_WINDOW, title: str | None = None) -> Figure:
    """alpha, beta and v_rot against step for one episode of each controller (Fig. 5), and the
    chattering measure over every recorded episode: the distribution of the sign changes of
    v_rot and of beta over the last ``window`` steps.

    The episode is the first shared pose from which every controller docked (else pose 0);
    its last ``window`` steps are shaded, and the paper's steps 415-450 (Fig. 5a) are marked.
    """
    _check_condition(arrays, condition)
    controllers = trajectory_controllers(arrays)
    if not controllers:
        raise KeyError("no traj_* arrays")
    n_traj = np.asarray(arrays[f"traj_{controllers[0]}"]).shape[1]
    if not 0 <= seed < n_traj:
        raise IndexError(f"seed {seed} not among the {n_traj} trajectory seeds")
    pose = _pick_pose(arrays, controllers, condition, seed) if pose is None else pose
    fig = Figure(figsize=(4.8 * len(controllers), 11.0), layout="constrained")
    axes = fig.subplots(4, len(controllers), squeeze=False)
    rows = ((3, "alpha (deg)"), (4, "beta (deg)"), (5, "v_rot (deg/s)"))
    n_eps = 0
    for j, name in enumerate(controllers):
        traj = np.asarray(arrays[f"traj_{name}"][condition])
        mask = np.asarray(arrays[f"traj_{name}_mask"][condition], bool)
        one, m = traj[seed, pose], mask[seed, pose]
        steps = np.arange(1, int(m.sum()) + 1)
        colour, ls = CONTROLLER_STYLE.get(name, ("tab:blue", "-"))
        for i, (col, label) in enumerate(rows):
            ax = axes[i, j]
            ax.plot(steps, one[m, col], color=colour, ls=ls, lw=1.0)
            ax.axhline(0.0, color="0.5", lw=0.6)
            if steps.size:
                ax.axvspan(max(steps[-1] - window, 0) + 0.5, steps[-1] + 0.5, color="tab:orange",
                           alpha=0.2, lw=0, label=f"last {window} steps")
            if name == "linear":
                ax.axvline(415, color="grey", ls=":", lw=1.0)
                ax.axvline(450, color="grey", ls=":", lw=1.0, label="paper: chattering, steps "
                           "415-450 (Fig. 5a)")
            ax.set_xlabel("step")
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
        axes[0, j].set_title(f"{CONTROLLER_NAME.get(name, name)}, pose {pose}", fontsize="medium")
        axes[0, j].legend(fontsize="x-small", loc="upper right")
        v = measures.sign_changes(traj[..., 5], mask, window).ravel()
        b = measures.sign_changes(traj[..., 4], mask, window).ravel()
        n_eps = v.size
        top = int(max(v.max(initial=0), b.max(initial=0)))
        bins = np.arange(-0.5, top + 1.5)
        ax = axes[3, j]
        ax.hist([v, b], bins=bins, label=[f"v_rot (mean {v.mean():.1f})",
                                          f"beta (mean {b.mean():.1f})"],
                color=[colour, "0.5"])
        ax.set_xlabel(f"sign changes over the last {window} steps (count)")
        ax.set_ylabel("episodes (count)")
        ax.legend(fontsize="small")
        ax.grid(alpha=0.3)
    what = condition_text(config_dict, condition)
    n_seeds = np.asarray(arrays["train_success"]).shape[1]
    fig.suptitle((title or "State and action profiles (Fig. 5)") + f": seed {seed} of {n_seeds};"
                 f" chattering over {n_eps} recorded episodes per controller"
                 f"{', ' + what if what else ''}")
    return fig


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def sweep_figure(arrays: Mapping[str, np.ndarray], config_dict: Mapping[str, Any],
                 title: str | None = None) -> Figure:
    """Success rate and steps of each evaluated controller against each swept field (95%
    bootstrap intervals over seeds); one line per combination of the other fields.

    Raises:
      KeyError: config.json has no sweep.
    """
    sweep = config_dict.get("sweep") or {}
    if not sweep:
        raise KeyError("no sweep in config.json")
    labels = results.condition_labels(config_dict)
    ctrls = [k[len("eval_"):-len("_success")] for k in arrays
             if k.startswith("eval_") and k.endswith("_success")]
    fig = Figure(figsize=(11.0, 4.2 * len(sweep)), layout="constrained")
    axes = fig.subplots(len(sweep), 2, squeeze=False)
    colours = matplotlib.colormaps["tab10"]
    for row, (key, values) in zip(axes, sweep.items(), strict=True):
        numeric = all(_is_number(v) for v in values)
        xs = [float(v) for v in values] if numeric else list(range(len(values)))
        others: dict[str, list[int]] = {}
        for c, lab in enumerate(labels):
            rest = {k: v for k, v in lab.items() if k != key}
            others.setdefault(calibration.label_text(rest), []).append(c)
        line = 0
        for rest_text, conds in others.items():
            for name in ctrls:
                rate, rlo, rhi, mean, mlo, mhi = ([] for _ in range(6))
                for c in conds:
                    s = np.asarray(arrays[f"eval_{name}_success"][c], bool)
                    t = np.asarray(arrays[f"eval_{name}_steps"][c], float)
                    r = stats.bootstrap_ratio_ci(s.sum(1), np.full(s.shape[0], s.shape[1]))
                    m = stats.bootstrap_ratio_ci(np.where(s, t, 0).sum(1), s.sum(1))
                    for lst, v in zip((rate, rlo, rhi, mean, mlo, mhi), (*r, *m), strict=True):
                        lst.append(v)
                x = [xs[values.index(labels[c][key])] for c in conds]
                label = CONTROLLER_NAME.get(name, name) + (f" ({rest_text})" if rest_text else "")
                for ax, (y, lo, hi) in zip(row, ((rate, rlo, rhi), (mean, mlo, mhi)), strict=True):
                    y, lo, hi = (np.asarray(a, float) for a in (y, lo, hi))
                    ax.errorbar(x, y, yerr=[y - lo, hi - y], marker="o", capsize=4,
                                color=colours(line % 10), label=label)
                line += 1
        for ax, ylabel in zip(row, ("success rate", "steps to the goal (successful, steps)"),
                              strict=True):
            ax.set_xlabel(calibration.axis_label(key))
            ax.set_ylabel(ylabel)
            if not numeric:
                ax.set_xticks(xs, [calibration.format_value(v) for v in values])
            ax.grid(alpha=0.3)
        row[0].set_ylim(-0.02, 1.02)
        row[0].legend(fontsize="small")
    n_seeds = np.asarray(arrays["train_success"]).shape[1]
    n_poses = next((np.asarray(arrays[f"eval_{c}_success"]).shape[2] for c in ctrls), 0)
    fig.suptitle((title or "Sweep") + f": {n_seeds} seeds x {n_poses} poses per condition, "
                 "95% bootstrap intervals over seeds")
    return fig


def load_arrays(run_dir: str | os.PathLike) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """metrics.npz's arrays and config.json's dict of a run directory.

    Raises:
      PlotError: the directory or one of the two files is missing.
    """
    try:
        run = results.load_run(run_dir)
    except results.RunDirError as err:  # the same one-line messages, as the plotting error
        raise PlotError(str(err)) from None
    return run.arrays, run.config


def draw(run_dir: str | os.PathLike, figure: str, condition: int = 0) -> Figure:
    """``qran plot``: one of ``FIGURES`` from a saved run directory, without recomputing.

    Raises:
      PlotError: bad input (no such directory or file, arrays the figure needs are missing, a
        condition out of range, a sweep figure of a run without a sweep); one line.
    """
    if figure not in FIGURES:
        raise PlotError(f"unknown figure {figure!r}; allowed: {', '.join(FIGURES)}")
    run_dir = Path(run_dir)
    arrays, config_dict = load_arrays(run_dir)
    name = run_dir.name
    if figure == "policy":
        missing = [n for n in POLICY_ARRAYS if n not in arrays]
        if missing:
            raise PlotError(f"{run_dir / 'metrics.npz'} has no policy arrays "
                            f"({', '.join(missing)}); rerun it with this version of `qran run`")
        n_cond, n_seeds = arrays["policy_q_grid"].shape[:2]
        if not 0 <= condition < n_cond:
            raise PlotError(f"--condition {condition} out of range; allowed: 0 to {n_cond - 1}")
        if n_seeds == 0:
            raise PlotError(f"{run_dir} saved no Q grid (experiment.trajectory_seeds = 0)")
        return policy_figure(arrays, config_dict, condition, run_name=name)
    if "train_success" not in arrays:
        raise PlotError(f"{run_dir / 'metrics.npz'} has no train_success array")
    n_cond = _n_conditions(arrays)
    if not 0 <= condition < n_cond:
        raise PlotError(f"--condition {condition} out of range; allowed: 0 to {n_cond - 1}")
    if figure in ("learning", "neurons"):
        if np.asarray(arrays["train_success"]).shape[2] == 0:
            raise PlotError(f"{run_dir} has no training episodes (experiment.train_episodes = 0)")
        series = learning_series(name, arrays, config_dict)
        if figure == "learning":
            return learning_figure(series, paper_marks(config_dict), f"Run {name!r}")
        return neurons_figure(series, f"Run {name!r}: Q-RAN growth (Fig. 4b)")
    if figure in ("trajectories", "profiles"):
        ctrls = trajectory_controllers(arrays)
        if not ctrls or np.asarray(arrays[f"traj_{ctrls[0]}"]).shape[1] == 0:
            raise PlotError(f"{run_dir} saved no trajectories (experiment.trajectory_seeds = 0)")
        fn = trajectories_figure if figure == "trajectories" else profiles_figure
        return fn(arrays, config_dict, condition, title=f"Run {name!r}")
    if not config_dict.get("sweep"):
        raise PlotError(f"{run_dir} is not a sweep run (config.json has no sweep)")
    return sweep_figure(arrays, config_dict, f"Run {name!r}")
