"""A run's metrics.npz as one long ("tidy") table for plotting scripts: ``qran export``.

``eval_rows`` gives one row per condition x seed x controller x evaluation pose, ``training_rows``
one per condition x seed x training episode; both lead with one column per swept field (the
condition's sweep labels) and the indices, then the values of metrics.npz at that index.
``write_table`` writes the rows as CSV (the standard library's ``csv``) or Parquet (pyarrow),
atomically. The columns are documented in docs/outputs.md, "A long table for plotting scripts".
"""

from __future__ import annotations

import csv
import json
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from qran_jax.run import results
from qran_jax.run.atomic import atomic_file
from qran_jax.tasks import docking

# The docking task's failure codes by the names of its ``FAIL_*`` constants (tasks/docking/
# core.py): 1 "collision" (table), 2 "lost" (the can left the image), 3 "alpha", 4 "beta"
# (|alpha_hat| or |beta_hat| past its limit). Another task's nonzero code is "failure".
DOCKING_FAILURES = dict(sorted((getattr(docking, name), name.removeprefix("FAIL_").lower())
                               for name in docking.__all__ if name.startswith("FAIL_")
                               and getattr(docking, name) != docking.FAIL_NONE))
FORMATS = (".csv", ".parquet")
Row = dict[str, Any]


class ExportError(ValueError):
    """An output the exporter cannot write (its suffix, a missing pyarrow), as one line."""


def cell(value: Any) -> Any:
    """A table cell of an array element or a label: bools as 0/1, numpy scalars as Python ones
    (a float32 by its shortest decimal, which reads back to the same float32), lists and dicts
    (a swept action set) as their JSON text."""
    if isinstance(value, list | tuple | dict):
        return json.dumps(value)
    if isinstance(value, bool | np.bool_):
        return int(value)
    if isinstance(value, np.floating):
        return float(str(value))
    return value.item() if isinstance(value, np.generic) else value


def cause(success: bool, failure: int, task: str) -> str:
    """The ending cause of an evaluation episode as a word: "goal", "time-out" (failure code 0
    without the goal), the docking task's failure name (``DOCKING_FAILURES``) or, for another
    task, "failure"."""
    if success:
        return "goal"
    if failure == docking.FAIL_NONE:
        return "time-out"
    return DOCKING_FAILURES.get(failure, str(failure)) if task == "docking" else "failure"


def _lead(run: results.RunData, c: int) -> Row:
    """The leading cells of condition ``c``'s rows: its sweep labels and its index."""
    labels = run.labels[c] if c < len(run.labels) else {}
    return {**{key: cell(v) for key, v in labels.items()}, "condition": c}


def eval_rows(run: results.RunData) -> list[Row]:
    """One row per condition x seed x controller x evaluation pose (in that order).

    Columns: the swept fields (one per sweep key), ``condition``, ``seed``, ``controller``,
    ``pose``, ``success`` (0/1), ``steps`` and, where the run records ``eval_<ctrl>_failure``,
    ``failure`` (the code) and ``cause`` (``cause``'s word).
    """
    if not run.controllers:
        return []
    n_cond, n_seeds = run.arrays[f"eval_{run.controllers[0]}_success"].shape[:2]
    return [row for c in range(n_cond) for s in range(n_seeds) for name in run.controllers
            for row in _episode_rows(run, c, s, name)]


def _episode_rows(run: results.RunData, c: int, s: int, name: str) -> list[Row]:
    """Controller ``name``'s evaluation rows of seed ``s`` in condition ``c``, one per pose."""
    a = run.arrays
    success, steps = a[f"eval_{name}_success"][c, s], a[f"eval_{name}_steps"][c, s]
    failure = a.get(f"eval_{name}_failure")
    task = str(results.section(run.config, "env", c).get("task", "docking"))
    rows = []
    for p in range(success.shape[0]):
        row = {**_lead(run, c), "seed": s, "controller": name, "pose": p,
               "success": cell(success[p]), "steps": cell(steps[p])}
        if failure is not None:
            code = int(failure[c, s, p])
            row.update(failure=code, cause=cause(bool(success[p]), code, task))
        rows.append(row)
    return rows


