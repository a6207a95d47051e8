"""Networks under test: a plain numpy affine+ReLU network and ONNX interchange."""

from fearl.nn.network import Network

__all__ = ["Network"]
