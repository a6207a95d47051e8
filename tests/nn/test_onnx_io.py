"""fearl.nn.onnx_io: ONNX -> Network conversion, onnxruntime cross-check, save round trip."""

import csv
import gzip
import subprocess
import sys

import numpy as np
import onnx
import onnxruntime as ort
import pytest
from onnx import TensorProto, helper, numpy_helper

from fearl.errors import ErrorList, FearlError, NetworkError
from fearl.nn.network import Network
from fearl.nn.onnx_io import load_network, load_onnx, save_npz, save_onnx


def _ort(path, x):
    s = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    i = s.get_inputs()[0]
    return s.run(None, {i.name: x})[0]


def _model(nodes, inits, in_shape, out_shape, opset=17, consts_as_inputs=False):
    inits = [numpy_helper.from_array(np.asarray(v, dtype=np.float32) if np.asarray(v).dtype.kind == "f" else np.asarray(v), k)
             for k, v in inits.items()]
    g = helper.make_graph(nodes, "g", [helper.make_tensor_value_info("x", TensorProto.FLOAT, in_shape)],
                          [helper.make_tensor_value_info("y", TensorProto.FLOAT, out_shape)], inits)
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", opset)])
    m.ir_version = 8
    return m


def _save(tmp_path, m, name="m.onnx"):
    p = tmp_path / name
    onnx.save(m, str(p))
    return p


# ---------------------------------------------------------------------------
# the VNN-COMP kit
KIT_FAST = [
    "acasxu/onnx/ACASXU_run2a_1_1_batch_2000.onnx",   # Sub, Flatten, MatMul x@W, [1,1,1,5] input
    "test/onnx/test_nano.onnx",                       # 1-D, no batch, ends in Relu, no bias
    "test/onnx/test_small.onnx",                      # W@x order, 1-D input
    "rl_benchmarks/onnx/cartpole.onnx",               # Flatten + Gemm transB
    "rl_benchmarks/onnx/dubinsrejoin.onnx",           # symbolic batch
    "reach_prob_density/onnx/vdp.onnx",
    "safenlp/onnx/medical/perturbations_0.onnx",
    "tllverifybench/onnx/tllBench_n=2_N=M=8_m=1_instance_0_0.onnx",  # affine layers folded
]


@pytest.mark.parametrize("rel", KIT_FAST)
def test_kit_network_matches_onnxruntime(vnncomp_dir, rel):
    path = vnncomp_dir / rel
    net = load_onnx(path)  # includes the onnxruntime check
    # an independent check here, on inputs the loader did not use
    s = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    i = s.get_inputs()[0]
    shape = [d if isinstance(d, int) else 1 for d in i.shape]
    shape[0:1] = [1] if len(shape) >= 2 else shape[0:1]
    rng = np.random.default_rng(123)
    for _ in range(5):
        x = rng.uniform(-0.5, 0.5, size=net.input_dim).astype(np.float32)
        y = s.run(None, {i.name: x.reshape(shape)})[0].reshape(-1)
        np.testing.assert_allclose(net.forward(x.astype(np.float64)), y, atol=1e-4, rtol=1e-4)


def test_kit_shapes(vnncomp_dir):
    acas = load_onnx(vnncomp_dir / "acasxu/onnx/ACASXU_run2a_1_1_batch_2000.onnx")
    assert (acas.input_dim, acas.hidden_sizes, acas.output_dim) == (5, (50,) * 6, 5)
    # 14 MatMul+Add and 6 Relu: consecutive affine maps fold into 7 layers
    tll = load_onnx(vnncomp_dir / "tllverifybench/onnx/tllBench_n=2_N=M=8_m=1_instance_0_0.onnx")
    assert tll.n_layers == 7 and tll.input_dim == 2 and tll.output_dim == 1
    nano = load_onnx(vnncomp_dir / "test/onnx/test_nano.onnx")
    # MatMul then Relu as the output: an identity layer follows the ReLU
    assert nano.n_layers == 2 and nano.hidden_sizes == (1,)
    assert nano.forward(np.array([-3.0]))[0] >= 0.0


