"""Eleventh pass: false proofs from solver tolerances and from the float32 rounding bound.

1. ``milp`` (and the MILPs inside ``exact``) trusted HiGHS's "infeasible" on a 2-1-1-5-4 net with
   weights from 1.9e-6 to 1.4e6: the violation (8e-17 in exact rationals) lives in a sliver of the
   hidden layer thinner than HiGHS's tolerances, and the margin 1e-6 (or 1e-4) did not widen it
   enough.  The margin now covers how far the tolerances can move the unsafe rows through the network
   (:func:`fearl.solvers.milp.tolerance_reach`).
2. ``semantics="float32"``: the rounding bound was purely relative.  A result in float32's subnormal
   range (1.6e-41, off by 7e-46), a weight below its normal range (1e-45 -> 1.4e-45: 40 %) and a
   weight beyond its range (1e39 -> inf) each gave a false float32 HOLDS.
"""

from __future__ import annotations

import numpy as np
import pytest

import fearl
from fearl.nn.network import Network
from fearl.solvers.semantics import SemanticsRangeError, evaluation_error_bound, forward_in
from fearl.spec import lower, parse_spec


def spread_net() -> Network:
    layers = [
        (np.array([[-0.625, 0.875]]), np.array([0.25])),
        (np.array([[1.8749999999999998e-06]]), np.array([2.5e-07])),
        (np.array([[375000.0], [-1375000.0], [-375000.0], [0.0], [0.0]]), np.array([0.0, 0.0, 0.375, 0.125, 0.1])),
        (np.array([[-0.625, -0.5, 0.25, -0.125, -0.125], [-0.75, -0.5, 0.5, -0.25, 0.625],
                   [0.0, -0.25, 0.125, 0.125, -0.5], [0.0, 0.625, 0.625, 0.5, -0.375]]),
         np.array([0.0, 0.625, -0.375, -0.5])),
    ]
    return Network.from_layers(layers)


SPREAD_SPEC = """(sensor s1 -0.25 2.75)
(context z 1 (-1.0 1.0))
(outputs (y0 0) (y1 1) (y2 2) (y3 3))
(property p
  (when (in s1 -0.244 0.685))
  (require (and (<= (+ (* -2.0 y1) y2) -0.23388671875000022) (<= (+ (* -2.0 y2) (* -2.0 y3)) 3.4714843749999997))))
"""


def test_spread_instance_is_really_violated():
    from fractions import Fraction as F

    net = spread_net()
    x = [F(-0.244), F(1)]
    h = x
    for k, (w, b) in enumerate(zip(net.weights, net.biases)):
        h = [sum(F(float(w[i, j])) * h[j] for j in range(len(h))) + F(float(b[i])) for i in range(w.shape[0])]
        if k < net.n_layers - 1:
            h = [max(v, F(0)) for v in h]
    assert -2 * h[1] + h[2] - F(-0.23388671875000022) >= 0  # the requirement fails: unsafe


@pytest.mark.parametrize("backend", ["milp", "exact"])
def test_regression_milp_does_not_trust_infeasible_below_its_tolerances(backend):
    rep = fearl.verify(spread_net(), lower(parse_spec(SPREAD_SPEC)), backend, timeout=30)
    assert rep.status.value != "holds"


def test_tolerance_reach_is_small_on_the_shipped_heads():
    from fearl.api import lower_queries
    from fearl.solvers import bounds as bd
    from fearl.solvers.milp import tolerance_reach
    from fearl.spec import load_spec

    net = fearl.load_network("models/indoor_sft/module_s.onnx")
    spec = load_spec("specs/indoor_nav.spec")
    q = lower_queries(spec.properties[0])[0]
    lb = [(p[0], u[0]) for p, u in bd.crown_layer_bounds(net, q.box.lo[None], q.box.hi[None])]
    P = q.polytopes[0]
    reach = tolerance_reach(net, P.A, lb, q.box.lo, q.box.hi, 1e-9)
    ymag = np.abs(net.weights[-1]) @ np.maximum(lb[-2][1], 0.0) + np.abs(net.biases[-1])
    tau = 1e-6 * (1.0 + np.abs(P.A) @ ymag + np.abs(P.b))
    assert np.all(2.0 * reach < 0.1 * tau)  # far inside the usual margin: nothing changes on such heads


