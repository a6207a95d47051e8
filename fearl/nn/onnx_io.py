"""ONNX interchange: feed-forward ReLU networks in and out of :class:`Network`.

:func:`load_onnx` evaluates the graph *symbolically*: every tensor computed
from the input is kept as an affine map ``W h + b`` of the output ``h`` of the
last ReLU (or of the input), so consecutive affine operations (MatMul, Gemm,
Add, Sub, Mul, Div, Neg, Transpose) fold into one layer and shape-only
operations (Flatten, Reshape, Squeeze, Unsqueeze, Identity, Cast to a float
type at least as precise as the input's, Dropout) change nothing; a Cast to
a narrower float type (FLOAT16 in a float32 graph, say) is refused.  Tensors that depend only on constants
(initializers, Constant nodes, Shape of a tensor of known shape, ...) are
folded with ``onnx.reference``; it computes in the tensors' dtype (``Div(1, 3)`` in float32 is not
1/3), so the rounding of such a fold is bounded (exactly in rationals for small tensors) and recorded
in :attr:`Network.fold_error` where the constant is used, like the rounding of the affine folds
(every error term rounded up, never underflowing to 0).  Shapes are evaluated with every symbolic
dimension (the batch) set to 1: the resulting :class:`Network` maps one input
vector (the input tensor flattened in C order) to one output vector.

On load the network is compared with onnxruntime on seeded random inputs and
refused when they disagree.  Anything else is refused with a
:class:`~fearl.errors.NetworkError` naming every offending node.

This module does not import torch.
"""

from __future__ import annotations

import gzip
import os
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fearl.errors import ErrorList, NetworkError
from fearl.nn.network import Network

__all__ = ["load_onnx", "save_onnx", "load_network", "save_npz", "NetworkErrorList", "SUPPORTED_OPS"]

#: Operator types :func:`load_onnx` understands (default ONNX domain).
SUPPORTED_OPS = frozenset({
    "Gemm", "MatMul", "Add", "Sub", "Mul", "Div", "Neg", "Relu", "Flatten", "Reshape", "Squeeze",
    "Unsqueeze", "Identity", "Cast", "Constant", "Dropout", "Transpose", "Shape", "Gather",
    "Concat", "Slice", "ConstantOfShape",
})
# ops allowed only when every input is a constant (folded)
_CONST_ONLY = frozenset({"Shape", "Gather", "Concat", "Slice", "ConstantOfShape"})
_SHAPE_ONLY = frozenset({"Flatten", "Reshape", "Squeeze", "Unsqueeze", "Identity", "Dropout", "Cast"})
_FLOAT_TYPES = frozenset({1, 10, 11, 16})  # FLOAT, FLOAT16, DOUBLE, BFLOAT16
#: Precision (significand bits) of the float types; a Cast to fewer bits than the graph's input rounds
#: values to a coarse grid -- not an identity, so refused (a Cast to FLOAT16 read as a no-op was a false proof)
_FLOAT_BITS = {1: 24, 10: 11, 11: 53, 16: 8}


class NetworkErrorList(ErrorList, NetworkError):
    """Several network problems at once (catchable as ``NetworkError`` and as ``ErrorList``)."""


@dataclass
class _Var:
    """A tensor computed from the input: ``W @ h + b`` reshaped to ``shape``.

    ``h`` is the output of the last completed layer's ReLU (``layers`` are the
    completed ``(W, b)`` layers, a ReLU after each), or the network input.
    """

    W: np.ndarray          # (prod(shape), dim h)
    b: np.ndarray          # (prod(shape),)
    shape: tuple[int, ...]
    layers: tuple          # tuple of (W, b); identity-compared
    relu_out: bool = False  # this value is exactly a ReLU output (W = I, b = 0)
    # rounding operations since the last ReLU, as the float semantics models a layer: 0 none (shape-only,
    # Neg, Transpose), 1 one product (MatMul, Gemm, Mul/Div by constants), 2 a product then one bias (or a
    # bias alone), 3 anything more (e.g. an Add before a MatMul: its rounding is not in the model)
    stage: int = 0
    # bounds on |W - W*| and |b - b*|, W* and b* the graph's real-arithmetic values (None: exact); see _fold
    EW: np.ndarray | None = None
    Eb: np.ndarray | None = None

    @property
    def n(self) -> int:
        return int(self.W.shape[0])


# --- exact bookkeeping of folding (the verified network must be the file's network in real arithmetic) ----
_U = 2.0 ** -53


def _sum_err(a, b, s) -> np.ndarray:
    """``|(a + b) - s|`` exactly for ``s = fl(a + b)`` (Knuth's TwoSum; no overflow in a kit network)."""
    a, b, s = np.broadcast_arrays(np.asarray(a, np.float64), np.asarray(b, np.float64), np.asarray(s, np.float64))
    with np.errstate(all="ignore"):
        bp = s - a
        e = np.abs((a - (s - bp)) + (b - bp))
    return np.where(np.isfinite(e), e, np.inf)


def _prod_err(a, b, p) -> np.ndarray:
    """A bound on ``|a * b - p|`` for ``p = fl(a * b)``: exact (Dekker's TwoProduct) in the normal range,
    else ``u |p|`` plus the smallest subnormal."""
    a, b, p = np.broadcast_arrays(np.asarray(a, np.float64), np.asarray(b, np.float64), np.asarray(p, np.float64))
    with np.errstate(all="ignore"):
        def split(v):
            c = 134217729.0 * v
            hi = c - (c - v)
            return hi, v - hi
        ah, al = split(a)
        bh, bl = split(b)
        e = np.abs(al * bl - (((p - ah * bh) - al * bh) - ah * bl))
        safe = (np.abs(a) < 1e150) & (np.abs(b) < 1e150) & ((p == 0) & ((a == 0) | (b == 0)) | (np.abs(p) > 1e-280))
        loose = _U * np.abs(p) + 5e-324
    return np.where(safe & np.isfinite(e), e, np.where(np.isfinite(loose), loose, np.inf))


def _none_if_zero(e):
    return None if e is None or not np.any(e) else e


# Error terms are bounds, so every float64 operation on them rounds up: a product or sum of non-negative
# bounds is inflated by _INFL (a few ulps), and a product of two positive bounds is never allowed to
# underflow to 0 (+ the smallest subnormal): an error that rounded to 0 read as "this fold was exact".
_TINY = 5e-324
_INFL = 1.0 + 2.0 ** -50


def _mul_up(a, b):
    """An upper bound on ``a * b`` for non-negative ``a``, ``b`` (rounded up; > 0 when both are)."""
    a, b = np.broadcast_arrays(np.asarray(a, np.float64), np.asarray(b, np.float64))
    with np.errstate(over="ignore", invalid="ignore"):
        p = a * b * _INFL
    return np.where((a > 0) & (b > 0), p + _TINY, p)


def _mm_up(A, B):
    """An upper bound on ``A @ B`` for non-negative matrices (any summation order, underflow included)."""
    k = A.shape[-1]
    with np.errstate(over="ignore", invalid="ignore"):
        S = (A @ B) * (1.0 + _gamma(k)) * _INFL
    nz = ((A > 0).astype(np.float64) @ (B > 0).astype(np.float64)) > 0
    return np.where(nz, S + k * _TINY, S)


