import numpy as np
import pytest
import torch

from fearl.errors import NetworkError
from fearl.nn.onnx_io import load_onnx
from fearl.policy.module_s import ModuleS, export_onnx, to_network


def test_export_reproduces_torch_logits(tmp_path):
    torch.manual_seed(0)
    head = ModuleS(66, (32, 32), 4)
    path = export_onnx(head, tmp_path / "s.onnx")
    net = load_onnx(path)  # the verifier's reader (also cross-checks with onnxruntime)
    assert (net.input_dim, net.hidden_sizes, net.output_dim) == (66, (32, 32), 4)
    x = np.random.default_rng(1).uniform(-1, 1, (500, 66))
    with torch.no_grad():
        ref = head(torch.from_numpy(x).float()).double().numpy()
    np.testing.assert_allclose(net.forward(x), ref, atol=1e-5)
    assert path.stat().st_size > 0 and not list(tmp_path.glob("*.data"))  # one self-contained file


def test_to_network_matches_layers():
    head = ModuleS(3, (5,), 2)
    net = to_network(head)
    np.testing.assert_array_equal(net.weights[0], head.linears[0].weight.detach().double().numpy())


def test_export_check_catches_mismatch(tmp_path, monkeypatch):
    import fearl.policy.module_s as ms

    head = ModuleS(4, (3,), 2)
    monkeypatch.setattr(ms, "_forward64", lambda lin, x: np.zeros((len(x), 2)) + 7.0)
    with pytest.raises(NetworkError):
        export_onnx(head, tmp_path / "bad.onnx")
