"""Calibration of the simulation against the paper's linear-controller trials (pure, no JAX).

The simulated environment is calibrated on the *baseline only*: the linear controller of eq. (15)
is run over a grid of ``env.*`` fields at the paper's two start distances, and each grid point is
scored against the paper's Section V-A (2 m) and V-B (4 m) linear-controller results. The Q-RAN
learner and the supervised RAN controller are held out (``PAPER_RAN`` is reported, never fitted):
calibrate on the baseline, predict the treatment. The rule is ``RULE`` (also docs/calibration.md).

Records and rows are plain dicts (JSON-ready). A *record* is one simulated condition: a grid
point's labels without the distance, the distance (m), and the linear controller's success rate,
step mean, step std (steps, over successful episodes) and episode count. A *row* is one grid point
with both distances paired, its z-scores, its score and the "inside" flags.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from qran_jax.base import stats

DISTANCE_KEY = "env.start_distance_m"
CONTROLLER = "linear"


class CalibrationError(ValueError):
    """A calibration config or input problem, reported to the user as one line."""


@dataclasses.dataclass(frozen=True)
class PaperResult:
    """One controller's trials in the paper at one start distance.

    Attributes:
      successes: trials that docked.
      trials: trials run (10 in the paper).
      steps_mean: mean steps to the goal over the successful trials (steps).
      steps_sd: the paper's "+-" on that mean, read as the spread (std) of its trials (steps).
      source: where in the paper.
    """

    successes: int
    trials: int
    steps_mean: float
    steps_sd: float
    source: str

    @property
    def rate(self) -> float:
        """Success rate, successes / trials."""
        return self.successes / self.trials

    @property
    def rate_se(self) -> float:
        """Binomial standard error of the rate from the paper's trials, sqrt(p (1 - p) / n)."""
        return math.sqrt(self.rate * (1 - self.rate) / self.trials)

    def ci95(self) -> tuple[float, float]:
        """95% Clopper-Pearson interval of the success rate."""
        return stats.clopper_pearson(self.successes, self.trials)

    def steps_ci95(self) -> tuple[float, float]:
        """95% t interval of the mean steps over the successful trials (``stats.t_interval``)."""
        return stats.t_interval(self.steps_mean, self.steps_sd, self.successes)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict with the rate and its 95% interval."""
        return {**dataclasses.asdict(self), "rate": self.rate, "ci95": list(self.ci95())}


# Start distance (m) -> the paper's linear controller (eq. 15).
PAPER_LINEAR: dict[float, PaperResult] = {
    2.0: PaperResult(8, 10, 458.0, 14.0, "Section V-A"),
    4.0: PaperResult(7, 10, 685.0, 30.0, "Section V-B"),
}
# Held-out check, reported and never fitted: the supervised RAN controller (Section V-B).
PAPER_RAN: dict[float, PaperResult] = {
    4.0: PaperResult(9, 10, 618.0, 28.0, "Section V-B"),
}

RULE = (
    "score = sum over the start distances d in {2 m, 4 m} of z_success(d)^2 + z_steps(d)^2, with "
    "z_success = (p_sim - p_paper) / sqrt(p_paper (1 - p_paper) / 10) (the paper's 10-trial "
    "binomial standard error) and z_steps = (mean_sim - mean_paper) / sd_paper (the paper's +- read "
    "as the spread of its trials; means over successful episodes). The profile is the grid point "
    "with the least score. A point with no success at some distance has no step mean: it is "
    "unscored (score infinite) and ranks after every scored point. Reported for the profile: "
    "whether p_sim lies inside the paper's 95% Clopper-Pearson interval at each distance, and "
    "whether mean_sim lies within mean_paper +- sd_paper."
)

_UNITS = (  # longest suffix first
    ("_deg_s", "degrees per second"),
    ("_steps", "steps"),
    ("_deg", "degrees"),
    ("_px", "pixels"),
    ("_s", "seconds"),
    ("_m", "metres"),
)
_NAMED_UNITS = {"dt": "seconds", "t_max": "steps"}  # EnvParams fields without a unit suffix


def _finite(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def z_success(p_sim: float, paper: PaperResult) -> float:
    """z of the simulated success rate against the paper's, in units of the paper's 10-trial SE.

    Args:
      p_sim: simulated success rate in [0, 1].
      paper: the paper's result at the same distance.
    """
    return (p_sim - paper.rate) / paper.rate_se


def z_steps(mean_sim: float | None, paper: PaperResult) -> float:
    """z of the simulated step mean against the paper's, in units of the paper's +- (steps).

    Args:
      mean_sim: simulated mean steps to the goal over successful episodes (None or NaN if none).
      paper: the paper's result at the same distance.

    Returns:
      The z-score, or NaN where there is no simulated step mean.
    """
    if not _finite(mean_sim):
        return float("nan")
    return (mean_sim - paper.steps_mean) / paper.steps_sd


def point_key(labels: Mapping[str, Any]) -> str:
    """A canonical, hashable key of a grid point's labels (list values such as pairs included)."""
    return json.dumps({k: labels[k] for k in sorted(labels)}, sort_keys=True)


