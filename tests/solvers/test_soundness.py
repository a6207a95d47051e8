"""Numeric soundness (issue 8, classes 2, 3, 4, 8): regression reproducers and the property-based suite.

Every reproducer here fails on the code before the fix (see the commit message
of each class); the property-based part runs per backend from conformance.py
(fast profile) and here in a longer profile under ``-m slow``.
"""

from __future__ import annotations

import time
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fearl.box import Box
from fearl.nn.network import Network
from fearl.result import GuaranteeKind, Status
from fearl.solvers import registry
from fearl.solvers.query import Query
from fearl.spec.property import UnsafeSet

import soundness  # tests/solvers is on sys.path


def _decide(backend, net, q, config=None, timeout=10.0):
    return registry.get_backend(backend)(net, q, config=config, deadline=time.perf_counter() + timeout, seed=0)


# --- class 2: CROWN round-off under cancellation --------------------------------------------
P, W, P2, W2 = 1e6 + 0.1, 1e6 + 0.1, 1e6 + 0.2, 1e6


def cancelling_net(delta: float = -0.010005) -> Network:
    """``y0 = -(P W - P2 W2) x``, ``y1 = delta`` on ``x >= 0``: ``P W - P2 W2`` cancels 1e12 to 0.01,
    and its float64 value (0.0100097...) is off by ~1e-5 from the real one (0.0099999...)."""
    return Network.from_layers([(np.array([[W], [W2]]), np.zeros(2)),
                                (np.array([[-P, P2], [0.0, 0.0]]), np.array([0.0, delta]))], name="cancel")


CANCEL_Q = Query(Box([1.0], [2.0]), UnsafeSet.from_forbidden_actions([0], 2), name="cancel")


def test_cancelling_net_is_violated_in_real_arithmetic():
    lam = Fraction(P) * Fraction(W) - Fraction(P2) * Fraction(W2)
    y0, y1 = -lam * 1, Fraction(-0.010005)
    assert y0 >= y1  # x = 1: action 0 is taken -> the forbidden action is reachable
    assert soundness.rational_referee(cancelling_net(), CANCEL_Q) == "sat"


@pytest.mark.parametrize("backend", ["bounds", "exact", "milp", "z3"])
def test_cancellation_never_holds(backend):
    # before the fix: bounds HOLDS (sound-incomplete), exact HOLDS (EXACT), milp HOLDS (EXACT)
    r = _decide(backend, cancelling_net(), CANCEL_Q)
    assert r.status is not Status.HOLDS, f"{backend}: {r.status} {r.guarantee.kind}"
    assert r.status is not Status.ERROR, r.reason


def test_crown_margin_is_below_the_real_minimum():
    from fearl.solvers.bounds import margins

    m = margins(cancelling_net(), CANCEL_Q.box.lo, CANCEL_Q.box.hi, CANCEL_Q.unsafe, method="crown")[0, 0]
    assert m <= 0.0  # the real minimum of y1 - y0 over the box is about -5e-6


