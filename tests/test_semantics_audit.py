"""Seventh audit: the semantics end to end, from spec text and ONNX file to verdict.

Ground truth never comes from the code under test: the networks are written
here as ONNX graphs with known real-arithmetic meaning (ties built exactly in
rationals), evaluated by onnxruntime and by an exact rational evaluator; the
verdicts are read through the public API (``fearl.load_network``,
``fearl.load_spec``, ``fearl.verify``, ``fearl.certify.certify``).

Findings (each test marked "regression" failed on the code before the fix):

* ONNX constant folding rounded in float64 (``Div`` by 3, ``Mul`` / Gemm
  ``alpha`` by constants, bias chains, consecutive affine layers), so the
  verified network was not the file's network in real arithmetic: an exact
  real tie (``x / 3`` against ``(11 x) / 33``, onnxruntime picks the forbidden
  action at 89 % of the points) was proved ``holds`` (``exact``) by ``milp``.
* A precondition that is a single point (a sensor domain ``(sensor s 0.5
  0.5)``, or ``(in s 0.5 0.5)`` with ``allow-vacuous``) made ``enumerate`` and
  ``eprove`` split the point into copies of itself until the time ran out,
  and certification then crashed ("a shard lost part of its region").
"""

from __future__ import annotations

import json
from fractions import Fraction as F

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

import fearl
from fearl.result import Status

QUERY = ["exact", "milp", "z3", "bounds"]


def _model(path, nodes, inits, in_shape, out_shape, dt=TensorProto.DOUBLE):
    g = helper.make_graph(nodes, "g", [helper.make_tensor_value_info("x", dt, in_shape)],
                          [helper.make_tensor_value_info("y", dt, out_shape)], inits)
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
    m.ir_version = 8
    onnx.checker.check_model(m)
    onnx.save(m, str(path))
    return path


def _div_tie(tmp_path, dt=TensorProto.DOUBLE):
    """y0 = x / 3, y1 = (11 x) / 33: equal for every real x (an exact tie), folded as x * fl(1/3) and
    x * fl(11 * fl(1/33)), which differ by an ulp."""
    npdt = np.float64 if dt == TensorProto.DOUBLE else np.float32
    W = numpy_helper.from_array(np.array([[1.0, 11.0]], dtype=npdt), "W")
    D = numpy_helper.from_array(np.array([3.0, 33.0], dtype=npdt), "D")
    nodes = [helper.make_node("MatMul", ["x", "W"], ["h"]), helper.make_node("Div", ["h", "D"], ["y"])]
    return _model(tmp_path / "div.onnx", nodes, [W, D], [1, 1], [1, 2], dt)