def paper_distance(value: Any, paper: Mapping[float, PaperResult] = PAPER_LINEAR) -> float:
    """The key of ``paper`` that equals a start distance label (m), else CalibrationError."""
    for d in paper:
        if _finite(value) and math.isclose(float(value), d, abs_tol=1e-9):
            return d
    raise CalibrationError(
        f"start distance {value!r} m has no paper result; allowed: "
        + ", ".join(f"{d:g}" for d in paper))


def records_from_summary(summary: Sequence[Mapping[str, Any]],
                         controller: str = CONTROLLER) -> list[dict[str, Any]]:
    """Per-condition calibration records from ``results.summarize`` output.

    Args:
      summary: one entry per condition, with ``labels`` (holding ``DISTANCE_KEY``) and
        ``eval[controller]`` (``success_rate``, ``steps_mean``, ``steps_std``, ``episodes``,
        ``successes``).
      controller: which evaluated controller to score.

    Returns:
      Records: ``labels`` (without the distance), ``distance_m`` (m), ``success_rate``,
      ``successes``, ``steps_mean``, ``steps_std`` (steps; None without successes), ``episodes``.
    """
    out = []
    for cond in summary:
        labels = dict(cond["labels"])
        if DISTANCE_KEY not in labels:
            raise CalibrationError(f"condition {labels} has no '{DISTANCE_KEY}' label")
        ev = cond["eval"][controller]
        out.append({
            "labels": {k: v for k, v in labels.items() if k != DISTANCE_KEY},
            "distance_m": float(labels[DISTANCE_KEY]),
            "success_rate": ev["success_rate"], "successes": ev.get("successes"),
            "steps_mean": ev["steps_mean"], "steps_std": ev["steps_std"],
            "episodes": ev["episodes"],
        })
    return out


def pair_records(records: Iterable[Mapping[str, Any]],
                 paper: Mapping[float, PaperResult] = PAPER_LINEAR
                 ) -> list[tuple[dict[str, Any], dict[float, Mapping[str, Any]]]]:
    """Groups records into grid points by their labels without the distance.

    Returns:
      (labels, {distance m: record}) per grid point, in the order of first appearance.

    Raises:
      CalibrationError: a point lacks a paper distance, or has one twice.
    """
    points: dict[str, tuple[dict[str, Any], dict[float, Mapping[str, Any]]]] = {}
    for rec in records:
        key = point_key(rec["labels"])
        labels, by_d = points.setdefault(key, (dict(rec["labels"]), {}))
        d = paper_distance(rec["distance_m"], paper)
        if d in by_d:
            raise CalibrationError(f"grid point {label_text(labels)} has {d:g} m twice")
        by_d[d] = rec
    for labels, by_d in points.values():
        missing = [f"{d:g} m" for d in paper if d not in by_d]
        if missing:
            raise CalibrationError(
                f"grid point {label_text(labels) or '(no labels)'} lacks {', '.join(missing)}")
    return list(points.values())


def _score_distance(rec: Mapping[str, Any], d: float, ref: PaperResult) -> dict[str, Any]:
    p, mean = rec["success_rate"], rec["steps_mean"]
    zs, zt = z_success(p, ref), z_steps(mean, ref)
    lo, hi = ref.ci95()
    return {
        "distance_m": d, "success_rate": p, "successes": rec.get("successes"),
        "episodes": rec["episodes"], "steps_mean": mean if _finite(mean) else None,
        "steps_std": rec["steps_std"] if _finite(rec["steps_std"]) else None,
        "z_success": zs, "z_steps": zt if math.isfinite(zt) else None,
        "paper_success_ci95": [lo, hi],
        "success_inside_ci95": bool(lo <= p <= hi),
        "steps_within_sd": bool(math.isfinite(zt) and abs(zt) <= 1.0),
    }


