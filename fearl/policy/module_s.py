"""Module S: the ReLU MLP on ``x = [s; z]`` and its export to the file ``fearl verify`` reads."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
import torch
from torch import nn


def linears_of(head: nn.Module) -> list[nn.Linear]:
    """The ``nn.Linear`` layers of a Linear/ReLU stack, in order."""
    return [m for m in head.modules() if isinstance(m, nn.Linear)]


class ModuleS(nn.Module):
    """``Linear(d_in, h1) ReLU ... Linear(h_k, n_actions)`` (paper: 2 x 32).

    Args:
        d_in: ``d_s + d_c``.
        hidden: hidden widths.
        n_actions: output scores.
    """

    def __init__(self, d_in: int, hidden: Sequence[int] = (32, 32), n_actions: int = 4):
        super().__init__()
        sizes = [d_in, *hidden, n_actions]
        layers: list[nn.Module] = []
        for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
            layers.append(nn.Linear(a, b))
            if i < len(sizes) - 2:
                layers.append(nn.ReLU())
        self.net = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)

    @property
    def linears(self) -> list[nn.Linear]:
        return linears_of(self.net)


def from_network(net) -> ModuleS:
    """A torch :class:`ModuleS` with the weights of a :class:`fearl.nn.network.Network` (e.g. a shipped
    ``module_s.onnx`` read by :func:`fearl.nn.onnx_io.load_onnx`); float32, as trained."""
    head = ModuleS(net.input_dim, net.hidden_sizes, net.output_dim)
    with torch.no_grad():
        for m, w, b in zip(head.linears, net.weights, net.biases):
            m.weight.copy_(torch.from_numpy(np.asarray(w, dtype=np.float32)))
            m.bias.copy_(torch.from_numpy(np.asarray(b, dtype=np.float32)))
    return head


def to_network(head: nn.Module, name: str = "module_s"):
    """The :class:`fearl.nn.network.Network` (float64) of a Linear/ReLU stack."""
    from fearl.nn.network import Network

    lin = linears_of(head)
    return Network(tuple(m.weight.detach().cpu().double().numpy() for m in lin),
                   tuple(m.bias.detach().cpu().double().numpy() for m in lin), name=name)


def export_onnx(head: nn.Module, path: str | Path, *, check: bool = True, seed: int = 0) -> Path:
    """Write ``head`` as one self-contained ONNX file (Gemm/Relu) that ``fearl verify`` loads.

    The file is written by :func:`fearl.nn.onnx_io.save_onnx` (the verifier's
    own writer, weights inline); with ``check`` it is read back with
    :func:`fearl.nn.onnx_io.load_onnx` and its outputs compared with the torch
    head on random inputs.

    Raises:
        NetworkError: the file read back does not reproduce the torch head.
    """
    from fearl.errors import NetworkError
    from fearl.nn.onnx_io import load_onnx, save_onnx

    path = Path(path)
    save_onnx(to_network(head), path)
    if check:
        net = load_onnx(path)
        lin = linears_of(head)
        x = np.random.default_rng(seed).uniform(-1, 1, (256, lin[0].in_features))
        ref = _forward64(lin, x)
        got = net.forward(x)
        err = float(np.max(np.abs(got - ref)))
        if err > 1e-6 * max(1.0, float(np.max(np.abs(ref)))):
            raise NetworkError(f"{path}: exported Module S differs from the torch head by {err:.3g}")
    return path


def _forward64(lin: list[nn.Linear], x: np.ndarray) -> np.ndarray:
    h = x
    for i, m in enumerate(lin):
        h = h @ m.weight.detach().cpu().double().numpy().T + m.bias.detach().cpu().double().numpy()
        if i < len(lin) - 1:
            h = np.maximum(h, 0.0)
    return h