def _kit_networks(vnncomp_dir):
    nets = set()
    for csv_path in sorted(vnncomp_dir.glob("*/instances.csv")):
        with open(csv_path) as fh:
            for row in csv.reader(fh):
                if row:
                    nets.add(csv_path.parent / row[0].strip())
    return sorted(nets)


@pytest.mark.slow
def test_every_kit_network_loads_and_matches_onnxruntime(vnncomp_dir):
    nets = _kit_networks(vnncomp_dir)
    assert len(nets) == 66
    for p in nets:
        load_onnx(p, n_check=64, seed=1)


# ---------------------------------------------------------------------------
# hand-built graphs
def test_gemm_attributes(tmp_path):
    rng = np.random.default_rng(0)
    W = rng.normal(size=(5, 3)).astype(np.float32)
    C = rng.normal(size=(5,)).astype(np.float32)
    nodes = [helper.make_node("Gemm", ["x", "W", "C"], ["h"], name="g1", alpha=0.5, beta=2.0, transB=1),
             helper.make_node("Relu", ["h"], ["r"], name="r1"),
             helper.make_node("Gemm", ["r", "W2", "C2"], ["y"], name="g2")]
    m = _model(nodes, {"W": W, "C": C, "W2": rng.normal(size=(5, 2)), "C2": np.ones((1, 2))},
               ["N", 3], ["N", 2])
    p = _save(tmp_path, m)
    net = load_onnx(p)
    x = rng.uniform(-1, 1, size=(6, 3)).astype(np.float32)
    np.testing.assert_allclose(net.forward(x), _ort(p, x), atol=1e-5)


def test_gemm_with_variable_as_B_and_transA(tmp_path):
    rng = np.random.default_rng(1)
    # x: [3] (1-D, no batch) -> column [3, 1]; y = 2 * M^T (transA) @ x + C
    M = rng.normal(size=(3, 4)).astype(np.float32)   # transA -> (4, 3)
    nodes = [helper.make_node("Unsqueeze", ["x", "ax"], ["col"], name="col"),
             helper.make_node("Gemm", ["M", "col", "C"], ["y"], name="g", transA=1, alpha=2.0)]
    m = _model(nodes, {"M": M, "C": np.arange(4.0).reshape(4, 1), "ax": np.array([1], np.int64)}, [3], [4, 1])
    p = _save(tmp_path, m)
    net = load_onnx(p)
    x = rng.uniform(-1, 1, size=3).astype(np.float32)
    np.testing.assert_allclose(net.forward(x), _ort(p, x).reshape(-1), atol=1e-5)


def test_constants_on_either_side_mul_div_neg_and_constant_nodes(tmp_path):
    rng = np.random.default_rng(2)
    W = rng.normal(size=(3, 4)).astype(np.float32)
    cst = helper.make_node("Constant", [], ["k"], name="k",
                           value=numpy_helper.from_array(np.array([1.0, -2.0, 3.0], np.float32)))
    nodes = [cst,
             helper.make_node("Sub", ["k", "x"], ["a"], name="sub_const_first"),   # k - x
             helper.make_node("Mul", ["a", "s"], ["b"], name="mul"),
             helper.make_node("Div", ["b", "d"], ["c"], name="div"),
             helper.make_node("Neg", ["c"], ["e"], name="neg"),
             helper.make_node("MatMul", ["e", "W"], ["f"], name="mm"),              # x @ W: (N,3)@(3,4)
             helper.make_node("Add", ["bias", "f"], ["y"], name="add_const_first")]
    m = _model(nodes, {"s": np.array([2.0, 0.5, -1.0]), "d": np.array([4.0]), "W": W, "bias": np.ones(4)},
               ["N", 3], ["N", 4])
    p = _save(tmp_path, m)
    net = load_onnx(p)
    assert net.n_layers == 1  # all affine: folded into a single layer
    x = rng.uniform(-1, 1, size=(8, 3)).astype(np.float32)
    np.testing.assert_allclose(net.forward(x), _ort(p, x), atol=1e-5)


