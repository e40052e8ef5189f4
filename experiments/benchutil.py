"""What every benchmark script shares: the repo path, device facts, memory readings, formatting."""

from __future__ import annotations

import os
import platform
import resource
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))


def device_info() -> dict:
    """Device, platform, versions, the host CPU's ``cpu_target`` fingerprint and host load, for
    the JSON."""
    import jax

    from qran_jax.run import cpu_target

    dev = jax.devices()[0]
    cpu = platform.processor()
    if os.path.exists("/proc/cpuinfo"):
        with open("/proc/cpuinfo") as f:
            cpu = next((line.split(":", 1)[1].strip() for line in f
                        if line.startswith("model name")), cpu)
    return dict(platform=dev.platform, device_kind=dev.device_kind,
                device_count=jax.device_count(), jax_version=jax.__version__,
                cpu_model=cpu, cpu_count=os.cpu_count(), python=platform.python_version(),
                host=platform.node(), cpu_target=cpu_target.fingerprint(),
                loadavg_1_5_15_at_start=list(os.getloadavg()))


def rss_bytes() -> int:
    """This process's peak resident set size, bytes."""
    r = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return r if sys.platform == "darwin" else r * 1024  # Linux reports KiB


def fmt_bytes(n: float | None) -> str:
    """``n`` bytes as B / KiB / MiB / GiB; "-" for None."""
    if n is None:
        return "-"
    for unit in ("B", "KiB", "MiB"):
        if abs(n) < 1024:
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} GiB"
