"""The report's numbers as text: values, intervals, p-values, rates and steps, the paper's.

Every number of REPORT.md's tables and notes goes through these (the claims' rows, the studies'
cells, the provenance), so that one value reads the same everywhere: "-" where it is None or not
finite, a value and its interval as "x [lo, hi]" with the same decimals, as many as two
significant digits of the interval's width need (``base.numfmt``), p-values to 3 significant
digits.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from qran_jax.base import numfmt, stats
from qran_jax.study.calibration import PaperResult


def fmt(x: Any, spec: str = ".3f") -> str:
    """``x`` by ``spec``, or "-" where it is None or not finite."""
    return format(float(x), spec) if stats.finite(x) else "-"


def _places(spec: str) -> tuple[int, bool]:
    """(decimals, signed) of a fixed-point spec such as ".3f" or "+.0f"."""
    return int(spec.lstrip("+").lstrip(".").rstrip("f")), spec.startswith("+")


def fmt_ci(ci: Sequence[float], spec: str = ".3f") -> str:
    """``"[lo, hi]"`` with as many decimals as the interval's width needs, at most ``spec``'s
    (``numfmt.decimals``)."""
    return numfmt.interval(ci, *_places(spec))


def fmt_vci(x: Any, ci: Sequence[float], spec: str = ".3f") -> str:
    """``"x [lo, hi]"``: a value and its interval with the same decimals, as many as the
    interval's width needs and at most ``spec``'s (``numfmt.value_ci``)."""
    return numfmt.value_ci(x, ci, *_places(spec))


def fmt_p(p: float) -> str:
    """A p-value: 3 significant digits, "< 1e-300" at the floor, "-" if undefined."""
    if not stats.finite(p):
        return "-"
    return "p < 1e-300" if p < 1e-300 else f"p = {p:.3g}"


def fmt_rate(r: Mapping[str, Any]) -> str:
    places = numfmt.decimals(*r["cp"])  # the rate and both intervals with the same decimals
    return (f"{numfmt.number(r['rate'], places)} ({r['k']}/{r['n']}), CP "
            f"{numfmt.bracket(r['cp'], places)}, boot {numfmt.bracket(r['boot'], places)}")


def fmt_steps(s: Mapping[str, Any]) -> str:
    if not s["n"]:
        return "- (no successful episode)"
    places = numfmt.decimals(*s["ci"], 1)
    return (f"{numfmt.number(s['mean'], places)} ± {numfmt.number(s['std'], places)} "
            f"{numfmt.bracket(s['ci'], places)} (n = {s['n']})")


def fmt_paper_rate(p: PaperResult) -> str:
    lo, hi = p.ci95()
    return f"{p.successes}/{p.trials} [{lo:.3f}, {hi:.3f}]"


def fmt_paper_steps(p: PaperResult) -> str:
    lo, hi = p.steps_ci95()
    return f"{p.steps_mean:.0f} ± {p.steps_sd:.0f} (mean's t interval [{lo:.1f}, {hi:.1f}])"


def fmt_diff(d: Mapping[str, Any], spec: str = "+.3f") -> str:
    return fmt_vci(d["diff"], d["ci"], spec)
