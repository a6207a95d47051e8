"""Audit of fearl/certify/stats.py against high-precision / scipy ground truth.

Ground truth: mpmath at 60 digits for the union bound ``k (1-rho)^n <= 1-delta``
(delta, rho taken as the exact binary values of the floats), scipy.stats for
binomial tails and Clopper-Pearson bounds.
"""

import mpmath as mp
import numpy as np
import pytest
from scipy.stats import beta, binom

from fearl.certify import stats

mp.mp.dps = 60


def _holds(rho, delta, k, n):
    return mp.mpf(k) * (1 - mp.mpf(rho)) ** n <= 1 - mp.mpf(delta)


# --- 1. samples_needed / max_boxes_covered: exact union-bound check --------------------------------
NICE = [(r, d, k) for r in (0.5, 0.1, 0.01, 0.005, 1e-3, 1e-4, 1e-6)
        for d in (0.9, 0.99, 0.9999, 0.999999, 0.9999999999) for k in (1, 10, 4161, 10**6, 10**9)]


def test_samples_needed_exact_on_round_values():
    for rho, delta, k in NICE:
        n = stats.samples_needed(rho, delta, k)
        assert _holds(rho, delta, k, n), (rho, delta, k, n)
        assert n == 1 or not _holds(rho, delta, k, n - 1), ("not minimal", rho, delta, k, n)


def test_samples_needed_extremes():
    # rho tiny, delta near 1, huge budget: still exact
    for rho, delta, k in [(1e-9, 0.999999, 10**6), (1e-7, 1 - 2**-40, 10**9), (0.999, 0.5, 1), (1e-12, 0.5, 1)]:
        n = stats.samples_needed(rho, delta, k)
        assert _holds(rho, delta, k, n), (rho, delta, k, n)
        # minimal; beyond the exact range a bound too close to call counts as not met (a few samples more)
        slack = 1 if n <= stats.EXACT_MAX_N else 1 + int(1e-9 * n)
        assert n == 1 or not _holds(rho, delta, k, n - slack)


def test_samples_needed_boundary_fuzz_round_values():
    """delta set to 1 - k(1-rho)^n +- 1 ulp for round rho, k: the result must meet the bound exactly."""
    bad = []
    for rho in (0.01, 0.005, 1e-3, 1e-4):
        for k in (1, 7, 100, 4161, 10**5):
            for n in (500, 1838, 3500, 10**4, 4 * 10**4):
                v = float(mp.mpf(k) * (1 - mp.mpf(rho)) ** n)
                if not 1e-12 < v < 0.5:
                    continue
                for q in (np.nextafter(v, 0), v, np.nextafter(v, 1)):
                    delta = 1.0 - float(q)
                    m = stats.samples_needed(rho, delta, k)
                    if not _holds(rho, delta, k, m):
                        bad.append((rho, delta, k, m))
    assert not bad, bad[:3]


# found by a boundary search (mpmath): the float comparison in samples_needed errs by ~1 ulp
# in the UNSAFE direction (true k(1-rho)^n exceeds 1 - delta by a relative 5.6e-16)
BOUNDARY = (0.001118857868608852, 0.9793354992440757, 39536544)


# fixed this round: this test failed on the code before the fix
def test_samples_needed_rounding_errs_safe_side():
    rho, delta, k = BOUNDARY
    n = stats.samples_needed(rho, delta, k)
    assert _holds(rho, delta, k, n), f"n={n}: k(1-rho)^n > 1-delta exactly"


# fixed this round: this test failed on the code before the fix
def test_max_boxes_covered_rounding_errs_safe_side():
    rho, delta, k = BOUNDARY
    n = 19091
    kk = stats.max_boxes_covered(rho, delta, n)
    assert _holds(rho, delta, kk, n), f"k={kk} at n={n} violates the bound exactly"


def test_max_boxes_covered_exact_on_round_values():
    for rho in (0.01, 0.005, 1e-3):
        for delta in (0.99, 0.9999, 0.999999):
            for n in (1000, 3500, 20000):
                k = stats.max_boxes_covered(rho, delta, n)
                if k >= 10**15:
                    continue
                assert k == 0 or _holds(rho, delta, k, n)
                assert not _holds(rho, delta, k + 1, n)


def test_run_confidence_never_overstates():
    # run_confidence is float maths (exp(n log1p(-rho))): it may overstate by ~1e-16 (seen: 2.4e-16 at
    # rho=1e-4, k=1e9); it is not used to state guarantees inside fearl, so only a float tolerance here
    for rho, delta, k in NICE:
        n = stats.samples_needed(rho, delta, k)
        c = stats.run_confidence(rho, n, k)
        assert mp.mpf(c) <= 1 - mp.mpf(k) * (1 - mp.mpf(rho)) ** n + mp.mpf(1e-14)


