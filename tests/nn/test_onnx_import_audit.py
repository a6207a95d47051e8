"""Soundness audit of the ONNX importer (fearl.nn.onnx_io.load_onnx).

Ground truth is onnxruntime on the original file.  The importer's own
onnxruntime cross-check only samples [-1, 1]^n; here the *converter* is tested
with ``check_ort=False`` and compared with onnxruntime at points far outside
that box (ReLU phases that are constant on [-1, 1]^n but flip further out), so
a conversion that merely agrees on the check box cannot hide.  Graphs use
every supported spelling of an affine layer (Gemm with transA/transB/alpha/beta,
MatMul either side + Add, Sub either side, Mul/Div/Neg, constants as
initializers or Constant nodes, Flatten/Reshape/Identity/Transpose/Squeeze/
Unsqueeze, symbolic / fixed / absent batch dimension).
"""

from __future__ import annotations

import random

import numpy as np
import onnx
import onnxruntime as ort
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from onnx import TensorProto, helper, numpy_helper

from fearl.errors import NetworkError
from fearl.nn.onnx_io import load_onnx

SETTINGS = settings(max_examples=30, derandomize=True, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


class _G:
    """A tiny graph builder: every tensor is 2-D (1, n) 'row' form unless stated."""

    def __init__(self, rnd: random.Random, as_constant_nodes: bool):
        self.rnd = rnd
        self.nodes, self.inits = [], []
        self.k = 0
        self.as_nodes = as_constant_nodes

    def name(self, p="t"):
        self.k += 1
        return f"{p}{self.k}"

    def const(self, arr):
        n = self.name("c")
        arr = np.asarray(arr, dtype=np.float32)
        if self.as_nodes and self.rnd.random() < 0.5:
            self.nodes.append(helper.make_node("Constant", [], [n], value=numpy_helper.from_array(arr, n + "v")))
        else:
            self.inits.append(numpy_helper.from_array(arr, n))
        return n

    def node(self, op, ins, **attrs):
        out = self.name(op.lower())
        self.nodes.append(helper.make_node(op, ins, [out], name=out + "_n", **attrs))
        return out

    def affine(self, x, n_in, n_out, rng):
        """x: a (1, n_in) tensor; returns a (1, n_out) tensor W x + b, spelled one of many ways."""
        W = rng.normal(size=(n_out, n_in)).astype(np.float32)
        b = rng.normal(size=(n_out,)).astype(np.float32) * 2
        style = self.rnd.randrange(8)
        if style == 0:   # Gemm, transB=1
            return self.node("Gemm", [x, self.const(W), self.const(b)], transB=1)
        if style == 1:   # Gemm, B = W^T, alpha/beta
            alpha, beta = 0.5, -2.0
            return self.node("Gemm", [x, self.const(W.T / alpha), self.const(b / beta)], alpha=alpha, beta=beta)
        if style == 2:   # Gemm with transA on a transposed input (column form)
            xt = self.node("Transpose", [x], perm=[1, 0])                         # (n_in, 1)
            return self.node("Gemm", [xt, self.const(W.T), self.const(b.reshape(1, -1))], transA=1)
        if style == 3:   # constant on the left: W @ x^T (+ b column), back to a row
            xt = self.node("Transpose", [x], perm=[1, 0])
            y = self.node("MatMul", [self.const(W), xt])                          # (n_out, 1)
            y = self.node("Add", [self.const(b.reshape(-1, 1)), y])
            return self.node("Transpose", [y], perm=[1, 0])
        if style == 4:   # MatMul + Sub of a constant; Sub with the constant first and a Neg
            y = self.node("MatMul", [x, self.const(W.T)])
            y = self.node("Sub", [self.const(-b), y])                             # -b - xW^T
            return self.node("Neg", [y])
        if style == 5:   # Mul / Div by constants around a MatMul
            s = rng.uniform(0.5, 2.0, size=(n_in,)).astype(np.float32)
            xs = self.node("Div", [x, self.const(s)])
            y = self.node("MatMul", [xs, self.const((W * s[None, :]).T)])
            return self.node("Add", [y, self.const(b)])
        if style == 6:   # Gemm on a transB=0 weight from a Constant node, then a Reshape [0, -1]
            y = self.node("Gemm", [x, self.const(W.T), self.const(b)])
            return self.node("Reshape", [y, self._shape_const([0, -1])])
        # Unsqueeze / Squeeze / Flatten detour
        u = self.node("Unsqueeze", [x, self._shape_const([0])])                  # (1, 1, n_in)
        y = self.node("MatMul", [u, self.const(W.T)])                             # (1, 1, n_out)
        y = self.node("Squeeze", [y, self._shape_const([0])])                     # (1, n_out)
        y = self.node("Add", [y, self.const(b)])
        return self.node("Flatten", [y], axis=1)

    def _shape_const(self, v):
        n = self.name("s")
        self.inits.append(numpy_helper.from_array(np.asarray(v, dtype=np.int64), n))
        return n


def _random_model(seed, batch):
    rnd = random.Random(seed)
    rng = np.random.default_rng(seed)
    g = _G(rnd, as_constant_nodes=rnd.random() < 0.5)
    n_in = rnd.randint(1, 4)
    sizes = [n_in] + [rnd.randint(1, 5) for _ in range(rnd.randint(1, 3))] + [rnd.randint(1, 4)]
    if batch == "none":
        in_dims = [n_in]
        x = g.node("Unsqueeze", ["x", g._shape_const([0])])
    else:
        in_dims = [batch, n_in]
        x = g.node("Identity", ["x"])
    for i in range(len(sizes) - 1):
        x = g.affine(x, sizes[i], sizes[i + 1], rng)
        if i < len(sizes) - 2:
            x = g.node("Relu", [x])
            if rnd.random() < 0.2:
                x = g.node("Relu", [x])  # idempotent
    if batch == "none":
        x = g.node("Reshape", [x, g._shape_const([-1])])
        out_dims = [sizes[-1]]
    else:
        out_dims = [batch, sizes[-1]]
    g.nodes.append(helper.make_node("Identity", [x], ["y"]))
    graph = helper.make_graph(g.nodes, "g", [helper.make_tensor_value_info("x", TensorProto.FLOAT, in_dims)],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, out_dims)], g.inits)
    m = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    m.ir_version = 8
    return m, n_in, sizes[-1], in_dims