def training_fields(arrays: Mapping[str, np.ndarray]) -> list[str]:
    """The per-episode arrays of a run: every ``train_<field>`` of ``train_success``'s shape
    [C, S, E] (success, steps, ret, neurons, examples, saturated, diverged, and any per-episode
    evaluation a run records under that prefix)."""
    shape = arrays["train_success"].shape
    return [k for k, v in arrays.items() if k.startswith("train_") and v.shape == shape]


def training_rows(run: results.RunData) -> list[Row]:
    """One row per condition x seed x training episode (in that order).

    Columns: the swept fields, ``condition``, ``seed``, ``episode`` (0-based), then one column
    per ``training_fields`` array, named without its ``train_`` prefix (``success``, ``steps``,
    ``ret``, ``neurons``, ...; bools as 0/1); with learning curves (``experiment.eval_at``),
    ``curve_<ctrl>_success`` and ``curve_<ctrl>_steps`` (``curve_cells``) on the rows of the
    episodes after which the greedy controller was evaluated, empty elsewhere.
    """
    fields = training_fields(run.arrays)
    n_cond, n_seeds, n_episodes = run.arrays["train_success"].shape
    rows = []
    for c in range(n_cond):
        lead = _lead(run, c)
        for s in range(n_seeds):
            for e in range(n_episodes):
                rows.append({**lead, "seed": s, "episode": e,
                             **{k.removeprefix("train_"): cell(run.arrays[k][c, s, e])
                                for k in fields}, **curve_cells(run, c, s, e)})
    return rows


def curve_cells(run: results.RunData, c: int, s: int, e: int) -> Row:
    """Seed ``s``'s learning-curve evaluation after training episode ``e`` (0-based), if the
    run evaluated there (``experiment.eval_at``, and the end of training): per learned
    controller its success rate over the shared poses and its mean steps of the successful
    ones ("" if none)."""
    exp = run.experiment
    points = [*exp.get("eval_at", ()), run.arrays["train_success"].shape[2]]
    if len(points) == 1 or e + 1 not in points:
        return {}
    k = points.index(e + 1)
    out: Row = {}
    a = run.arrays
    for name in (n for n in run.controllers if f"curve_{n}_success" in a):
        if k == len(points) - 1:  # the end of training: the run's own evaluation
            success, steps = a[f"eval_{name}_success"][c, s], a[f"eval_{name}_steps"][c, s]
        else:
            success, steps = a[f"curve_{name}_success"][c, s, k], a[f"curve_{name}_steps"][c, s, k]
        success, steps = np.asarray(success, bool), np.asarray(steps)
        out[f"curve_{name}_success"] = float(success.mean())
        out[f"curve_{name}_steps"] = float(steps[success].mean()) if success.any() else ""
    return out


def columns(rows: Iterable[Row]) -> list[str]:
    """Every key of the rows, in the order they first appear."""
    return list(dict.fromkeys(k for row in rows for k in row))


def write_csv(rows: Sequence[Row], stream: TextIO) -> None:
    """Writes the rows to ``stream`` as CSV with a header; a cell a row lacks is empty."""
    writer = csv.DictWriter(stream, fieldnames=columns(rows), restval="", lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)


def write_table(rows: Sequence[Row], path: str | Path) -> Path:
    """Writes the rows to ``path`` atomically (a temporary sibling renamed over it): CSV for a
    ``.csv`` suffix, Parquet for ``.parquet`` (needs pyarrow); creates its directory.

    Returns:
      The path written.

    Raises:
      ExportError: another suffix, or ``.parquet`` without pyarrow.
    """
    path = Path(path)
    if path.suffix not in FORMATS:
        raise ExportError(f"--out {path}: allowed suffixes {', '.join(FORMATS)} "
                          "(or - for CSV on stdout)")
    if path.suffix == ".parquet":
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError:
            raise ExportError(f"writing {path} needs pyarrow: pip install pyarrow (or "
                              "pip install 'qran_jax[parquet]'), or write a .csv") from None
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file(path) as tmp:
        if path.suffix == ".parquet":
            pq.write_table(pa.table({k: [row.get(k) for row in rows] for k in columns(rows)}), tmp)
        else:
            with open(tmp, "w", newline="", encoding="utf-8") as stream:
                write_csv(rows, stream)
    return path
