"""Provenance of a report: what produced its numbers (REPORT.md's "Provenance", report.json).

The git commit and whether the working tree was dirty, the versions of the packages the results
depend on, the JAX device, the XLA flags and the host CPU (``cpu_target``), the sha256 of each
run's canonical config and its seeds in words.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import os
import subprocess
from collections.abc import Mapping
from typing import Any

from qran_jax.run import cpu_target


def canonical_json(obj: Any) -> str:
    """JSON with sorted keys and no whitespace (the input of ``config_hash``)."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=list)


def config_hash(config_dict: Mapping[str, Any]) -> str:
    """sha256 of the canonical JSON of ``Config.to_dict()``."""
    return hashlib.sha256(canonical_json(config_dict).encode()).hexdigest()


def git_info(cwd: str | os.PathLike | None = None) -> dict[str, Any]:
    """{"commit": HEAD or None, "dirty": working tree differs from HEAD, or None without git}."""
    def run(*args: str) -> str | None:
        try:
            proc = subprocess.run(["git", *args], capture_output=True, text=True, timeout=20,
                                  cwd=cwd)
        except (OSError, subprocess.SubprocessError):
            return None
        return proc.stdout if proc.returncode == 0 else None

    commit = run("rev-parse", "HEAD")
    status = run("status", "--porcelain") if commit else None
    return {"commit": commit.strip() if commit else None,
            "dirty": None if status is None else bool(status.strip())}


VERSION_PACKAGES = ("qran_jax", "jax", "jaxlib", "mujoco", "mujoco-mjx", "optax", "numpy", "scipy",
                    "matplotlib")


def package_versions() -> dict[str, str | None]:
    """Installed versions of the packages the results depend on (None if not installed)."""
    out = {}
    for name in VERSION_PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    return out


def device_info() -> dict[str, Any]:
    """The JAX device the runs used, the XLA flags and the host CPU (``cpu_target``)."""
    import jax

    dev = jax.devices()[0]
    return {"device_kind": dev.device_kind, "platform": dev.platform,
            "device_count": jax.device_count(), "xla_flags": os.environ.get("XLA_FLAGS", ""),
            "cpu": cpu_target.fingerprint()}


def seed_list(root_seed: int, seeds: int) -> str:
    """The seeds of a run in words (``engine.make_setups``: key i = fold_in(key(root), i))."""
    return f"root_seed {root_seed}: seeds 0..{seeds - 1} (key_i = fold_in(key({root_seed}), i))"