@settings(max_examples=40, deadline=None, derandomize=True)
@given(st.integers(1, 40), st.integers(1, 40), st.integers(1, 300), st.integers(0, 2**31 - 1))
def test_forward_is_batch_invariant(n_in, width, batch, seed):
    # before the fix (BLAS gemm vs gemv) ~all rows differed in the last bits from the 1-D evaluation
    rng = np.random.default_rng(seed)
    net = Network.random([n_in, width, width, 3], seed=rng)
    net = Network(tuple(w * 10.0 ** rng.uniform(-6, 6, w.shape) for w in net.weights), net.biases)
    X = rng.normal(size=(batch, n_in))
    Y = net.forward(X)
    for i in {0, batch // 2, batch - 1}:
        assert np.array_equal(Y[i], net.forward(X[i]))
        assert np.array_equal(Y[i], net.forward(X[i : i + 1])[0])
    pre = net.pre_activations(X)
    assert np.array_equal(pre[-1], Y)


# --- class 3: MILP tolerance ------------------------------------------------------------------
@pytest.mark.parametrize("bounds", ["ibp", "crown"])
def test_milp_holds_needs_a_margin_beyond_highs_tolerance(bounds):
    # before the fix: HiGHS called the 1e12-coefficient model infeasible -> HOLDS with guarantee EXACT
    r = _decide("milp", cancelling_net(), CANCEL_Q, config={"bounds": bounds})
    assert r.status is not Status.HOLDS


def test_milp_tiny_violation_found_or_unknown():
    # a 1e-8 violation: y0 - y1 = x - (1 - 1e-8) on x in [0, 1]
    net = Network.from_layers([(np.array([[1.0], [-1.0]]), np.zeros(2)),
                               (np.array([[1.0, -1.0], [0.0, 0.0]]), np.array([0.0, 1.0 - 1e-8]))])
    q = Query(Box([0.0], [1.0]), UnsafeSet.from_forbidden_actions([0], 2))
    for backend in ("milp", "exact"):
        r = _decide(backend, net, q)
        assert r.status is Status.VIOLATED, (backend, r.status, r.reason)


def test_milp_margin_case_is_rechecked_exactly():
    # y0 - y1 = -2^-40 (safe by a margin far below the MILP margin): the exact re-check decides it
    net = Network.from_layers([(np.array([[1.0], [-1.0]]), np.zeros(2)),
                               (np.array([[1.0, -1.0], [0.0, 0.0]]), np.array([0.0, 1.0 + 2.0**-40]))])
    q = Query(Box([0.0], [1.0]), UnsafeSet.from_forbidden_actions([0], 2))
    r = _decide("milp", net, q)
    assert r.status is Status.HOLDS and r.guarantee.kind is GuaranteeKind.EXACT
    assert r.stats.get("recheck_status") == "holds"
    r = _decide("milp", net, q, config={"recheck": "none"})
    assert r.status is Status.UNKNOWN and "margin" in r.reason


# --- class 4: overflow ---------------------------------------------------------------------------
def _abs_net():
    return Network.from_layers([(np.array([[1.0], [-1.0]]), np.zeros(2)),
                                (np.array([[1.0, -1.0], [0.0, 0.0]]), np.zeros(2))])


@pytest.mark.parametrize("backend", ["bounds", "exact", "milp", "z3"])
@pytest.mark.parametrize("scale", [1e308, 1e200, 1e120])
def test_huge_box_never_holds_and_never_warns(backend, scale):
    # before the fix: numpy overflow warnings, exact/milp HOLDS, z3 OverflowError
    q = Query(Box([-scale], [scale]), UnsafeSet.from_forbidden_actions([0], 2))
    r = _decide(backend, _abs_net(), q)  # the conftest turns FP warnings into errors
    assert r.status in (Status.UNKNOWN, Status.VIOLATED), (r.status, r.reason)
    if r.status is Status.UNKNOWN:
        assert "numeric range" in r.reason


def test_huge_weights_never_hold():
    net = Network.from_layers([(np.array([[1e200], [-1e200]]), np.zeros(2)),
                               (np.array([[1e200, -1e200], [0.0, 0.0]]), np.zeros(2))])
    q = Query(Box([-1.0], [1.0]), UnsafeSet.from_forbidden_actions([0], 2))
    for backend in ("bounds", "exact", "milp", "z3"):
        r = _decide(backend, net, q)
        assert r.status is not Status.HOLDS and r.status is not Status.ERROR, (backend, r.status, r.reason)


def test_margins_of_overflowing_boxes_are_not_proofs():
    from fearl.solvers.bounds import margins, prove_safe

    lo = np.array([[-1e308], [-1.0]])
    hi = np.array([[1e308], [-0.5]])
    m = margins(_abs_net(), lo, hi, UnsafeSet.from_forbidden_actions([0], 2))
    assert m[0, 0] == -np.inf and m[1, 0] > 0
    assert prove_safe(_abs_net(), lo, hi, UnsafeSet.from_forbidden_actions([0], 2)).tolist() == [False, True]


def test_non_finite_weights_are_refused():
    with pytest.raises(ValueError, match=r"layer 1 bias\[0\] = nan"):
        Network.from_layers([(np.ones((2, 1)), np.zeros(2)), (np.ones((2, 2)), np.array([np.nan, 0.0]))])
    with pytest.raises(ValueError, match=r"layer 0 weight\[1, 0\] = inf"):
        Network.from_layers([(np.array([[1.0], [np.inf]]), np.zeros(2))])


# --- the property-based suite, long profile ----------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("backend", ["bounds", "exact", "milp", "z3"])
@settings(max_examples=300, deadline=None, derandomize=False,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much, HealthCheck.differing_executors])
@given(inst=soundness.instances())
def test_soundness_long(backend, inst):
    net, q = inst
    with np.errstate(over="raise", invalid="raise", divide="raise", under="ignore"):
        soundness.check_sound(backend, net, q)


