"""Summaries of a run and its files on disk: config.json, metrics.npz, summary.json, written
(``write_run``) and read back (``load_run``: a ``RunData``, what ``qran plot`` and the report read).

An output directory is written whole or not at all: files go to a temporary sibling directory that
is renamed into place at the end, so an interrupted run never leaves something that looks finished.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax
import numpy as np

from qran_jax.base import stats
from qran_jax.base.numfmt import bracket, number, value_ci
from qran_jax.run import cpu_target
from qran_jax.run.assembly import Results
from qran_jax.run.atomic import atomic_dir


def _eval_summary(success: np.ndarray, steps: np.ndarray) -> dict[str, Any]:
    """Success rate and steps-to-goal over seeds x poses ([S, P] arrays) with 95% CIs."""
    n_per_seed = np.full(success.shape[0], success.shape[1])
    rate, lo, hi = stats.bootstrap_ratio_ci(success.sum(1), n_per_seed)
    ok_steps = np.where(success, steps, 0)
    m, mlo, mhi = stats.bootstrap_ratio_ci(ok_steps.sum(1), success.sum(1))
    succ = steps[success]
    return {
        "success_rate": rate, "success_ci95": [lo, hi], "episodes": int(success.size),
        "successes": int(success.sum()),
        "steps_mean": m, "steps_std": float(succ.std()) if succ.size else float("nan"),
        "steps_ci95": [mlo, mhi],
    }


def _first_goal(success: np.ndarray) -> np.ndarray:
    """[S] 1-based index of each seed's first successful training episode, or 0 if none."""
    hit = success.any(1)
    return np.where(hit, success.argmax(1) + 1, 0)