def test_shape_ops_and_shape_folding(tmp_path):
    """torch-style flatten: Shape -> Gather -> Unsqueeze -> Concat -> Reshape, plus Squeeze/Unsqueeze."""
    rng = np.random.default_rng(3)
    W = rng.normal(size=(6, 2)).astype(np.float32)
    nodes = [
        helper.make_node("Shape", ["x"], ["shp"], name="shape"),
        helper.make_node("Gather", ["shp", "zero"], ["n"], name="gather", axis=0),
        helper.make_node("Unsqueeze", ["n", "ax0"], ["n1"], name="unsq_const"),
        helper.make_node("Concat", ["n1", "minus1"], ["newshape"], name="concat", axis=0),
        helper.make_node("Reshape", ["x", "newshape"], ["flat"], name="reshape"),      # (N,2,3)->(N,6)
        helper.make_node("Unsqueeze", ["flat", "ax1"], ["u"], name="unsq"),           # (N,1,6)
        helper.make_node("Squeeze", ["u", "ax1"], ["sq"], name="sq"),                 # (N,6)
        helper.make_node("Identity", ["sq"], ["idn"], name="id"),
        helper.make_node("Cast", ["idn"], ["cst"], name="cast", to=TensorProto.FLOAT),
        helper.make_node("MatMul", ["cst", "W"], ["y"], name="mm"),
    ]
    m = _model(nodes, {"zero": np.array(0, np.int64), "ax0": np.array([0], np.int64),
                       "minus1": np.array([-1], np.int64), "ax1": np.array([1], np.int64), "W": W},
               ["N", 2, 3], ["N", 2])
    p = _save(tmp_path, m)
    net = load_onnx(p)
    assert net.input_dim == 6
    x = rng.uniform(-1, 1, size=(4, 2, 3)).astype(np.float32)
    np.testing.assert_allclose(net.forward(x.reshape(4, 6)), _ort(p, x), atol=1e-5)


def test_transpose_permutes_features(tmp_path):
    rng = np.random.default_rng(4)
    W = rng.normal(size=(6, 2)).astype(np.float32)
    nodes = [helper.make_node("Transpose", ["x"], ["t"], name="tr", perm=[0, 2, 1]),
             helper.make_node("Flatten", ["t"], ["f"], name="fl", axis=1),
             helper.make_node("MatMul", ["f", "W"], ["y"], name="mm")]
    p = _save(tmp_path, _model(nodes, {"W": W}, [1, 2, 3], [1, 2]))
    net = load_onnx(p)
    x = rng.uniform(-1, 1, size=(1, 2, 3)).astype(np.float32)
    np.testing.assert_allclose(net.forward(x.reshape(-1)), _ort(p, x).reshape(-1), atol=1e-5)


def test_relu_first_and_double_relu(tmp_path):
    W = np.array([[1.0, -1.0]], np.float32)
    nodes = [helper.make_node("Relu", ["x"], ["r"], name="r0"),
             helper.make_node("Relu", ["r"], ["rr"], name="r1"),
             helper.make_node("MatMul", ["rr", "W"], ["y"], name="mm")]
    p = _save(tmp_path, _model(nodes, {"W": W.T}, [1, 2], [1, 1]))
    net = load_onnx(p)
    assert net.n_layers == 2  # identity layer, ReLU (once), then W
    assert net.forward(np.array([-1.0, 2.0]))[0] == pytest.approx(-2.0)
    assert net.forward(np.array([3.0, -2.0]))[0] == pytest.approx(3.0)


def test_every_offending_node_named_at_once(tmp_path):
    nodes = [helper.make_node("MatMul", ["x", "W"], ["h"], name="mm"),
             helper.make_node("Sigmoid", ["h"], ["s"], name="sigmoid_1"),
             helper.make_node("Mul", ["s", "h"], ["p"], name="gated"),
             helper.make_node("Tanh", ["p"], ["y"], name="")]
    p = _save(tmp_path, _model(nodes, {"W": np.ones((2, 2))}, [1, 2], [1, 2]))
    with pytest.raises(ErrorList) as ei:
        load_onnx(p)
    msg = str(ei.value)
    assert "Sigmoid node 'sigmoid_1'" in msg and "Tanh node (unnamed" in msg
    assert all(isinstance(e, NetworkError) for e in ei.value.errors)
    assert len(ei.value.errors) == 2  # 'gated' depends on a refused node: not blamed on its own

    nodes = [helper.make_node("MatMul", ["x", "W"], ["h"], name="mm"),
             helper.make_node("Mul", ["h", "h"], ["sq"], name="square"),
             helper.make_node("Div", ["one", "h"], ["inv"], name="reciprocal"),
             helper.make_node("Add", ["sq", "inv"], ["y"], name="sum")]
    p = _save(tmp_path, _model(nodes, {"W": np.ones((2, 2)), "one": np.ones(2)}, [1, 2], [1, 2]), "b.onnx")
    with pytest.raises(ErrorList) as ei:
        load_onnx(p)
    msg = str(ei.value)
    assert "Mul node 'square'" in msg and "not affine" in msg and "Div node 'reciprocal'" in msg


