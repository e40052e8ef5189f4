"""`qran export`: a run's metrics.npz as one long table, every cell read back against the arrays."""

from __future__ import annotations

import csv
import io
import json
import sys

import numpy as np
import pytest
from fake_runs import make_run

from qran_jax import cli
from qran_jax.run import export, results
from qran_jax.tasks import docking


def read_csv(path) -> list[dict[str, str]]:
    with open(path, newline="") as stream:
        return list(csv.DictReader(stream))


def same(cell: str, value) -> bool:
    """A CSV cell equals an array element: bools and ints exactly, floats at the array's own
    precision (NaN equal to NaN)."""
    value = np.asarray(value)
    if value.dtype.kind in "biu":
        return int(cell) == int(value)
    return bool(np.asarray(float(cell), value.dtype) == value) or (
        np.isnan(value) and np.isnan(float(cell)))


def expected_cause(success: bool, code: int) -> str:
    return "goal" if success else "time-out" if code == 0 else export.DOCKING_FAILURES[code]


def check_eval(rows: list[dict[str, str]], arrays: dict[str, np.ndarray], controllers) -> None:
    """One row per condition x seed x controller x pose, each equal to metrics.npz there."""
    n_cond, n_seeds, n_poses = arrays[f"eval_{controllers[0]}_success"].shape
    assert len(rows) == n_cond * n_seeds * len(controllers) * n_poses
    keys = {(int(r["condition"]), int(r["seed"]), r["controller"], int(r["pose"])) for r in rows}
    assert len(keys) == len(rows)
    for r in rows:
        c, s, name, p = int(r["condition"]), int(r["seed"]), r["controller"], int(r["pose"])
        success = arrays[f"eval_{name}_success"][c, s, p]
        code = arrays[f"eval_{name}_failure"][c, s, p]
        assert r["success"] in ("0", "1") and same(r["success"], success), r
        assert same(r["steps"], arrays[f"eval_{name}_steps"][c, s, p]), r
        assert same(r["failure"], code), r
        assert r["cause"] == expected_cause(bool(success), int(code)), r


def check_training(rows: list[dict[str, str]], arrays: dict[str, np.ndarray]) -> None:
    """One row per condition x seed x episode, each equal to every train_* array there."""
    fields = [k for k in arrays if k.startswith("train_")]
    assert {"train_success", "train_steps", "train_ret", "train_neurons"} <= set(fields)
    n_cond, n_seeds, n_episodes = arrays["train_success"].shape
    assert len(rows) == n_cond * n_seeds * n_episodes
    assert len({(r["condition"], r["seed"], r["episode"]) for r in rows}) == len(rows)
    for r in rows:
        c, s, e = int(r["condition"]), int(r["seed"]), int(r["episode"])
        for key in fields:
            assert same(r[key.removeprefix("train_")], arrays[key][c, s, e]), (key, r)


def test_eval_table_has_a_row_per_episode_equal_to_the_arrays(tiny_run, capsys):
    assert cli.main(["export", str(tiny_run)]) == 0
    out = tiny_run / "eval.csv"
    rows = read_csv(out)
    assert capsys.readouterr().out.strip() == f"wrote {out} ({len(rows)} rows)"
    run = results.load_run(tiny_run)
    assert list(rows[0]) == ["condition", "seed", "controller", "pose", "success", "steps",
                             "failure", "cause"]  # no sweep: no label columns
    check_eval(rows, run.arrays, run.controllers)
    assert not [p for p in tiny_run.iterdir() if p.name.startswith(".")]  # no temporary left


def test_training_table_has_a_row_per_episode_equal_to_the_arrays(tiny_run, tmp_path, capsys):
    out = tmp_path / "sub" / "log.csv"
    assert cli.main(["export", str(tiny_run), "--training", "--out", str(out)]) == 0
    rows = read_csv(out)
    assert capsys.readouterr().out.strip() == f"wrote {out} ({len(rows)} rows)"
    check_training(rows, results.load_run(tiny_run).arrays)
    assert cli.main(["export", str(tiny_run), "--training"]) == 0
    assert read_csv(tiny_run / "training.csv") == rows


def test_stdout_is_the_csv_alone(tiny_run, capsys):
    assert cli.main(["export", str(tiny_run), "--out", "-"]) == 0
    captured = capsys.readouterr()
    rows = list(csv.DictReader(io.StringIO(captured.out)))
    assert captured.err.strip() == f"wrote - ({len(rows)} rows)"
    run = results.load_run(tiny_run)
    check_eval(rows, run.arrays, run.controllers)


def test_sweep_labels_lead_every_row(tmp_path, capsys):
    sweep = {"ran.basis": ["gaussian", "quadratic"], "qlearning.actions": [[-8.0, 8.0],
                                                                           [-8.0, 0.0, 8.0]]}
    path = make_run(tmp_path / "swept", n_cond=4, sweep=sweep, seeds=3, poses=2, episodes=4,
                    controllers=("linear", "qran"))
    run = results.load_run(path)
    for flag, name in (([], "eval.csv"), (["--training"], "training.csv")):
        assert cli.main(["export", str(path), *flag]) == 0
        rows = read_csv(path / name)
        assert list(rows[0])[:3] == ["ran.basis", "qlearning.actions", "condition"]
        for r in rows:
            labels = run.labels[int(r["condition"])]
            assert r["ran.basis"] == labels["ran.basis"]
            assert json.loads(r["qlearning.actions"]) == labels["qlearning.actions"]
        if flag:
            check_training(rows, run.arrays)
        else:
            check_eval(rows, run.arrays, ["linear", "qran"])
            assert {r["cause"] for r in rows} == {"goal", "alpha"}  # the fake's codes 0 and 3
    capsys.readouterr()


def test_causes_are_the_tasks_own_names():
    assert export.DOCKING_FAILURES == {docking.FAIL_COLLISION: "collision",
                                       docking.FAIL_LOST: "lost", docking.FAIL_ALPHA: "alpha",
                                       docking.FAIL_BETA: "beta"}
    assert export.cause(True, 0, "docking") == "goal"
    assert export.cause(False, 0, "docking") == "time-out"
    assert export.cause(False, docking.FAIL_LOST, "docking") == "lost"
    assert export.cause(False, 1, "gymnax:CartPole-v1") == "failure"


def test_bad_input_is_one_line_and_status_2(tmp_path, capsys, monkeypatch):
    empty = tmp_path / "empty"
    empty.mkdir()
    run = make_run(tmp_path / "run", seeds=2, poses=2, episodes=2)
    cases = [([str(tmp_path / "absent")], "not found"),
             ([str(empty)], "metrics.npz not found"),
             ([str(run), "--out", str(tmp_path / "t.txt")], "allowed suffixes .csv, .parquet")]
    monkeypatch.setitem(sys.modules, "pyarrow", None)  # import pyarrow raises ImportError
    cases.append(([str(run), "--out", str(tmp_path / "t.parquet")], "pip install pyarrow"))
    for args, message in cases:
        assert cli.main(["export", *args]) == 2, args
        captured = capsys.readouterr()
        lines = captured.err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("qran: error: ") and message in lines[0]
        assert captured.out == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty", "run"]  # nothing written


def test_parquet_round_trip(tmp_path):
    pq = pytest.importorskip("pyarrow.parquet")
    run = results.load_run(make_run(tmp_path / "run", seeds=2, poses=2, episodes=3))
    rows = export.eval_rows(run)
    out = export.write_table(rows, tmp_path / "eval.parquet")
    assert pq.read_table(out).to_pylist() == rows