def _ort_eval(path, X, in_dims):
    s = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    out = []
    for x in X:
        shape = [1 if not isinstance(d, int) else d for d in in_dims]
        if len(shape) >= 2:
            feed = np.repeat(x.reshape(1, -1), shape[0], axis=0).astype(np.float32)
            out.append(s.run(None, {"x": feed})[0][0].reshape(-1))
        else:
            out.append(s.run(None, {"x": x.astype(np.float32)})[0].reshape(-1))
    return np.array(out, dtype=np.float64)


@SETTINGS
@given(st.integers(0, 10**9), st.sampled_from(["batch", 1, 3, "none"]))
def test_converter_matches_onnxruntime_far_outside_check_box(tmp_path_factory, seed, batch):
    m, n_in, n_out, in_dims = _random_model(seed, batch)
    onnx.checker.check_model(m)
    path = tmp_path_factory.mktemp("onnx") / "m.onnx"
    onnx.save(m, str(path))
    net = load_onnx(path, check_ort=False)
    assert (net.input_dim, net.output_dim) == (n_in, n_out)
    rng = np.random.default_rng(seed)
    X = np.concatenate([rng.uniform(-1, 1, size=(8, n_in)), rng.uniform(-30, 30, size=(24, n_in))])
    X = X.astype(np.float32).astype(np.float64)  # exactly what onnxruntime is fed
    want = _ort_eval(path, X, in_dims)
    got = net.forward(X)
    scale = 1.0 + np.abs(want).max()
    np.testing.assert_allclose(got, want, atol=1e-4 * scale, rtol=1e-4)
    # and the checked loader accepts the same file
    load_onnx(path)


