"""The instruction set XLA:CPU compiles for, and the fingerprint of the CPU a run's floats came from.

XLA:CPU writes code for the host's own instruction set unless told otherwise. On a CPU with
AVX-512 it writes other vector code for the same loops (other instructions, other reduction
orders; which of them matters was not measured), so some float32 sums round otherwise, and
Table I's chaotic learner turns one ulp into another episode: the pinned run of
tests/test_engine.py, written on an AVX2 AMD EPYC, gave the supervised RAN's episode 625 steps
instead of 626 on an AVX-512 Intel Xeon, and the quickstart's Q-RAN rate 0.039 instead of 0.087
(docs/benchmarks.md, "Portability").

XLA's ``--xla_cpu_max_isa`` caps the instruction set. It is read from ``XLA_FLAGS`` when the CPU
backend starts; as a per-program compile option it is accepted and ignored (jaxlib 0.10). So
``apply``, run when qran_jax is imported, appends ``--xla_cpu_max_isa=AVX2`` to ``XLA_FLAGS``
on an x86-64 host, unless the backend has already started or ``XLA_FLAGS`` names a cap of its own.
Every x86-64 CPU since 2013 (Haswell, Zen) has AVX2 with FMA; with the cap the two CPU models
measured (an AMD EPYC, an AVX-512 Intel Xeon) give the same numbers: the pins hold and the
quickstart gives 0.087 on both. (LLVM still tunes for the host's CPU model within the cap, so
other models may yet differ: the pins' fallback covers that.)
``QRAN_CPU_ISA`` chooses another cap (one of ``ISAS``) or ``native`` (none).
"""

from __future__ import annotations

import os
import platform
import sys
from functools import cache

ENV_VAR = "QRAN_CPU_ISA"
DEFAULT = "AVX2"
# XLA:CPU's names for --xla_cpu_max_isa (xla/service/cpu/cpu_options), lowest first.
ISAS = ("SSE4_2", "AVX", "AVX2", "AVX512", "AVX512_VNNI", "AVX512_BF16", "AMX", "AMX_FP16")
FLAG = "--xla_cpu_max_isa"
MARK = "QRAN_CPU_ISA_APPLIED"  # the cap qran_jax put in XLA_FLAGS (children inherit both)
# /proc/cpuinfo flags recorded with a run: those XLA:CPU's code generation may use.
SIMD_FLAGS = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512dq", "avx512bw", "avx512vl",
              "avx512_vnni", "avx512_bf16", "avx512_fp16", "amx_tile", "asimd", "sve")
# The host's instruction set in XLA's terms: the highest ISAS entry whose flags it has.
_NEEDS = {"SSE4_2": ("sse4_2",), "AVX": ("avx",), "AVX2": ("avx2", "fma"),
          "AVX512": ("avx512f", "avx512dq", "avx512bw", "avx512vl"),
          "AVX512_VNNI": ("avx512_vnni",), "AVX512_BF16": ("avx512_bf16",),
          "AMX": ("amx_tile",), "AMX_FP16": ("amx_fp16",)}

_state: dict[str, str] = {}


def is_x86() -> bool:
    """Whether this host is x86-64 (the only one ``--xla_cpu_max_isa`` applies to)."""
    return platform.machine().lower() in ("x86_64", "amd64")


def requested() -> str:
    """``QRAN_CPU_ISA`` (upper case; ``native`` lower case), or ``DEFAULT`` when unset.

    Raises:
      ValueError: the variable names no entry of ``ISAS`` nor ``native``.
    """
    value = os.environ.get(ENV_VAR, "").strip() or DEFAULT
    if value.lower() == "native":
        return "native"
    if value.upper() not in ISAS:
        raise ValueError(f"{ENV_VAR}={value!r}: allowed: native, {', '.join(ISAS)}")
    return value.upper()


def _flag_in(flags: str) -> str | None:
    """The value of ``--xla_cpu_max_isa`` in an ``XLA_FLAGS`` string, or None."""
    for word in flags.split():
        if word.startswith(FLAG + "="):
            return word.split("=", 1)[1].upper()
    return None


def backend_started() -> bool:
    """Whether JAX's backends have started (after which XLA_FLAGS and device counts are fixed)."""
    if "jax" not in sys.modules:  # no backend without jax; importing it here would cost start-up
        return False
    try:
        from jax._src import xla_bridge
        return bool(xla_bridge.backends_are_initialized())
    except (ImportError, AttributeError):  # a JAX without the (private) query: assume not
        return False


