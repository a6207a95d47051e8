"""The falsifier (fearl.solvers.falsify)."""

import numpy as np

from fearl.box import Box
from fearl.nn.network import Network
from fearl.solvers import milp
from fearl.solvers.falsify import falsify, gradients
from fearl.solvers.query import Query
from fearl.result import Status
from fearl.spec.property import UnsafeSet

FORB0 = UnsafeSet.from_forbidden_actions([0], 2)


def needle(d=4, c=0.3, r=0.05):
    """y0 = r - sum_i |x_i - c|, y1 = 0: action 0 wins only in a tiny L1 ball around (c, ..., c)."""
    I = np.eye(d)
    W0 = np.vstack([I, -I])
    b0 = np.concatenate([-c * np.ones(d), c * np.ones(d)])
    W1 = np.vstack([-np.ones(2 * d), np.zeros(2 * d)])
    return Network.from_layers([(W0, b0), (W1, np.array([r, 0.0]))])


def test_finds_replayed_witness_on_easy_case():
    net = Network.random([3, 8, 8, 3], 2)
    q = Query(Box(-np.ones(3), np.ones(3)), UnsafeSet.from_forbidden_actions([0, 1, 2], 3))
    cex = falsify(net, q, rng=np.random.default_rng(0))
    assert cex is not None and q.box.contains(cex.x) and q.unsafe.contains(net.forward(cex.x))


def test_pgd_finds_needle_sampling_misses():
    net = needle()
    q = Query(Box(np.zeros(4), np.ones(4)), FORB0)
    assert falsify(net, q, rng=np.random.default_rng(0), n_samples=64, pgd_steps=0) is None
    cex = falsify(net, q, rng=np.random.default_rng(0), n_samples=64, pgd_steps=40)
    assert cex is not None
    assert np.abs(cex.x - 0.3).sum() <= 0.05 + 1e-12


def test_none_on_safe_query_and_deterministic():
    net = Network.random([3, 8, 8, 3], 4)
    for seed in range(30):
        rng = np.random.default_rng(seed)
        lo = rng.uniform(-1, 0.8, 3)
        q = Query(Box(lo, lo + 0.2), UnsafeSet.from_forbidden_actions([seed % 3], 3))
        a = falsify(net, q, rng=np.random.default_rng(seed), n_samples=128)
        b = falsify(net, q, rng=np.random.default_rng(seed), n_samples=128)
        assert (a is None) == (b is None)
        if a is not None:
            assert a.x.tobytes() == b.x.tobytes()
            assert milp.decide(net, q).status is Status.VIOLATED
        elif milp.decide(net, q).status is Status.HOLDS:
            assert a is None


def test_gradients_match_finite_differences():
    rng = np.random.default_rng(1)
    net = Network.random([5, 7, 7, 3], 1)
    X = rng.uniform(-1, 1, (10, 5))
    C = rng.normal(size=(10, 3))
    g = gradients(net, X, C)
    h = 1e-6
    for i in range(5):
        e = np.zeros(5)
        e[i] = h
        fd = ((net.forward(X + e) - net.forward(X - e)) * C).sum(1) / (2 * h)
        np.testing.assert_allclose(g[:, i], fd, atol=1e-5)


def test_empty_box_gives_none():
    net = needle()
    assert falsify(net, Query(Box(np.ones(4), np.zeros(4)), FORB0), rng=np.random.default_rng(0)) is None


def test_config_object_and_mapping():
    import pytest

    from fearl.errors import ConfigError
    from fearl.solvers.configs import FalsifyConfig

    net = needle()
    q = Query(Box(np.zeros(4), np.ones(4)), FORB0)
    assert falsify(net, q, rng=np.random.default_rng(0), config=FalsifyConfig(n_samples=64, pgd_steps=0)) is None
    assert falsify(net, q, rng=np.random.default_rng(0), config={"n_samples": 64, "pgd_steps": 40}) is not None
    with pytest.raises(ConfigError):
        falsify(net, q, rng=np.random.default_rng(0), config={"samples": 3})


def test_pgd_until_unsafe_stops_at_the_first_unsafe_trajectory(monkeypatch):
    from fearl.solvers import margin
    from fearl.solvers.bounds import unsafe_rows

    net = needle()
    A, b, sl = unsafe_rows(FORB0)
    lo, hi = np.zeros(4), np.ones(4)
    start = np.full((4, 4), 0.6)
    calls = []
    real = margin._search_step
    monkeypatch.setattr(margin, "_search_step", lambda *a: calls.append(1) or real(*a))
    full = margin.pgd(net, start, lo, hi, A, b, sl, 40)
    n_full = len(calls)
    calls.clear()
    early = margin.pgd(net, start, lo, hi, A, b, sl, 40, until_unsafe=True)
    s_early, _ = margin.scores(net, early, A, b, sl)
    assert s_early.min() < 0.0  # it still returns an unsafe point ...
    assert len(calls) < n_full  # ... after fewer steps
    assert margin.scores(net, full, A, b, sl)[0].min() < 0.0


def _face_strip_net():
    """Forbidden action 0 wins iff ``1e6 x0 + |x1 - 0.5| <= 0.1`` on ``[0, 1]^4``: a slab ``x0 <= 1e-7`` on the
    face ``x0 = 0``, away from every corner (``|x1 - 0.5| = 0.5`` there) and far too thin for uniform samples."""
    W0 = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, -1.0, 0, 0]])
    b0 = np.array([0.0, -0.5, 0.5])
    W1 = np.array([[-1e6, -1.0, -1.0], [0.0, 0.0, 0.0]])
    b1 = np.array([0.1, 0.0])
    net = Network([W0, W1], [b0, b1])
    return net, Query(Box(np.zeros(4), np.ones(4)), UnsafeSet.from_forbidden_actions([0], 2))


def test_face_samples_lie_in_the_box_and_on_faces_as_asked():
    from fearl.solvers.falsify import face_samples

    lo, hi = np.array([-1.0, 0.0, 2.0]), np.array([1.0, 0.5, 2.0])
    rng = np.random.default_rng(0)
    X = face_samples(lo, hi, 4000, rng, pin=0.4)
    assert X.shape == (4000, 3) and np.all(X >= lo) and np.all(X <= hi)
    on = (X == lo) | (X == hi)
    assert 0.35 < on[:, :2].mean() < 0.45  # each coordinate on a face with chance 0.4
    assert np.all(np.isin(face_samples(lo, hi, 50, rng, pin=1.0)[:, 0], [-1.0, 1.0]))
    per = face_samples(np.zeros((5, 2)), np.arange(1.0, 11.0).reshape(5, 2), 5, rng)  # one box per point
    assert np.all(per >= 0) and np.all(per <= np.arange(1.0, 11.0).reshape(5, 2))
    a = face_samples(lo, hi, 7, np.random.default_rng(3))
    assert a.tobytes() == face_samples(lo, hi, 7, np.random.default_rng(3)).tobytes()  # same seed, same bytes


def test_a_violation_only_on_a_face_is_found_by_the_falsifier():
    """ACAS Xu 1_9 prop 7 in miniature: 1 in 3.5 M uniform points violated there, the corners none; the
    falsifier's face samples find such a witness at once (before: none, whatever the sample count)."""
    net, q = _face_strip_net()
    cex = falsify(net, q, rng=np.random.default_rng(0), n_samples=256, pgd_steps=0)
    assert cex is not None and cex.x[0] == 0.0 and abs(cex.x[1] - 0.5) <= 0.1
    assert falsify(net, q, rng=np.random.default_rng(0), n_samples=256, pgd_steps=0, face_pin=0.0) is None

