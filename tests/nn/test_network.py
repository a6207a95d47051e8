"""fearl.nn.network.Network: shapes, forward semantics, digest, random()."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fearl.nn.network import Network


def _manual_forward(net, x):
    h = np.asarray(x, dtype=np.float64)
    for i, (W, b) in enumerate(zip(net.weights, net.biases)):
        h = W @ h + b
        if i < net.n_layers - 1:
            h = np.where(h > 0, h, 0.0)
    return h


def test_shapes_and_properties():
    net = Network.random([3, 5, 4, 2], seed=0)
    assert (net.input_dim, net.output_dim) == (3, 2)
    assert net.hidden_sizes == (5, 4)
    assert net.n_layers == 3
    assert net.forward(np.zeros(3)).shape == (2,)
    assert net.forward(np.zeros((7, 3))).shape == (7, 2)
    pre = net.pre_activations(np.zeros((7, 3)))
    assert [p.shape for p in pre] == [(7, 5), (7, 4), (7, 2)]


def test_forward_matches_layer_by_layer_and_relu_only_between_layers():
    # last layer has no ReLU: a negative output must survive
    net = Network.from_layers([(np.array([[1.0], [-1.0]]), np.zeros(2)), (np.array([[1.0, 1.0]]), np.array([-5.0]))])
    assert net.forward(np.array([2.0]))[0] == pytest.approx(-3.0)
    # hidden ReLU clips the negative unit: 2 -> [2, -2] -> [2, 0] -> 2 - 5
    rng = np.random.default_rng(3)
    big = Network.random([4, 16, 16, 3], seed=rng)
    X = rng.normal(size=(20, 4))
    batched = big.forward(X)
    for x, y in zip(X, batched):
        np.testing.assert_allclose(y, _manual_forward(big, x), rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(big(X), batched)


def test_pre_activations_end_with_output():
    net = Network.random([2, 3, 2], seed=5)
    x = np.array([0.3, -0.7])
    pre = net.pre_activations(x)
    np.testing.assert_allclose(pre[-1], net.forward(x))
    np.testing.assert_allclose(pre[0], net.weights[0] @ x + net.biases[0])


def test_arrays_are_read_only_copies():
    W = np.eye(2)
    net = Network.from_layers([(W, np.zeros(2))])
    W[0, 0] = 5.0  # caller's array changes; the network's must not
    assert net.weights[0][0, 0] == 1.0
    with pytest.raises(ValueError):
        net.weights[0][0, 0] = 3.0
    assert net.weights[0].dtype == np.float64


def test_digest_stable_and_sensitive():
    a = Network.random([3, 4, 2], seed=11)
    b = Network.from_layers([(w.copy(), bb.copy()) for w, bb in zip(a.weights, a.biases)], name="other name")
    assert a.digest == b.digest  # the name is not part of the digest
    assert len(a.digest) == 64
    w = a.weights[1].copy()
    w[0, 0] = np.nextafter(w[0, 0], np.inf)  # one ulp
    c = Network.from_layers([(a.weights[0], a.biases[0]), (w, a.biases[1])])
    assert c.digest != a.digest
    # float32 weights are widened; same values -> same digest
    d = Network.from_layers([(np.float32(1.5) * np.ones((1, 1), np.float32), np.zeros(1, np.float32))])
    e = Network.from_layers([(1.5 * np.ones((1, 1)), np.zeros(1))])
    assert d.digest == e.digest


def test_digest_depends_on_layer_shapes():
    flat = np.arange(4.0)
    a = Network.from_layers([(flat.reshape(1, 4), np.zeros(1))])
    b = Network.from_layers([(flat.reshape(4, 1), np.zeros(4)), (np.zeros((1, 4)), np.zeros(1))])
    assert a.digest != b.digest


def test_random_is_seeded():
    a = Network.random([3, 8, 2], seed=7)
    b = Network.random([3, 8, 2], seed=7)
    c = Network.random([3, 8, 2], seed=8)
    assert a.digest == b.digest != c.digest
    g1, g2 = np.random.default_rng(1), np.random.default_rng(1)
    assert Network.random([2, 2], seed=g1).digest == Network.random([2, 2], seed=g2).digest
    assert a.name == "random(3, 8, 2)"


@pytest.mark.parametrize("layers", [
    [],
    [(np.ones((2, 3)), np.zeros(3))],                                  # bias length
    [(np.ones((2, 3)), np.zeros(2)), (np.ones((1, 3)), np.zeros(1))],  # chaining
    [(np.ones(3), np.zeros(3))],                                       # 1-D weight
])
def test_inconsistent_layers_rejected(layers):
    with pytest.raises(ValueError):
        Network.from_layers(layers)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.integers(1, 6), min_size=2, max_size=5), st.integers(0, 2**31 - 1))
def test_positive_homogeneity_without_biases(sizes, seed):
    """A bias-free ReLU net is positively homogeneous: f(t x) = t f(x) for t > 0."""
    net = Network.random(sizes, seed=seed)
    nb = Network(net.weights, tuple(np.zeros_like(b) for b in net.biases))
    x = np.random.default_rng(seed).normal(size=sizes[0])
    np.testing.assert_allclose(nb.forward(3.0 * x), 3.0 * nb.forward(x), rtol=1e-9, atol=1e-9)