def score_rows(records: Iterable[Mapping[str, Any]],
               paper: Mapping[float, PaperResult] = PAPER_LINEAR) -> list[dict[str, Any]]:
    """Pairs the records' distances per grid point and scores each point by ``RULE``.

    Args:
      records: per-(point, distance) records (see ``records_from_summary``).
      paper: distance (m) -> the paper's result to score against.

    Returns:
      One row per grid point, sorted by score (least first; unscored points last, in grid
      order): ``rank`` (1 = the profile), ``labels``, ``label`` (text), ``score`` (inf when
      unscored), ``scored``, ``by_distance`` (per distance: the record's numbers, ``z_success``,
      ``z_steps``, ``paper_success_ci95``, ``success_inside_ci95``, ``steps_within_sd``) and
      ``all_inside`` (every flag true).
    """
    rows = []
    for order, (labels, by_d) in enumerate(pair_records(records, paper)):
        parts = [_score_distance(by_d[d], d, ref) for d, ref in paper.items()]
        zs = [z for part in parts for z in (part["z_success"], part["z_steps"])]
        scored = all(z is not None and math.isfinite(z) for z in zs)
        rows.append({
            "labels": labels, "label": label_text(labels),
            "score": sum(z * z for z in zs) if scored else math.inf, "scored": scored,
            "by_distance": parts,
            "all_inside": all(p["success_inside_ci95"] and p["steps_within_sd"] for p in parts),
            "_order": order,
        })
    rows.sort(key=lambda r: (r["score"], r["_order"]))
    for rank, row in enumerate(rows, 1):
        del row["_order"]
        row["rank"] = rank
    return rows


def _score_of(row: Mapping[str, Any]) -> float:
    s = row.get("score")
    return float(s) if _finite(s) else math.inf


def pick(rows: Sequence[Mapping[str, Any]]) -> Mapping[str, Any]:
    """The calibrated profile: the row with the least score (the first such row on ties)."""
    if not rows:
        raise CalibrationError("no grid points to pick from")
    return min(rows, key=_score_of)


def check_config(experiment: Any, sweep: Sequence[tuple[str, Sequence[Any]]]) -> None:
    """Checks that a resolved config is a calibration run; raises CalibrationError otherwise.

    A calibration config runs only the linear controller with no training
    (``experiment.train_episodes = 0``, ``experiment.controllers = ["linear"]``), sweeps only
    ``env.*`` fields, and its sweep has ``"env.start_distance_m" = [2.0, 4.0]``.

    Args:
      experiment: the config's ``ExperimentConfig`` (``train_episodes``, ``controllers``).
      sweep: the config's sweep axes, (key, values) pairs.
    """
    axes = dict(sweep)
    want = ", ".join(f"{d:g}" for d in PAPER_LINEAR)
    if DISTANCE_KEY not in axes:
        raise CalibrationError(f"[sweep] needs \"{DISTANCE_KEY}\" = [{want}] (the paper's start "
                               "distances); this config has no distance axis")
    values = sorted(float(v) for v in axes[DISTANCE_KEY])
    if len(values) != len(PAPER_LINEAR) or any(
            not math.isclose(v, d) for v, d in zip(values, sorted(PAPER_LINEAR), strict=True)):
        raise CalibrationError(f"[sweep] \"{DISTANCE_KEY}\" = {list(axes[DISTANCE_KEY])}: "
                               f"expected [{want}] (the paper's start distances)")
    others = [k for k in axes if not k.startswith("env.")]
    if others:
        raise CalibrationError(f"[sweep] {', '.join(others)}: calibration sweeps env.* fields only")
    if experiment.train_episodes != 0 or tuple(experiment.controllers) != (CONTROLLER,):
        raise CalibrationError(
            "calibration runs the linear controller alone: set experiment.train_episodes = 0 and "
            f"experiment.controllers = [\"linear\"] (got {experiment.train_episodes} and "
            f"{list(experiment.controllers)})")


def swept_fields(sweep: Sequence[tuple[str, Sequence[Any]]] | Mapping[str, Any]) -> list[str]:
    """The swept keys other than the start distance, in sweep order."""
    keys = list(sweep) if isinstance(sweep, Mapping) else [k for k, _ in sweep]
    return [k for k in keys if k != DISTANCE_KEY]


