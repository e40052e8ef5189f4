"""The qran command line: help, version, errors as one line with status 2, atomic outputs."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from qran_jax import __version__, cli
from qran_jax.run import cpu_target

ROOT = Path(__file__).resolve().parents[1]
QUICK = str(ROOT / "configs" / "quickstart.toml")
TINY = ["--seeds", "2", "--set", "experiment.train_episodes=1", "--set", "experiment.eval_poses=2",
        "--set", "env.sensing=ideal", "--set", "ran.capacity=32", "--quiet"]


def qran(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "qran_jax.cli", *args], capture_output=True,
                          text=True, timeout=300, cwd=ROOT)


def test_version_and_help():
    assert qran("--version").stdout.strip() == f"qran_jax {__version__}"
    out = qran("--help").stdout
    assert "run" in out and "demo" in out


@pytest.mark.parametrize("args, message", [
    (["--set", "ran.eta_0=0.1"], "[ran] eta_0: unknown key; did you mean eta0?"),
    (["--set", "ran.basis=cubic"], "allowed: gaussian, quadratic"),
    (["--set", "qlearning.gamma=2"], "[qlearning] gamma = 2.0: out of range; allowed: 0..1"),
    (["--set", "env.dt=-0.1"], "[env] dt = -0.1: out of range; allowed: > 0"),
])
def test_bad_input_is_one_line_and_status_2(tmp_path, args, message):
    proc = qran("run", QUICK, *args, "--out", str(tmp_path / "o"))
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], proc.stderr
    assert not (tmp_path / "o").exists()


def test_missing_config_file(tmp_path):
    proc = qran("run", str(tmp_path / "absent.toml"))
    assert proc.returncode == 2 and "not found" in proc.stderr


def test_run_writes_outputs_and_refuses_to_overwrite(tmp_path, capsys):
    out = tmp_path / "run"
    assert cli.main(["run", QUICK, *TINY, "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["config.json", "metrics.npz", "summary.json"]
    config = json.loads((out / "config.json").read_text())
    assert config["experiment"]["seeds"] == 2 and config["env"]["sensing"] == "ideal"
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary[0]["eval"]) == {"linear", "qran"}
    metrics = np.load(out / "metrics.npz")
    assert metrics["train_success"].shape == (1, 2, 1)
    assert metrics["eval_linear_steps"].shape == (1, 2, 2)
    assert "success" in capsys.readouterr().out

    before = (out / "summary.json").read_text()
    assert cli.main(["run", QUICK, *TINY, "--out", str(out)]) == 2
    assert "exists; pass --force" in capsys.readouterr().err
    assert (out / "summary.json").read_text() == before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp dirs left


def test_demo_ran(capsys):
    assert cli.main(["demo", "ran", "--samples", "500", "--epochs", "2"]) == 0
    out = capsys.readouterr().out
    assert "neurons" in out and "NRMSE" in out


def _strict_json(text: str):
    def no_constants(name):
        raise ValueError(f"non-standard JSON constant {name}")

    return json.loads(text, parse_constant=no_constants)


def test_divergence_mid_run_is_reported_and_results_kept(tmp_path, capsys):
    out = tmp_path / "div"
    status = cli.main(["run", QUICK, *TINY, "--set", "ran.eta0=1000", "--set",
                       "experiment.train_episodes=2", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 3
    assert len(err) == 1 and "non-finite" in err[0] and "train_diverged" in err[0]
    summary = _strict_json((out / "summary.json").read_text())  # NaN written as null
    assert summary[0]["train"]["diverged_fraction"] == 1.0
    assert np.load(out / "metrics.npz")["train_diverged"].any()


def _one_error(err: str, message: str) -> None:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("qran: error: ") and message in lines[0], err


def test_rerun_from_config_json_reproduces_the_run_and_warns_on_versions(tmp_path, capsys):
    first, again = tmp_path / "first", tmp_path / "again"
    assert cli.main(["run", QUICK, *TINY, "--out", str(first)]) == 0
    saved = json.loads((first / "config.json").read_text())
    saved["versions"]["jax"] = "0.0.1"
    (tmp_path / "config.json").write_text(json.dumps(saved))
    capsys.readouterr()
    assert cli.main(["run", str(tmp_path / "config.json"), "--quiet", "--out", str(again)]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("qran: warning: ") and "jax 0.0.1 (now" in err[0]
    a, b = np.load(first / "metrics.npz"), np.load(again / "metrics.npz")
    assert sorted(a.files) == sorted(b.files)
    for name in a.files:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    assert json.loads((again / "config.json").read_text())["ran"] == saved["ran"]


def test_rerun_on_another_cpu_codegen_warns_in_one_line(tmp_path, capsys):
    first = tmp_path / "first"
    assert cli.main(["run", QUICK, *TINY, "--out", str(first)]) == 0
    saved = json.loads((first / "config.json").read_text())
    summary = json.loads((first / "summary.json").read_text())
    assert saved["host"] == summary[0]["host"] == cpu_target.fingerprint()
    capsys.readouterr()
    assert cli.main(["run", str(first / "config.json"), "--quiet", "--out",
                     str(tmp_path / "same")]) == 0
    assert capsys.readouterr().err == ""  # this host's own config.json: nothing to say
    saved["host"] = dict(saved["host"], cpu="Another CPU", key="x86_64 AVX512, jaxlib 0.10.2")
    (tmp_path / "config.json").write_text(json.dumps(saved))
    assert cli.main(["run", str(tmp_path / "config.json"), "--quiet", "--out",
                     str(tmp_path / "again")]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("qran: warning: ") and "Another CPU" in err[0]
    assert "in distribution" in err[0]


def test_plot_draws_the_learning_figure_by_default(tmp_path, capsys):
    out = tmp_path / "run"
    assert cli.main(["run", QUICK, *TINY, "--out", str(out)]) == 0
    assert cli.main(["plot", str(out)]) == 0
    assert (out / "figures" / "learning.png").stat().st_size > 1000


def test_run_of_a_study_file_notes_that_it_ignores_the_study_table(tmp_path, capsys):
    study = (ROOT / "configs" / "studies" / "readings.toml").read_text()
    (tmp_path / "readings.toml").write_text(study)
    out = tmp_path / "run"
    assert cli.main(["run", str(tmp_path / "readings.toml"), *TINY, "--set",
                     "env.sensing=ideal", "--out", str(out)]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("qran: note: ")
    assert "qran reproduce --only readings" in err[0]
    assert "study" not in json.loads((out / "config.json").read_text())


def test_bad_instruction_set_variable_is_one_line_and_status_2(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "qran_jax.cli", "run", QUICK], cwd=ROOT,
                          capture_output=True, text=True, timeout=300,
                          env={**os.environ, cpu_target.ENV_VAR: "avx9"})
    assert proc.returncode == 2
    _one_error(proc.stderr, "QRAN_CPU_ISA='avx9': allowed: native, SSE4_2")


@pytest.mark.parametrize("sets, message", [
    (["ran.eta0=nan"], "[ran] eta0 = nan: expected a finite number"),
    (["env.dt=inf"], "[env] dt = inf"),
    (["foo.bar=1"], "[foo]: unknown section"),
    (["sweep.ran.eta0=[]"], "expected a non-empty list"),
    (["sweep.experiment.seeds=[1, 2]"], "[sweep] experiment.seeds: not a sweep key"),
    (["sweep.ran.nope=[1]"], "[ran] nope: unknown key"),
    (["env.dynamics=mjx", "sweep.env.dt=[0.1, 0.5]"], "dt = 0.5 with dynamics = 'mjx'"),
    (["env.dynamics=mjx", "env.cam_height_m=1.3"], "assets/docking.xml fixes it"),
    (['ran.basis="a\\nb"'], "basis = 'a\\nb'"),
])
def test_bad_settings_exit_2_with_one_line_in_process(tmp_path, capsys, sets, message):
    args = [x for s in sets for x in ("--set", s)]
    assert cli.main(["run", QUICK, *args, "--out", str(tmp_path / "o")]) == 2
    _one_error(capsys.readouterr().err, message)
    assert not (tmp_path / "o").exists() and not (tmp_path / "o.ckpt").exists()


@pytest.mark.parametrize("kind", ["empty", "comment", "directory", "binary", "newline_key"])
def test_unusable_config_files_exit_2_with_one_line(tmp_path, capsys, kind):
    path = tmp_path / "c.toml"
    if kind == "directory":
        path.mkdir()
    elif kind == "binary":
        path.write_bytes(b"\x00\xff\xfe")
    elif kind == "newline_key":
        path.write_text('["sec\\ntion\\u2028"]\nx = 1\n')
    else:
        path.write_text("# only a comment\n" if kind == "comment" else "")
    assert cli.main(["run", str(path), "--out", str(tmp_path / "o")]) == 2
    message = {"empty": "is empty", "comment": "is empty", "directory": "is a directory",
               "binary": "not valid UTF-8", "newline_key": "[sec\\ntion\\u2028]: unknown section"}
    _one_error(capsys.readouterr().err, message[kind])
    assert not (tmp_path / "o").exists()