def _dot_round(aM, aX):
    """A bound on ``|fl(M @ X) - M @ X|`` (``aM = |M|``, ``aX = |X|``) for any summation order (BLAS, FMA):
    ``gamma_k |M| |X|``, plus ``k`` smallest subnormals where a product is not exactly 0 (a product that
    underflows loses up to half of one)."""
    k = aM.shape[-1]
    with np.errstate(over="ignore", invalid="ignore"):
        S = (aM @ aX) * (1.0 + _gamma(k)) * _gamma(k) * _INFL
    nz = ((aM > 0).astype(np.float64) @ (aX > 0).astype(np.float64)) > 0
    return np.where(nz, S + k * _TINY, S)


def _add_err(*parts):
    """Sum of the error arrays that are not None, rounded up (None when all are None or zero)."""
    got = [p for p in parts if p is not None]
    if not got:
        return None
    out = got[0]
    for p in got[1:]:
        out = out + p
    if len(got) > 1:
        with np.errstate(over="ignore", invalid="ignore"):
            out = out * _INFL
    return _none_if_zero(out)


def _gamma(k: int) -> float:
    return (k + 2) * _U / (1.0 - (k + 2) * _U) * (1.0 + 1e-12)


def _compose(M: np.ndarray, EM, v: "_Var"):
    """``(W, b, EW, Eb)`` of ``M @ (v.W h + v.b)`` with ``M`` a constant (real value within ``EM`` of it)."""
    W, b = M @ v.W, M @ v.b
    aM = np.abs(M)
    EM = None if EM is None else np.abs(EM)
    single = (v.EW is None and v.Eb is None and not np.any(v.b)
              and bool(np.all(np.count_nonzero(v.W, axis=0) <= 1)))
    if single:  # every entry is one product M[i, j] v.W[j, c] (plus exact zeros): its own rounding only
        j = np.argmax(v.W != 0, axis=0)
        col = v.W[j, np.arange(v.W.shape[1])]
        P = M[:, j] * col[None, :]
        EW = _prod_err(M[:, j], col[None, :], P)
        EW = _add_err(EW, None if EM is None else _mm_up(EM, np.abs(v.W)))
        return W, b, EW, _none_if_zero(None if EM is None else _mm_up(EM, np.abs(v.b)))
    aW = np.abs(v.W) if v.EW is None else np.abs(v.W) + v.EW
    ab = np.abs(v.b) if v.Eb is None else np.abs(v.b) + v.Eb
    EW = _add_err(_dot_round(aM, np.abs(v.W)), None if v.EW is None else _mm_up(aM, v.EW),
                  None if EM is None else _mm_up(EM, aW))
    Eb = _add_err(_dot_round(aM, np.abs(v.b)[:, None])[:, 0], None if v.Eb is None else _mm_up(aM, v.Eb[:, None])[:, 0],
                  None if EM is None else _mm_up(EM, ab[:, None])[:, 0])
    return W, b, EW, Eb


def _after_product(stage: int) -> int:
    return 1 if stage == 0 else 3


def _after_bias(stage: int) -> int:
    return 2 if stage <= 1 else 3


class _Unsupported(Exception):
    pass


def _node_label(node) -> str:
    return f"{node.op_type} node {node.name!r}" if node.name else f"{node.op_type} node (unnamed, output {node.output[0]!r})"


def _attrs(node) -> dict:
    from onnx import helper

    return {a.name: helper.get_attribute_value(a) for a in node.attribute}


def _read_model(path: Path):
    import onnx

    if not path.is_file():
        raise NetworkError(f"{path}: no such ONNX file")
    try:
        with open(path, "rb") as fh:
            data = fh.read()
        if data[:2] == b"\x1f\x8b":
            data = gzip.decompress(data)
        model = onnx.load_from_string(data)
        if any(t.data_location == 1 for t in model.graph.initializer):  # EXTERNAL
            model = onnx.load(str(path))
    except Exception as e:  # onnx raises DecodeError and friends
        raise NetworkError(f"{path}: not a readable ONNX model: {e}") from None
    return model, data


def _tensor_shape(vi) -> tuple[int, ...] | None:
    """Declared shape with symbolic/unknown dims set to 1 (None: no shape)."""
    t = vi.type.tensor_type
    if not t.HasField("shape"):
        return None
    return tuple(int(d.dim_value) if d.HasField("dim_value") else 1 for d in t.shape.dim)


def _check_const_fold(node, consts: dict) -> None:
    """Refuse constant folds where ``onnx.reference`` and onnxruntime compute different tensors.

    Found by an audit, each a false proof (the network proved was not the file's): a Dropout in training
    mode on a constant (the reference draws its own random mask), a Cast of a STRING constant (Python's
    ``float("1_000")`` is 1000, onnxruntime reads 1), a Slice with a negative step (the two clamp
    ``end = INT64_MAX`` differently: an empty tensor against one element).
    """
    op, ins = node.op_type, list(node.input)
    if op == "Dropout":
        train = consts.get(ins[2]) if len(ins) > 2 and ins[2] else None
        ratio = consts.get(ins[1]) if len(ins) > 1 and ins[1] else None
        training = train is not None and bool(np.asarray(train).reshape(-1)[0])
        if training and (ratio is None or float(np.asarray(ratio).reshape(-1)[0]) != 0.0):
            raise _Unsupported("Dropout in training mode on a constant: onnxruntime draws its own random mask")
    if op == "Cast" and ins and np.asarray(consts[ins[0]]).dtype.kind in "OSU":
        raise _Unsupported("Cast of a string constant: onnxruntime and onnx.reference parse strings differently")
    if op == "Slice":
        steps = consts.get(ins[4]) if len(ins) > 4 and ins[4] else None
        if steps is not None and np.any(np.asarray(steps) < 0):
            raise _Unsupported("Slice of a constant with a negative step: onnxruntime and onnx.reference clamp "
                               "its ends differently")


def _fold(node, consts: dict, opset: int) -> list[np.ndarray]:
    """Evaluate a node whose inputs are all constants with the ONNX reference runtime."""
    from onnx import helper
    from onnx.reference import ReferenceEvaluator

    if node.op_type == "Constant":
        a = _attrs(node)
        from onnx import numpy_helper

        if "value" in a:
            return [numpy_helper.to_array(a["value"])]
        for k in ("value_float", "value_int"):
            if k in a:
                return [np.asarray(a[k], dtype=np.float32 if k == "value_float" else np.int64)]
        for k in ("value_floats", "value_ints"):
            if k in a:
                return [np.asarray(a[k], dtype=np.float32 if k == "value_floats" else np.int64)]
        raise _Unsupported("Constant without a numeric value")
    ins = [i for i in node.input if i]
    inputs = [helper.make_tensor_value_info(n, helper.np_dtype_to_tensor_dtype(consts[n].dtype),
                                            consts[n].shape) for n in ins]
    outputs = [helper.make_tensor_value_info(o, 0, None) for o in node.output if o]
    graph = helper.make_graph([node], "fold", inputs, outputs)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", opset)])
    res = ReferenceEvaluator(model).run(None, {n: consts[n] for n in ins})
    return [np.asarray(r) for r in res]


