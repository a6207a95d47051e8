"""The VNN-COMP witness check on the original ONNX file under onnxruntime.

A ``violated`` answer on an ONNX model is replayed twice: through our float64
network (every backend) and here, through onnxruntime on the file as given,
with the competition's tolerance :data:`VNNCOMP_ATOL`.  Shared by
:mod:`fearl.api` and :mod:`fearl.vnncomp` (which imports it back under its old
names), so that neither imports the other.
"""

from __future__ import annotations

import gzip
import os
from pathlib import Path

import numpy as np

from fearl.errors import NetworkError
from fearl.solvers.query import Query

__all__ = ["VNNCOMP_ATOL", "OrtModel", "ort_check"]

#: VNN-COMP counterexample tolerance (absolute, inputs and output constraints).
VNNCOMP_ATOL = 1e-4


class OrtModel:
    """The original ONNX file under onnxruntime, fed one flat input vector.

    Symbolic (or 0) dimensions are set to 1; the declared element type is used
    (float32 for almost every benchmark).
    """

    def __init__(self, path: str | os.PathLike):
        import onnx
        import onnxruntime as ort

        path = Path(path)
        try:
            raw = path.read_bytes()
            if raw[:2] == b"\x1f\x8b":
                raw = gzip.decompress(raw)
            model = onnx.load_from_string(raw)
        except Exception as exc:  # noqa: BLE001
            raise NetworkError(f"{path}: cannot read ONNX model: {exc}") from None
        inits = {t.name for t in model.graph.initializer}
        inputs = [i for i in model.graph.input if i.name not in inits]
        if len(inputs) != 1:
            raise NetworkError(f"{path}: expected one network input, found {len(inputs)}")
        tt = inputs[0].type.tensor_type
        self.input_name = inputs[0].name
        self.shape = tuple(int(d.dim_value) if d.HasField("dim_value") and d.dim_value > 0 else 1
                           for d in tt.shape.dim)
        self.dtype = {1: np.float32, 10: np.float16, 11: np.float64}.get(tt.elem_type, np.float32)
        so = ort.SessionOptions()
        so.intra_op_num_threads = 1
        so.inter_op_num_threads = 1
        so.log_severity_level = 3
        try:
            self.session = ort.InferenceSession(raw, so, providers=["CPUExecutionProvider"])
        except Exception as exc:  # noqa: BLE001
            raise NetworkError(f"{path}: onnxruntime cannot load the model: {exc}") from None
        self.output_name = self.session.get_outputs()[0].name

    def __call__(self, x) -> np.ndarray:
        """Outputs (flattened, float64) for one flat input ``x``."""
        x = np.asarray(x, dtype=np.float64).reshape(-1)
        feed = x.astype(self.dtype).reshape(self.shape if self.shape else x.shape)
        out = self.session.run([self.output_name], {self.input_name: feed})[0]
        return np.asarray(out, dtype=np.float64).reshape(-1)


def ort_check(ort_model: OrtModel, query: Query, x, *, atol: float = VNNCOMP_ATOL) -> tuple[np.ndarray | None, str]:
    """Replay witness ``x`` through onnxruntime with the VNN-COMP tolerance.

    Returns:
        ``(y_ort, "")`` if ``x`` is within ``atol`` of the box and ``y_ort`` is in
        some unsafe polytope up to ``atol``; else ``(None, reason)``.
    """
    x = np.asarray(x, dtype=np.float64)
    if not query.box.contains(x, atol):
        return None, "witness outside the input box by more than the VNN-COMP tolerance"
    try:
        y = ort_model(x)
    except Exception as exc:  # noqa: BLE001
        return None, f"onnxruntime failed on the witness: {exc}"
    if y.shape != (query.unsafe.n_outputs,):
        return None, f"onnxruntime gives {y.size} outputs, the property has {query.unsafe.n_outputs}"
    if not query.unsafe.contains(y, atol):
        worst = min(float(p.margin(y)) for p in query.polytopes)
        return None, f"onnxruntime outputs miss every unsafe polytope (best margin {worst:.3g} > {atol:g})"
    return y, ""