def apply() -> str:
    """Puts the cap in ``XLA_FLAGS`` for the CPU backend to come (once a process); returns
    the cap in force: an ``ISAS`` name, ``native``, or a sentence saying why it is unknown.

    A cap that ``XLA_FLAGS`` names is kept, unless qran_jax put it there in a parent process
    (``MARK``): a child started with another ``QRAN_CPU_ISA`` gets that one.

    Raises:
      ValueError: ``QRAN_CPU_ISA`` is not allowed (``requested``).
    """
    if "cap" in _state:
        return _state["cap"]
    want, flags = requested(), os.environ.get("XLA_FLAGS", "")
    own = _flag_in(flags)
    if own is not None and os.environ.get(MARK) == own:
        flags, own = " ".join(w for w in flags.split() if not w.startswith(FLAG + "=")), None
    if not is_x86():
        cap = "native"  # XLA knows no ISA names for other architectures
    elif own is not None:
        cap = own
    elif backend_started():
        cap = "unknown (the CPU backend started before qran_jax was imported)"
        print(f"qran_jax: warning: the XLA CPU backend started before qran_jax was imported, so "
              f"{FLAG}={want} was not applied: floats may differ from other CPU models' "
              "(import qran_jax before using JAX)", file=sys.stderr)
    else:
        if want != "native":
            flags = f"{flags} {FLAG}={want}".strip()
            os.environ[MARK] = want
        os.environ["XLA_FLAGS"] = flags
        cap = want
    _state["cap"] = cap
    return cap


@cache
def _cpuinfo() -> tuple[str, tuple[str, ...]]:
    """(model name with its family and model numbers, flags) of the first CPU in /proc/cpuinfo;
    ``platform.processor()`` and no flags where there is none."""
    try:
        with open("/proc/cpuinfo") as f:
            text = f.read()
    except OSError:
        return platform.processor(), ()
    first: dict[str, str] = {}
    for line in text.split("\n\n")[0].splitlines():
        key, _, value = line.partition(":")
        first.setdefault(key.strip(), value.strip())
    name = first.get("model name") or first.get("Model") or platform.processor()
    if "cpu family" in first and "model" in first:
        name += f" (family {first['cpu family']}, model {first['model']})"
    return name, tuple((first.get("flags") or first.get("Features") or "").split())


def host_isa(flags: tuple[str, ...]) -> str:
    """The highest ``ISAS`` entry whose /proc/cpuinfo ``flags`` all appear (x86-64), else
    ``platform.machine()``."""
    if not is_x86():
        return platform.machine()
    have = [isa for isa in ISAS if all(f in flags for f in _NEEDS[isa])]
    return have[-1] if have else "x86-64"


def codegen(cap: str, host: str) -> str:
    """The instruction set XLA:CPU writes code for: the lower of ``cap`` and ``host``."""
    if host not in ISAS or cap == "native":
        return host
    return min(cap, host, key=ISAS.index) if cap in ISAS else "unknown"


def fingerprint() -> dict[str, str]:
    """What a run's float32 numbers depend on besides the code: the CPU model, its SIMD flags,
    the cap in force and the instruction set XLA:CPU compiled for, and jaxlib's version.

    ``key`` joins the last two: two hosts with the same key run the same CPU programs.
    """
    import jaxlib

    model, flags = _cpuinfo()
    cap = _state.get("cap") or apply()
    isa = codegen(cap, host_isa(flags))
    return {"cpu": model or "unknown", "machine": platform.machine(),
            "simd_flags": " ".join(f for f in SIMD_FLAGS if f in flags),
            "xla_cpu_max_isa": cap, "codegen_isa": isa, "jaxlib": jaxlib.__version__,
            "key": f"{platform.machine()} {isa}, jaxlib {jaxlib.__version__}"}


def describe(fp: dict[str, str]) -> str:
    """One line of ``fingerprint()``'s facts, for logs and reports."""
    return (f"{fp.get('cpu', '?')} ({fp.get('machine', '?')}; SIMD {fp.get('simd_flags') or '-'});"
            f" XLA:CPU code for {fp.get('codegen_isa', '?')} (cap {fp.get('xla_cpu_max_isa', '?')}"
            f"), jaxlib {fp.get('jaxlib', '?')}")
