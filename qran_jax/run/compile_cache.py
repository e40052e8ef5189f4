"""JAX's persistent compilation cache, on by default in ``qran run`` and ``qran reproduce``.

A run compiles one program per static shape (training chunks per buffer size, evaluation, the
probe); on a 2-core CPU that is about half of the quickstart's time. The cache keeps the compiled
programs on disk, so a run repeated with the same shapes on the same backend loads them instead.
"""

from __future__ import annotations

import argparse
import os
import threading
from pathlib import Path


def default_dir() -> Path:
    """Where the cache lives unless ``--compile-cache`` says: ``$QRAN_COMPILE_CACHE``, else
    ``$XDG_CACHE_HOME/qran_jax/jax-cache`` (``~/.cache`` without it)."""
    if os.environ.get("QRAN_COMPILE_CACHE"):
        return Path(os.environ["QRAN_COMPILE_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "qran_jax" / "jax-cache"


def enable(path: str | os.PathLike) -> Path:
    """Turns on JAX's persistent compilation cache in ``path`` (created if needed)."""
    import jax

    path = Path(path).expanduser()
    path.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    return path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``--compile-cache`` and ``--no-compile-cache`` options of a subcommand."""
    parser.add_argument("--compile-cache", metavar="CACHE",
                        help="JAX persistent compilation cache directory (default "
                        "$QRAN_COMPILE_CACHE or ~/.cache/qran_jax/jax-cache)")
    parser.add_argument("--no-compile-cache", action="store_true",
                        help="do not use the persistent compilation cache")


def from_args(args: argparse.Namespace) -> Path | None:
    """Enables the cache the options ask for; returns its directory (None: off)."""
    if args.no_compile_cache:
        return None
    return enable(args.compile_cache or default_dir())


# JAX's duration event around every backend compile, a load from the persistent cache included.
BACKEND_COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"


class CompileClock:
    """Seconds JAX spends compiling programs (or loading them from the persistent cache) while
    the clock runs, and how many: ``with CompileClock() as clock: ...; clock.seconds``.

    Only the compiles of the thread that started the clock count (JAX reports each in the
    thread that compiles), so work drawn in another thread meanwhile is not counted here.
    """

    def __init__(self) -> None:
        self.seconds, self.programs = 0.0, 0
        self._thread: int | None = None

    def _listen(self, event: str, duration: float, **_: object) -> None:
        if event == BACKEND_COMPILE_EVENT and threading.get_ident() == self._thread:
            self.seconds += duration
            self.programs += 1

    def __enter__(self) -> CompileClock:
        import jax

        self._thread = threading.get_ident()
        jax.monitoring.register_event_duration_secs_listener(self._listen)
        return self

    def __exit__(self, *exc: object) -> None:
        import jax

        jax.monitoring.unregister_event_duration_listener(self._listen)
