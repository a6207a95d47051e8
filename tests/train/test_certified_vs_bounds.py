"""The torch certified-training bounds (fearl.train.certified) against the verifier's numpy bounds.

The training term is only useful if a zero loss means what the verifier will prove: the torch IBP
bound must be the verifier's IBP bound (same arithmetic up to outward rounding), and the CROWN-IBP
bound must be sound on sampled points.
"""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from fearl.nn import Network  # noqa: E402
from fearl.solvers.bounds import interval_bounds  # noqa: E402
from fearl.spec import parse_spec, lower  # noqa: E402
from fearl.train.certified import IBPSpecLoss  # noqa: E402

SPEC = """
(sensor s_x 0 1) (sensor s_y 0 1)
(context z 3)
(actions (Right 0) (Left 1) (Up 2) (Down 3))
(property p (when (in s_x 0.9 1)) (forbid Right))
"""


def _linears(net: Network):
    out = []
    for w, b in zip(net.weights, net.biases):
        lin = torch.nn.Linear(w.shape[1], w.shape[0]).double()
        with torch.no_grad():
            lin.weight.copy_(torch.from_numpy(np.array(w)))
            lin.bias.copy_(torch.from_numpy(np.array(b)))
        out.append(lin)
    return out


@pytest.mark.parametrize("seed", range(5))
def test_torch_ibp_equals_the_verifiers_ibp_and_crown_ibp_is_sound(seed):
    spec = lower(parse_spec(SPEC))
    net = Network.random([5, 32, 32, 4], seed=seed)
    loss = IBPSpecLoss(spec, d_z=3, torch=torch, samples=8)
    _, _, C = loss.props[0]
    rng = np.random.default_rng(seed)
    c = rng.uniform(0.9, 1.0, size=(16, 2))
    w = rng.uniform(0.0, 0.05, size=(16, 2))
    s_lo, s_hi = np.clip(c - w, 0.9, 1.0), np.clip(c + w, 0.9, 1.0)
    r = float(rng.uniform(0.1, 1.0))
    lin = _linears(net)
    ibp = loss.upper_gaps(lin, torch.from_numpy(s_lo), torch.from_numpy(s_hi), r, C).detach().numpy()
    crown = loss.crown_upper_gaps(lin, torch.from_numpy(s_lo), torch.from_numpy(s_hi), r, C).detach().numpy()

    # the verifier's IBP (outward-rounded) on the same boxes, last layer folded into the spec rows
    lo = np.hstack([s_lo, np.full((16, 3), -r)])
    hi = np.hstack([s_hi, np.full((16, 3), r)])
    bounds = interval_bounds(net, lo, hi)
    hl, hu = np.maximum(bounds[-2][0], 0), np.maximum(bounds[-2][1], 0)
    Cn = C.numpy()
    W = np.einsum("fao,oh->fah", Cn, net.weights[-1])
    b = np.einsum("fao,o->fa", Cn, net.biases[-1])
    mid, rad = (hl + hu) / 2, (hu - hl) / 2
    ref = np.einsum("nh,fah->nfa", mid, W) + np.einsum("nh,fah->nfa", rad, np.abs(W)) + b
    np.testing.assert_allclose(ibp, ref, rtol=1e-9, atol=1e-9)

    # sound on sampled points of every box (C y <= upper gap), for both bounds
    for i in range(16):
        pts = np.hstack([rng.uniform(s_lo[i], s_hi[i], size=(256, 2)), rng.uniform(-r, r, size=(256, 3))])
        gaps = np.einsum("fao,no->nfa", Cn, net.forward(pts))
        assert (gaps <= ibp[i] + 1e-9).all() and (gaps <= crown[i] + 1e-9).all()


def test_the_term_trains_on_the_specs_own_context_box():
    """A spec that declares Z = [0.2, 0.6] x [-0.5, 0.5] is bounded over that box (was: always [-1, 1]^d_c)."""
    spec = lower(parse_spec(SPEC.replace("(context z 3)", "(context z 2 (0.2 0.6) (-0.5 0.5))")))
    net = Network.random([4, 32, 32, 4], seed=7)
    loss = IBPSpecLoss(spec, d_z=2, torch=torch, samples=8)
    _, _, C = loss.props[0]
    s_lo, s_hi = np.array([[0.9, 0.1]]), np.array([[0.95, 0.2]])
    lin = _linears(net)
    ibp = loss.upper_gaps(lin, torch.from_numpy(s_lo), torch.from_numpy(s_hi), 1.0, C).detach().numpy()
    bounds = interval_bounds(net, np.array([[0.9, 0.1, 0.2, -0.5]]), np.array([[0.95, 0.2, 0.6, 0.5]]))
    hl, hu = np.maximum(bounds[-2][0], 0), np.maximum(bounds[-2][1], 0)
    Cn = C.numpy()
    W = np.einsum("fao,oh->fah", Cn, net.weights[-1])
    b = np.einsum("fao,o->fa", Cn, net.biases[-1])
    ref = np.einsum("nh,fah->nfa", (hl + hu) / 2, W) + np.einsum("nh,fah->nfa", (hu - hl) / 2, np.abs(W)) + b
    np.testing.assert_allclose(ibp, ref, rtol=1e-9, atol=1e-9)
    zl, zu = loss.z_bounds(1, 0.5)  # the curriculum shrinks Z about its centre
    np.testing.assert_allclose(zl.numpy(), [[0.3, -0.25]])
    np.testing.assert_allclose(zu.numpy(), [[0.5, 0.25]])
