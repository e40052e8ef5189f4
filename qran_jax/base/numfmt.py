"""A value and its interval as text, in one format everywhere (the CLI's tables, summary lines,
REPORT.md): the value and both ends with the same decimals, as many as two significant digits
of the interval's width need (``decimals``), so that a value never shows outside its own
interval by rounding ("496.6 [497, 497]").
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from qran_jax.base.stats import finite


def decimals(lo: float | None, hi: float | None, most: int = 3) -> int:
    """Decimals that show two significant digits of the width ``hi - lo``, between 0 and
    ``most``; ``most`` where the width is zero or not finite (a degenerate interval)."""
    if not (finite(lo) and finite(hi)) or hi - lo <= 0:
        return most
    return min(most, max(0, 1 - math.floor(math.log10(hi - lo))))


def number(x: float | None, places: int, signed: bool = False) -> str:
    """``x`` with ``places`` decimals (a sign always where ``signed``), "-" where it is None
    or not finite."""
    return format(float(x), f"{'+' if signed else ''}.{places}f") if finite(x) else "-"


def bracket(ci: Sequence[float | None], places: int, signed: bool = False) -> str:
    """``"[lo, hi]"`` with ``places`` decimals."""
    return f"[{number(ci[0], places, signed)}, {number(ci[1], places, signed)}]"


def interval(ci: Sequence[float | None], most: int = 3, signed: bool = False) -> str:
    """``"[lo, hi]"`` with the decimals of ``decimals(lo, hi, most)``."""
    return bracket(ci, decimals(*ci, most), signed)


def value_ci(x: float | None, ci: Sequence[float | None], most: int = 3,
             signed: bool = False) -> str:
    """``"x [lo, hi]"``: the value and its interval with the same decimals (``decimals``)."""
    places = decimals(*ci, most)
    return f"{number(x, places, signed)} {bracket(ci, places, signed)}"