def _spec(tmp_path, text, name="p.spec"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_ground_truth_div_tie_is_exact_and_onnxruntime_picks_the_forbidden_action(tmp_path):
    import onnxruntime as ort

    path = _div_tie(tmp_path)
    for x in (0.5, 0.7, 1.0):
        assert F(x) / 3 == F(11) * F(x) / 33  # a tie in real arithmetic: argmax is A (ties count as unsafe)
    sess = ort.InferenceSession(str(path))
    ys = np.array([sess.run(None, {"x": np.array([[v]])})[0][0] for v in np.linspace(0.5, 1, 201)])
    assert (ys.argmax(axis=1) == 0).mean() > 0.5  # the runtime picks the forbidden A most of the time


@pytest.mark.parametrize("dt", [TensorProto.DOUBLE, TensorProto.FLOAT])
@pytest.mark.parametrize("backend", QUERY)
def test_regression_inexact_constant_folding_is_never_proved(tmp_path, backend, dt):
    path = _div_tie(tmp_path, dt)
    spec = _spec(tmp_path, "(sensor s 0.5 1)\n(actions (A 0) (B 1))\n(property p (forbid A))\n")
    r = fearl.verify(str(path), str(spec), backend=backend, timeout=30)
    assert r.status is not Status.HOLDS, (backend, r.properties[0].boxes[0].result.stats)
    if r.status is Status.VIOLATED:
        x = r.properties[0].counterexample.x
        assert 0.5 <= x[0] <= 1.0



@pytest.mark.parametrize("backend", ["eprove", "enumerate", "eprove-joint-z"])
def test_regression_certification_refuses_inexactly_folded_constants(tmp_path, backend):
    from fearl.certify import certify
    from fearl.errors import VerificationError

    path = _div_tie(tmp_path)
    spec = _spec(tmp_path, "(sensor s 0.5 1)\n(actions (A 0) (B 1))\n(property p (forbid A))\n")
    with pytest.raises(VerificationError, match="folds ONNX constants"):
        certify(str(path), str(spec), backend, timeout=20)


def test_regression_cli_never_exits_0_on_the_folded_tie(tmp_path):
    from typer.testing import CliRunner

    from fearl.cli.main import app

    path = _div_tie(tmp_path)
    spec = _spec(tmp_path, "(sensor s 0.5 1)\n(actions (A 0) (B 1))\n(property p (forbid A))\n")
    for backend in ("milp", "exact"):
        res = CliRunner().invoke(app, ["verify", str(path), str(spec), "--backend", backend, "--json", "-", "-q"])
        assert res.exit_code in (1, 3), (backend, res.output)
        doc = json.loads(res.stdout)
        assert doc["status"] != "holds"
    res = CliRunner().invoke(app, ["verify", str(path), str(spec), "--backend", "enumerate", "-q"])
    assert res.exit_code == 2 and "folds ONNX constants" in res.output


@pytest.mark.parametrize("op", ["mul", "alpha", "bias_chain", "two_layers"])
def test_regression_every_inexact_fold_is_accounted_for(tmp_path, op):
    """Each folding op that rounds: the stored layers differ from the exact rational fold, and the
    recorded bound covers the difference."""
    from fearl.nn.onnx_io import load_onnx

    rng = np.random.default_rng(3)
    A = rng.normal(size=(3, 2)).round(3)
    c = np.array([0.1, 1 / 3.0])
    inits, nodes = [numpy_helper.from_array(A, "A")], []
    if op == "mul":
        inits.append(numpy_helper.from_array(c, "c"))
        nodes = [helper.make_node("MatMul", ["x", "A"], ["h"]), helper.make_node("Mul", ["h", "c"], ["y"])]
        exact = [[F(A[i, j]) * F(c[j]) for j in range(2)] for i in range(3)], [F(0)] * 2
    elif op == "alpha":
        nodes = [helper.make_node("Gemm", ["x", "A"], ["y"], alpha=0.1)]
        alpha = F(float(np.float32(0.1)))  # an ONNX float attribute is a float32
        exact = [[alpha * F(A[i, j]) for j in range(2)] for i in range(3)], [F(0)] * 2
    elif op == "bias_chain":
        b1, b2 = np.array([1e8, 0.1]), np.array([1e-9, 0.2])
        inits += [numpy_helper.from_array(b1, "b1"), numpy_helper.from_array(b2, "b2")]
        nodes = [helper.make_node("MatMul", ["x", "A"], ["h"]), helper.make_node("Add", ["h", "b1"], ["g"]),
                 helper.make_node("Add", ["g", "b2"], ["y"])]
        exact = [[F(A[i, j]) for j in range(2)] for i in range(3)], [F(b1[j]) + F(b2[j]) for j in range(2)]
    else:
        B = rng.normal(size=(2, 2)) / 3
        inits.append(numpy_helper.from_array(B, "B"))
        nodes = [helper.make_node("MatMul", ["x", "A"], ["h"]), helper.make_node("MatMul", ["h", "B"], ["y"])]
        exact = ([[sum(F(A[i, k]) * F(B[k, j]) for k in range(2)) for j in range(2)] for i in range(3)],
                 [F(0)] * 2)
    path = _model(tmp_path / f"{op}.onnx", nodes, inits, [1, 3], [1, 2])
    net = load_onnx(path)
    W, b = net.weights[0], net.biases[0]  # (2, 3): W[j, i] multiplies x_i
    diff_w = [[abs(F(W[j, i]) - exact[0][i][j]) for i in range(3)] for j in range(2)]
    diff_b = [abs(F(b[j]) - exact[1][j]) for j in range(2)]
    assert any(d > 0 for row in diff_w for d in row) or any(d > 0 for d in diff_b)  # the fold rounds
    assert net.fold_error is not None
    EW, Eb = net.fold_error[0]
    assert all(diff_w[j][i] <= F(EW[j, i]) for j in range(2) for i in range(3))
    assert all(diff_b[j] <= F(Eb[j]) for j in range(2))


def test_plain_layers_fold_exactly(tmp_path):
    """What the shipped Module S files are (Gemm transB, MatMul + Add, Flatten, Identity, two Relus in a
    row): no fold error, so verdicts and certificates are unchanged."""
    from fearl.nn.network import Network
    from fearl.nn.onnx_io import load_onnx, save_onnx

    net = Network.random([4, 5, 3], seed=2)
    for batch in ("symbolic", None, 1):
        assert load_onnx(save_onnx(net, tmp_path / f"n{batch}.onnx", batch=batch)).fold_error is None
    W0, W1 = net.weights[0].astype(np.float32), net.weights[1].astype(np.float32)
    inits = [numpy_helper.from_array(W0.T.copy(), "W0"), numpy_helper.from_array(net.biases[0].astype(np.float32), "b0"),
             numpy_helper.from_array(W1, "W1"), numpy_helper.from_array(net.biases[1].astype(np.float32), "b1")]
    nodes = [helper.make_node("Flatten", ["x"], ["f"]), helper.make_node("Identity", ["f"], ["i"]),
             helper.make_node("MatMul", ["i", "W0"], ["m"]), helper.make_node("Add", ["m", "b0"], ["a"]),
             helper.make_node("Relu", ["a"], ["r"]), helper.make_node("Relu", ["r"], ["r2"]),
             helper.make_node("Gemm", ["r2", "W1", "b1"], ["y"], transB=1)]
    got = load_onnx(_model(tmp_path / "mix.onnx", nodes, inits, ["N", 4], ["N", 3], TensorProto.FLOAT))
    assert got.fold_error is None
    assert np.array_equal(got.weights[0], W0.astype(np.float64))


# --- point preconditions in certification ---------------------------------------------------------------
def _point_tie_net():
    """y0 = 0 (A), y1 = -|s - 0.5| - |z - 0.25| (B): B ties A at exactly (s, z) = (0.5, 0.25), else A wins."""
    from fearl.nn.network import Network

    W0 = np.array([[1.0, 0], [-1, 0], [0, 1], [0, -1]])
    b0 = np.array([-0.5, 0.5, -0.25, 0.25])
    W1 = np.array([[0, 0, 0, 0], [-1.0, -1, -1, -1]])
    return Network.from_layers([(W0, b0), (W1, np.zeros(2))], name="pointtie")


POINT_SPECS = {
    "pinned-domain": "(sensor s {v} {v})\n(context z 1)\n(actions (A 0) (B 1))\n(property p (forbid B))\n",
    "point-when": "(option allow-vacuous)\n(sensor s 0 1)\n(context z 1)\n(actions (A 0) (B 1))\n"
                  "(property p (when (in s {v} {v})) (forbid B))\n",
}


@pytest.mark.parametrize("kind", sorted(POINT_SPECS))
@pytest.mark.parametrize("backend", ["enumerate", "eprove", "eprove-joint-z"])
def test_regression_point_precondition_is_decided_not_split_forever(tmp_path, kind, backend):
    from fearl.certify import certify

    net = _point_tie_net()
    for v, truth in ((0.5, Status.VIOLATED), (0.4, Status.HOLDS)):
        spec = fearl.load_spec(str(_spec(tmp_path, POINT_SPECS[kind].format(v=v), f"{kind}{v}.spec")))
        cert = certify(net, spec, backend, timeout=20)
        p = cert.properties[0]
        assert p.n_boxes <= 2, (backend, kind, v, p.n_boxes)  # the point is one box, not 2^depth copies
        assert cert.seconds < 15, cert.seconds
        if backend == "eprove-joint-z":
            assert cert.status is not Status.HOLDS  # never a proof
        elif backend == "enumerate":
            assert cert.status is truth, (kind, v, cert.status)
        else:
            assert cert.status in (truth, Status.UNKNOWN) if truth is Status.HOLDS else cert.status is truth
        if cert.status is Status.VIOLATED:
            w = p.counterexample
            assert w.s.tolist() == [v] and -1 <= w.z[0] <= 1


@pytest.mark.parametrize("semantics", ["float32", "float64", "real"])
@pytest.mark.parametrize("backend", ["exact", "milp"])
def test_regression_a_float_semantics_witness_is_unsafe_exactly_not_by_its_rounded_residual(tmp_path, backend,
                                                                                              semantics):
    """The identity net on ``[1, 2] x [2^-60, 1]`` never reaches ``y0 + y1 <= 1``: its corner ``(1, 2^-60)``
    has the float64 residual ``fl(1 + 2^-60 - 1) = 0``, which the float-semantics check read as "inside"
    and reported VIOLATED (thirteenth pass; replay itself is fixed in ``fearl.solvers.replay``)."""
    t = 2.0 ** -60
    onnx_path = _model(tmp_path / "ident.onnx", [helper.make_node("Identity", ["x"], ["y"])], [], [1, 2], [1, 2],
                       TensorProto.FLOAT)
    vnnlib = tmp_path / "p.vnnlib"
    vnnlib.write_text("".join(f"(declare-const {v} Real)\n" for v in ("X_0", "X_1", "Y_0", "Y_1"))
                      + f"(assert (>= X_0 1.0))\n(assert (<= X_0 2.0))\n(assert (>= X_1 {t!r}))\n"
                        "(assert (<= X_1 1.0))\n(assert (<= (+ Y_0 Y_1) 1.0))\n")
    r = fearl.verify(str(onnx_path), str(vnnlib), backend=backend, timeout=30, semantics=semantics)
    assert r.status is not Status.VIOLATED, r.properties[0].boxes[0].result.reason