def _train_summary(log) -> dict[str, Any]:
    """Training statistics of one condition; ``log`` fields are [S, E]."""
    success = np.asarray(log.success)
    if success.shape[1] == 0:
        return {"episodes": 0}
    first = _first_goal(success)
    tail = max(1, success.shape[1] // 10)
    neurons = np.asarray(log.neurons)[:, -1]
    examples = np.asarray(log.examples)[:, -1]
    reached = first[first > 0]
    return {
        "episodes": int(success.shape[1]),
        "final_neurons_mean": stats.bootstrap_mean_ci(neurons)[0],
        "final_neurons_ci95": list(stats.bootstrap_mean_ci(neurons)[1:]),
        "training_examples_mean": float(examples.mean()),
        "episodes_to_first_goal_median": float(np.median(reached)) if reached.size else None,
        "never_reached_goal_fraction": float(np.mean(first == 0)),
        "train_success_last_10pct": float(success[:, -tail:].mean()),
        "saturated_fraction": float(np.asarray(log.saturated)[:, -1].mean()),
        "diverged_fraction": float(np.asarray(log.diverged)[:, -1].mean()),
    }


def _mean_or_none(x: np.ndarray) -> float | None:
    """Mean of the finite entries of ``x``, or None where there is none."""
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(x.mean()) if x.size else None


def _probe_summary(probe: dict[str, np.ndarray], c: int) -> dict[str, Any]:
    """Condition ``c``'s probe statistics: mean over seeds of the outside-box share, mean over
    trajectory seeds of the greedy/prior agreement (None where undefined), and the health
    measures (``_health_summary``)."""
    if not probe:
        return {}
    agreement = probe["agreement"][c] if "agreement" in probe else np.zeros(0)
    return {"centres_outside_box_mean": _mean_or_none(probe["centres_outside"][c]),
            "policy_agreement_mean": _mean_or_none(agreement),
            **_health_summary(probe, c)}


HEALTH_MEANS = ("q_outside_grid", "max_abs_q", "q_outside_train", "max_abs_q_train", "failures",
                "failure_insertions")
HEALTH_FLAGS = ("centres_outside", "q_outside", "max_abs_q", "no_failure_insertion")


def _health_summary(probe: dict[str, np.ndarray], c: int) -> dict[str, Any]:
    """Condition ``c``'s health: ``health_return_bounds`` [lo, hi], ``health_<m>_mean`` (mean
    over seeds of the finite values) and ``health_<f>_flagged_fraction`` (share of seeds)."""
    if "return_bounds" not in probe:
        return {}
    out: dict[str, Any] = {"health_return_bounds": [float(v) for v in probe["return_bounds"][c]]}
    for name in HEALTH_MEANS:
        out[f"health_{name}_mean"] = _mean_or_none(probe[f"health_{name}"][c])
    for name in HEALTH_FLAGS:
        out[f"health_{name}_flagged_fraction"] = float(
            np.mean(probe[f"health_flag_{name}"][c]))
    return out


def json_safe(obj: Any) -> Any:
    """``obj`` with every non-finite float replaced by None (JSON has no NaN or Infinity)."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def summarize(results: Results) -> list[dict[str, Any]]:
    """One summary dict per condition (the content of summary.json)."""
    out = []
    for c, labels in enumerate(results.labels):
        out.append({
            "condition": c,
            "labels": labels,
            "eval": {name: _eval_summary(np.asarray(o.success[c]), np.asarray(o.steps[c]))
                     for name, o in results.eval.items()},
            "train": {**_train_summary(type(results.train)(*(f[c] for f in results.train))),
                      **_probe_summary(results.probe, c)},
        })
    return json_safe(out)


def metrics_arrays(results: Results) -> dict[str, np.ndarray]:
    """The arrays of metrics.npz (names and layout are documented in docs/outputs.md)."""
    arrays = {f"train_{k}": np.asarray(v) for k, v in results.train._asdict().items()}
    for name, o in results.eval.items():
        for k, v in o._asdict().items():
            arrays[f"eval_{name}_{k}"] = np.asarray(v)
    for name, (traj, mask) in results.trajectories.items():
        arrays[f"traj_{name}"] = traj.astype(np.float32)
        arrays[f"traj_{name}_mask"] = mask
    arrays["traj_fields"] = np.asarray(results.traj_fields)
    if results.probe:
        arrays.update(_probe_arrays(results.probe))
    arrays.update(net_arrays(results.nets))
    for name, o in (results.curves or {}).items():
        for k, v in o._asdict().items():
            arrays[f"curve_{name}_{k}"] = np.asarray(v)
    return arrays


# metrics.npz's ``trajnet_<prefix>_<leaf>``: the Q-network ("q") and the supervised net ("prior").
NET_PREFIXES = ("q", "prior")


def leaf_items(tree: Any) -> list[tuple[str, Any]]:
    """(name, leaf) of every leaf of a pytree, named by its path: ``centers``, ``params_0_1``."""
    return [(jax.tree_util.keystr(path, simple=True, separator="_"), leaf)
            for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]]


def net_arrays(nets: list[tuple[Any, Any]]) -> dict[str, np.ndarray]:
    """``trajnet_q_<leaf>`` and ``trajnet_prior_<leaf>`` [C, T, ...]: the trajectory seeds'
    nets (``Results.nets``), one array per pytree leaf.

    Compile groups may hold nets of other shapes or structures (a swept capacity, action set, Q
    form or approximator), so each leaf is stacked at its largest shape over the conditions,
    zero-padded; ``saved_net`` cuts a condition's own shape back out.
    """
    out = {}
    for i, prefix in enumerate(NET_PREFIXES):
        per_cond = [dict(leaf_items(pair[i])) for pair in nets]
        for name in dict.fromkeys(k for leaves in per_cond for k in leaves):
            out[f"trajnet_{prefix}_{name}"] = _stack_padded([leaves.get(name)
                                                             for leaves in per_cond])
    return out


def _stack_padded(parts: list[np.ndarray | None]) -> np.ndarray:
    """[C, T, ...] of per-condition [T, ...] arrays, zero-padded to the largest shape; a part of
    fewer axes gets leading axes of size 1 after T first, and a missing part (None) is zeros."""
    given = [np.asarray(p) for p in parts if p is not None]
    ndim = max(p.ndim for p in given)

    def lift(p: np.ndarray) -> np.ndarray:
        return p.reshape(p.shape[:1] + (1,) * (ndim - p.ndim) + p.shape[1:])

    shape = tuple(int(n) for n in np.max([lift(p).shape for p in given], axis=0))
    out = np.zeros((len(parts), *shape), np.result_type(*given))
    for c, p in enumerate(parts):
        if p is not None:
            p = lift(np.asarray(p))
            out[(c, *(slice(0, n) for n in p.shape))] = p
    return out


def saved_net(arrays: dict[str, np.ndarray], prefix: str, like: Any, c: int, t: int) -> Any:
    """Condition ``c``'s net of trajectory seed ``t`` from metrics.npz (``trajnet_<prefix>_*``).

    Args:
      arrays: the run's metrics.npz arrays.
      prefix: "q" (the Q-network) or "prior" (the supervised net), ``NET_PREFIXES``.
      like: a net of the condition's structure, shapes and dtypes in full slots (e.g.
        ``jax.eval_shape`` of a fresh one).
      c, t: the condition and the trajectory seed.

    Returns:
      The net as host arrays in ``like``'s structure, or None where the run saved none that
      fits (a run made before nets were saved, a seed past its trajectory seeds).
    """
    leaves = []
    for name, leaf in leaf_items(like):
        saved = arrays.get(f"trajnet_{prefix}_{name}")
        if saved is None or t >= saved.shape[1] or saved.ndim - 2 < len(leaf.shape):
            return None
        x = np.asarray(saved[c, t])
        x = x[(0,) * (x.ndim - len(leaf.shape))][tuple(slice(0, n) for n in leaf.shape)]
        if x.shape != tuple(leaf.shape):
            return None
        leaves.append(x.astype(leaf.dtype))
    return jax.tree.unflatten(jax.tree.structure(like), leaves)


def _probe_arrays(probe: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The ``policy_*`` arrays of metrics.npz; the grid axes are [G] when every condition shares
    them (they differ only if the failure bounds are swept), else [C, G]. A task without the
    docking task's policy grid has no ``policy_q_grid``, ``policy_agreement`` or axes."""
    out = {"policy_centres_outside": probe["centres_outside"].astype(np.float32)}
    if "q_grid" in probe:
        out["policy_q_grid"] = probe["q_grid"].astype(np.float32)
        out["policy_agreement"] = probe["agreement"].astype(np.float32)
    for axis in ("alpha", "beta") if "q_grid" in probe else ():
        grid = np.asarray(probe[f"grid_{axis}_deg"], np.float32)
        out[f"policy_grid_{axis}_deg"] = grid[0] if (grid == grid[:1]).all() else grid
    out.update({name: np.asarray(v) for name, v in probe.items() if name.startswith("health_")})
    if "return_bounds" in probe:
        out["health_return_bounds"] = np.asarray(probe["return_bounds"], np.float32)
    return out