def test_referee_decides_hand_cases():
    from conformance import hand_cases

    for c in hand_cases():
        want = "unsat" if c.expected is Status.HOLDS else "sat"
        assert soundness.rational_referee(c.net, c.query) == want, c.name


@pytest.mark.parametrize("backend", ["milp", "exact"])
def test_large_scale_milp_infeasibility_is_not_trusted(backend):
    # found by the long soundness profile: a 5e8 big-M model; HiGHS says "infeasible" although
    # x0 = 5e5 is unsafe (y0 == y1 and y0 - y2 = 1.5e8 > 0); before the fix: HOLDS with guarantee EXACT
    net = Network((np.array([[1.0, 0], [0, 1], [1000, 0]]), np.array([[1, 1, 1], [1, 1, 1], [1, 1e4, 0.5]])),
                  (np.array([1, 1e4, 1]), np.array([1, 1, 0.0])))
    q = Query(Box([-5e5, 0], [5e5, 0]), UnsafeSet.from_forbidden_actions([0], 3))
    assert soundness.rational_referee(net, q) == "sat"
    r = _decide(backend, net, q)
    assert r.status is Status.VIOLATED, (r.status, r.reason)


def test_public_bound_functions_give_trivial_bounds_out_of_range():
    from fearl.solvers.bounds import crown_layer_bounds, interval_bounds, linear_lower_bounds

    lo, hi = np.array([[-1e308], [-1.0]]), np.array([[1e308], [-0.5]])
    for fn in (interval_bounds, crown_layer_bounds):
        b = fn(_abs_net(), lo, hi)
        assert np.all(b[-1][0][0] == -np.inf) and np.all(b[-1][1][0] == np.inf)
        assert np.all(np.isfinite(b[-1][0][1])) and b[-1][0][1][0] <= -0.5 <= b[-1][1][1][0]
    lb = linear_lower_bounds(_abs_net(), lo, hi, np.array([[1.0, 0.0]]))
    assert lb[0, 0] == -np.inf and lb[1, 0] <= -0.5


@pytest.mark.parametrize("backend", ["milp", "exact"])
def test_tiny_big_m_milp_infeasibility_is_not_trusted(backend):
    # found by the long soundness profile (near-tie strategy): a neuron unstable by +-5e-10 on a
    # degenerate box; HiGHS drops the tiny big-M entries and says "infeasible" -> was HOLDS (EXACT)
    net = Network((np.array([[1e-06, -10000.0], [1.0, 1.0], [-1.0, 1.0]]),
                   np.array([[0.0, 1.0, 1.0], [1.0, 1.0, 1.0]]), np.array([[1.0, 1.0], [1.0, 0.0], [1.0, 1.0]])),
                  (np.ones(3), np.ones(2), np.ones(3)))
    q = Query(Box([-1.0, -5e-10], [-1.0, 5e-10]), UnsafeSet.from_forbidden_actions([0], 3))
    assert soundness.rational_referee(net, q) == "sat"
    r = _decide(backend, net, q)
    assert r.status is not Status.HOLDS, (r.status, r.reason)