# --- the rounding of constant subgraphs (their real value is the exact result of the ops) ---------------
#: ops that only move, select or copy constant values (exact); the error of their output is the same op
#: applied to their inputs' errors
_CONST_MOVE = frozenset({"Identity", "Dropout", "Reshape", "Flatten", "Squeeze", "Unsqueeze", "Transpose", "Gather",
                         "Slice", "Concat"})
_EXACT_LIMIT = 1 << 16  # largest constant (elements, or multiply-adds) whose rounding is computed exactly


def _is_float(a) -> bool:
    return np.asarray(a).dtype.kind == "f"


def _unit(dtype) -> tuple[float, float]:
    """``(u, eta)`` of a float dtype: unit roundoff and smallest subnormal (bfloat16 and unknown: coarse)."""
    try:
        fi = np.finfo(dtype)
        return float(fi.eps) / 2.0, float(fi.smallest_subnormal)
    except Exception:  # noqa: BLE001 -- e.g. ml_dtypes' bfloat16
        return 2.0 ** -8, 2.0 ** -133


def _frac(a: np.ndarray) -> np.ndarray:
    from fractions import Fraction

    out = np.empty(a.shape, dtype=object)
    flat = out.reshape(-1)
    for i, v in enumerate(np.asarray(a).reshape(-1).tolist()):
        flat[i] = Fraction(v)
    return out


def _dist_up(res: np.ndarray, exact: np.ndarray) -> np.ndarray:
    """``|res - exact|`` (exact: rationals) as float64, rounded up."""
    from fractions import Fraction

    r = _frac(res.astype(np.float64))
    out = np.empty(r.size)
    for i, (a, e) in enumerate(zip(r.reshape(-1), np.asarray(exact, dtype=object).reshape(-1))):
        d = abs(a - e)
        f = float(d)
        out[i] = np.nextafter(f, np.inf) if Fraction(f) < d else f
    return out.reshape(res.shape)


def _loose(res: np.ndarray, k: int = 1) -> np.ndarray:
    """A bound on the rounding of ``k`` chained operations that gave ``res`` in its dtype (any order; double
    rounding through a wider format included)."""
    u, eta = _unit(res.dtype)
    g = 2.0 * (k + 1) * u
    return (np.abs(res.astype(np.float64)) * g + 2 * (k + 1) * eta) * _INFL


def _const_fold_error(node, consts: dict, cerr: dict, res: list, opset: int) -> list:
    """For each output of a folded constant node: ``None`` (exactly its real value) or a bound on
    ``|value - real value|``, the real value being the node's exact result on its inputs' real values.

    onnx's ReferenceEvaluator computes in the tensors' dtype (``Div(1, 3)`` in float32 is not 1/3); that
    rounding, and the rounding its inputs carry, is recorded here and enters ``Network.fold_error`` where
    the constant is used.  What cannot be bounded is refused (``_Unsupported``).
    """
    op = node.op_type
    ins = [i for i in node.input]
    carried = [cerr.get(i) if i else None for i in ins]
    if op in ("Constant", "Shape", "ConstantOfShape"):
        return [None] * len(res)
    if not any(_is_float(r) for r in res):
        if any(e is not None for e in carried):
            raise _Unsupported(f"{op} turns a constant expression that rounds into a non-float tensor")
        return [None] * len(res)
    if op in _CONST_MOVE:
        if all(e is None for e in carried):
            return [None] * len(res)
        sub = dict(consts)
        for i, e in zip(ins, carried):
            if i and _is_float(consts[i]):
                sub[i] = np.zeros(consts[i].shape) if e is None else np.asarray(e, np.float64)
        return [np.asarray(r, np.float64) for r in _fold(node, sub, opset)]
    if op in ("Neg", "Relu"):  # exact, 1-Lipschitz
        return [carried[0]]
    if op == "Cast":
        a, r = consts[ins[0]], res[0]
        if _is_float(a):
            d = np.abs(r.astype(np.float64) - a.astype(np.float64)) * _INFL
        else:
            d = _dist_up(r, _frac(a.astype(object))) if a.size <= _EXACT_LIMIT else _loose(r)
        return [_add_err(carried[0], _none_if_zero(d))]
    if op in ("Add", "Sub", "Mul", "Div"):
        a, b = (consts[i] for i in ins[:2])
        r = res[0]
        if r.size <= _EXACT_LIMIT:
            A, B = _frac(a.astype(np.float64)), _frac(b.astype(np.float64))
            if op == "Div" and np.any(B == 0):
                raise _Unsupported("division by zero")
            E = {"Add": lambda: A + B, "Sub": lambda: A - B, "Mul": lambda: A * B, "Div": lambda: A / B}[op]()
            rnd = _none_if_zero(_dist_up(r, np.broadcast_to(E, r.shape)))
        else:
            rnd = _loose(r)
        Ea, Eb = carried[0], carried[1]
        if Ea is None and Eb is None:
            return [rnd]
        aa, ab = np.abs(a.astype(np.float64)), np.abs(b.astype(np.float64))
        Ea0 = np.zeros(a.shape) if Ea is None else Ea
        Eb0 = np.zeros(b.shape) if Eb is None else Eb
        if op in ("Add", "Sub"):
            prop = Ea0 + Eb0
        elif op == "Mul":
            prop = _mul_up(aa, Eb0) + _mul_up(Ea0, ab + Eb0)
        else:
            if Eb is not None:
                raise _Unsupported("division by a constant expression that rounds")
            with np.errstate(divide="ignore"):
                prop = _mul_up(Ea0, (1.0 / ab) * _INFL)
        return [_add_err(rnd, np.broadcast_to(prop * _INFL, r.shape).astype(np.float64))]
    if op in ("MatMul", "Gemm"):
        a_ = _attrs(node)
        A, B = consts[ins[0]], consts[ins[1]]
        EA, EB = carried[0], carried[1]
        C = consts[ins[2]] if op == "Gemm" and len(ins) > 2 and ins[2] else None
        EC = carried[2] if C is not None else None
        alpha, beta = (float(a_.get("alpha", 1.0)), float(a_.get("beta", 1.0))) if op == "Gemm" else (1.0, 1.0)
        ta, tb = (int(a_.get("transA", 0)), int(a_.get("transB", 0))) if op == "Gemm" else (0, 0)
        r = res[0]
        if A.ndim > 2 or B.ndim > 2:
            raise _Unsupported("a batched MatMul of constants is not supported")
        A2 = A.reshape(1, -1) if A.ndim == 1 else (A.T if ta else A)
        B2 = B.reshape(-1, 1) if B.ndim == 1 else (B.T if tb else B)
        k = A2.shape[1]
        # always the bound for ANY summation order, doubled: onnxruntime computes this product again when
        # it runs the file, in its own order, so the exact distance of the reference's result from the real
        # value (0 for [1, 2^25, -2^25] . [1, 1, 1]) says nothing of the weights that run (there 0, not 1,
        # under a float32 "holds"); |ort - stored| <= |ort - real| + |real - stored|
        mag = abs(alpha) * (np.abs(A2.astype(np.float64)) @ np.abs(B2.astype(np.float64)))
        if C is not None:
            mag = mag + abs(beta) * np.abs(np.broadcast_to(C.astype(np.float64), mag.shape))
        u, eta = _unit(r.dtype)
        rnd = 2.0 * (2.0 * (k + 3) * u * mag.reshape(r.shape) + 2 * (k + 3) * eta + _loose(r)) * _INFL
        prop = None
        if EA is not None or EB is not None:
            EA2 = np.zeros(A2.shape) if EA is None else (EA.reshape(1, -1) if A.ndim == 1 else (EA.T if ta else EA))
            EB2 = np.zeros(B2.shape) if EB is None else (EB.reshape(-1, 1) if B.ndim == 1 else (EB.T if tb else EB))
            aA, aB = np.abs(A2.astype(np.float64)), np.abs(B2.astype(np.float64))
            prop = _mul_up(abs(alpha), _mm_up(aA, EB2) + _mm_up(EA2, aB + EB2)).reshape(r.shape)
        if EC is not None:
            ec = _mul_up(abs(beta), np.broadcast_to(EC, r.shape))
            prop = ec if prop is None else (prop + ec) * _INFL
        return [_add_err(rnd, prop)]
    raise _Unsupported(f"cannot bound the rounding of {op} on constants")