def _simple(nodes, inits, in_dims=("batch", 2), out_dims=("batch", 2), outputs=None, opset=17):
    outs = outputs or [helper.make_tensor_value_info("y", TensorProto.FLOAT, list(out_dims))]
    g = helper.make_graph(nodes, "g", [helper.make_tensor_value_info("x", TensorProto.FLOAT, list(in_dims))], outs,
                          [numpy_helper.from_array(np.asarray(v), k) for k, v in inits.items()])
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", opset)])
    m.ir_version = 8
    return m


W = np.array([[1.0, -2.0], [0.5, 3.0]], dtype=np.float32)


@pytest.mark.parametrize("op, attrs, extra_inits, extra_in", [
    ("Sigmoid", {}, {}, []),
    ("Tanh", {}, {}, []),
    ("LeakyRelu", {"alpha": 0.1}, {}, []),
    ("Abs", {}, {}, []),
    ("Clip", {}, {"lo": np.array(0.0, np.float32), "hi": np.array(1.0, np.float32)}, ["lo", "hi"]),
    ("Max", {}, {"z": np.zeros(2, np.float32)}, ["z"]),
    ("Softmax", {"axis": 1}, {}, []),
    ("Exp", {}, {}, []),
])
@pytest.mark.parametrize("check_ort", [True, False])
def test_unsupported_ops_raise_even_without_ort_check(tmp_path, op, attrs, extra_inits, extra_in, check_ort):
    nodes = [helper.make_node("Gemm", ["x", "W"], ["h"], transB=1),
             helper.make_node(op, ["h"] + extra_in, ["a"], **attrs),
             helper.make_node("Gemm", ["a", "W"], ["y"], transB=1)]
    m = _simple(nodes, {"W": W, **extra_inits})
    p = tmp_path / "m.onnx"
    onnx.save(m, str(p))
    with pytest.raises(NetworkError):
        load_onnx(p, check_ort=check_ort)


def test_unused_unsupported_branch_is_still_refused(tmp_path):
    nodes = [helper.make_node("Gemm", ["x", "W"], ["y"], transB=1),
             helper.make_node("Sigmoid", ["y"], ["dead"])]
    p = tmp_path / "m.onnx"
    onnx.save(_simple(nodes, {"W": W}), str(p))
    with pytest.raises(NetworkError):
        load_onnx(p, check_ort=False)


def test_multiple_outputs_and_inputs_refused(tmp_path):
    nodes = [helper.make_node("Gemm", ["x", "W"], ["y"], transB=1), helper.make_node("Relu", ["y"], ["y2"])]
    outs = [helper.make_tensor_value_info("y2", TensorProto.FLOAT, ["batch", 2]),
            helper.make_tensor_value_info("y", TensorProto.FLOAT, ["batch", 2])]
    p = tmp_path / "m.onnx"
    onnx.save(_simple(nodes, {"W": W}, outputs=outs), str(p))
    with pytest.raises(NetworkError):
        load_onnx(p, check_ort=False)
    g = helper.make_graph([helper.make_node("Add", ["x", "x2"], ["y"])], "g",
                          [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 2]),
                           helper.make_tensor_value_info("x2", TensorProto.FLOAT, [1, 2])],
                          [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 2])])
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
    m.ir_version = 8
    onnx.save(m, str(p))
    with pytest.raises(NetworkError):
        load_onnx(p, check_ort=False)


def test_residual_connection_refused(tmp_path):
    nodes = [helper.make_node("Gemm", ["x", "W"], ["h"], transB=1),
             helper.make_node("Relu", ["h"], ["r"]),
             helper.make_node("Add", ["r", "x"], ["y"])]
    p = tmp_path / "m.onnx"
    onnx.save(_simple(nodes, {"W": W}), str(p))
    with pytest.raises(NetworkError):
        load_onnx(p, check_ort=False)


