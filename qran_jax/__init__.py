"""qran_jax: Q-RAN (Q-learning with a Resource Allocating Network) in JAX.

The package is in layers (docs/architecture.md): ``base``, ``learn``, ``tasks``, ``run``,
``study``, ``viz``, then the commands (``cli``, ``reproduce``). The flat names of earlier releases
(``from qran_jax import ran``, ``qran_jax.envs``) still resolve here, with a DeprecationWarning,
for this release only.
"""

import contextlib
import importlib
import importlib.metadata
import pathlib
import tomllib
import warnings

from qran_jax.run import cpu_target as _cpu_target


def _version() -> str:
    """The installed distribution's version, else pyproject.toml's beside the package (a tree
    put on PYTHONPATH), else "unknown"."""
    with contextlib.suppress(importlib.metadata.PackageNotFoundError):
        return importlib.metadata.version("qran_jax")
    pyproject = pathlib.Path(__file__).resolve().parents[1] / "pyproject.toml"
    with contextlib.suppress(OSError, tomllib.TOMLDecodeError, KeyError):
        return str(tomllib.loads(pyproject.read_text())["project"]["version"])
    return "unknown"


__version__ = _version()

# Before any JAX computation starts the CPU backend: the same code on every x86-64. A bad
# QRAN_CPU_ISA is left for `qran` to report in one line (and for fingerprint() to raise).
with contextlib.suppress(ValueError):
    _cpu_target.apply()

_MOVED = {
    "validate": "base.validate", "stats": "base.stats",
    "ran": "learn.ran", "qlearning": "learn.qlearning", "mlp_q": "learn.mlp_q",
    "envs": "tasks.docking", "controllers": "tasks.docking.controllers",
    **{name: f"run.{name}" for name in (
        "config", "agent", "engine", "checkpoint", "sharding", "compile_cache", "cpu_tuning",
        "cpu_target", "results", "atomic", "policy_probe")},
    "calibration": "study.calibration", "value_probe": "study.value_probe",
    "report": "study.report", "plots": "viz.plots", "render": "viz.render",
}


def __getattr__(name: str):
    """The module a flat name of an earlier release now lives in (``_MOVED``), with a warning."""
    if name not in _MOVED:
        raise AttributeError(f"module 'qran_jax' has no attribute {name!r}")
    target = f"qran_jax.{_MOVED[name]}"
    warnings.warn(f"qran_jax.{name} is now {target}; the old name goes in the next release",
                  DeprecationWarning, stacklevel=2)
    return importlib.import_module(target)