def _bcast_const(c: np.ndarray, shape: tuple[int, ...], what: str) -> tuple[np.ndarray, tuple]:
    """``c`` broadcast against a tensor of ``shape``: (flat constant, result shape)."""
    try:
        out = np.broadcast_shapes(tuple(shape), c.shape)
    except ValueError:
        raise _Unsupported(f"{what}: constant of shape {c.shape} does not broadcast to {shape}") from None
    if int(np.prod(out)) != int(np.prod(shape)):
        raise _Unsupported(f"{what}: constant of shape {c.shape} expands the tensor {shape} to {out}")
    return np.broadcast_to(c.astype(np.float64), out).reshape(-1), tuple(out)


class _Converter:
    def __init__(self, model, fname: str):
        self.model = model
        self.g = model.graph
        self.fname = fname
        self.in_type = 1  # the input's float type (set when the input is read)
        self.unmodelled: set[int] = set()  # layers whose ONNX nodes round more than the float model covers
        # constants computed by a folded constant subgraph that rounds: a bound on |value - real value|
        self.cerr: dict[str, np.ndarray] = {}
        self.opset = next((o.version for o in model.opset_import if o.domain in ("", "ai.onnx")), 13)
        self.errors: list[NetworkError] = []
        self.batch_dependent: set[str] = set()  # constants computed from a Shape of a computed tensor

    def fail(self, node, msg: str) -> None:
        self.errors.append(NetworkError(f"{self.fname}: {_node_label(node)}: {msg}"))

    def run(self) -> tuple[Network, str, tuple[int, ...], int]:
        from onnx import numpy_helper

        g = self.g
        # one definition per name: onnxruntime takes the LAST of duplicated initializers / Constant outputs /
        # sparse initializers while a reader that folds in node order sees the first at an earlier use (a
        # Constant after its consumer redefining a weight was a false proof)
        if len(g.sparse_initializer):
            raise NetworkError(f"{self.fname}: sparse initializers are not supported "
                               f"({', '.join(repr(t.values.name) for t in g.sparse_initializer)})")
        init_names = [t.name for t in g.initializer]
        inits = set(init_names)
        defined = Counter(init_names + [o for n in g.node for o in n.output if o]
                          # an initializer may be listed as an input too (its default value)
                          + [i.name for i in g.input if i.name not in inits])
        dup = sorted(n for n, c in defined.items() if c > 1)
        if dup:
            raise NetworkError(f"{self.fname}: name(s) defined more than once (initializer, graph input or node "
                               f"output): {', '.join(map(repr, dup[:5]))}; the graph is not in SSA form")
        consts: dict[str, np.ndarray] = {t.name: numpy_helper.to_array(t) for t in g.initializer}
        bad = []
        for name, a in consts.items():
            if a.dtype.kind in "fc" and not np.all(np.isfinite(a)):
                idx = tuple(int(i) for i in np.argwhere(~np.isfinite(a))[0])
                n_bad = int(np.sum(~np.isfinite(a)))
                bad.append(NetworkError(f"{self.fname}: initializer {name!r}: {n_bad} non-finite value(s), "
                                        f"first at {list(idx)} = {a[idx]} (NaN/infinity weights are refused)"))
        if len(bad) == 1:
            raise bad[0]
        if bad:
            raise NetworkErrorList(bad)
        inputs = [i for i in g.input if i.name not in consts]
        if len(inputs) != 1:
            raise NetworkError(f"{self.fname}: expected exactly one (non-initializer) input, found "
                               f"{len(inputs)}: {[i.name for i in inputs]}")
        if len(g.output) != 1:
            raise NetworkError(f"{self.fname}: expected exactly one output, found {len(g.output)}")
        inp = inputs[0]
        in_shape = _tensor_shape(inp)
        if in_shape is None or len(in_shape) == 0:
            raise NetworkError(f"{self.fname}: input {inp.name!r} has no (or a scalar) shape")
        if inp.type.tensor_type.elem_type not in _FLOAT_TYPES:
            raise NetworkError(f"{self.fname}: input {inp.name!r} is not a float tensor")
        self.in_type = inp.type.tensor_type.elem_type
        if len(in_shape) >= 2:  # dim 0 is the batch (symbolic, 1, or fixed N): one sample
            in_shape = (1,) + in_shape[1:]
        n_in = int(np.prod(in_shape))
        vals: dict[str, _Var] = {inp.name: _Var(np.eye(n_in), np.zeros(n_in), in_shape, ())}
        poisoned: set[str] = set()

        # every unsupported op type first, all at once
        for node in g.node:
            if node.domain not in ("", "ai.onnx") or node.op_type not in SUPPORTED_OPS:
                dom = f" (domain {node.domain!r})" if node.domain not in ("", "ai.onnx") else ""
                self.fail(node, f"unsupported operator{dom}")
                poisoned.update(node.output)
        for node in g.node:
            if poisoned.intersection(node.output):
                continue
            if poisoned.intersection(node.input):
                poisoned.update(node.output)
                continue
            try:
                self.step(node, consts, vals)
            except _Unsupported as e:
                self.fail(node, str(e))
                poisoned.update(node.output)
            except KeyError as e:
                self.fail(node, f"input {e.args[0]!r} is not computed before this node "
                                "(graph not topologically sorted?)")
                poisoned.update(node.output)
            except (ValueError, IndexError, TypeError) as e:  # malformed node (wrong arity, shapes)
                self.fail(node, f"malformed node: {type(e).__name__}: {e}")
                poisoned.update(node.output)
        if len(self.errors) == 1:
            raise self.errors[0]
        if self.errors:
            raise NetworkErrorList(self.errors)
        out = g.output[0].name
        if out in consts:
            raise NetworkError(f"{self.fname}: output {out!r} does not depend on the input")
        if out not in vals:
            raise NetworkError(f"{self.fname}: output {out!r} is not computed by any node")
        v = vals[out]
        layers = list(v.layers) + [(v.W, v.b, v.EW, v.Eb)]
        self.note_stage(len(v.layers), v.stage)
        fold_error = None
        if any(ew is not None or eb is not None for _, _, ew, eb in layers):
            fold_error = tuple((np.zeros_like(w) if ew is None else ew, np.zeros_like(b) if eb is None else eb)
                               for w, b, ew, eb in layers)
            if not all(np.all(np.isfinite(ew)) and np.all(np.isfinite(eb)) for ew, eb in fold_error):
                raise NetworkError(f"{self.fname}: folding the graph's constants overflows float64")
        layers = [(w, b) for w, b, _, _ in layers]
        name = Path(self.fname).name
        note = ""
        if self.unmodelled:
            note = (f"{name}: layer(s) {', '.join(map(str, sorted(self.unmodelled)))} fold several rounding ONNX "
                    "nodes (e.g. an Add or Mul before a MatMul, two products in a row); the float rounding between "
                    "them is not modelled, so a float semantics cannot be decided")
        try:
            net = Network.from_layers(layers, name=name, unmodelled_rounding=note, fold_error=fold_error)
        except ValueError as e:  # e.g. weights that overflowed to infinity when folded
            raise NetworkError(f"{self.fname}: {e}") from None
        return net, inp.name, in_shape, inp.type.tensor_type.elem_type

    def note_stage(self, layer: int, stage: int) -> None:
        """Layer ``layer`` ends (a ReLU or the output) after rounding stage ``stage`` (see :class:`_Var`)."""
        if stage > 2:
            self.unmodelled.add(layer)

    # -- one node -------------------------------------------------------------
    def step(self, node, consts: dict, vals: dict) -> None:
        op = node.op_type
        ins = list(node.input)
        var_ins = [i for i in ins if i and i in vals]
        if not var_ins:  # constant folding
            for i in ins:
                if i and i not in consts:
                    raise KeyError(i)
            if any(i in self.batch_dependent for i in ins):
                self.batch_dependent.update(o for o in node.output if o)
            _check_const_fold(node, consts)
            try:
                res = _fold(node, consts, self.opset)
            except _Unsupported:
                raise
            except Exception as e:
                raise _Unsupported(f"cannot fold this constant expression: {e}") from None
            errs = _const_fold_error(node, consts, self.cerr, res, self.opset)
            for o, r, e in zip(node.output, res, errs):
                if o:
                    consts[o] = r
                    if e is not None:
                        if not np.all(np.isfinite(e)):
                            raise _Unsupported("the rounding of this constant expression cannot be bounded")
                        self.cerr[o] = e
            return
        if op in _CONST_ONLY and op != "Shape":
            raise _Unsupported("only supported on constants (here it gets a computed tensor)")
        # Shape of a computed tensor is read with the batch dimension as 1: a value computed from it is the
        # batch size, so it may only say how to Reshape (x * f(batch) matched onnxruntime at batch 1 and 64
        # only, and was proved for one)
        tainted = [i for k, i in enumerate(ins) if i in self.batch_dependent and not (op == "Reshape" and k == 1)]
        if tainted:
            raise _Unsupported(f"uses {tainted[0]!r}, computed from a tensor's Shape (the batch size): only a "
                               "Reshape target may depend on it")
        out = node.output[0]
        a = _attrs(node)
        if op == "Shape":
            v = vals[ins[0]]
            shp = np.asarray(v.shape, dtype=np.int64)
            start, end = a.get("start", 0), a.get("end", None)
            consts[out] = shp[start:end]
            self.batch_dependent.add(out)
            return
        if op == "Relu":
            v = vals[ins[0]]
            if v.relu_out:
                vals[out] = v
            else:
                layers = v.layers + ((v.W, v.b, v.EW, v.Eb),)
                self.note_stage(len(v.layers), v.stage)
                vals[out] = _Var(np.eye(v.n), np.zeros(v.n), v.shape, layers, True)
            return
        if op in _SHAPE_ONLY:
            v = vals[ins[0]]
            if op == "Cast" and a.get("to") not in _FLOAT_TYPES:
                raise _Unsupported(f"Cast to a non-float type ({a.get('to')})")
            if op == "Cast" and _FLOAT_BITS[a["to"]] < _FLOAT_BITS[self.in_type]:
                raise _Unsupported(f"Cast to a narrower float type ({a['to']}) than the input's "
                                   f"({self.in_type}) rounds values: not an identity")
            if op == "Dropout" and len(node.output) > 1 and node.output[1]:
                raise _Unsupported("Dropout with a mask output")
            if op == "Dropout" and len(ins) > 2 and ins[2]:
                # training_mode: onnxruntime drops and rescales where it cannot remove the node (a final
                # Dropout); an identity only when training is a constant False or the ratio a constant 0
                train = consts.get(ins[2])
                ratio = consts.get(ins[1]) if len(ins) > 1 and ins[1] else np.zeros(())
                if train is None or (bool(np.asarray(train).reshape(-1)[0])
                                     and (ratio is None or float(np.asarray(ratio).reshape(-1)[0]) != 0.0)):
                    raise _Unsupported("Dropout in training mode (not a constant False) with a nonzero ratio: "
                                       "onnxruntime may drop and rescale; not an identity")
            shape = self.new_shape(node, v, consts, a)
            vals[out] = _Var(v.W, v.b, shape, v.layers, v.relu_out, v.stage, v.EW, v.Eb)
            return
        if op == "Transpose":
            v = vals[ins[0]]
            perm = a.get("perm", list(range(len(v.shape)))[::-1])
            order = np.arange(v.n).reshape(v.shape).transpose(perm).reshape(-1)
            vals[out] = _Var(v.W[order], v.b[order], tuple(v.shape[p] for p in perm), v.layers,
                             v.relu_out and bool(np.all(order == np.arange(v.n))), v.stage,
                             None if v.EW is None else v.EW[order], None if v.Eb is None else v.Eb[order])
            return
        if op == "Neg":
            v = vals[ins[0]]
            vals[out] = _Var(-v.W, -v.b, v.shape, v.layers, stage=v.stage, EW=v.EW, Eb=v.Eb)
            return
        if op in ("Add", "Sub", "Mul", "Div"):
            vals[out] = self.elementwise(op, ins, consts, vals)
            return
        if op == "MatMul":
            vals[out] = self.matmul(ins, consts, vals)
            return
        if op == "Gemm":
            vals[out] = self.gemm(ins, consts, vals, a)
            return
        raise _Unsupported("unsupported here")

    def const(self, name: str, consts: dict) -> np.ndarray:
        if name not in consts:
            raise KeyError(name)
        return np.asarray(consts[name])

    def new_shape(self, node, v: _Var, consts, a) -> tuple[int, ...]:
        op, shape = node.op_type, v.shape
        if op in ("Identity", "Dropout", "Cast"):
            return shape
        if op == "Flatten":
            ax = a.get("axis", 1)
            ax = ax + len(shape) if ax < 0 else ax
            return (int(np.prod(shape[:ax])), int(np.prod(shape[ax:])))
        if op == "Reshape":
            target = [int(t) for t in self.const(node.input[1], consts).reshape(-1)]
            allowzero = a.get("allowzero", 0)
            new = [shape[i] if (t == 0 and not allowzero and i < len(shape)) else t
                   for i, t in enumerate(target)]
            if new.count(-1) > 1:
                raise _Unsupported("Reshape with more than one -1")
            if -1 in new:
                known = int(np.prod([t for t in new if t != -1]))
                if known == 0 or v.n % known:
                    raise _Unsupported(f"cannot reshape {shape} to {target}")
                new[new.index(-1)] = v.n // known
            if int(np.prod(new)) != v.n:
                raise _Unsupported(f"cannot reshape {shape} to {target}")
            return tuple(new)
        # Squeeze / Unsqueeze: axes from the attribute (opset < 13) or the second input
        if len(node.input) > 1 and node.input[1]:
            axes = [int(x) for x in self.const(node.input[1], consts).reshape(-1)]
        else:
            axes = a.get("axes")
        if op == "Squeeze":
            if axes is None:
                return tuple(d for d in shape if d != 1)
            axes = {x + len(shape) if x < 0 else x for x in axes}
            if any(shape[x] != 1 for x in axes):
                raise _Unsupported(f"Squeeze of a dimension that is not 1 ({shape}, axes {sorted(axes)})")
            return tuple(d for i, d in enumerate(shape) if i not in axes)
        if axes is None:
            raise _Unsupported("Unsqueeze without axes")
        r = len(shape) + len(axes)
        axes = sorted(x + r if x < 0 else x for x in axes)
        new, it = [], iter(shape)
        for i in range(r):
            new.append(1 if i in axes else next(it))
        return tuple(new)

    def elementwise(self, op, ins, consts, vals) -> _Var:
        x, y = ins[0], ins[1]
        if x in vals and y in vals:
            vx, vy = vals[x], vals[y]
            if op not in ("Add", "Sub"):
                raise _Unsupported(f"{op} of two computed tensors is not affine")
            if vx.layers is not vy.layers or vx.shape != vy.shape:
                raise _Unsupported(f"{op} of two computed tensors from different layers or shapes "
                                   "(residual connections are not supported)")
            s = 1.0 if op == "Add" else -1.0
            W, b = vx.W + s * vy.W, vx.b + s * vy.b
            EW = _add_err(vx.EW, vy.EW, _sum_err(vx.W, s * vy.W, W))
            Eb = _add_err(vx.Eb, vy.Eb, _sum_err(vx.b, s * vy.b, b))
            return _Var(W, b, vx.shape, vx.layers, stage=3, EW=EW, Eb=Eb)
        var_first = x in vals
        v = vals[x] if var_first else vals[y]
        cname = y if var_first else x
        c, shape = _bcast_const(self.const(cname, consts), v.shape, op)
        Ec = self.cerr.get(cname)  # the constant's own rounding (a folded constant subgraph), or None
        if Ec is not None:
            Ec, _ = _bcast_const(Ec, v.shape, op)
        if op in ("Add", "Sub"):
            if op == "Add" or var_first:
                sc = c if op == "Add" else -c
                W, b = v.W, v.b + sc
                return _Var(W, b, shape, v.layers, stage=_after_bias(v.stage), EW=v.EW,
                            Eb=_add_err(v.Eb, Ec, _sum_err(v.b, sc, b)))
            b = c - v.b
            return _Var(-v.W, b, shape, v.layers, stage=_after_bias(v.stage), EW=v.EW,
                        Eb=_add_err(v.Eb, Ec, _sum_err(c, -v.b, b)))
        if op == "Div":
            if not var_first:
                raise _Unsupported("division by a computed tensor is not affine")
            if np.any(c == 0):
                raise _Unsupported("division by zero")
            if Ec is not None:
                raise _Unsupported("division by a folded constant expression that rounds (its real value is "
                                   "not known exactly)")
            from fractions import Fraction

            rc = 1.0 / c
            # |1/c - fl(1/c)|, exactly in rationals and rounded up
            d1 = np.array([float(abs(1 / Fraction(float(ci)) - Fraction(float(ri)))) for ci, ri in zip(c, rc)])
            d1 = np.where(d1 > 0, np.nextafter(d1, np.inf), 0.0)
            W, b = v.W * rc[:, None], v.b * rc
            scale = (np.abs(rc) + d1) * _INFL
            EW = _add_err(None if v.EW is None else _mul_up(v.EW, scale[:, None]), _mul_up(np.abs(v.W), d1[:, None]),
                          _prod_err(v.W, rc[:, None], W))
            Eb = _add_err(None if v.Eb is None else _mul_up(v.Eb, scale), _mul_up(np.abs(v.b), d1),
                          _prod_err(v.b, rc, b))
            return _Var(W, b, shape, v.layers, stage=_after_product(v.stage), EW=EW, Eb=Eb)
        W, b = v.W * c[:, None], v.b * c
        ac = np.abs(c) if Ec is None else (np.abs(c) + Ec) * _INFL
        EW = _add_err(None if v.EW is None else _mul_up(v.EW, ac[:, None]), _prod_err(v.W, c[:, None], W),
                      None if Ec is None else _mul_up(np.abs(v.W), Ec[:, None]))
        Eb = _add_err(None if v.Eb is None else _mul_up(v.Eb, ac), _prod_err(v.b, c, b),
                      None if Ec is None else _mul_up(np.abs(v.b), Ec))
        return _Var(W, b, shape, v.layers, stage=_after_product(v.stage), EW=EW, Eb=Eb)

    def matmul(self, ins, consts, vals) -> _Var:
        x, y = ins
        if x in vals and y in vals:
            raise _Unsupported("MatMul of two computed tensors is not affine")
        if x in vals:  # v @ M
            v, M = vals[x], self.const(y, consts).astype(np.float64)
            EM = self.cerr.get(y)
            s = v.shape
            if M.ndim == 1:
                if s[-1] != M.shape[0] or int(np.prod(s[:-1])) != 1:
                    raise _Unsupported(f"MatMul {s} @ {M.shape} is not a matrix-vector product")
                W, b, EW, Eb = _compose(M[None, :], None if EM is None else EM[None, :], v)
                return _Var(W, b, s[:-1], v.layers, stage=_after_product(v.stage), EW=EW, Eb=Eb)
            if M.ndim != 2:
                raise _Unsupported(f"MatMul by a constant of rank {M.ndim} (batched matmul)")
            if s[-1] != M.shape[0]:
                raise _Unsupported(f"MatMul shapes {s} @ {M.shape} do not match")
            if int(np.prod(s[:-1])) != 1:
                raise _Unsupported(f"MatMul of a {s} tensor (several rows per sample) is not supported")
            W, b, EW, Eb = _compose(M.T, None if EM is None else EM.T, v)
            return _Var(W, b, s[:-1] + (M.shape[1],), v.layers, stage=_after_product(v.stage), EW=EW, Eb=Eb)
        v, M = vals[y], self.const(x, consts).astype(np.float64)  # M @ v
        EM = self.cerr.get(x)
        s = v.shape
        if M.ndim > 2:
            raise _Unsupported(f"MatMul by a constant of rank {M.ndim} (batched matmul)")
        Mm = M if M.ndim == 2 else M[None, :]
        if len(s) == 1:
            if s[0] != Mm.shape[1]:
                raise _Unsupported(f"MatMul shapes {M.shape} @ {s} do not match")
            out_shape = (Mm.shape[0],) if M.ndim == 2 else ()
        else:
            if s[-1] != 1 or s[-2] != Mm.shape[1] or int(np.prod(s[:-2])) != 1:
                raise _Unsupported(f"MatMul {M.shape} @ {s} is not a matrix-vector product")
            out_shape = s[:-2] + ((Mm.shape[0], 1) if M.ndim == 2 else (1,))
        EMm = None if EM is None else (EM if M.ndim == 2 else EM[None, :])
        W, b, EW, Eb = _compose(Mm, EMm, v)
        return _Var(W, b, out_shape, v.layers, stage=_after_product(v.stage), EW=EW, Eb=Eb)

    def gemm(self, ins, consts, vals, a) -> _Var:
        alpha, beta = float(a.get("alpha", 1.0)), float(a.get("beta", 1.0))
        ta, tb = int(a.get("transA", 0)), int(a.get("transB", 0))
        A, B = ins[0], ins[1]
        C = ins[2] if len(ins) > 2 and ins[2] else None
        if C is not None and C in vals:
            raise _Unsupported("Gemm with a computed bias C")
        if A in vals and B in vals:
            raise _Unsupported("Gemm of two computed tensors is not affine")
        if A in vals:
            v = vals[A]
            if len(v.shape) != 2:
                raise _Unsupported(f"Gemm input A must be 2-D, got {v.shape}")
            M_, K = (v.shape[1], v.shape[0]) if ta else v.shape
            if M_ != 1:
                raise _Unsupported(f"Gemm with {M_} rows per sample is not supported")
            Bm = self.const(B, consts).astype(np.float64)
            EB = self.cerr.get(B)
            Bm = Bm.T if tb else Bm                 # (K, N)
            EB = None if EB is None else (EB.T if tb else EB)
            if Bm.ndim != 2 or Bm.shape[0] != K:
                raise _Unsupported(f"Gemm shapes do not match: A {v.shape} (transA={ta}), B {Bm.shape}")
            N = Bm.shape[1]
            Wt = alpha * Bm.T                        # (N, K)
            EWt = None if alpha == 1.0 else _none_if_zero(_prod_err(alpha, Bm.T, Wt))
            EWt = _add_err(EWt, None if EB is None else _mul_up(abs(alpha), EB.T))
            out_shape = (1, N)
        else:
            v = vals[B]
            if len(v.shape) != 2:
                raise _Unsupported(f"Gemm input B must be 2-D, got {v.shape}")
            K, N = (v.shape[1], v.shape[0]) if tb else v.shape
            if N != 1:
                raise _Unsupported(f"Gemm with {N} columns per sample in B is not supported")
            Am = self.const(A, consts).astype(np.float64)
            EA = self.cerr.get(A)
            Am = Am.T if ta else Am                 # (M, K)
            EA = None if EA is None else (EA.T if ta else EA)
            if Am.ndim != 2 or Am.shape[1] != K:
                raise _Unsupported(f"Gemm shapes do not match: A {Am.shape}, B {v.shape} (transB={tb})")
            Wt = alpha * Am
            EWt = None if alpha == 1.0 else _none_if_zero(_prod_err(alpha, Am, Wt))
            EWt = _add_err(EWt, None if EA is None else _mul_up(abs(alpha), EA))
            out_shape = (Am.shape[0], 1)
        bias = np.zeros(int(np.prod(out_shape)))
        Ebias = None
        if C is not None:
            c = self.const(C, consts).astype(np.float64)
            try:
                cb = np.broadcast_to(c, out_shape).reshape(-1)
            except ValueError:
                raise _Unsupported(f"Gemm bias of shape {c.shape} does not broadcast to {out_shape}") from None
            bias = beta * cb
            Ebias = None if beta == 1.0 else _none_if_zero(_prod_err(beta, cb, bias))
            EC = self.cerr.get(C)
            if EC is not None:
                Ebias = _add_err(Ebias, _mul_up(abs(beta), np.broadcast_to(EC, out_shape).reshape(-1)))
        if alpha != 1.0 or (C is not None and beta != 1.0):
            stage = 3  # alpha * (A B) + beta * C: more roundings than one product and one bias
        else:
            stage = _after_bias(_after_product(v.stage)) if C is not None else _after_product(v.stage)
        W, b0, EW, Eb = _compose(Wt, EWt, v)
        b = b0 + bias
        Eb = _add_err(Eb, Ebias, _sum_err(b0, bias, b))
        return _Var(W, b, out_shape, v.layers, stage=stage, EW=EW, Eb=Eb)


