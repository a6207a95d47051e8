"""The linear-region walk (fearl.solvers.regions): a falsifier, one LP per activation pattern."""

import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fearl.box import Box
from fearl.nn.network import Network
from fearl.result import Status
from fearl.solvers import bab
from fearl.solvers import bounds as bd
from fearl.solvers.margin import pgd, scores
from fearl.solvers.query import Query
from fearl.solvers.regions import RegionWalk, _affine, pattern
from fearl.solvers.replay import replay
from fearl.spec.property import UnsafeSet


def _net(seed: int, sizes) -> Network:
    rng = np.random.default_rng(seed)
    net = Network.random(list(sizes), rng)
    return Network(net.weights, tuple(rng.normal(0.0, 1.0, b.shape) for b in net.biases))


def thin(seed: int = 0, d_s: int = 2, d_c: int = 8, eps: float = 0.01):
    """A FEARL-shaped query whose violation is thin (``bench_fearl_hard.py``'s "full thin", generated heads).

    A 2x32 head over ``d_s`` sensors (a 0.25 box) and the whole context box
    ``[-1, 1]^d_c``; the forbidden action's bias is shifted so that the most
    unsafe point a 256-start PGD finds is safe by ``eps``: the property is
    violated only deeper than that attack reaches.
    """
    rng = np.random.default_rng([seed, d_s, d_c])
    net = Network.random([d_s + d_c, 32, 32, 4], rng)
    net = Network(net.weights, tuple(rng.normal(0.0, 1.0, b.shape) for b in net.biases))
    rng = np.random.default_rng([seed, d_s, d_c, 0, 7])
    s_lo = rng.uniform(0, 0.75, d_s)
    lo, hi = np.concatenate([s_lo, -np.ones(d_c)]), np.concatenate([s_lo + 0.25, np.ones(d_c)])
    forbid = int(rng.integers(4))
    unsafe = UnsafeSet.from_forbidden_actions([forbid], 4)
    A, b, sl = bd.unsafe_rows(unsafe)
    X = lo + rng.random((2048, lo.size)) * (hi - lo)
    S, _ = scores(net, X, A, b, sl)
    Xp = pgd(net, X[np.argsort(S, kind="stable")[:256]], lo, hi, A, b, sl, 100)
    best = float(scores(net, Xp, A, b, sl)[0].min())
    bs = [np.array(v) for v in net.biases]
    bs[-1][forbid] += best - eps
    return Network(net.weights, tuple(bs)), Query(Box(lo, hi), unsafe, name="thin", d_s=d_s)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 6), st.integers(1, 3))
def test_the_affine_map_is_the_network_on_its_region(seed, n_in, depth):
    net = _net(seed, [n_in] + [7] * depth + [3])
    x = np.random.default_rng(seed).uniform(-1, 1, n_in)
    maps = _affine(net, pattern(net, x))
    h = x
    for k, (w, b) in enumerate(zip(net.weights, net.biases)):
        z = w @ h + b
        Z, z0 = maps[k]
        assert np.allclose(Z @ x + z0, z, rtol=1e-9, atol=1e-9)
        h = np.maximum(z, 0.0)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 5), st.integers(2, 4))
def test_every_point_the_walk_returns_is_in_the_box_and_replays_as_a_violation(seed, n_in, n_act):
    """Soundness of the candidates: the walk returns nothing that the canonical replay does not confirm."""
    rng = np.random.default_rng(seed)
    net = _net(seed, [n_in, 8, 8, n_act])
    lo = rng.uniform(-1, 0, n_in)
    hi = lo + rng.uniform(0.0, 1.0, n_in)
    unsafe = UnsafeSet.from_forbidden_actions([int(rng.integers(n_act))], n_act)
    q = Query(Box(lo, hi), unsafe, name="h")
    A, b, sl = bd.unsafe_rows(unsafe)
    X = lo + rng.random((16, n_in)) * (hi - lo)
    S, _ = scores(net, X, A, b, sl)
    walk = RegionWalk(net, lo, hi, A, b, sl, max_lps=8)
    walk.offer(X, S, 4)
    P = walk.run(8)
    assert walk.lps <= 8
    for x in P:
        assert np.all(x >= lo) and np.all(x <= hi)
        cex, why = replay(net, q, x)
        assert cex is not None, why
    if bd.prove_safe(net, lo, hi, unsafe)[0]:
        assert P.shape[0] == 0


def test_the_region_lp_goes_to_the_regions_most_unsafe_point():
    """Within the start's own region the LP optimum is at least as unsafe as the start."""
    net, q = thin()
    A, b, sl = bd.unsafe_rows(q.unsafe)
    rng = np.random.default_rng(3)
    for x in q.box.lo + rng.random((5, q.box.dim)) * (q.box.hi - q.box.lo):
        walk = RegionWalk(net, q.box.lo, q.box.hi, A, b, sl)
        xs, t = walk._solve(pattern(net, x), 0)
        assert xs is not None
        assert t <= scores(net, x[None], A, b, sl)[0][0] + 1e-9
        if _same_region(net, x, xs):
            assert abs(scores(net, xs[None], A, b, sl)[0][0] - t) < 1e-6