def format_value(value: Any) -> str:
    """A label value as short text: numbers with up to 6 significant digits, pairs as [a, b]."""
    if isinstance(value, list | tuple):
        return "[" + ", ".join(format_value(v) for v in value) + "]"
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


def short_name(key: str) -> str:
    """``"env.dt"`` -> ``"dt"``."""
    return key.partition(".")[2] or key


def label_text(labels: Mapping[str, Any]) -> str:
    """``{"env.dt": 0.1, "env.position_angle_range_deg": [-20, 20]}`` ->
    ``"dt=0.1, position_angle_range_deg=[-20, 20]"``."""
    return ", ".join(f"{short_name(k)}={format_value(v)}" for k, v in labels.items())


def unit_of(key: str) -> str:
    """The unit of a field, from its name's suffix (_s seconds, _m metres, _deg degrees,
    _px pixels, _steps steps, _deg_s degrees per second; ``dt`` and ``t_max``, which have no
    suffix, are seconds and steps); "" when the name says none."""
    name = short_name(key)
    if name in _NAMED_UNITS:
        return _NAMED_UNITS[name]
    return next((unit for suffix, unit in _UNITS if name.endswith(suffix)), "")


def axis_label(key: str) -> str:
    """A plot axis label: the field name and its unit, e.g. ``"env.dt (seconds)"``."""
    unit = unit_of(key)
    return f"{key} ({unit})" if unit else key


def slice_rows(rows: Sequence[Mapping[str, Any]], field: str, at: Mapping[str, Any],
               values: Sequence[Any] | None = None) -> list[Mapping[str, Any]]:
    """The rows that vary ``field`` with every other label equal to those of ``at``.

    Args:
      rows: scored rows.
      field: the swept key to vary.
      at: the labels to hold (the picked point's).
      values: the sweep's values of ``field``, to order the slice (else sorted by value).

    Returns:
      The slice, ordered along ``field``.
    """
    held = {k: v for k, v in at.items() if k != field}
    same = [r for r in rows if all(r["labels"].get(k) == v for k, v in held.items())]
    if values is not None:
        pos = {point_key({"v": v}): i for i, v in enumerate(values)}
        return sorted(same, key=lambda r: pos.get(point_key({"v": r["labels"][field]}), len(pos)))
    return sorted(same, key=lambda r: json.dumps(r["labels"][field]))


def format_number(x: Any, spec: str) -> str:
    """``x`` formatted by ``spec``, or "-" when it is None or not finite."""
    return format(x, spec) if _finite(x) else "-"


def markdown_table(rows: Sequence[Mapping[str, Any]], fields: Sequence[str],
                   limit: int | None = None,
                   paper: Mapping[float, PaperResult] = PAPER_LINEAR) -> str:
    """A markdown table of the rows (in the given order), the paper's row on top.

    Columns: rank, one per swept field, then per distance the success rate and the step mean +-
    std (steps, over successes) with their z-scores, then the score and whether every flag holds.
    """
    dist = list(paper)
    head = (["rank", *[short_name(f) for f in fields]]
            + [c for d in dist for c in (f"success {d:g} m", "z", f"steps {d:g} m", "z")]
            + ["score", "inside"])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    ref = ["paper (10 trials)", *[""] * len(fields)]
    for d in dist:
        r = paper[d]
        lo, hi = r.ci95()
        ref += [f"{r.successes}/{r.trials} [{lo:.3f}, {hi:.3f}]", "",
                f"{r.steps_mean:.0f} ± {r.steps_sd:.0f}", ""]
    lines.append("| " + " | ".join(ref + ["", ""]) + " |")
    num = format_number
    for row in rows[:limit] if limit else rows:
        cells = [str(row["rank"]), *[format_value(row["labels"].get(f)) for f in fields]]
        by_d = {float(p["distance_m"]): p for p in row["by_distance"]}
        for d in dist:
            p = by_d[d]
            mark = "" if p["success_inside_ci95"] else " ✗"
            smark = "" if p["steps_within_sd"] else " ✗"
            steps = (f"{num(p['steps_mean'], '.1f')} ± {num(p['steps_std'], '.1f')}{smark}"
                     if _finite(p["steps_mean"]) else f"-{smark}")
            cells += [f"{num(p['success_rate'], '.3f')}{mark}", num(p["z_success"], "+.2f"),
                      steps, num(p["z_steps"], "+.2f")]
        score = num(row["score"], ".2f") if row.get("scored", True) else "unscored"
        cells += [score, "yes" if row["all_inside"] else "no"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