def _ort_check(net: Network, data: bytes, in_name: str, in_shape: tuple[int, ...], elem_type: int,
               batch: int | None, n_check: int, seed: int, atol: float, rtol: float, fname: str) -> float:
    """Max |onnxruntime - net| over seeded random inputs; raises NetworkError beyond tolerance."""
    from fearl.nn.ort import session

    dtype = {1: np.float32, 10: np.float16, 11: np.float64}.get(elem_type, np.float32)
    rng = np.random.default_rng(seed)
    # inputs in the box [-1, 1]^n around 0 (verification benchmarks feed normalised inputs)
    X = rng.uniform(-1.0, 1.0, size=(n_check, net.input_dim)).astype(dtype)
    try:
        sess = session(data)
        out_name = sess.get_outputs()[0].name
        ys = None
        if batch == 0:  # symbolic batch: all at once, else one by one
            try:
                ys = np.asarray(sess.run([out_name], {in_name: X.reshape((n_check,) + in_shape[1:])})[0])
                ys = ys.reshape(n_check, -1)
            except Exception:
                ys = None
        if ys is None and batch and batch > 1:  # fixed batch N: groups of N (last one padded)
            pad = (-n_check) % batch
            Xp = np.concatenate([X, np.repeat(X[:1], pad, axis=0)])
            ys = np.concatenate([np.asarray(sess.run([out_name], {
                in_name: Xp[i:i + batch].reshape((batch,) + in_shape[1:])})[0]).reshape(batch, -1)
                for i in range(0, len(Xp), batch)])[:n_check]
        if ys is None:
            ys = np.stack([np.asarray(sess.run([out_name], {in_name: x.reshape(in_shape)})[0]).reshape(-1)
                           for x in X])
    except Exception as e:
        raise NetworkError(f"{fname}: onnxruntime cannot run the model: {e}") from None
    ours = net.forward(X.astype(np.float64))
    if ys.shape != ours.shape:
        raise NetworkError(f"{fname}: onnxruntime gives outputs of shape {ys.shape[1:]}, "
                           f"the converted network {ours.shape[1:]}")
    diff = np.abs(ys.astype(np.float64) - ours)
    # float32 rounding grows with the size of the values: scale by the largest output magnitude seen, but
    # per output never beyond that output's magnitude before cancellation (|W| ... |W| |x| + ...), which
    # bounds its own rounding: one large output once widened the tolerance enough to hide a 0.5 misread
    # of a small one
    scale = float(np.max(np.abs(ours))) if ours.size else 0.0
    mag = np.abs(X.astype(np.float64)).reshape(len(X), -1)
    for w, b in zip(net.weights, net.biases):
        mag = mag @ np.abs(w).T + np.abs(b)
    tol = atol + rtol * np.minimum(scale, mag)
    bad = diff > tol
    if not np.all(np.isfinite(ys)) or bad.any():
        raise NetworkError(f"{fname}: the converted network disagrees with onnxruntime: max |difference| "
                           f"{np.nanmax(diff):.3g} > tolerance {float(np.max(tol)):.3g} (= {atol:g} + {rtol:g} * "
                           f"min(max|y| {scale:.3g}, the output's magnitude before cancellation)) on "
                           f"{int(bad.any(axis=1).sum())} of {n_check} random inputs")
    return float(diff.max()) if diff.size else 0.0