def test_residual_and_batched_matmul_refused(tmp_path):
    nodes = [helper.make_node("MatMul", ["x", "W"], ["h"], name="mm"),
             helper.make_node("Relu", ["h"], ["r"], name="relu"),
             helper.make_node("Add", ["r", "x"], ["y"], name="skip")]
    p = _save(tmp_path, _model(nodes, {"W": np.eye(2)}, [1, 2], [1, 2]))
    with pytest.raises(NetworkError, match="skip.*residual"):
        load_onnx(p)


def test_mismatch_with_onnxruntime_is_refused(tmp_path, monkeypatch):
    p = save_onnx(Network.random([3, 4, 2], seed=0), tmp_path / "n.onnx")
    import fearl.nn.onnx_io as mod

    real = mod._Converter.gemm

    def wrong(self, *a, **k):  # a conversion bug: drop the bias
        v = real(self, *a, **k)
        return mod._Var(v.W, v.b * 0.0 + 0.1, v.shape, v.layers)

    monkeypatch.setattr(mod._Converter, "gemm", wrong)
    with pytest.raises(NetworkError, match="disagrees with onnxruntime: max"):
        load_onnx(p)
    net = load_onnx(p, check_ort=False)  # the check can be switched off
    assert net.output_dim == 2


def test_unreadable_and_missing_files(tmp_path):
    with pytest.raises(NetworkError, match="no such"):
        load_onnx(tmp_path / "nope.onnx")
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not a protobuf at all \x00\xff")
    with pytest.raises(NetworkError):
        load_onnx(bad)
    with pytest.raises(NetworkError, match="unknown network format"):
        load_network(tmp_path / "x.pt")


# ---------------------------------------------------------------------------
# save_onnx / npz
@pytest.mark.parametrize("batch", ["symbolic", None, 1, 3])
def test_save_onnx_round_trip(tmp_path, batch):
    net = Network.random([4, 8, 8, 3], seed=1, name="policy")
    p = save_onnx(net, tmp_path / "sub" / "n.onnx", batch=batch)
    m = onnx.load(str(p))
    assert m.opset_import[0].version >= 17
    assert not any(t.data_location == 1 for t in m.graph.initializer)  # self-contained
    ops = {n.op_type for n in m.graph.node}
    assert ops == ({"MatMul", "Add", "Relu"} if batch is None else {"Gemm", "Relu"})
    x = np.random.default_rng(0).uniform(-1, 1, size=(3, 4)).astype(np.float32)
    xin = x[0] if batch is None else x if batch != 1 else x[:1]
    y = _ort(p, xin)
    np.testing.assert_allclose(y.reshape(-1, 3), net.forward(np.atleast_2d(xin.astype(np.float64))),
                               atol=1e-5, rtol=1e-5)
    back = load_onnx(p)
    for a, b in zip(net.weights + net.biases, back.weights + back.biases):
        np.testing.assert_allclose(a, b, atol=1e-6, rtol=1e-6)  # float32 storage


def test_save_onnx_float64_is_exact(tmp_path):
    net = Network.random([2, 5, 2], seed=9)
    back = load_onnx(save_onnx(net, tmp_path / "n.onnx", dtype="float64"), atol=1e-12, rtol=0.0)
    assert back.digest == net.digest


