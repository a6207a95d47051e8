"""Falsifier: search for a replayed counterexample (never a proof of anything).

Candidates are the box centre, box corners, uniform samples, then a
projected sign-gradient attack (PGD) on the margin of the *most violated*
unsafe polytope.  The margin of polytope ``k`` at ``x`` is
``max_i (A_k,i f(x) - b_k,i)`` (``<= 0``: ``f(x)`` is inside, i.e. unsafe);
the net is piecewise linear so its gradient is one backward matrix pass per
point.  Everything is batched numpy; only witnesses that pass
:func:`fearl.solvers.replay.replay` are returned.
"""

from __future__ import annotations

import numpy as np

from fearl.nn.network import Network
from fearl.result import Counterexample
from fearl.solvers.query import Query
from fearl.solvers.replay import replay


def _stack(query_or_unsafe):
    from fearl.solvers.bounds import _rows

    unsafe = getattr(query_or_unsafe, "unsafe", query_or_unsafe)
    return _rows(unsafe)


def scores(net: Network, X: np.ndarray, A: np.ndarray, b: np.ndarray, sl: list[slice]):
    """Unsafe score of points ``X`` ``(P, n_in)``: ``min_k margin_k`` (``<= 0``: unsafe).

    Returns ``(score (P,), row (P,))`` where ``row`` is the stacked row index
    attaining the max of the minimising polytope (``-1`` for a row-less one).
    """
    Y = net.forward(X)
    R = Y @ A.T - b if A.shape[0] else np.zeros((X.shape[0], 0))
    P = X.shape[0]
    best = np.full(P, np.inf)
    row = np.full(P, -1, dtype=np.int64)
    for s in sl:
        if s.stop == s.start:  # every output is unsafe
            m = np.full(P, -np.inf)
            r = np.full(P, -1, dtype=np.int64)
        else:
            r = s.start + np.argmax(R[:, s], axis=1)
            m = R[np.arange(P), r]
        better = m < best
        best = np.where(better, m, best)
        row = np.where(better, r, row)
    return best, row


def gradients(net: Network, X: np.ndarray, C: np.ndarray) -> np.ndarray:
    """``d (C_p f(x_p)) / d x_p`` for points ``X (P, n_in)`` and rows ``C (P, n_out)``."""
    masks = [p > 0.0 for p in net.pre_activations(X)[:-1]]
    g = C @ net.weights[-1]
    for j in range(net.n_layers - 2, -1, -1):
        g = (g * masks[j]) @ net.weights[j]
    return g


def _corners(lo: np.ndarray, hi: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    n = lo.size
    if k <= 0:
        return np.zeros((0, n))
    if n <= 12 and 2**n <= k:
        bits = ((np.arange(2**n)[:, None] >> np.arange(n)) & 1).astype(bool)
    else:
        bits = rng.random((k, n)) < 0.5
    return np.where(bits, hi, lo)


def pgd(net: Network, X: np.ndarray, lo: np.ndarray, hi: np.ndarray, A, b, sl, steps: int) -> np.ndarray:
    """Sign-gradient descent on the unsafe score, projected into each point's box.

    ``lo``/``hi`` are ``(n_in,)`` or per point ``(P, n_in)``.  Step sizes go
    from 10% to 0.5% of the box width (geometric).
    """
    if steps <= 0 or X.shape[0] == 0 or A.shape[0] == 0:
        return X
    width = hi - lo
    alphas = np.geomspace(0.1, 0.005, steps)
    best_x = X.copy()
    best_s, _ = scores(net, X, A, b, sl)
    for a in alphas:
        _, row = scores(net, X, A, b, sl)
        C = A[np.maximum(row, 0)]
        g = gradients(net, X, C)
        X = np.clip(X - a * width * np.sign(g), lo, hi)
        s, _ = scores(net, X, A, b, sl)
        imp = s < best_s
        best_x[imp] = X[imp]
        best_s[imp] = s[imp]
    return best_x


def _first_replayed(net, query, X, s) -> Counterexample | None:
    for i in np.argsort(s, kind="stable"):
        if s[i] > 0:
            break
        cex, _ = replay(net, query, X[i])
        if cex is not None:
            return cex
    return None


def falsify(
    net: Network,
    query: Query,
    *,
    rng: np.random.Generator,
    n_samples: int = 256,
    pgd_steps: int = 30,
    batch: int = 4096,
    max_corners: int = 64,
    pgd_starts: int = 16,
    config=None,
) -> Counterexample | None:
    """Look for an input of ``query.box`` whose output is unsafe.

    Args:
        net: the network.
        query: box and unsafe set.
        rng: randomness (same generator state, same result).
        n_samples: uniform samples.
        pgd_steps: PGD steps from the ``pgd_starts`` best candidates.
        batch: points evaluated per vectorised batch.
        max_corners: random corners (all corners when ``2**n_in <= max_corners``).
        pgd_starts: number of PGD starting points.
        config: a :class:`fearl.solvers.configs.FalsifyConfig` (or mapping);
            when given, its values replace the keyword arguments above.

    Returns:
        A replayed :class:`~fearl.result.Counterexample`, or ``None`` (which
        proves nothing).
    """
    from fearl.solvers.bounds import single_blas

    if config is not None:
        from fearl.solvers.configs import FalsifyConfig, resolve

        c = resolve(FalsifyConfig, config, "falsify")
        n_samples, pgd_steps, batch, max_corners, pgd_starts = c.n_samples, c.pgd_steps, c.batch, c.max_corners, c.pgd_starts
    with single_blas():
        return _falsify(net, query, rng, n_samples, pgd_steps, batch, max_corners, pgd_starts)


def _falsify(net, query, rng, n_samples, pgd_steps, batch, max_corners, pgd_starts):
    box = query.box
    lo, hi = box.lo, box.hi
    if box.is_empty or not query.polytopes:
        return None
    A, b, sl = _stack(query)
    cands = [0.5 * (lo + hi)[None], _corners(lo, hi, max_corners, rng)]
    if n_samples > 0:
        cands.append(lo + rng.random((n_samples, lo.size)) * (hi - lo))
    X = np.vstack(cands)
    S = np.concatenate([scores(net, X[i : i + batch], A, b, sl)[0] for i in range(0, X.shape[0], batch)])
    cex = _first_replayed(net, query, X, S)
    if cex is not None or pgd_steps <= 0 or pgd_starts <= 0:
        return cex
    start = X[np.argsort(S, kind="stable")[:pgd_starts]]
    Xp = pgd(net, start, lo, hi, A, b, sl, pgd_steps)
    Sp, _ = scores(net, Xp, A, b, sl)
    return _first_replayed(net, query, Xp, Sp)
