"""The one margin / gradient / PGD implementation (fearl.solvers.margin)."""

import numpy as np
import pytest

from fearl.certify import forall_z
from fearl.nn.network import Network
from fearl.solvers import margin
from fearl.spec.property import Polytope, UnsafeSet


def _blas_outputs(net, X):
    h = X
    for i, (w, b) in enumerate(zip(net.weights, net.biases)):
        h = h @ w.T + b
        if i < net.n_layers - 1:
            h = np.maximum(h, 0.0)
    return h


def _wild_net(seed, n_in=9, width=33):
    """Weights over 12 orders of magnitude and cancelling neurons: large BLAS-vs-index-order differences."""
    rng = np.random.default_rng(seed)
    sizes = [n_in, width, width, 3]
    layers = []
    for a, b in zip(sizes[:-1], sizes[1:]):
        w = rng.normal(size=(b, a)) * 10.0 ** rng.uniform(-6, 6, size=(b, a))
        layers.append((w, rng.normal(size=b) * 10.0 ** rng.uniform(-3, 3, size=b)))
    return Network.from_layers(layers)


@pytest.mark.parametrize("seed", range(6))
def test_fast_forward_error_bound_covers_the_canonical_forward(seed):
    net = _wild_net(seed)
    X = np.random.default_rng(seed).uniform(-2, 2, (700, net.input_dim))
    Y, E = margin.fast_forward(net, X)
    C = net.forward(X)
    assert np.all(np.abs(Y - C) <= E)
    assert np.any(Y != C)  # the two evaluations do differ: the bound is doing work


def test_scores_are_sign_exact_where_blas_and_canonical_disagree():
    """A point exactly on the unsafe boundary in the canonical forward, but off it in BLAS.

    A BLAS-only score calls it safe (> 0); the screened score must re-evaluate
    it canonically and call it unsafe (ties are unsafe).
    """
    found = 0
    for seed in range(20):
        net = _wild_net(seed)
        X = np.random.default_rng(100 + seed).uniform(-2, 2, (400, net.input_dim))
        C, F = net.forward(X), _blas_outputs(net, X)
        ii, jj = np.nonzero(F > C)
        if ii.size == 0:
            continue
        i, j = int(ii[0]), int(jj[0])
        A = np.zeros((1, 3))
        A[0, j] = 1.0
        b = np.array([C[i, j]])  # unsafe: y_j <= (canonical y_j), met with equality by the canonical forward
        sl = [slice(0, 1)]
        assert (F[i] @ A.T - b)[0] > 0  # BLAS alone would miss this violation
        s, row = margin.scores(net, X[i : i + 1], A, b, sl)
        assert s[0] <= 0 and row[0] == 0
        # and in a batch: same verdict for every point as the canonical forward
        S, _ = margin.scores(net, X, A, b, sl)
        assert np.array_equal(S <= 0, (C @ A.T - b)[:, 0] <= 0)
        found += 1
    assert found >= 5


def test_empty_polytope_is_unsafe_in_margin_and_gradient_alike():
    """Issue 9 item 4: the for-all-z PGD margin skipped row-less (everything unsafe) polytopes."""
    net = Network.random([3, 6, 3], 0)
    u = UnsafeSet((Polytope(np.zeros((0, 3)), np.zeros(0)), UnsafeSet.from_forbidden_actions([0], 3).polytopes[0]), 3)
    x = np.random.default_rng(0).uniform(-1, 1, (5, 3))
    m, g = forall_z._margin_and_grad(net, x, u)
    assert np.all(np.isneginf(m)) and np.array_equal(m, forall_z.unsafe_margin(net, x, u))
    assert np.all(np.isfinite(g))


def test_gradient_matches_finite_differences_of_the_score():
    net = Network.random([4, 7, 7, 3], 3)
    A, b = np.array([[1.0, -1.0, 0.0], [0.0, 1.0, -1.0]]), np.array([0.1, -0.2])
    sl = [slice(0, 2)]
    X = np.random.default_rng(2).uniform(-1, 1, (8, 4))
    s, g = margin.margin_and_grad(net, X, A, b, sl)
    h = 1e-6
    for k in range(4):
        d = np.zeros(4)
        d[k] = h
        fd = (margin.scores(net, X + d, A, b, sl)[0] - margin.scores(net, X - d, A, b, sl)[0]) / (2 * h)
        ok = np.abs(fd - g[:, k]) <= 1e-4 * (1 + np.abs(fd))
        assert ok.mean() >= 0.75  # away from kinks


@pytest.mark.parametrize("seed", range(4))
def test_pgd_search_step_is_margin_and_grad_from_one_forward(seed):
    """PGD's step (one BLAS forward for score and gradient) moves as the sign-exact pair would."""
    net = Network.random([5, 16, 16, 4], seed)
    unsafe = UnsafeSet.from_forbidden_actions([seed % 4], 4)
    from fearl.solvers.bounds import unsafe_rows

    A, b, sl = unsafe_rows(unsafe)
    X = np.random.default_rng(seed).uniform(-1, 1, (64, 5))
    s_fast, g_fast = margin._search_step(net, X, A, b, sl)
    s, g = margin.margin_and_grad(net, X, A, b, sl)
    assert np.allclose(s_fast, s, rtol=0, atol=1e-12)
    assert np.array_equal(g_fast, g)  # same activation pattern, same rows: the same products


def test_pgd_returns_points_whose_exact_scores_the_caller_rechecks():
    """The best point PGD keeps is chosen by BLAS scores; re-scored sign-exactly it is still unsafe."""
    net = Network.random([3, 12, 12, 3], 5)
    unsafe = UnsafeSet.from_forbidden_actions([1], 3)
    from fearl.solvers.bounds import unsafe_rows

    A, b, sl = unsafe_rows(unsafe)
    rng = np.random.default_rng(0)
    lo, hi = -np.ones(3), np.ones(3)
    X = rng.uniform(lo, hi, (32, 3))
    Xp = margin.pgd(net, X, lo, hi, A, b, sl, 40)
    s0, s1 = margin.scores(net, X, A, b, sl)[0], margin.scores(net, Xp, A, b, sl)[0]
    assert np.all(s1 <= s0 + 1e-12) and np.all((Xp >= lo) & (Xp <= hi))
    assert s1.min() < 0.0  # the attack reaches the unsafe side on this net
