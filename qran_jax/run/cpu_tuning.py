"""XLA:CPU settings that make the training and evaluation programs about 4x faster on a CPU.

Two defaults of XLA:CPU cost most of a CPU training step (``experiments/profile_step.py``,
docs/benchmarks.md "CPU tuning"):

- jaxlib 0.10 hands reductions to YNNPACK fusions, which run the RAN's basis sums (over the
  [agents, actions, slots, input] differences) about 3x slower than XLA's own loops; the compile
  option ``xla_cpu_experimental_ynn_fusion_type = ""`` keeps them in XLA.
- JAX lowers threefry on the CPU as a rolled loop of five rounds (it compiles faster), and a
  training step draws about ten times, so ten small while loops run per step; the unrolled
  lowering is the one JAX uses on GPUs.

The threefry lowering draws the same bits. Keeping the sums out of YNNPACK rounds some float32
sums 1 ulp otherwise, and makes them round alike at any batch size (YNNPACK is taken from about
64 rows on, so with it a row's sum depended on the batch it ran in: tests/test_cpu_tuning.py).
The pinned runs of tests/test_engine.py (3 agents, float32 and float64) are bit-identical with
and without; larger Q-RAN runs move per seed, as any rounding moves them (README,
"Reproducibility"). ``jit`` is ``jax.jit`` with both applied on a CPU backend; on any other
backend, or with ``QRAN_CPU_TUNING=0`` in the environment, it is plain ``jax.jit``. A jaxlib
that lacks the option or the lowering gets what it supports, silently.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable
from typing import Any

import jax

ENV_VAR = "QRAN_CPU_TUNING"
OPTIONS = {"xla_cpu_experimental_ynn_fusion_type": ""}


def enabled() -> bool:
    """Whether the tuning is on: the default backend is the CPU and ``QRAN_CPU_TUNING`` != 0."""
    return os.environ.get(ENV_VAR, "1") != "0" and jax.default_backend() == "cpu"


def unroll_threefry() -> bool:
    """Lowers threefry unrolled on the CPU too (for every program compiled after the call).

    Returns:
      Whether this JAX has the lowering rule (a private API: another version may not).
    """
    try:
        from jax._src.interpreters import mlir
        from jax._src.random import threefry2x32
        mlir.register_lowering(threefry2x32.threefry2x32_p,
                               threefry2x32._threefry2x32_lowering_rule, platform="cpu")
    except (ImportError, AttributeError):
        return False
    return True


@functools.cache
def compiler_options() -> dict[str, str] | None:
    """``OPTIONS`` if the tuning is on and this jaxlib knows them, else None; sets up threefry."""
    if not enabled():
        return None
    unroll_threefry()
    try:
        jax.jit(lambda x: x + 1, compiler_options=OPTIONS).lower(1.0).compile()
    except Exception:  # noqa: BLE001 (jaxlib raises its own error type for an unknown option)
        return None
    return dict(OPTIONS)


class TunedJit:
    """``jax.jit(fun, **kwargs)`` with ``compiler_options()``, built at its first use (the
    backend is only known then); calls and ``lower`` go to it. Called inside another trace
    (``jax.eval_shape``, an outer jit), where JAX refuses compile options, it is plain."""

    def __init__(self, fun: Callable, **kwargs: Any):
        functools.update_wrapper(self, fun)
        self._fun, self._kwargs = fun, kwargs

    @functools.cached_property
    def _plain(self) -> Callable:
        return jax.jit(self._fun, **self._kwargs)

    @functools.cached_property
    def _jitted(self) -> Callable:
        options = compiler_options()
        return jax.jit(self._fun, compiler_options=options, **self._kwargs) if options else (
            self._plain)

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        tracer = getattr(jax.core, "Tracer", ())
        nested = compiler_options() is not None and any(
            isinstance(x, tracer) for x in jax.tree.leaves((args, kwargs)))
        return (self._plain if nested else self._jitted)(*args, **kwargs)

    def lower(self, *args: Any, **kwargs: Any) -> Any:
        return self._jitted.lower(*args, **kwargs)


def jit(fun: Callable | None = None, **kwargs: Any) -> Any:
    """``jax.jit`` as a decorator (bare or with ``jax.jit``'s keywords), tuned on the CPU."""
    if fun is None:
        return lambda f: TunedJit(f, **kwargs)
    return TunedJit(fun, **kwargs)