def _share(fraction: float) -> str:
    return "every seed" if fraction >= 1.0 else f"{100 * fraction:.0f} % of the seeds"


# What each health flag says of the learner's net, in a sentence (docs/outputs.md, "health").
_FLAG_SENTENCES = {
    "q_outside": "the learner's Q-values left the range a discounted return can reach",
    "max_abs_q": "the learner's largest |Q| lies beyond that range",
    "centres_outside": "some of the learner's neurons are centred outside the input box",
    "no_failure_insertion": "the learner met failures and inserted no neuron at any",
}


def health_lines(summary: list[dict[str, Any]]) -> list[str]:
    """One sentence per condition with flagged seeds: what each flag says of the learner, on
    what share of the seeds, and where the flags are explained."""
    lines = []
    for cond in summary:
        train = cond["train"]
        flagged = [f"{_FLAG_SENTENCES[name]} on {_share(train[key])}" for name in HEALTH_FLAGS
                   if (train.get(key := f"health_{name}_flagged_fraction") or 0.0) > 0]
        if flagged:
            where = f"condition {cond['condition']}: " if len(summary) > 1 else ""
            lines.append(
                f"health: {where}{'; '.join(flagged)} (returns lie in "
                f"{bracket(train['health_return_bounds'], 3)}). For the faithful Q-RAN "
                "(approximator 'ran') this is its known failure (README, 'The result'); what "
                "each flag means: docs/outputs.md, 'health'.")
    return lines


