"""Field checks shared by every frozen config and parameter dataclass.

Configs here are also pytrees: JAX rebuilds them with tracers or batched arrays as leaves (under
``jit``/``vmap``), which calls ``__post_init__`` again. The checks therefore test only values that
are concrete numbers and let anything else pass; the values were checked when the config was built
from the user's input.

Every message names the field as a config file writes it, in the one voice of config errors
(``name = value: what is wrong; allowed: ...``): never the class (``owner``, kept on the error as
``FieldError.owner``); ``run.config`` puts the ``[section]`` in front. Ranges read ``>= 0``,
``1..64`` (integers), ``> 0``, ``0..1`` and ``[0, 1)`` (floats, brackets only where a bound is
open), never with an infinite bound.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import numpy as np


class FieldError(ValueError):
    """A field check failed; ``owner`` is the dataclass (or function) whose field it is."""

    owner: str = ""


def _fail(owner: str, message: str) -> FieldError:
    err = FieldError(message)
    err.owner = owner
    return err


def show(value: Any, limit: int = 60) -> str:
    """``repr(value)`` as a config file would write it (NumPy and JAX numbers as plain ones),
    shortened to ``limit`` characters (a value may be a huge list)."""
    if isinstance(value, np.ndarray | np.generic) or type(value).__name__ == "ArrayImpl":
        value = np.asarray(value).tolist()
    if isinstance(value, tuple):  # a config's list, as the file writes it
        value = list(value)
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) > 10**limit:
        return "a huge integer"  # repr of an int over 4300 digits raises
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 5] + " ...]"


def _bound(x: float) -> str:
    """A bound as a user writes it: 0, 0.5, 1000000 (not 0.0 or 1e+06)."""
    x = float(x)
    return str(int(x)) if x.is_integer() and abs(x) < 1e16 else repr(x)


def describe_range(lo: float = -math.inf, hi: float = math.inf, *, lo_open: bool = False,
                   hi_open: bool = False, integer: bool = False) -> str:
    """The values of an interval, as messages write them: integers ``>= 1``, ``1..64``; floats
    ``> 0``, ``<= 1``, ``0..1``, ``[0, 1)``; "a finite number" if unbounded."""
    has_lo, has_hi = math.isfinite(lo), math.isfinite(hi)
    if integer:  # an open integer bound is the closed one next to it
        lo, hi = lo + (1 if lo_open and has_lo else 0), hi - (1 if hi_open and has_hi else 0)
        lo_open = hi_open = False
    if has_lo and has_hi:
        if lo_open or hi_open:
            return f"{'(' if lo_open else '['}{_bound(lo)}, {_bound(hi)}{')' if hi_open else ']'}"
        return f"{_bound(lo)}..{_bound(hi)}"
    if has_lo:
        return f"{'>' if lo_open else '>='} {_bound(lo)}"
    if has_hi:
        return f"{'<' if hi_open else '<='} {_bound(hi)}"
    return "an integer" if integer else "a finite number"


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
    integer: bool = False,
) -> None:
    """Raises FieldError naming ``name`` unless ``value`` is finite and inside the interval.

    Args:
      owner: the dataclass name (``FieldError.owner``; not in the message).
      name: the field name.
      value: the value; skipped unless concrete.
      lo, hi: the bounds.
      lo_open, hi_open: whether each bound is excluded.
      integer: whether the field is an integer (the range reads ``>= 1``, ``1..64``).
    """
    arr = _concrete(value)
    if arr is None:
        return
    bad_lo = arr <= lo if lo_open else arr < lo
    bad_hi = arr >= hi if hi_open else arr > hi
    finite = bool(np.all(np.isfinite(arr)))
    if not finite or np.any(bad_lo) or np.any(bad_hi):
        allowed = describe_range(lo, hi, lo_open=lo_open, hi_open=hi_open, integer=integer)
        problem = "out of range" if finite else "not a finite number"
        raise _fail(owner, f"{name} = {show(value)}: {problem}; allowed: {allowed}")


def check_choice(owner: str, name: str, value: Any, choices: Iterable[str]) -> None:
    """Raises FieldError naming ``name`` unless ``value`` is one of ``choices``."""
    choices = tuple(choices)
    if value not in choices:
        raise _fail(owner, f"{name} = {show(value)}: unknown; allowed: {', '.join(choices)}")


def check_int(owner: str, name: str, value: Any, lo: int = 0, hi: int | None = None) -> None:
    """Raises FieldError unless ``value`` is a Python int (not bool) in ``[lo, hi]``."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise _fail(owner, f"{name} = {show(value)}: expected an integer")
    check_range(owner, name, value, lo, math.inf if hi is None else hi, integer=True)
