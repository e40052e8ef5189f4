"""The report's numbers as text: values, intervals, p-values, rates and steps, the paper's.

Every number of REPORT.md's tables and notes goes through these (the claims' rows, the studies'
cells, the provenance), so that one value reads the same everywhere: "-" where it is None or not
finite, intervals as "[lo, hi]", p-values to 3 significant digits.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from qran_jax.base import stats
from qran_jax.study.calibration import PaperResult


def fmt(x: Any, spec: str = ".3f") -> str:
    """``x`` by ``spec``, or "-" where it is None or not finite."""
    return format(float(x), spec) if stats.finite(x) else "-"


def fmt_ci(ci: Sequence[float], spec: str = ".3f") -> str:
    return f"[{fmt(ci[0], spec)}, {fmt(ci[1], spec)}]"


def fmt_p(p: float) -> str:
    """A p-value: 3 significant digits, "< 1e-300" at the floor, "-" if undefined."""
    if not stats.finite(p):
        return "-"
    return "p < 1e-300" if p < 1e-300 else f"p = {p:.3g}"


def fmt_rate(r: Mapping[str, Any]) -> str:
    return (f"{fmt(r['rate'])} ({r['k']}/{r['n']}), CP {fmt_ci(r['cp'])}, "
            f"boot {fmt_ci(r['boot'])}")


def fmt_steps(s: Mapping[str, Any]) -> str:
    if not s["n"]:
        return "- (no successful episode)"
    return f"{fmt(s['mean'], '.1f')} ± {fmt(s['std'], '.1f')} {fmt_ci(s['ci'], '.1f')} (n = {s['n']})"


def fmt_paper_rate(p: PaperResult) -> str:
    lo, hi = p.ci95()
    return f"{p.successes}/{p.trials} [{lo:.3f}, {hi:.3f}]"


def fmt_paper_steps(p: PaperResult) -> str:
    lo, hi = p.steps_ci95()
    return f"{p.steps_mean:.0f} ± {p.steps_sd:.0f} (mean's t interval [{lo:.1f}, {hi:.1f}])"


def fmt_diff(d: Mapping[str, Any], spec: str = "+.3f") -> str:
    return f"{fmt(d['diff'], spec)} {fmt_ci(d['ci'], spec)}"