def verdict_lines(summary: list[dict[str, Any]]) -> list[str]:
    """One plain line per controller (and condition, for a sweep of a few): how often it
    docked, in how many steps, with 95% intervals."""
    if len(summary) > 3:
        return [f"{len(summary)} conditions: each controller's success and steps in the table "
                "above (summary.json has them all)"]
    lines = []
    for cond in summary:
        where = f"condition {cond['condition']}, " if len(summary) > 1 else ""
        for name, ev in cond["eval"].items():
            n, k = ev["episodes"], ev.get("successes", 0)
            if not k:
                lines.append(f"{where}{name}: reached the goal in none of its {n} evaluation "
                             "episodes")
                continue
            lines.append(f"{where}{name}: reached the goal in "
                         f"{value_ci(ev['success_rate'], ev['success_ci95'])} of its {n} "
                         f"evaluation episodes, in {value_ci(ev['steps_mean'], ev['steps_ci95'], 1)}"
                         " steps")
    return lines


def console_table(summary: list[dict[str, Any]]) -> str:
    """A short fixed-width table (one row per condition and controller), then a plain line
    per controller and a sentence per condition whose health flags are raised."""
    head = (f"{'cond':>4}  {'controller':<14} {'success [95% CI]':>22} {'steps [95% CI]':>22} "
            f"{'neurons':>8}  labels")
    lines = [head, "-" * len(head)]
    for cond in summary:
        neurons = cond["train"].get("final_neurons_mean")
        for name, ev in cond["eval"].items():
            lines.append(
                f"{cond['condition']:>4}  {name:<14} "
                f"{value_ci(ev['success_rate'], ev['success_ci95']):>22} "
                f"{value_ci(ev['steps_mean'], ev['steps_ci95'], 1):>22} "
                f"{number(neurons if name == 'qran' else None, 1):>8}  "
                f"{json.dumps(cond['labels']) if cond['labels'] else ''}"
            )
    return "\n".join(lines + [""] + verdict_lines(summary) + health_lines(summary))


def write_run(out_dir: str | Path, config_dict: dict, results: Results, force: bool,
              extra: dict[str, Any] | None = None) -> list[dict[str, Any]]:
    """Writes config.json, metrics.npz and summary.json into ``out_dir`` atomically; both JSON
    files record ``cpu_target.fingerprint()`` as ``host`` (config.json once, summary.json in every
    condition).

    Raises:
      FileExistsError: ``out_dir`` exists and ``force`` is false.
    """
    host = cpu_target.fingerprint()  # what the CPU's floats depend on (README, "Reproducibility")
    summary = [dict(cond, host=host) for cond in summarize(results)]
    with atomic_dir(out_dir, force) as tmp:
        (tmp / "config.json").write_text(json.dumps({**config_dict, **(extra or {}), "host": host},
                                                    indent=2))
        np.savez_compressed(tmp / "metrics.npz", **metrics_arrays(results))
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


# ---------------------------------------------------------------------------------------------
# Run directories read back.


class RunDirError(ValueError):
    """A run directory or one of its files is missing, reported as one line."""


def condition_labels(config_dict: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Each condition's sweep values, in the order of metrics.npz (``config.conditions``)."""
    sweep = config_dict.get("sweep") or {}
    keys = list(sweep)
    return [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*sweep.values())]


