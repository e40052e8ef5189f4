"""Checkpoints and resume: atomic files, bit-identical resumed runs (in-process and after SIGKILL),
refusals (another config, another version, a damaged file, an interrupted run in the way)."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from qran_jax import cli
from qran_jax.run import checkpoint, engine, results
from qran_jax.run import config as C

ROOT = Path(__file__).resolve().parents[1]
# Kinematic base, ideal sensing, short chunks: many chunk boundaries in a few seconds of training
# (about 25 chunks of 40 steps); one controller and no trajectories keep compiling short.
TINY_TOML = """
[experiment]
name = "tiny"
seeds = 2
train_episodes = 2
eval_poses = 2
chunk_steps = 40
trajectory_seeds = 0
controllers = ["qran"]
[env]
dynamics = "kinematic"
sensing = "ideal"
[ran]
capacity = 16
"""
TWO_GROUPS = TINY_TOML + '[sweep]\n"ran.capacity" = [16, 32]\n'  # capacity is static


def tiny(tmp_path: Path, text: str = TINY_TOML) -> Path:
    path = tmp_path / "tiny.toml"
    path.write_text(text)
    return path


def arrays_of(res: engine.Results) -> dict[str, np.ndarray]:
    return results.metrics_arrays(res)


def assert_same(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    assert sorted(a) == sorted(b)
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("qran: error: "), err
    return lines[0]


# ---------------------------------------------------------------------------------------------
# Files


def test_config_hash_is_canonical_and_tells_configs_apart(tmp_path):
    cfg = C.load(tiny(tmp_path))
    d = cfg.to_dict()
    assert checkpoint.config_hash(d) == checkpoint.config_hash(dict(reversed(list(d.items()))))
    assert len(checkpoint.config_hash(d)) == 64
    other = C.load(tiny(tmp_path), ["ran.eta0=0.25"]).to_dict()
    assert checkpoint.config_hash(other) != checkpoint.config_hash(d)


def test_write_npz_is_atomic(tmp_path, monkeypatch):
    path = tmp_path / "state.npz"
    checkpoint.write_npz(path, {"a": np.arange(3)})

    def crash(*args, **kwargs):
        raise KeyboardInterrupt  # as if killed mid-write

    monkeypatch.setattr(np, "savez", crash)
    with pytest.raises(KeyboardInterrupt):
        checkpoint.write_npz(path, {"a": np.arange(5)})
    np.testing.assert_array_equal(np.load(path)["a"], np.arange(3))  # the last good one
    assert [p.name for p in tmp_path.iterdir()] == ["state.npz"]  # no temporary file left


def test_locate_accepts_the_checkpoint_or_its_run_directory(tmp_path):
    ck = tmp_path / "run.ckpt"
    ck.mkdir()
    checkpoint.write_npz(ck / checkpoint.STATE, {"a": np.zeros(1)})
    assert checkpoint.locate(ck, None) == (ck, tmp_path / "run")
    assert checkpoint.locate(tmp_path / "run", None) == (ck, tmp_path / "run")
    assert checkpoint.locate(ck, tmp_path / "o") == (ck, tmp_path / "o")
    with pytest.raises(checkpoint.CheckpointError, match="no checkpoint there"):
        checkpoint.locate(tmp_path / "absent", None)


# ---------------------------------------------------------------------------------------------
# Resume in-process: a crash simulated at a chunk boundary of the second group


class Crash(Exception):
    pass


def resumed_after_crash(cfg: C.Config, ck: Path, at_chunk: int) -> engine.Results:
    """``cfg`` run with a checkpoint every chunk, crashed after chunk ``at_chunk`` was saved,
    then resumed from the checkpoint: the resumed run's results."""
    saver = checkpoint.Saver(ck, cfg.to_dict(), every=1)
    after_chunk = saver.after_chunk

    def crash(index, chunk, agents):
        after_chunk(index, chunk, agents)
        if chunk == at_chunk:
            raise Crash

    saver.after_chunk = crash
    with pytest.raises(Crash):
        engine.run(cfg, progress=False, saver=saver)
    assert checkpoint.read_state(ck).chunk == at_chunk
    return engine.run(cfg, progress=False,
                      saver=checkpoint.Saver(ck, cfg.to_dict(), every=1, resume=True))


def test_resumed_run_is_bit_identical_and_skips_finished_work(tmp_path, monkeypatch):
    cfg = C.load(tiny(tmp_path, TWO_GROUPS))
    calls = []
    real_chunk = engine.chunk_batch
    monkeypatch.setattr(engine, "chunk_batch", lambda *a, **k: calls.append(1) or real_chunk(*a, **k))
    reference = arrays_of(engine.run(cfg, progress=False))
    n_total = len(calls)

    ck = tmp_path / "run.ckpt"
    saver = checkpoint.Saver(ck, cfg.to_dict(), every=2)
    after_chunk = saver.after_chunk

    def crash_at_group_1_chunk_3(index, chunk, agents):
        after_chunk(index, chunk, agents)
        if index == 1 and chunk == 3:
            raise Crash

    saver.after_chunk = crash_at_group_1_chunk_3
    with pytest.raises(Crash):
        engine.run(cfg, progress=False, saver=saver)
    state = checkpoint.read_state(ck)
    assert (state.groups_done, state.chunk) == (1, 2) and state.leaves
    done_0 = int(np.load(ck / "group-000.npz")["chunk"])

    calls.clear()
    resumed = engine.run(cfg, progress=False,
                         saver=checkpoint.Saver(ck, cfg.to_dict(), every=2, resume=True))
    assert_same(arrays_of(resumed), reference)
    assert len(calls) == n_total - done_0 - 2  # group 0 and two chunks of group 1 not redone


