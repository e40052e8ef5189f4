"""Field checks shared by every frozen config and parameter dataclass.

Configs here are also pytrees: JAX rebuilds them with tracers or batched arrays as leaves (under
``jit``/``vmap``), which calls ``__post_init__`` again. The checks therefore test only values that
are concrete numbers and let anything else pass; the values were checked when the config was built
from the user's input.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import numpy as np


def _concrete(value: Any) -> np.ndarray | None:
    """Returns ``value`` as a NumPy array if it is a concrete number (or array of them), else None."""
    if isinstance(value, bool | int | float | np.number | np.ndarray):
        return np.asarray(value)
    if type(value).__name__ == "ArrayImpl":  # a concrete jax.Array, not a tracer
        return np.asarray(value)
    return None


def check_range(
    owner: str,
    name: str,
    value: Any,
    lo: float = -math.inf,
    hi: float = math.inf,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
) -> None:
    """Raises ValueError naming ``owner.name`` unless ``value`` is finite and inside the interval.

    Args:
      owner: the dataclass name, used in the message.
      name: the field name.
      value: the value; skipped unless concrete.
      lo, hi: the bounds.
      lo_open, hi_open: whether each bound is excluded.
    """
    arr = _concrete(value)
    if arr is None:
        return
    left = "(" if lo_open else "["
    right = ")" if hi_open else "]"
    allowed = f"{left}{lo:g}, {hi:g}{right}"
    bad_lo = arr <= lo if lo_open else arr < lo
    bad_hi = arr >= hi if hi_open else arr > hi
    if not np.all(np.isfinite(arr)) or np.any(bad_lo) or np.any(bad_hi):
        raise ValueError(f"{owner}.{name} = {value!r} is out of range; allowed: {allowed}")


def check_choice(owner: str, name: str, value: Any, choices: Iterable[str]) -> None:
    """Raises ValueError naming ``owner.name`` unless ``value`` is one of ``choices``."""
    choices = tuple(choices)
    if value not in choices:
        raise ValueError(f"{owner}.{name} = {value!r} is not allowed; allowed: {', '.join(choices)}")


def check_int(owner: str, name: str, value: Any, lo: int = 0, hi: int | None = None) -> None:
    """Raises ValueError unless ``value`` is a Python int (not bool) in ``[lo, hi]``."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ValueError(f"{owner}.{name} = {value!r} must be an integer")
    check_range(owner, name, value, lo, math.inf if hi is None else hi)
