"""Output written whole or not at all: a directory assembled aside and renamed into place.

Every command that writes a directory (``qran run``, ``qran probe``, ``experiments/calibrate.py``)
goes through ``atomic_dir``, so an interrupted run never leaves something that looks finished
and never loses the previous complete one.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path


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
