"""Constant folds where onnx.reference and onnxruntime disagree (twelfth soundness pass).

Each constant scales a neuron that is inactive on [-1, 1]^n, where the load-time onnxruntime check
samples, so that check could not see the difference; FEARL then proved the reference's network, not
the one onnxruntime runs.  All four tests fail on the code before the fix."""

import numpy as np
import onnx
import pytest
from onnx import TensorProto as T
from onnx import helper
from onnx import numpy_helper as nh

from fearl.errors import NetworkError
from fearl.nn.onnx_io import load_onnx


def _save(tmp_path, nodes, inits, n_in, n_out, name):
    g = helper.make_graph(nodes, "g", [helper.make_tensor_value_info("x", T.FLOAT, [1, n_in])],
                          [helper.make_tensor_value_info("y", T.FLOAT, [1, n_out])], inits)
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
    m.ir_version = 8
    p = tmp_path / f"{name}.onnx"
    onnx.save(m, p)
    return p


def _scaled(c_name: str, n: int):
    """``y = relu(x - 2) * C``: zero on the load check's [-1, 1]^n."""
    return [helper.make_node("Sub", ["x", "two"], ["z"]), helper.make_node("Relu", ["z"], ["h"]),
            helper.make_node("Mul", ["h", c_name], ["y"])], [nh.from_array(np.full(n, 2.0, np.float32), "two")]


def test_dropout_in_training_mode_on_a_constant_is_refused(tmp_path):
    # was: folded with the reference's random mask ([2 0 0 0 0 0 2 2], another on the next load), while
    # onnxruntime draws its own; exact answered unsat where onnxruntime's Y_4 = 2 >= 0.5
    nodes, inits = _scaled("D", 8)
    nodes = [helper.make_node("Dropout", ["C", "ratio", "train"], ["D"], seed=0)] + nodes
    inits += [nh.from_array(np.ones(8, np.float32), "C"), nh.from_array(np.array(0.5, np.float32), "ratio"),
              nh.from_array(np.array(True), "train")]
    with pytest.raises(NetworkError, match="Dropout in training mode on a constant"):
        load_onnx(_save(tmp_path, nodes, inits, 8, 8, "dropout"))


def test_a_cast_of_a_string_constant_is_refused(tmp_path):
    # was: float("1_000") = 1000 stored, onnxruntime reads 1; exact proved Y_0 > 10 unreachable
    nodes, inits = _scaled("f", 1)
    nodes = [helper.make_node("Cast", ["s"], ["f"], to=T.FLOAT)] + nodes
    inits.append(helper.make_tensor("s", T.STRING, [1], [b"1_000"]))
    with pytest.raises(NetworkError, match="Cast of a string constant"):
        load_onnx(_save(tmp_path, nodes, inits, 1, 1, "cast"))


def test_a_slice_of_a_constant_with_a_negative_step_is_refused(tmp_path):
    # was: the reference gave an empty tensor ([1] after Concat, broadcast), onnxruntime [1, 7]
    nodes, inits = _scaled("c", 2)
    nodes = [helper.make_node("Slice", ["data", "st", "en", "ax", "sp"], ["sl"]),
             helper.make_node("Concat", ["one", "sl"], ["c"], axis=0)] + nodes
    inits += [nh.from_array(np.array([100.0, 7.0], np.float32), "data"), nh.from_array(np.array([-1]), "st"),
              nh.from_array(np.array([np.iinfo(np.int64).max]), "en"), nh.from_array(np.array([0]), "ax"),
              nh.from_array(np.array([-2]), "sp"), nh.from_array(np.array([1.0], np.float32), "one")]
    with pytest.raises(NetworkError, match="Slice of a constant with a negative step"):
        load_onnx(_save(tmp_path, nodes, inits, 2, 2, "slice"))


def test_a_constant_matmul_carries_the_rounding_of_any_summation_order(tmp_path):
    # [1, 2^25, -2^25] . [1, 1, 1] is exactly 1 (the reference's result), but onnxruntime sums it in float32
    # left to right: 0.  No fold error was recorded, and --semantics float32 answered "holds" for
    # y <= 0.1 unreachable on x in [2.5, 3], where onnxruntime gives y = 0
    from fearl.api import verify

    nodes, inits = _scaled("C", 1)
    big = np.float32(2 ** 25)
    nodes = [helper.make_node("MatMul", ["A", "B"], ["C"])] + nodes
    inits += [nh.from_array(np.array([[1, big, -big]], np.float32), "A"), nh.from_array(np.ones((3, 1), np.float32), "B")]
    p = _save(tmp_path, nodes, inits, 1, 1, "matmul")
    net = load_onnx(p)
    assert net.fold_error is not None and float(np.max(net.fold_error[-1][0])) >= 1.0  # covers 1 -> 0
    v = tmp_path / "p.vnnlib"
    v.write_text("(declare-const X_0 Real)\n(declare-const Y_0 Real)\n(assert (>= X_0 2.5))\n(assert (<= X_0 3.0))\n"
                 "(assert (<= Y_0 0.1))\n")
    for sem in ("real", "float32"):
        assert verify(p, v, backend="exact", timeout=30, semantics=sem).status.value != "holds"
