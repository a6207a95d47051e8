"""fearl.solvers.semantics: the float32 / float64 evaluation-error bound is sound (vs exact rationals)."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fearl.box import Box
from fearl.nn.network import Network
from fearl.solvers.query import Query
from fearl.solvers.semantics import (
    SemanticsRangeError,
    enlarge,
    evaluation_error_bound,
    forward_in,
)
from fearl.spec.property import UnsafeSet


def _exact(net: Network, x) -> list[Fraction]:
    h = [Fraction(float(v)) for v in x]
    for i, (w, b) in enumerate(zip(net.weights, net.biases)):
        z = [sum((Fraction(float(w[j, k])) * h[k] for k in range(w.shape[1])), Fraction(float(b[j])))
             for j in range(w.shape[0])]
        h = z if i == net.n_layers - 1 else [max(v, Fraction(0)) for v in z]
    return h


@settings(max_examples=30, deadline=None, derandomize=True)
@given(st.integers(0, 2**31 - 1), st.sampled_from(["float32", "float64"]), st.booleans())
def test_error_bound_covers_the_format_evaluation(seed, sem, f32_weights):
    rng = np.random.default_rng(seed)
    net = Network.random([3, 6, 5, 3], seed=rng)
    ws = [w * 10.0 ** rng.uniform(-3, 3, w.shape) for w in net.weights]
    if f32_weights:
        ws = [w.astype(np.float32).astype(np.float64) for w in ws]
    net = Network(tuple(ws), net.biases)
    lo = rng.uniform(-2, 0, 3)
    hi = lo + rng.uniform(0, 2, 3)
    err = evaluation_error_bound(net, lo, hi, sem)
    X = rng.uniform(lo, hi, size=(8, 3))
    if sem == "float32":
        X = X.astype(np.float32).astype(np.float64)  # a runtime float32 input (clipped into the box)
        X = np.clip(X, lo, hi)
    for x in X:
        exact = _exact(net, x)
        got = forward_in(net, x, sem)
        for i in range(net.output_dim):
            assert abs(Fraction(float(got[i])) - exact[i]) <= Fraction(float(err[i])), (i, got[i], float(exact[i]))


def test_real_semantics_has_no_margin_and_range_is_checked():
    net = Network.random([2, 3, 2], seed=0)
    assert np.all(evaluation_error_bound(net, [-1, -1], [1, 1], "real") == 0)
    big = Network((net.weights[0] * 1e20, net.weights[1] * 1e20), net.biases)
    with pytest.raises(SemanticsRangeError, match="float32 range"):
        evaluation_error_bound(big, [-1, -1], [1, 1], "float32")
    with pytest.raises(ValueError, match="semantics must be"):
        evaluation_error_bound(net, [-1, -1], [1, 1], "float16")


def test_enlarge_relaxes_every_row_outwards():
    q = Query(Box([0.0], [1.0]), UnsafeSet.from_forbidden_actions([0], 3))
    e = enlarge(q, np.array([1e-3, 2e-3, 0.0]))
    for p, p2 in zip(q.polytopes, e.polytopes):
        assert np.array_equal(p.A, p2.A)
        assert np.all(p2.b >= p.b + np.abs(p.A) @ np.array([1e-3, 2e-3, 0.0]))
    assert e.unsafe.forbidden_actions == (0,)


def test_error_bound_covers_onnxruntime(tmp_path):
    import onnxruntime as ort

    from fearl.nn.onnx_io import load_network, save_onnx

    rng = np.random.default_rng(5)
    for t in range(5):
        net = Network.random([4, 16, 16, 3], seed=rng)
        net = Network(tuple(w * 10.0 ** rng.uniform(-2, 2, w.shape) for w in net.weights), net.biases)
        net = load_network(save_onnx(net, tmp_path / f"m{t}.onnx"), check_ort=False)  # float32 weights
        lo, hi = -np.ones(4), np.ones(4)
        err = evaluation_error_bound(net, lo, hi, "float32")
        X = rng.uniform(lo, hi, size=(16, 4)).astype(np.float32)
        Y = ort.InferenceSession(str(tmp_path / f"m{t}.onnx")).run(None, {"x": X})[0]
        for x, y in zip(X, Y):
            exact = _exact(net, x.astype(np.float64))
            for i in range(3):
                assert abs(Fraction(float(y[i])) - exact[i]) <= Fraction(float(err[i]))