def test_fixed_batch_bias_per_row_refused(tmp_path):
    # a bias of shape (2, 2) on a fixed batch 2 gives each batch row its own bias: not one network
    nodes = [helper.make_node("Add", ["x", "B"], ["y"])]
    p = tmp_path / "m.onnx"
    onnx.save(_simple(nodes, {"B": np.array([[0, 0], [5, 5]], np.float32)}, in_dims=(2, 2), out_dims=(2, 2)), str(p))
    with pytest.raises(NetworkError):
        load_onnx(p, check_ort=False)


def test_relu_phase_only_outside_check_box(tmp_path):
    """A hidden unit that is active on all of [-1, 1] (bias 10) and inactive for x < -10:
    an importer that dropped or misplaced that ReLU would pass the [-1, 1] check."""
    nodes = [helper.make_node("Gemm", ["x", "W1", "b1"], ["h"], transB=1),
             helper.make_node("Relu", ["h"], ["r"]),
             helper.make_node("Gemm", ["r", "W2"], ["y"], transB=1)]
    inits = {"W1": np.array([[1.0]], np.float32), "b1": np.array([10.0], np.float32),
             "W2": np.array([[1.0], [-1.0]], np.float32)}
    p = tmp_path / "m.onnx"
    onnx.save(_simple(nodes, inits, in_dims=("batch", 1), out_dims=("batch", 2)), str(p))
    net = load_onnx(p)
    for x in (-25.0, -10.0, -3.0, 0.0, 4.0):
        want = _ort_eval(p, np.array([[x]]), ["batch", 1])[0]
        np.testing.assert_allclose(net.forward(np.array([[x]]))[0], want, atol=1e-5)


def _fp16_cast_model(path):
    """y = [fp16(r), r + 1e-3] with r = relu(-x - 5): r = 0 on the whole check box [-1, 1]."""
    f32 = lambda a: np.asarray(a, np.float32)  # noqa: E731
    inits = {"W1": f32([[-1.0]]), "b1": f32([-5.0]), "Wq": f32([[1.0], [0.0]]), "Wr": f32([[0.0], [1.0]]),
             "br": f32([0.0, 1e-3])}
    nodes = [helper.make_node("Gemm", ["x", "W1", "b1"], ["h"], transB=1),
             helper.make_node("Relu", ["h"], ["r"]),
             helper.make_node("Cast", ["r"], ["r16"], to=TensorProto.FLOAT16),
             helper.make_node("Cast", ["r16"], ["q"], to=TensorProto.FLOAT),
             helper.make_node("Gemm", ["q", "Wq"], ["qq"], transB=1),
             helper.make_node("Gemm", ["r", "Wr", "br"], ["rr"], transB=1),
             helper.make_node("Add", ["qq", "rr"], ["y"])]
    onnx.save(_simple(nodes, inits, in_dims=("batch", 1), out_dims=("batch", 2)), str(path))


# a Cast to FLOAT16 was once read as a no-op: this test and the next failed on that code
def test_narrowing_cast_is_refused_or_exact(tmp_path):
    p = tmp_path / "fp16.onnx"
    _fp16_cast_model(p)
    try:
        net = load_onnx(p)  # the onnxruntime check on [-1, 1] passes: r = 0 there
    except NetworkError:
        return  # refusing a rounding Cast is sound
    # the imported network says y1 - y0 = 1e-3 > 0 for every x <= -5, so a verifier proves
    # "argmax != 0 on x in [-1010, -1000]"; onnxruntime on the file picks action 0 at x = -1005.3
    X = np.array([[-1005.3], [-1005.7], [-2000.2], [0.0]])
    want = _ort_eval(p, X, ["batch", 1])
    got = net.forward(X)
    assert (want.argmax(axis=1) == got.argmax(axis=1)).all(), (want, got)


