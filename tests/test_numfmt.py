"""One format for a value and its interval (base/numfmt.py): the same decimals for the value and
both ends, two significant digits of the width."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from qran_jax.base import numfmt
from qran_jax.study.fmt import fmt_rate, fmt_steps, fmt_vci


def test_decimals_follow_the_width():
    assert numfmt.decimals(0.742, 0.755) == 3      # width 0.013: 0.013
    assert numfmt.decimals(0.037, 0.145) == 2      # width 0.108: 0.11
    assert numfmt.decimals(405.5, 460.3, 1) == 0   # width 54.8: 55
    assert numfmt.decimals(496.2, 497.1, 1) == 1   # width 0.9, at most 1
    assert numfmt.decimals(1.0, 1.0) == 3          # degenerate: the most
    assert numfmt.decimals(None, 1.0, 2) == 2


def test_the_quickstarts_steps_no_longer_fall_outside_their_interval():
    # the CLI printed "496.6 [497, 497]": the mean with one decimal, its interval with none
    assert numfmt.value_ci(496.6, (496.2, 497.1), 1) == "496.6 [496.2, 497.1]"
    assert numfmt.value_ci(0.087, (0.037, 0.145)) == "0.09 [0.04, 0.14]"
    assert numfmt.value_ci(-16.4, (-23.0, -9.2), 0, signed=True) == "-16 [-23, -9]"
    assert numfmt.value_ci(float("nan"), (0.0, 1.0)) == "- [0.0, 1.0]"


@given(st.floats(-1e4, 1e4), st.floats(0, 1e3), st.floats(0, 1), st.integers(0, 4))
def test_a_value_inside_its_interval_reads_inside_it(lo, width, at, most):
    hi = lo + width
    x = lo + at * width
    text = numfmt.value_ci(x, (lo, hi), most)
    v, a, b = (float(t) for t in text.replace("[", "").replace("]", "").replace(",", "").split())
    assert a <= v <= b  # rounding to common decimals keeps the order
    places = {len(t.partition(".")[2]) for t in text.replace("[", "").replace("]", "")
              .replace(",", "").split()}
    assert len(places) == 1 and places.pop() == numfmt.decimals(lo, hi, most)
    if width > 0 and numfmt.decimals(lo, hi, most) < most:
        assert abs(b - a - width) <= 10 ** -numfmt.decimals(lo, hi, most)  # width kept


def test_report_cells_share_decimals():
    rate = {"rate": 0.0869, "k": 89, "n": 1024, "cp": (0.070, 0.106), "boot": (0.037, 0.145)}
    assert fmt_rate(rate) == "0.087 (89/1024), CP [0.070, 0.106], boot [0.037, 0.145]"
    wide = {"rate": 0.5, "k": 5, "n": 10, "cp": (0.187, 0.813), "boot": (0.2, 0.8)}
    assert fmt_rate(wide) == "0.50 (5/10), CP [0.19, 0.81], boot [0.20, 0.80]"
    steps = {"n": 413, "mean": 431.4, "std": 117.5, "ci": (405.5, 460.3)}
    assert fmt_steps(steps) == "431 ± 118 [406, 460] (n = 413)"
    assert fmt_vci(53.94, (51.0, 56.8), ".1f") == "53.9 [51.0, 56.8]"
