"""Checkpoints of a training run at chunk boundaries, so that a crashed run can be resumed.

A checkpoint directory (``OUT.ckpt`` beside the output directory OUT of ``qran run``) holds:

- ``state.npz``: the run's meta data (format, the config's sha256, the versions, the number of
  compile groups whose training is finished, the chunk index of the group in progress) and the
  carry (``agent.Agent``, every leaf as flattened by ``jax.tree``) of the group in progress;
- ``group-NNN.npz``: the carry of compile group NNN after its last training chunk (written once,
  when its training ends, before the ``state.npz`` that counts it as finished).

Every file is written to a temporary name, fsynced and renamed over the old one (``os.replace``),
so a crash mid-write leaves the previous good checkpoint. Only the real agents' rows are stored
(not the padding to the device count). Resuming reruns the missing chunks from the stored carry;
every random stream is folded from the seed's key and the agent's step count (``agent.py``), so
the resumed run's numbers are bit-identical to an uninterrupted run's.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import tempfile
import zipfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

from qran_jax.run.config import ConfigError

FORMAT = 1
STATE = "state.npz"
SUFFIX = ".ckpt"
_META = "__meta__"


class CheckpointError(ConfigError):
    """A checkpoint that cannot be used (missing, damaged, of another config): one line, exit 2."""


def config_hash(config_dict: Mapping[str, Any]) -> str:
    """sha256 (hex) of the canonical JSON (sorted keys, no spaces) of ``Config.to_dict()``."""
    text = json.dumps(config_dict, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def directory_for(out: str | Path) -> Path:
    """The checkpoint directory of output directory ``out``: its sibling ``out.ckpt``."""
    out = Path(out)
    return out.with_name(out.name + SUFFIX)


def locate(resume: str | Path, out: str | Path | None) -> tuple[Path, Path]:
    """(checkpoint directory, output directory) for ``--resume RESUME [--out OUT]``.

    RESUME is a checkpoint directory or the output directory it belongs to (``X`` for
    ``X.ckpt``); the output directory defaults to the checkpoint's name without ``.ckpt``.

    Raises:
      CheckpointError: no checkpoint there, or no output directory can be derived.
    """
    directory = Path(resume)
    if not (directory / STATE).is_file() and (directory_for(directory) / STATE).is_file():
        directory = directory_for(directory)
    if not (directory / STATE).is_file():
        raise CheckpointError(f"--resume {resume}: no checkpoint there ({STATE} not found)")
    if out is None and not directory.name.endswith(SUFFIX):
        raise CheckpointError(f"--resume {resume}: the name does not end in {SUFFIX}; name the "
                              "output directory with --out")
    return directory, Path(out) if out is not None else directory.with_name(
        directory.name[: -len(SUFFIX)])


def _fsync_dir(directory: Path) -> None:
    """Makes a rename inside ``directory`` durable (where the platform allows)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_npz(path: Path, arrays: Mapping[str, np.ndarray]) -> None:
    """Writes ``arrays`` to ``path`` atomically: temporary file, fsync, ``os.replace``."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.tmp-", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


def _read_npz(path: Path) -> dict[str, np.ndarray]:
    """Every array of an npz file; CheckpointError if it is missing or damaged."""
    try:
        with np.load(path, allow_pickle=False) as npz:
            return {k: npz[k] for k in npz.files}
    except FileNotFoundError:
        raise CheckpointError(f"{path} not found: not a checkpoint of `qran run`") from None
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as err:
        raise CheckpointError(f"{path} is damaged ({type(err).__name__}); start over "
                              "with --force") from None


def _leaves_arrays(leaves: Sequence[np.ndarray]) -> dict[str, np.ndarray]:
    return {f"leaf_{i:05d}": np.asarray(x) for i, x in enumerate(leaves)}


def _arrays_leaves(arrays: Mapping[str, np.ndarray]) -> list[np.ndarray]:
    return [arrays[k] for k in sorted(k for k in arrays if k.startswith("leaf_"))]


@dataclasses.dataclass(frozen=True)
class State:
    """What a checkpoint says about a run.

    Attributes:
      config_sha256: ``config_hash`` of the run's config.
      versions: qran_jax, jax and backend of the writer (a resume must match them).
      groups_done: compile groups (in ``Program.groups`` order) whose training is finished.
      chunk: training chunks run so far in group ``groups_done`` (the group in progress).
      leaves: the in-progress group's carry, flattened (empty if none is in progress).
    """

    config_sha256: str
    versions: dict[str, str]
    groups_done: int
    chunk: int
    leaves: list[np.ndarray]


def read_state(directory: str | Path) -> State:
    """Reads ``directory/state.npz``; CheckpointError if it is missing or damaged."""
    arrays = _read_npz(Path(directory) / STATE)
    try:
        meta = json.loads(str(arrays[_META]))
        if meta["format"] != FORMAT:
            raise CheckpointError(f"{directory}: checkpoint format {meta['format']}, this qran "
                                  f"reads format {FORMAT}; start over with --force")
        return State(meta["config_sha256"], dict(meta["versions"]), int(meta["groups_done"]),
                     int(meta["chunk"]), _arrays_leaves(arrays))
    except (KeyError, TypeError, ValueError) as err:
        raise CheckpointError(f"{directory / STATE} is damaged ({err!r}); start over with "
                              "--force") from None


def versions() -> dict[str, str]:
    """What a resumed run must share with the run that wrote the checkpoint.

    The device count is among them: it sets the padded batch size, and XLA's CPU code for a
    batch of another size can round differently (an agent's numbers are not always independent
    of its batch; tests/test_engine.py checks small nets only). On the CPU backend the
    ``cpu_target`` key is too: another instruction set or jaxlib rounds float32 sums otherwise
    (README, "Reproducibility").
    """
    from qran_jax import __version__
    from qran_jax.run import cpu_target

    out = {"qran_jax": __version__, "jax": jax.__version__, "backend": jax.default_backend(),
           "devices": str(jax.device_count())}
    if out["backend"] == "cpu":
        out["cpu"] = cpu_target.fingerprint()["key"]
    return out


class Saver:
    """Writes a run's checkpoints and hands a resumed run its stored carries.

    The engine calls ``restored`` when it starts a compile group, ``after_chunk`` after every
    training chunk and ``group_trained`` when a group's training ends. Only process 0 writes.

    Args:
      directory: the checkpoint directory (created at the first write).
      config_dict: ``Config.to_dict()`` of the run (its hash is stored and checked).
      every: a checkpoint after every ``every``-th chunk of a group (and when a group's training
        ends); 0 writes none (a resumed run still reads its checkpoint).
      resume: continue from the checkpoint in ``directory``.

    Raises:
      CheckpointError: ``resume`` and the checkpoint is missing, damaged, of another config or
        written by other versions.
    """

    def __init__(self, directory: str | Path, config_dict: Mapping[str, Any], every: int,
                 resume: bool = False):
        self.directory, self.every = Path(directory), every
        self.sha256 = config_hash(config_dict)
        self.state = self._check(read_state(self.directory)) if resume else None
        if self.directory.is_dir() and jax.process_index() == 0:
            for stale in self.directory.glob(".*.tmp-*"):  # left by a kill mid-write
                stale.unlink(missing_ok=True)

    def _check(self, state: State) -> State:
        """``state`` if it belongs to this config and these versions, else CheckpointError."""
        if state.config_sha256 != self.sha256:
            raise CheckpointError(
                f"checkpoint {self.directory} is of a different config (sha256 "
                f"{state.config_sha256[:12]}, this config {self.sha256[:12]}); resume with the "
                "config and --set options it was written with, or start over with --force")
        mine = versions()
        if state.versions != mine:
            diff = ", ".join(f"{k} {state.versions.get(k)} (now {v})" for k, v in mine.items()
                             if state.versions.get(k) != v)
            raise CheckpointError(f"checkpoint {self.directory} was written by {diff}: a resumed "
                                  "run would not be bit-identical; start over with --force")
        return state

    def restored(self, index: int) -> tuple[int, list[np.ndarray]] | None:
        """(chunks run, flattened carry) stored for group ``index``, or None to start it fresh."""
        if self.state is None:
            return None
        if index < self.state.groups_done:
            path = self.directory / f"group-{index:03d}.npz"
            if not path.is_file():
                return None  # it trained no chunk (no episodes): it is rebuilt as it was
            stored = _read_npz(path)
            return int(stored["chunk"]), _arrays_leaves(stored)
        if index == self.state.groups_done and self.state.leaves:
            return self.state.chunk, self.state.leaves
        return None

    def after_chunk(self, index: int, chunk: int, agents: Callable[[], Any]) -> None:
        """Called after chunk ``chunk`` (1-based) of group ``index``; ``agents`` is a callable
        returning the real agents' carry as host arrays (gathered only when a checkpoint is due)."""
        if self.every > 0 and chunk % self.every == 0:
            self._write_state(index, chunk, agents())

    def group_trained(self, index: int, chunk: int, agents: Callable[[], Any]) -> None:
        """Called when group ``index`` finished training after ``chunk`` chunks (see above)."""
        restored_done = self.state is not None and index < self.state.groups_done
        if self.every <= 0 or chunk == 0 or restored_done:
            return
        leaves = jax.tree.leaves(agents())
        if jax.process_index() == 0:
            self.directory.mkdir(parents=True, exist_ok=True)
            write_npz(self.directory / f"group-{index:03d}.npz",
                      {**_leaves_arrays(leaves), "chunk": np.asarray(chunk)})
        self._write_state(index + 1, 0, None)

    def _write_state(self, index: int, chunk: int, agents: Any | None) -> None:
        """Writes state.npz: groups before ``index`` finished, ``index`` at ``chunk`` with the
        host carry ``agents`` (None: no group in progress)."""
        leaves = [] if agents is None else jax.tree.leaves(agents)
        if jax.process_index() != 0:
            return
        self.directory.mkdir(parents=True, exist_ok=True)
        meta = {"format": FORMAT, "config_sha256": self.sha256, "versions": versions(),
                "groups_done": index, "chunk": chunk}
        write_npz(self.directory / STATE, {_META: np.asarray(json.dumps(meta)),
                                           **_leaves_arrays(leaves)})

    def finish(self) -> None:
        """Removes the checkpoint directory once the run's outputs are written."""
        if jax.process_index() == 0:
            shutil.rmtree(self.directory, ignore_errors=True)
