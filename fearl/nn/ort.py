"""The one onnxruntime helper of FEARL: a session on an ONNX file, fed flat vectors.

:func:`session` opens an onnxruntime session the way every caller needs it
(one thread, CPU, quiet); :mod:`fearl.nn.onnx_io` compares a converted network
with it on load, and :class:`OrtModel` evaluates the original file on a
witness (the VNN-COMP replay in :func:`fearl.pipeline.ort_check`, the float32
evaluation of ``--semantics float32``).
"""

from __future__ import annotations

import gzip
import os
from pathlib import Path

import numpy as np

from fearl.errors import NetworkError

__all__ = ["OrtModel", "session"]


def session(data: bytes):
    """An onnxruntime ``InferenceSession`` on the model bytes: CPU, one thread, errors only."""
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    so.log_severity_level = 3
    return ort.InferenceSession(data, so, providers=["CPUExecutionProvider"])


class OrtModel:
    """The original ONNX file under onnxruntime, fed one flat input vector.

    Symbolic (or 0) dimensions are set to 1; the declared element type is used
    (float32 for almost every benchmark).
    """

    def __init__(self, path: str | os.PathLike):
        import onnx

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
        try:
            self.session = session(raw)
        except Exception as exc:  # noqa: BLE001
            raise NetworkError(f"{path}: onnxruntime cannot load the model: {exc}") from None
        self.output_name = self.session.get_outputs()[0].name

    def __call__(self, x) -> np.ndarray:
        """Outputs (flattened, float64) for one flat input ``x``."""
        x = np.asarray(x, dtype=np.float64).reshape(-1)
        feed = x.astype(self.dtype).reshape(self.shape if self.shape else x.shape)
        out = self.session.run([self.output_name], {self.input_name: feed})[0]
        return np.asarray(out, dtype=np.float64).reshape(-1)

