"""Witness replay (fearl.solvers.replay): a VIOLATED answer's witness must really land in the unsafe set."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from fearl.box import Box
from fearl.nn.network import Network
from fearl.result import Status
from fearl.solvers import registry
from fearl.solvers.query import Query
from fearl.solvers.replay import replay
from fearl.spec.property import Polytope, UnsafeSet

T = 2.0 ** -60


def _rounding_case():
    # y = x on [1, 2] x [2^-60, 1]; unsafe: y0 + y1 <= 1.  Everywhere y0 + y1 >= 1 + 2^-60 (exactly, and in
    # float64: the outputs at the corner are exactly (1, 2^-60)), but fl(1 + 2^-60) - 1 = 0.
    net = Network([np.eye(2), np.eye(2)], [np.zeros(2), np.zeros(2)])
    q = Query(Box([1.0, T], [2.0, 1.0]), UnsafeSet((Polytope([[1.0, 1.0]], [1.0]),), 2), name="p")
    return net, q


def test_regression_membership_is_decided_exactly_not_by_the_rounded_residual():
    net, q = _rounding_case()
    x = np.array([1.0, T])
    y = net.forward(x)
    assert Fraction(float(y[0])) + Fraction(float(y[1])) > 1  # the float64 outputs are outside the unsafe set
    cex, why = replay(net, q, x)
    assert cex is None and "exact" in why


@pytest.mark.parametrize("backend", ["exact", "milp", "z3"])
def test_regression_no_backend_reports_a_rounding_only_violation(backend):
    # exact and milp answered VIOLATED with the corner (1, 2^-60) as witness (z3 answered HOLDS)
    net, q = _rounding_case()
    r = registry.BACKENDS[backend](net, q, seed=0)
    assert r.status is not Status.VIOLATED


def test_a_witness_inside_by_rounding_tolerance_still_replays():
    # the exact decision keeps true boundary witnesses (a tie is unsafe) and the easy cases
    net, q = _rounding_case()
    q2 = Query(Box([1.0, 0.0], [2.0, 1.0]), q.unsafe)
    cex, _ = replay(net, q2, np.array([1.0, 0.0]))
    assert cex is not None and cex.margin == 0.0
    q3 = Query(q2.box, UnsafeSet((Polytope([[1.0, 1.0]], [5.0]), Polytope([[1.0, 1.0]], [1.0])), 2))
    cex, _ = replay(net, q3, np.array([1.0, 0.5]))
    assert cex is not None and cex.disjunct == 0


def test_regression_non_finite_outputs_are_never_a_witness():
    # 1e200 * 1e200 overflows to inf in both hidden neurons, inf - inf = nan: NaN > tol is False, and the
    # nan outputs were accepted as a violation of y0 <= -1
    net = Network([np.array([[1e200], [1e200]]), np.array([[1.0, -1.0], [0.0, 0.0]])], [np.zeros(2), np.zeros(2)])
    q = Query(Box([1e200], [1e200]), UnsafeSet((Polytope([[1.0, 0.0]], [-1.0]),), 2))
    cex, why = replay(net, q, np.array([1e200]))
    assert cex is None and "finite" in why