def _same_region(net, x, y) -> bool:
    return all(np.array_equal(p, r) for p, r in zip(pattern(net, x), pattern(net, y)))


def test_exact_finds_a_thin_violation_at_the_root_by_the_walk():
    """Before the walk, ``exact`` needed 43,003 nodes (6.6 s, the raced MILP answered) for this query of
    ``bench_fearl_hard.py``; the search alone took 11.6 s.  The walk from the root attack's points finds
    the violation in one LP, at the root, before the root is bounded."""
    net, q = thin()
    off = bab.decide(net, q, config={"portfolio": False, "region_lps": 0}, deadline=time.perf_counter() + 1.0)
    assert off.status is not Status.VIOLATED  # the search alone does not find it in a second
    r = bab.decide(net, q, config={"portfolio": False}, deadline=time.perf_counter() + 30)
    assert r.status is Status.VIOLATED and r.stats["nodes"] == 0 and r.stats["region_lps"] == 1  # before any bounding
    assert replay(net, q, r.counterexample.x)[0] is not None
    again = bab.decide(net, q, config={"portfolio": False}, deadline=time.perf_counter() + 30)
    assert again.counterexample.x.tobytes() == r.counterexample.x.tobytes()  # same seed, same witness


def test_the_walk_stops_at_its_lp_cap():
    net, q = thin()
    A, b, sl = bd.unsafe_rows(q.unsafe)
    walk = RegionWalk(net, q.box.lo, q.box.hi, A, b, sl, max_lps=3, patience=100)
    X = q.box.lo + np.random.default_rng(0).random((64, q.box.dim)) * (q.box.hi - q.box.lo)
    walk.offer(X, np.zeros(64), 16)  # all equal: the walk cannot know which is best
    for _ in range(5):
        walk.run(2)
    assert walk.lps <= 3 and walk.spent


def test_on_a_property_that_holds_the_walk_spends_lps_by_log_nodes():
    """The schedule ``1 + floor(2 log2(1 + nodes / region_nodes))`` bounds what a proof pays for the walk."""
    net, q = thin(eps=0.3)  # safe by 0.3 at the attack's best point: here the property holds
    r = bab.decide(net, q, config={"portfolio": False}, deadline=time.perf_counter() + 60)
    assert r.status is Status.HOLDS
    n = r.stats["nodes"]
    assert 1 <= r.stats["region_lps"] <= min(32, 1 + int(2 * np.log2(1 + n / 64)))


def test_region_config_is_checked():
    from fearl.solvers.configs import BabConfig

    with pytest.raises(ValueError):
        BabConfig(region_lps=-1)
    with pytest.raises(ValueError):
        BabConfig(region_nodes=0)


def test_a_network_too_large_to_walk_is_not_walked():
    from fearl.solvers import regions

    net = _net(0, [400, 400, 300, 3])  # 700 neurons x 401 coefficients > MAX_ENTRIES
    A, b, sl = bd.unsafe_rows(UnsafeSet.from_forbidden_actions([0], 3))
    walk = RegionWalk(net, -np.ones(400), np.ones(400), A, b, sl)
    assert sum(net.hidden_sizes) * 401 > regions.MAX_ENTRIES and walk.spent
    walk.offer(np.zeros((1, 400)), np.zeros(1))
    assert walk.run(5).shape == (0, 400) and walk.lps == 0


def test_degenerate_boxes_and_affine_networks_are_walked():
    """A point box (every side 0) and a network without hidden layers: the LP still solves, or the walk ends."""
    unsafe = UnsafeSet.from_forbidden_actions([1], 2)
    A, b, sl = bd.unsafe_rows(unsafe)
    lin = Network.from_layers([(np.array([[1.0, 0.0], [0.0, 1.0]]), np.zeros(2))])  # y = x: action 1 iff x1 >= x0
    walk = RegionWalk(lin, np.zeros(2), np.array([1.0, 0.2]), A, b, sl)
    walk.offer(np.array([[0.9, 0.1]]), np.array([0.8]))
    P = walk.run(4)
    assert P.shape[0] == 1 and P[0, 1] >= P[0, 0]  # the one region's LP goes straight to x1 >= x0
    net = _net(1, [3, 6, 2])
    x = np.array([0.2, -0.1, 0.4])
    walk = RegionWalk(net, x, x, A, b, sl)
    walk.offer(x[None], np.zeros(1))
    walk.run(4)
    assert walk.lps <= 1
