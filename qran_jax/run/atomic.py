"""Output written whole or not at all: a directory or file assembled aside and renamed into place.

Every command that writes a directory (``qran run``, ``qran probe``, ``experiments/calibrate.py``)
goes through ``atomic_dir``, and figures and renders through ``atomic_file``, so an interrupted
run never leaves something that looks finished and never loses the previous complete one. Both
give what they write the mode of a plain new file or directory under the umask, not the 0600 /
0700 of ``tempfile``'s private names.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any


def plain_mode(directory: bool = False) -> int:
    """The mode a new file (0o666) or directory (0o777) gets under the process's umask."""
    umask = os.umask(0)
    os.umask(umask)
    return (0o777 if directory else 0o666) & ~umask


@contextlib.contextmanager
def atomic_file(path: str | Path) -> Iterator[str]:
    """Yields a temporary sibling of ``path`` (same suffix, so writers that pick the format from
    it still can) that replaces ``path`` when the block completes; removed if the block raises.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.tmp-", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        yield tmp
        os.chmod(tmp, plain_mode())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_json(path: str | Path, doc: Any, **dumps: Any) -> None:
    """Writes ``json.dumps(doc, indent=2, **dumps)`` to ``path`` atomically (``atomic_file``),
    creating its directory."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file(path) as tmp:
        Path(tmp).write_text(json.dumps(doc, indent=2, **dumps))


@contextlib.contextmanager
def atomic_dir(out: str | Path, force: bool) -> Iterator[Path]:
    """Yields a temporary sibling directory that replaces ``out`` when the block completes.

    If the block raises (or is interrupted), the temporary directory is removed and ``out``, if
    it existed, is left as it was.

    Raises:
      FileExistsError: ``out`` exists and ``force`` is false (before anything is written).
    """
    out = Path(out)
    if out.exists() and not force:
        raise FileExistsError(f"output directory {out} exists; pass --force to replace it")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    try:
        yield tmp
        os.chmod(tmp, plain_mode(directory=True))
        if out.exists():
            old = out.with_name(f".{out.name}.old-{os.getpid()}")
            out.rename(old)
            tmp.rename(out)
            shutil.rmtree(old)
        else:
            tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