# --- Clopper-Pearson and binomial tails vs scipy -------------------------------------------------------
@pytest.mark.parametrize("v,m,conf", [(0, 3500, 0.9999), (1, 100, 0.95), (5, 50, 0.99), (49, 50, 0.9),
                                      (0, 1, 0.5), (10, 10**6, 0.999999)])
def test_binomial_upper_is_clopper_pearson(v, m, conf):
    u = stats.binomial_upper(v, m, conf)
    assert u == pytest.approx(beta.ppf(conf, v + 1, m - v), rel=1e-12)
    # defining property: P(Bin(m, u) <= v) = 1 - conf, and u is an upper bound at level conf
    assert binom.cdf(v, m, u) == pytest.approx(1 - conf, rel=1e-6, abs=1e-12)
    assert binom.cdf(v, m, u * (1 + 1e-6)) <= 1 - conf + 1e-15


def test_binomial_upper_edges():
    assert stats.binomial_upper(5, 5, 0.9) == 1.0
    assert stats.binomial_upper(7, 5, 0.9) == 1.0  # clipped to m
    assert stats.binomial_upper(0, 0, 0.9) == 1.0
    assert stats.binomial_upper(-3, 10, 0.9) == pytest.approx(beta.ppf(0.9, 1, 10))


@pytest.mark.parametrize("v,m,p", [(0, 10, 0.5), (1, 10, 0.5), (3, 3500, 0.005), (30, 3500, 0.005),
                                   (17, 3500, 0.005), (100, 100, 0.9), (101, 100, 0.9), (1, 10**6, 1e-7)])
def test_binomial_tail_vs_scipy(v, m, p):
    got = stats.binomial_tail(v, m, p)
    exp = 1.0 if v <= 0 else (0.0 if v > m else binom.sf(v - 1, m, p))
    assert got == pytest.approx(exp, rel=1e-12, abs=1e-300)


def test_binomial_tail_exact_small():
    from fractions import Fraction
    from math import comb
    m, p = 12, Fraction(1, 3)
    for v in range(0, 14):
        exact = sum(comb(m, i) * p**i * (1 - p) ** (m - i) for i in range(max(v, 0), m + 1))
        assert stats.binomial_tail(v, m, 1 / 3) == pytest.approx(float(exact), rel=1e-12, abs=1e-300)


# --- recheck: alpha and Bonferroni count -----------------------------------------------------------------
def test_recheck_alpha_bonferroni(monkeypatch):
    import sys, os
    sys.path.insert(0, os.path.dirname(__file__))
    from certify_nets import SMALL_EPROVE, halfplane_net, spec_of
    from fearl.certify.api import certify
    from fearl.certify import recheck as rc

    net, prop = halfplane_net()
    spec = spec_of(net, prop)
    cert = certify(net, spec, "eprove", config={**SMALL_EPROVE, "prove_boxes": False}, seed=0)
    seen = []
    orig = rc._binomial_test

    def spy(m, v, o, rho, delta, alpha):
        seen.append((m, v, o, rho, delta, alpha))
        return orig(m, v, o, rho, delta, alpha)

    monkeypatch.setattr(rc, "_binomial_test", spy)
    rep = rc.recheck(cert, net, spec, timeout=60)
    k = sum(1 for pc in cert.properties for r in pc.certified if rc._is_prob(r))
    props = sum(1 for pc in cert.properties if any(rc._is_prob(r) for r in pc.certified))
    assert k > 0
    T = k + props
    assert len(seen) == T
    g = next(r.guarantee for pc in cert.properties for r in pc.certified if rc._is_prob(r))
    for m, v, o, rho, delta, alpha in seen:
        assert alpha == pytest.approx((1 - g.delta) / T, rel=1e-15)
        assert m == g.n
    assert rep.accepted, rep.reasons


# more boundary cases (one box, delta < 0.5, where 1.0 - delta itself rounds): n falls one short exactly
LOW_DELTA = [(0.0013573255359420298, 0.4867024284560165, 1), (5.34823555627093e-05, 0.2737297142740919, 1),
             (1.4444245852514592e-05, 0.3691141442208261, 1), (0.018926862801566007, 0.367830954434313, 1)]


# fixed this round: this test failed on the code before the fix
@pytest.mark.parametrize("rho,delta,k", LOW_DELTA)
def test_samples_needed_low_delta_boundary(rho, delta, k):
    n = stats.samples_needed(rho, delta, k)
    assert _holds(rho, delta, k, n), (rho, delta, k, n)