def test_npz_round_trip_and_gzipped_onnx(tmp_path):
    net = Network.random([3, 6, 2], seed=4, name="abc")
    back = load_network(save_npz(net, tmp_path / "n.npz"))
    assert back.digest == net.digest and back.name == "abc"
    p = save_onnx(net, tmp_path / "n.onnx")
    gz = tmp_path / "n.onnx.gz"
    gz.write_bytes(gzip.compress(p.read_bytes()))
    assert load_network(gz).digest == load_network(p).digest
    (tmp_path / "bad.npz").write_bytes(b"zip? no")
    with pytest.raises(NetworkError):
        load_network(tmp_path / "bad.npz")


def test_check_is_seeded(tmp_path, monkeypatch):
    import fearl.nn.onnx_io as mod

    seen = []
    real = mod._ort_check

    def spy(*a, **k):
        seen.append(a[6:8])
        return real(*a, **k)

    monkeypatch.setattr(mod, "_ort_check", spy)
    p = save_onnx(Network.random([2, 3, 1], seed=0), tmp_path / "n.onnx")
    load_onnx(p, n_check=16, seed=5)
    assert seen == [(16, 5)]


def test_importing_onnx_io_does_not_import_torch():
    code = "import fearl.nn.onnx_io, fearl.spec.vnnlib, sys; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_errors_are_fearl_errors(tmp_path):
    assert issubclass(NetworkError, FearlError)


def test_old_opset_squeeze_axes_attribute_and_gemm_without_bias(tmp_path):
    rng = np.random.default_rng(6)
    W = rng.normal(size=(3, 2)).astype(np.float32)
    nodes = [helper.make_node("Unsqueeze", ["x"], ["u"], name="u", axes=[1]),      # (1,3)->(1,1,3)
             helper.make_node("Squeeze", ["u"], ["s"], name="s", axes=[1]),        # -> (1,3)
             helper.make_node("Gemm", ["s", "W"], ["y"], name="g")]                # no C
    p = _save(tmp_path, _model(nodes, {"W": W}, [1, 3], [1, 2], opset=11))
    net = load_onnx(p)
    x = rng.uniform(-1, 1, size=(1, 3)).astype(np.float32)
    np.testing.assert_allclose(net.forward(x[0]), _ort(p, x)[0], atol=1e-5)
    np.testing.assert_array_equal(net.biases[0], np.zeros(2))


def test_graph_shape_errors(tmp_path):
    # output computed from constants only
    nodes = [helper.make_node("Add", ["a", "a"], ["y"], name="const_add"),
             helper.make_node("Relu", ["x"], ["unused"], name="r")]
    p = _save(tmp_path, _model(nodes, {"a": np.ones((1, 2))}, [1, 2], [1, 2]))
    with pytest.raises(NetworkError, match="does not depend on the input"):
        load_onnx(p)
    # two graph inputs
    g = helper.make_graph([helper.make_node("Add", ["x", "z"], ["y"], name="add")], "g",
                          [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 2]),
                           helper.make_tensor_value_info("z", TensorProto.FLOAT, [1, 2])],
                          [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 2])])
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
    m.ir_version = 8
    with pytest.raises(NetworkError, match="exactly one"):
        load_onnx(_save(tmp_path, m, "two.onnx"))
    # a Reshape that changes the number of features per sample
    nodes = [helper.make_node("Reshape", ["x", "shp"], ["y"], name="bad_reshape")]
    p = _save(tmp_path, _model(nodes, {"shp": np.array([1, 3], np.int64)}, [1, 4], [1, 3]), "r.onnx")
    with pytest.raises(NetworkError, match="bad_reshape.*cannot reshape"):
        load_onnx(p)


def test_non_finite_initializer_is_refused_with_its_name(tmp_path):
    net = Network.from_layers([(np.ones((2, 1)), np.zeros(2)), (np.ones((2, 2)), np.zeros(2))])
    path = save_onnx(net, tmp_path / "ok.onnx")
    m = onnx.load(str(path))
    for t in m.graph.initializer:
        if t.name == "layer1.bias":
            a = numpy_helper.to_array(t).copy()
            a[1] = np.nan
            t.CopyFrom(numpy_helper.from_array(a, t.name))
    bad = tmp_path / "nan.onnx"
    onnx.save(m, str(bad))
    with pytest.raises(NetworkError, match=r"nan.onnx: initializer 'layer1.bias': 1 non-finite value\(s\), first at \[1\]"):
        load_network(bad)