def load_onnx(path: str | os.PathLike, *, check_ort: bool = True, n_check: int = 64, seed: int = 0,
              atol: float = 1e-5, rtol: float = 1e-5) -> Network:
    """Convert an ONNX feed-forward ReLU network into a :class:`Network`.

    The result maps the input tensor flattened in C order (``n_in`` values; a
    batch dimension, symbolic or 1, is dropped) to the output tensor flattened
    (``n_out`` values), in float64.

    Args:
        path: ``.onnx`` file (may be gzipped).
        check_ort: compare with onnxruntime (float32 inputs, ``n_check`` of
            them, seeded by ``seed``, uniform in the box [-1, 1]^n_in)
            and raise if ``|ort - ours| > atol + rtol * max|ours|`` anywhere
            (the max over all checked outputs).
        n_check: number of random inputs for the check.
        seed: seed of the check's inputs.
        atol: absolute tolerance of the check.
        rtol: tolerance relative to the largest output magnitude (float32
            ONNX arithmetic rounds relative to the size of the values).

    Raises:
        NetworkError: unreadable file; unsupported graph (one message per
            offending node, all at once as a :class:`NetworkErrorList`, which is
            also an ErrorList); mismatch with onnxruntime.
    """
    path = Path(path)
    model, data = _read_model(path)
    conv = _Converter(model, str(path))
    net, in_name, in_shape, elem_type = conv.run()
    if check_ort and n_check > 0:
        inp = next(i for i in model.graph.input if i.name == in_name)
        dims = inp.type.tensor_type.shape.dim
        # 0: symbolic batch; N: fixed batch N; None: no batch dimension (1-D input)
        batch = (int(dims[0].dim_value) if dims[0].HasField("dim_value") else 0) if len(dims) >= 2 else None
        if not data or any(t.data_location == 1 for t in model.graph.initializer):
            data = model.SerializeToString()
        _ort_check(net, data, in_name, in_shape, elem_type, batch, n_check, seed, atol, rtol, str(path))
    return net


