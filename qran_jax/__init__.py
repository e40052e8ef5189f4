"""qran_jax: Q-RAN (Q-learning with a Resource Allocating Network) in JAX."""

import contextlib

from qran_jax import cpu_target as _cpu_target

__version__ = "0.1.0"

# Before any JAX computation starts the CPU backend: the same code on every x86-64. A bad
# QRAN_CPU_ISA is left for `qran` to report in one line (and for fingerprint() to raise).
with contextlib.suppress(ValueError):
    _cpu_target.apply()
