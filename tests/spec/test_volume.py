"""Exact union-of-boxes volume vs inclusion-exclusion."""

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fearl.box import Box
from fearl.spec.volume import VolumeTooExpensive, share, union_volume


def incl_excl(boxes):
    total = 0.0
    for k in range(1, len(boxes) + 1):
        for sub in itertools.combinations(boxes, k):
            lo = np.max([b.lo for b in sub], axis=0)
            hi = np.min([b.hi for b in sub], axis=0)
            total += (-1) ** (k + 1) * float(np.prod(np.maximum(hi - lo, 0)))
    return total


def test_simple_cases():
    assert union_volume([]) == 0.0
    assert union_volume([Box([0, 0], [1, 1]), Box([2, 2], [3, 4])]) == 3.0
    assert union_volume([Box([0, 0], [2, 2]), Box([0.5, 0.5], [1, 1])]) == 4.0
    assert union_volume([Box([0, 0], [2, 1]), Box([1, 0], [3, 1])]) == 3.0
    assert union_volume([Box([0], [1]), Box([0.5], [0.2])]) == 1.0  # empty box ignored
    assert union_volume([Box([0, 0], [2, 2])], clip=Box([1, 1], [5, 5])) == 1.0


def test_share_of_playground_boundaries():
    dom = Box([0, 0], [1, 1])
    boxes = [Box([0.9, 0], [1, 1]), Box([0, 0], [0.1, 1]), Box([0, 0.9], [1, 1]), Box([0, 0], [1, 0.1])]
    assert share(boxes, dom) == pytest.approx(0.36, abs=1e-12)
    assert share(boxes, Box([0, 0], [0, 1])) is None


@settings(max_examples=150, deadline=None)
@given(st.integers(1, 3).flatmap(lambda d: st.lists(
    st.tuples(st.lists(st.integers(0, 6), min_size=d, max_size=d),
              st.lists(st.integers(0, 6), min_size=d, max_size=d)), min_size=1, max_size=5)))
def test_matches_inclusion_exclusion(pairs):
    boxes = [Box(np.minimum(a, b) / 2, np.maximum(a, b) / 2) for a, b in pairs]
    assert union_volume(boxes) == pytest.approx(incl_excl(boxes), abs=1e-12)


def test_step_cap():
    rng = np.random.default_rng(0)
    lo = rng.random((30, 6))
    boxes = [Box(l, l + 0.3) for l in lo]
    with pytest.raises(VolumeTooExpensive):
        union_volume(boxes, max_steps=50)