def save_onnx(net: Network, path: str | os.PathLike, *, input_name: str = "x", output_name: str = "y",
              batch: str | int | None = "symbolic", dtype: str = "float32", opset: int = 17) -> Path:
    """Write ``net`` as a self-contained ONNX file of Gemm/Relu layers.

    Args:
        net: the network.
        path: where to write (parent folders are created).
        input_name / output_name: tensor names.
        batch: ``"symbolic"`` (input ``[batch, n_in]``), an int (that fixed
            batch size), or ``None``/``"none"`` (a 1-D input ``[n_in]``; then
            MatMul/Add replace Gemm, which needs 2-D tensors).
        dtype: ``"float32"`` (what most verifiers expect) or ``"float64"``.
        opset: ONNX opset (>= 13).

    Returns:
        The path written.
    """
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    np_dt, t_dt = {"float32": (np.float32, TensorProto.FLOAT),
                   "float64": (np.float64, TensorProto.DOUBLE)}[dtype]
    one_d = batch is None or batch == "none"
    if one_d:
        in_dims, out_dims = [net.input_dim], [net.output_dim]
    else:
        b = "batch" if batch == "symbolic" else int(batch)
        in_dims, out_dims = [b, net.input_dim], [b, net.output_dim]
    inits, nodes = [], []
    cur = input_name
    last = net.n_layers - 1
    for i, (W, bvec) in enumerate(zip(net.weights, net.biases)):
        wn, bn = f"layer{i}.weight", f"layer{i}.bias"
        out = output_name if i == last else f"layer{i}.out"
        if one_d:
            inits.append(numpy_helper.from_array(np.ascontiguousarray(W.T).astype(np_dt), wn))
            inits.append(numpy_helper.from_array(bvec.astype(np_dt), bn))
            nodes.append(helper.make_node("MatMul", [cur, wn], [f"layer{i}.mm"], name=f"matmul{i}"))
            nodes.append(helper.make_node("Add", [f"layer{i}.mm", bn], [out], name=f"add{i}"))
        else:
            inits.append(numpy_helper.from_array(W.astype(np_dt), wn))
            inits.append(numpy_helper.from_array(bvec.astype(np_dt), bn))
            nodes.append(helper.make_node("Gemm", [cur, wn, bn], [out], name=f"gemm{i}", transB=1))
        if i < last:
            nodes.append(helper.make_node("Relu", [out], [f"layer{i}.relu"], name=f"relu{i}"))
            cur = f"layer{i}.relu"
    graph = helper.make_graph(nodes, net.name or "fearl_network",
                              [helper.make_tensor_value_info(input_name, t_dt, in_dims)],
                              [helper.make_tensor_value_info(output_name, t_dt, out_dims)], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", opset)],
                              producer_name="fearl")
    model.ir_version = 8
    onnx.checker.check_model(model)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save_model(model, str(path), save_as_external_data=False)
    return path