def _f32_spec(sensor, require):
    return lower(parse_spec(f"{sensor}\n(outputs (y 0))\n(property p (require {require}))\n"))


def test_regression_float32_underflow_is_in_the_bound():
    w = float(np.float32(1e-6))
    net = Network.from_layers([(np.array([[w]]), np.array([0.0]))])
    lo, hi = 1.6302000169212004e-35, float(np.float32(3e-35))
    y32 = float(forward_in(net, np.array([lo]), "float32")[0])
    c = y32 + (w * lo - y32) / 2  # between the float32 value and the real one
    assert y32 < c < w * lo
    spec = _f32_spec(f"(sensor s {lo!r} {hi!r})", f"(>= y {c!r})")
    for backend in ("z3", "milp", "exact"):
        assert fearl.verify(net, spec, backend, timeout=20, semantics="float32").status.value != "holds", backend


def test_regression_float32_weight_below_the_normal_range():
    net = Network.from_layers([(np.array([[1e-45]]), np.array([0.0])), (np.array([[1.0]]), np.array([0.0]))])
    e = evaluation_error_bound(net, np.array([1e30]), np.array([2e30]), "float32")
    y_real = float(net.forward(np.array([2e30]))[0])
    y32 = float(forward_in(net, np.array([2e30]), "float32")[0])
    assert abs(y32 - y_real) <= e[0]
    spec = _f32_spec("(sensor s 1e30 2e30)", "(<= y 2.5e-15)")
    for backend in ("z3", "milp", "exact"):
        assert fearl.verify(net, spec, backend, timeout=20, semantics="float32").status.value != "holds", backend


def test_regression_float32_weight_overflow_is_refused():
    net = Network.from_layers([(np.array([[1e39]]), np.array([0.0])), (np.array([[1.0]]), np.array([0.0]))])
    with pytest.raises(SemanticsRangeError):
        evaluation_error_bound(net, np.array([1e-10]), np.array([2e-10]), "float32")
    spec = _f32_spec(f"(sensor s {float(np.float32(1e-10))!r} {float(np.float32(2e-10))!r})", "(<= y 3e29)")
    for backend in ("z3", "milp", "exact", "bounds"):
        assert fearl.verify(net, spec, backend, timeout=20, semantics="float32").status.value != "holds", backend
    assert fearl.verify(net, spec, "exact", timeout=20).status.value == "holds"  # in real arithmetic it holds


def test_tolerance_reach_skips_stably_inactive_neurons_and_counts_big_m_moves():
    """A stably inactive neuron has no MILP column, so HiGHS's tolerances neither move it nor pass
    through it: its 1e6 outgoing weight must not inflate the margin (ACAS Xu 1_1 prop 5: a margin of
    0.0135 on every box, whatever its size, turned a 48 s proof into a timeout). An unstable neuron's
    value moves by up to tol * max(|l|, u) through its big-M rows when a binary is tol off 0 or 1."""
    from fearl.nn.network import Network
    from fearl.solvers.milp import tolerance_reach

    W0 = np.array([[1.0], [1.0]])
    W1 = np.array([[1e6, 1.0]])
    net = Network([W0, W1], [np.zeros(2), np.zeros(1)])
    A = np.array([[1.0]])
    lo, hi = np.array([-1.0]), np.array([1.0])
    off = [(np.array([-3.0, 0.5]), np.array([-1.0, 2.0])), (np.array([-1.0]), np.array([1.0]))]
    on = [(np.array([0.5, 0.5]), np.array([2.0, 2.0])), (np.array([-1.0]), np.array([1.0]))]
    assert tolerance_reach(net, A, off, lo, hi, 1e-9)[0] == pytest.approx(1e-9 * 1.0)  # only the kept neuron
    assert tolerance_reach(net, A, on, lo, hi, 1e-9)[0] == pytest.approx(1e-9 * (1e6 + 1.0))  # the input moves too
    big = [(np.array([-50.0, 0.5]), np.array([40.0, 2.0])), (np.array([-1.0]), np.array([1.0]))]
    assert tolerance_reach(net, A, big, lo, hi, 1e-9)[0] == pytest.approx(1e-9 * 1e6 * 50.0)  # binary tolerance