@pytest.mark.slow  # ~25 s; the resume in fixed buffers stays in the suite
def test_resume_in_growing_slots_is_bit_identical(tmp_path):
    """Buffers from 2 slots up to capacity 32, a crash mid-growth: the resumed run picks the
    slots the first run had (they follow the carry alone) and gives its every array."""
    text = TINY_TOML.replace("capacity = 16", "capacity = 32\nerr_threshold = 0.01").replace(
        'name = "tiny"', 'name = "tiny"\nstart_capacity = 2')
    cfg = C.load(tiny(tmp_path, text))
    reference = arrays_of(engine.run(cfg, progress=False))
    assert reference["train_neurons"].max() > 4  # the nets outgrew the first buffers
    assert_same(arrays_of(resumed_after_crash(cfg, tmp_path / "run.ckpt", 9)), reference)


# ---------------------------------------------------------------------------------------------
# The command line


def test_resume_with_another_config_exits_2(tmp_path, capsys):
    path = tiny(tmp_path)
    ck = tmp_path / "run.ckpt"
    checkpoint.Saver(ck, C.load(path).to_dict(), every=1)._write_state(0, 0, None)
    status = cli.main(["run", str(path), "--set", "ran.eta0=0.25", "--resume", str(ck), "--quiet"])
    assert status == 2
    assert "is of a different config" in one_error_line(capsys.readouterr().err)
    assert not (tmp_path / "run").exists()


def test_resume_refuses_other_versions_and_damaged_files(tmp_path, capsys, monkeypatch):
    path = tiny(tmp_path)
    ck = tmp_path / "run.ckpt"
    checkpoint.Saver(ck, C.load(path).to_dict(), every=1)._write_state(0, 0, None)
    monkeypatch.setattr(checkpoint, "versions", lambda: {"qran_jax": "9.9", "jax": "0",
                                                         "backend": "cpu", "devices": "1"})
    assert cli.main(["run", str(path), "--resume", str(ck), "--quiet"]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert "(now 9.9)" in line and "not be bit-identical" in line
    (ck / checkpoint.STATE).write_bytes(b"PK\x03\x04 not a zip")
    assert cli.main(["run", str(path), "--resume", str(ck), "--quiet"]) == 2
    assert "is damaged" in one_error_line(capsys.readouterr().err)


def test_an_interrupted_run_is_not_silently_replaced(tmp_path, capsys):
    path = tiny(tmp_path)
    out = tmp_path / "run"
    checkpoint.Saver(checkpoint.directory_for(out), C.load(path).to_dict(), 1)._write_state(0, 0,
                                                                                          None)
    assert cli.main(["run", str(path), "--out", str(out), "--quiet"]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert "interrupted run" in line and "--resume" in line
    assert cli.main(["run", str(path), "--out", str(out), "--checkpoint-every", "-1"]) == 2
    assert "--checkpoint-every -1" in one_error_line(capsys.readouterr().err)


def _qran(args: list[str], env: dict[str, str]) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "qran_jax.cli", "run", *args, "--quiet"],
                            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def _kill_when(proc: subprocess.Popen, ck: Path, ready, delay_s: float) -> bool:
    """SIGKILLs ``proc`` ``delay_s`` after ``ready(state)`` holds; False if it finished first."""
    while proc.poll() is None:
        try:
            state = checkpoint.read_state(ck) if (ck / checkpoint.STATE).exists() else None
        except checkpoint.CheckpointError:
            state = None
        if state is not None and ready(state):
            time.sleep(delay_s)
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            return True
        time.sleep(0.005)
    return False


@pytest.mark.slow  # kills at random points; the unit suite resumes at chunk boundaries (tests above)
def test_sigkill_at_random_points_then_resume_is_bit_identical(tmp_path):
    """A run killed three times (right after its first checkpoint, then at two random later
    chunks, each after a random delay) and resumed writes the uninterrupted run's arrays."""
    path = tiny(tmp_path)
    env = {**os.environ, "JAX_COMPILATION_CACHE_DIR": str(tmp_path / "jax-cache"),
           "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
           "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0"}  # later processes skip compiling
    ref = _qran([str(path), "--out", str(tmp_path / "ref"), "--checkpoint-every", "0"], env)
    assert ref.wait(timeout=300) == 0, ref.stderr.read()
    assert not checkpoint.directory_for(tmp_path / "ref").exists()

    out = tmp_path / "run"
    ck = checkpoint.directory_for(out)
    rng = random.Random(13)
    k1 = rng.randint(3, 10)
    k2 = rng.randint(k1 + 3, 20)
    kills = [lambda s: True, lambda s: s.chunk >= k1, lambda s: s.chunk >= k2]
    killed = 0
    for i, ready in enumerate(kills):
        args = [str(path), "--out", str(out), "--checkpoint-every", "1"]
        proc = _qran(args + (["--resume", str(ck)] if i else []), env)
        killed += _kill_when(proc, ck, ready, rng.uniform(0.0, 0.05))
        assert proc.returncode in (0, -signal.SIGKILL), proc.stderr.read()
        if proc.returncode == 0:
            break
    assert killed >= 2
    if not (out / "metrics.npz").exists():
        final = _qran([str(path), "--resume", str(ck), "--checkpoint-every", "1"], env)
        assert final.wait(timeout=300) == 0, final.stderr.read()
    with np.load(out / "metrics.npz") as a, np.load(tmp_path / "ref" / "metrics.npz") as b:
        assert_same({n: a[n] for n in a.files}, {n: b[n] for n in b.files})
    assert not ck.exists()  # removed once the outputs are written
