"""Pair bounds (fearl.solvers.bounds.pair_margins): a polytope excluded by a convex combination of two rows."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from fearl.box import Box
from fearl.nn.network import Network
from fearl.result import Status
from fearl.solvers import bab, milp
from fearl.solvers import bounds as bd
from fearl.solvers.query import Query
from fearl.spec.property import UnsafeSet


def turns():
    """y0 = x, y1 = 1 - x, y2 = 0.4 on x in [0, 1]: action 2 is never the best (y0 or y1 >= 0.5 > 0.4),
    but neither y0 > y2 nor y1 > y2 holds on the whole box: the two actions take turns."""
    W0, b0 = np.array([[1.0]]), np.zeros(1)
    W1, b1 = np.array([[1.0], [-1.0], [0.0]]), np.array([0.0, 1.0, 0.4])
    return Network.from_layers([(W0, b0), (W1, b1)]), UnsafeSet.from_forbidden_actions([2], 3)


def test_a_pair_proves_what_no_single_row_proves():
    net, unsafe = turns()
    A, b, sl = bd.unsafe_rows(unsafe)
    lo, hi = np.zeros((1, 1)), np.ones((1, 1))
    assert bd.margins(net, lo, hi, unsafe)[0, 0] < 0  # row by row: not proved
    marg = bd._margins_chunk(net, lo, hi, A, b, sl, "crown", pairs=True)[0]
    assert 0.09 < marg[0, 0] <= 0.1  # 0.5 (x - 0.4) + 0.5 (0.6 - x) = 0.1 on the whole box


def test_exact_proves_the_turn_taking_box_at_the_root():
    net, unsafe = turns()
    q = Query(Box(np.zeros(1), np.ones(1)), unsafe, name="turns")
    off = bab.decide(net, q, config={"portfolio": False, "pair_bounds": False})
    on = bab.decide(net, q, config={"portfolio": False})
    assert off.status is on.status is Status.HOLDS
    assert on.stats["nodes"] == 1 < off.stats["nodes"] and on.stats["pair_proved"] == 1


def test_a_pair_never_proves_a_box_with_an_unsafe_point():
    """With y2 = 0.5 + 1e-6 the box holds unsafe points around x = 0.5: no pair may prove it."""
    net, unsafe = turns()
    bs = list(net.biases)
    bs[-1] = np.array([0.0, 1.0, 0.5 + 1e-6])
    net = Network(net.weights, tuple(bs))
    A, b, sl = bd.unsafe_rows(unsafe)
    marg = bd._margins_chunk(net, np.zeros((1, 1)), np.ones((1, 1)), A, b, sl, "crown", pairs=True)[0]
    assert not marg[0, 0] > 0


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 100_000), st.integers(1, 4), st.integers(3, 5))
def test_pair_proofs_are_sound_on_random_nets(seed, n_in, n_act):
    """Every box the pairs prove holds no unsafe point among 4,000 samples, and the MILP agrees."""
    rng = np.random.default_rng(seed)
    net = Network.random([n_in, 8, 8, n_act], rng)
    net = Network(net.weights, tuple(rng.normal(0.0, 0.3, v.shape) for v in net.biases))
    unsafe = UnsafeSet.from_forbidden_actions([int(rng.integers(n_act))], n_act)
    A, b, sl = bd.unsafe_rows(unsafe)
    lo = rng.uniform(-1, 0.5, (6, n_in))
    hi = lo + rng.uniform(0.01, 1.0, (6, n_in))
    count: dict = {}
    marg = bd._margins_chunk(net, lo, hi, A, b, sl, "crown", pairs=count)[0]
    plain = bd._margins_chunk(net, lo, hi, A, b, sl, "crown")[0]
    assert np.all((marg > 0) | ~(plain > 0))  # the pairs only ever add proofs (a box proved earlier skips a stage)
    for i in np.flatnonzero(np.all(marg > 0, axis=1)):
        X = lo[i] + rng.random((4000, n_in)) * (hi[i] - lo[i])
        assert not any(unsafe.contains(y) for y in net.forward(X))
        q = Query(Box(lo[i], hi[i]), unsafe, name="pairs")
        assert milp.decide(net, q).status is not Status.VIOLATED


def test_pair_margins_on_polytopes_of_one_row_are_not_computed():
    lam = np.ones((2, 1, 3))
    out = bd.pair_margins(lam, np.zeros((2, 1)), np.zeros((2, 3)), np.ones((2, 3)), np.zeros(1), [slice(0, 1)])
    assert np.all(np.isneginf(out))
