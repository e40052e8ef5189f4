"""One XLA CPU device per core for ``qran``'s commands, so a CPU host runs on all its cores.

XLA:CPU runs a program of small vmapped steps (an env step of 64 agents, a rollout of 64 lanes)
on about one core: its threads split only large operations. JAX exposes one CPU device unless
told otherwise, so the other cores of a CPU host stay idle. ``qran`` asks for one device per
core (``jax_num_cpu_devices``) and the engine and the probes split their agents, poses or
trajectories over the devices (``sharding.per_device``), each device running its own share.
On this project's 2-core VM that made a headroom run about 2.3x and training 1.7x faster,
with the same numbers (docs/benchmarks.md, "Two CPU devices").

``QRAN_CPU_DEVICES`` sets the count: ``auto`` (the default: the cores this process may use) or
a whole number from 1. ``XLA_FLAGS`` naming ``--xla_force_host_platform_device_count`` wins.
It only applies before JAX's backends start, and it does not touch an accelerator's devices.
"""

from __future__ import annotations

import os

ENV_VAR = "QRAN_CPU_DEVICES"
XLA_FLAG = "--xla_force_host_platform_device_count"


def cores() -> int:
    """The cores this process may run on (its affinity mask where the OS has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def requested() -> int:
    """``QRAN_CPU_DEVICES`` as a count (``auto`` or unset: ``cores()``).

    Raises:
      ValueError: the variable is neither ``auto`` nor a whole number from 1.
    """
    value = os.environ.get(ENV_VAR, "").strip().lower() or "auto"
    if value == "auto":
        return cores()
    if not value.isdigit() or int(value) < 1:
        raise ValueError(f"{ENV_VAR}={os.environ[ENV_VAR]!r}: allowed: auto or a whole number "
                         "from 1")
    return int(value)


def apply() -> int | None:
    """Asks JAX for ``requested()`` CPU devices, unless ``XLA_FLAGS`` sets a count or the
    backends have started (then the count stays as it is).

    Returns:
      The count asked for, or None where nothing was changed.

    Raises:
      ValueError: a bad ``QRAN_CPU_DEVICES`` (``requested``).
    """
    import jax

    from qran_jax.run import cpu_target

    n = requested()
    if XLA_FLAG in os.environ.get("XLA_FLAGS", "") or cpu_target.backend_started():
        return None
    jax.config.update("jax_num_cpu_devices", n)
    return n