def test_narrowing_cast_inside_check_box(tmp_path):
    f32 = lambda a: np.asarray(a, np.float32)  # noqa: E731
    inits = {"Wq": f32([[1.0], [0.0], [0.0]]), "Wr": f32([[0.0], [1.0], [0.0]]), "br": f32([0.0, 1e-4, -1000.0])}
    nodes = [helper.make_node("Cast", ["x"], ["x16"], to=TensorProto.FLOAT16),
             helper.make_node("Cast", ["x16"], ["q"], to=TensorProto.FLOAT),
             helper.make_node("Gemm", ["q", "Wq"], ["qq"], transB=1),
             helper.make_node("Gemm", ["x", "Wr", "br"], ["rr"], transB=1),
             helper.make_node("Add", ["qq", "rr"], ["y"])]
    p = tmp_path / "fp16b.onnx"
    onnx.save(_simple(nodes, inits, in_dims=("batch", 1), out_dims=("batch", 3)), str(p))
    try:
        net = load_onnx(p)
    except NetworkError:
        return
    # imported: y1 - y0 = 1e-4 > 0 for every x, so "argmax != 0 on [-1, 1]" is 'proved'
    X = np.linspace(-1, 1, 201).reshape(-1, 1)
    s = ort.InferenceSession(str(p), providers=["CPUExecutionProvider"])
    want = s.run(None, {"x": X.astype(np.float32)})[0]
    got = net.forward(X)
    assert (want.argmax(axis=1) == got.argmax(axis=1)).all()


def test_narrowing_cast_is_refused_by_name_and_a_widening_cast_loads(tmp_path):
    p = tmp_path / "fp16.onnx"
    _fp16_cast_model(p)
    with pytest.raises(NetworkError, match="narrower float type"):
        load_onnx(p, check_ort=False)  # refused by the converter itself, not only by its onnxruntime check
    f32 = lambda a: np.asarray(a, np.float32)  # noqa: E731
    nodes = [helper.make_node("Cast", ["x"], ["x64"], to=TensorProto.DOUBLE),
             helper.make_node("Cast", ["x64"], ["x32"], to=TensorProto.FLOAT),
             helper.make_node("Gemm", ["x32", "W", "b"], ["y"], transB=1)]
    q = tmp_path / "wide.onnx"
    onnx.save(_simple(nodes, {"W": f32([[2.0], [-1.0]]), "b": f32([0.5, 0.0])}, in_dims=("batch", 1),
                      out_dims=("batch", 2)), str(q))
    np.testing.assert_allclose(load_onnx(q).forward(np.array([[0.25]]))[0], [1.0, -0.25])


def test_folded_rounding_chains_are_recorded_and_plain_layers_are_not(tmp_path):
    from fearl.nn.network import Network
    from fearl.nn.onnx_io import save_onnx

    plain = save_onnx(Network.random([3, 4, 2], seed=1), tmp_path / "plain.onnx", dtype="float32")
    assert load_onnx(plain).unmodelled_rounding == ""
    f32 = lambda a: np.asarray(a, np.float32)  # noqa: E731
    norm = [helper.make_node("Sub", ["x", "mean"], ["xc"]), helper.make_node("Div", ["xc", "std"], ["xn"]),
            helper.make_node("Gemm", ["xn", "W", "b"], ["y"], transB=1)]  # (x - mean) / std, then a layer
    q = tmp_path / "norm.onnx"
    onnx.save(_simple(norm, {"mean": f32([0.5]), "std": f32([3.0]), "W": f32([[2.0], [-1.0]]), "b": f32([0.5, 0.0])},
                      in_dims=("batch", 1), out_dims=("batch", 2)), str(q))
    net = load_onnx(q)
    assert "layer(s) 0" in net.unmodelled_rounding
    np.testing.assert_allclose(net.forward(np.array([[2.0]]))[0], [1.5, -0.5], rtol=1e-6)  # real values unchanged