def save_npz(net: Network, path: str | os.PathLike) -> Path:
    """Write ``net`` as ``.npz`` (``W0, b0, W1, b1, ...`` float64 and ``name``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {}
    for i, (W, b) in enumerate(zip(net.weights, net.biases)):
        arrays[f"W{i}"], arrays[f"b{i}"] = W, b
    with open(path, "wb") as fh:
        np.savez(fh, name=np.asarray(net.name), **arrays)
    return path


def _load_npz(path: Path) -> Network:
    try:
        with np.load(path, allow_pickle=False) as z:
            n = sum(1 for k in z.files if k.startswith("W"))
            layers = [(z[f"W{i}"], z[f"b{i}"]) for i in range(n)]
            name = str(z["name"]) if "name" in z.files else path.name
    except (OSError, KeyError, ValueError) as e:
        raise NetworkError(f"{path}: not a FEARL .npz network (W0, b0, W1, b1, ...): {e}") from None
    try:
        return Network.from_layers(layers, name=name)
    except ValueError as e:
        raise NetworkError(f"{path}: {e}") from None


def load_network(path: str | os.PathLike, **onnx_kwargs) -> Network:
    """Load a network from ``.onnx`` (or ``.onnx.gz``; see :func:`load_onnx`) or our ``.npz``."""
    path = Path(path)
    if path.suffix == ".npz":
        if not path.is_file():
            raise NetworkError(f"{path}: no such network file")
        return _load_npz(path)
    if path.suffix == ".onnx" or path.name.endswith(".onnx.gz"):
        return load_onnx(path, **onnx_kwargs)
    raise NetworkError(f"{path}: unknown network format (expected .onnx, .onnx.gz or .npz)")
