"""Number and box text (fearl.spec.text)."""

import math

from hypothesis import given
from hypothesis import strategies as st

from fearl.spec.text import box_text, fmt_num, interval_text


@given(st.floats(allow_nan=False))
def test_fmt_num_reads_back_exactly(x):
    assert float(fmt_num(x)) == x and (fmt_num(x) != "-0")


def test_fmt_num_short_forms():
    assert [fmt_num(1.0), fmt_num(-0.0), fmt_num(0.25), fmt_num(math.nan)] == ["1", "0", "0.25", "nan"]
    assert interval_text(0.0, 1.5) == "[0, 1.5]"


def test_box_text_merges_vector_runs_and_skips_full_coordinates():
    names = ["x", "lidar_1", "lidar_2", "lidar_3", "y"]
    lo, hi = [0, 0, 0, 0, 0.5], [1, 0.5, 0.5, 0.5, 1]
    dom_lo, dom_hi = [0] * 5, [1] * 5
    assert box_text(names, lo, hi, dom_lo, dom_hi) == "lidar_1..lidar_3 in [0, 0.5], y in [0.5, 1]"
    assert box_text(names, dom_lo, dom_hi, dom_lo, dom_hi) == "whole domain"
    assert box_text(["x"], [0], [1]) == "x in [0, 1]"