def section(config_dict: Mapping[str, Any], name: str, condition: int = 0) -> dict[str, Any]:
    """A config.json section with the condition's swept values of that section applied."""
    out = dict(config_dict.get(name) or {})
    labels = condition_labels(config_dict)
    if condition < len(labels):
        out.update({k.partition(".")[2]: v for k, v in labels[condition].items()
                    if k.startswith(name + ".")})
    return out


@dataclasses.dataclass
class RunData:
    """A run directory's files: config.json, metrics.npz arrays and summary.json."""

    name: str
    path: Path
    config: dict[str, Any]
    arrays: dict[str, np.ndarray]
    summary: list[dict[str, Any]]

    @property
    def labels(self) -> list[dict[str, Any]]:
        return condition_labels(self.config) or [{}]

    @property
    def experiment(self) -> dict[str, Any]:
        return dict(self.config.get("experiment") or {})

    @property
    def meta(self) -> dict[str, Any]:
        """What ``qran reproduce`` recorded about the run (empty for a plain ``qran run``)."""
        return dict(self.config.get("reproduce") or {})

    @property
    def seeds(self) -> int:
        return int(self.experiment.get("seeds", self.arrays["train_success"].shape[1]))

    @property
    def controllers(self) -> list[str]:
        return [k[len("eval_"):-len("_success")] for k in self.arrays
                if k.startswith("eval_") and k.endswith("_success")]

    def eval(self, controller: str, c: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(success, steps, failure) [S, P] of a controller in condition ``c``."""
        a = self.arrays
        return (np.asarray(a[f"eval_{controller}_success"][c], bool),
                np.asarray(a[f"eval_{controller}_steps"][c], float),
                np.asarray(a[f"eval_{controller}_failure"][c]))

    def train(self, field: str, c: int = 0) -> np.ndarray:
        """[S, E] training records (``train_<field>``) of condition ``c``."""
        return np.asarray(self.arrays[f"train_{field}"][c])

    def traj(self, controller: str, c: int = 0) -> tuple[np.ndarray, np.ndarray] | None:
        """([T, P, L, F], [T, P, L]) recorded trajectories, or None if none were saved."""
        key = f"traj_{controller}"
        if key not in self.arrays or self.arrays[key].shape[1] == 0:
            return None
        return np.asarray(self.arrays[key][c]), np.asarray(self.arrays[f"{key}_mask"][c], bool)

    def condition(self, key: str, value: Any) -> int | None:
        """Index of the condition whose sweep label ``key`` equals ``value`` (None if none)."""
        for i, labels in enumerate(self.labels):
            got = labels.get(key)
            if got is not None and json.dumps(plain_value(got)) == json.dumps(plain_value(value)):
                return i
        return None


def plain_value(value: Any) -> Any:
    """``value`` as JSON compares it across config.json and a sweep label: numbers as floats
    (1 and 1.0 alike), tuples as lists."""
    if isinstance(value, list | tuple):
        return [plain_value(v) for v in value]
    return float(value) if isinstance(value, int | float) and not isinstance(value, bool) \
        else value


def load_run(path: str | os.PathLike, name: str | None = None) -> RunData:
    """Reads a run directory (``qran run`` or ``qran reproduce`` output).

    Raises:
      RunDirError: the directory, its metrics.npz or config.json is missing.
    """
    path = Path(path)
    if not path.is_dir():
        raise RunDirError(f"run directory {path} not found")
    for file in ("metrics.npz", "config.json"):
        if not (path / file).is_file():
            raise RunDirError(f"{path / file} not found (written by `qran run`)")
    with np.load(path / "metrics.npz") as npz:
        arrays = {k: npz[k] for k in npz.files}
    config = json.loads((path / "config.json").read_text())
    summary = (json.loads((path / "summary.json").read_text())
               if (path / "summary.json").is_file() else [])
    return RunData(name or path.name, path, config, arrays, summary)
