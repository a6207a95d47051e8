import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fearl.certify import stats


def test_paper_numbers():
    # one box at 99.99 % with rho = 0.5 % needs 1838 points; 3500 points cover 4161 boxes
    assert stats.samples_needed(0.005, 0.9999, 1) == 1838
    assert stats.max_boxes_covered(0.005, 0.9999, 3500) == 4161
    assert stats.samples_needed(0.005, 0.9999, 4161) == 3500
    assert stats.samples_needed(0.005, 0.9999, 4162) == 3501


@settings(max_examples=100, deadline=None)
@given(rho=st.floats(1e-4, 0.5), delta=st.floats(0.5, 0.999999), k=st.integers(1, 10**6))
def test_samples_needed_is_the_smallest_sufficient(rho, delta, k):
    n = stats.samples_needed(rho, delta, k)
    assert k * (1 - rho) ** n <= (1 - delta) * (1 + 1e-12)
    if n > 1:
        assert k * (1 - rho) ** (n - 1) > (1 - delta) * (1 - 1e-9)
    assert stats.run_confidence(rho, n, k) >= delta - 1e-12


@settings(max_examples=100, deadline=None)
@given(rho=st.floats(1e-3, 0.3), delta=st.floats(0.5, 0.9999), n=st.integers(1, 20000))
def test_max_boxes_inverse(rho, delta, n):
    k = stats.max_boxes_covered(rho, delta, n)
    if k > 10**12:  # beyond float resolution of k * (1 - rho)^n; no run samples that many boxes
        return
    if k >= 1:
        assert stats.samples_needed(rho, delta, k) <= n
    assert stats.samples_needed(rho, delta, k + 1) > n


def test_reference_confidence_is_weaker_claim():
    # the reference's (1-(1-rho)^n)^k for the same k is at least our union bound
    for k in (1, 10, 1000):
        assert stats.reference_confidence(0.005, 3500, k) >= stats.run_confidence(0.005, 3500, k)


@pytest.mark.parametrize("bad", [0.0, 1.0, -0.1, 1.5])
def test_rejects_bad_rho(bad):
    with pytest.raises(ValueError):
        stats.samples_needed(bad, 0.99)
    with pytest.raises(ValueError):
        stats.samples_needed(0.01, bad)
