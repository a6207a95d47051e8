"""The unsafe margin, its gradient and PGD on it: the one implementation.

Used by the falsifier (:mod:`fearl.solvers.falsify`), the branch and bound
(:mod:`fearl.solvers.bab`), enumeration and the for-all-z point decisions
(:mod:`fearl.certify.forall_z`).

The margin of unsafe polytope ``k`` at ``x`` is ``max_i (A_k,i f(x) - b_k,i)``
(``<= 0``: ``f(x)`` is inside, i.e. unsafe); a polytope without rows is the
whole output space (margin ``-inf``).  The *score* of ``x`` is the smallest
margin over the polytopes.

**Fast and sign-exact.**  The canonical :meth:`fearl.nn.network.Network.forward`
is batch-invariant but avoids BLAS (~15x slower on a 66-32-32-4 head).  Here
the batch is first evaluated with BLAS (:func:`fast_forward`) together with a
rigorous bound on how far that evaluation can be from the canonical one
(forward error analysis, below).  Every point whose fast score is within that
bound of 0 is re-evaluated with the canonical forward.  So the *sign* of a
score (``<= 0`` or not) is always the one the canonical forward gives: a
violation the canonical forward sees is never lost, and no point counts as
unsafe unless the canonical forward says so.  Witnesses are still replayed
(:func:`fearl.solvers.replay.replay`) before anyone reports them.

Error bound: for any summation order (BLAS blocking, FMA), a float64 affine map
satisfies ``|fl(W h + b) - (W h + b)| <= g (|W| |h| + |b|)`` with
``g = gamma_{n+2} = (n+2) u / (1 - (n+2) u)``, ``u = 2^-53``, ``n`` inputs.
Both evaluations (fast ``F``, canonical ``C``) are within ``e_j`` of the real
layer ``j``, with ``e_0 = 0`` and
``e_{j+1} = |W| e_j + g (|W| (|F_j| + 2 e_j) + |b|)`` (``|C_j| <= |F_j| + 2 e_j``;
ReLU is 1-Lipschitz), so ``|F - C| <= 2 e_L`` at the output; the rows
``A y - b`` add ``|A| 2 e_L`` and their own rounding.  The bound is computed in
float64 and then doubled, which covers its own rounding.
"""

from __future__ import annotations

import numpy as np

from fearl.nn.network import Network
from fearl.result import Counterexample
from fearl.solvers.query import Query
from fearl.solvers.replay import replay

_U = 2.0**-53


def _gamma(n: int) -> float:
    return (n + 2) * _U / (1.0 - (n + 2) * _U)


def fast_pre_activations(net: Network, X: np.ndarray, *, with_error: bool = False):
    """BLAS pre-activations of every layer for a batch ``X (P, n_in)`` (NOT batch-invariant).

    Returns the list of pre-activations (the last is the output) and, with
    ``with_error``, ``E (P, n_out)``: ``|output - Network.forward(X)| <= E``
    elementwise (see the module docstring).  Non-finite values give a
    non-finite ``E`` (the caller then falls back to the canonical forward).
    """
    h = np.asarray(X, dtype=np.float64)
    e = np.zeros_like(h) if with_error else None
    out = []
    last = net.n_layers - 1
    with np.errstate(over="ignore", invalid="ignore"):
        for i, (w, b) in enumerate(zip(net.weights, net.biases)):
            z = h @ w.T + b
            if with_error:
                g = _gamma(w.shape[1])
                e = np.abs(w) @ ((1.0 + 2.0 * g) * e + g * np.abs(h)).T
                e = e.T + g * np.abs(b)
            out.append(z)
            h = np.maximum(z, 0.0) if i < last else z
    if with_error:
        return out, e
    return out


def fast_forward(net: Network, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(Y, E)``: BLAS outputs of ``X`` and the bound ``|Y - Network.forward(X)| <= E``."""
    pre, e = fast_pre_activations(net, X, with_error=True)
    return pre[-1], e


def _score_rows(Y: np.ndarray, A: np.ndarray, b: np.ndarray, sl: list[slice]):
    R = Y @ A.T - b if A.shape[0] else np.zeros((Y.shape[0], 0))
    P = Y.shape[0]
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


def scores(net: Network, X: np.ndarray, A: np.ndarray, b: np.ndarray, sl: list[slice]):
    """Unsafe score of points ``X`` ``(P, n_in)``: ``min_k margin_k`` (``<= 0``: unsafe).

    Sign-exact: ``score <= 0`` exactly where the canonical float64 forward
    gives ``<= 0`` (points near 0 are re-evaluated canonically; the values of
    the others are BLAS values within a tiny bound of the canonical ones).

    Returns ``(score (P,), row (P,))`` where ``row`` is the stacked row index
    attaining the max of the minimising polytope (``-1`` for a row-less one).
    """
    X = np.asarray(X, dtype=np.float64)
    if X.shape[0] == 0:
        return np.zeros(0), np.zeros(0, dtype=np.int64)
    Y, E = fast_forward(net, X)
    with np.errstate(over="ignore", invalid="ignore"):
        best, row = _score_rows(Y, A, b, sl)
        if A.shape[0]:
            aA = np.abs(A)
            m = A.shape[1] + 2
            gr = m * _U / (1.0 - m * _U)
            # |R_fast - R_canonical| per row: propagated output error + both rows' rounding
            slack_rows = aA @ (2.0 * E).T + 2.0 * gr * (aA @ (np.abs(Y) + 2.0 * E).T + np.abs(b)[:, None])
            slack = 2.0 * np.max(slack_rows, axis=0)
        else:
            slack = np.zeros(X.shape[0])
        near = ~(np.abs(best) > slack)  # also every non-finite case
        near &= ~np.isneginf(best) | ~np.isfinite(Y).all(axis=1)
    if np.any(near):
        idx = np.flatnonzero(near)
        bc, rc = _score_rows(net.forward(X[idx]), A, b, sl)
        best[idx] = bc
        row[idx] = rc
    return best, row


def unsafe_margin(net: Network, X: np.ndarray, unsafe) -> np.ndarray:
    """:func:`scores` of ``X`` for an :class:`~fearl.spec.property.UnsafeSet` (``<= 0`` iff unsafe, sign-exact)."""
    from fearl.solvers.bounds import unsafe_rows

    A, b, sl = unsafe_rows(unsafe)
    return scores(net, X, A, b, sl)[0]


def gradients(net: Network, X: np.ndarray, C: np.ndarray) -> np.ndarray:
    """``d (C_p f(x_p)) / d x_p`` for points ``X (P, n_in)`` and rows ``C (P, n_out)``.

    The activation pattern comes from the BLAS forward (a search direction,
    never a decision).
    """
    return _backprop(net, fast_pre_activations(net, X), C)


def _backprop(net: Network, pre: list[np.ndarray], C: np.ndarray) -> np.ndarray:
    """``d (C_p f(x_p)) / d x_p`` through the activation pattern of the pre-activations ``pre``."""
    g = C @ net.weights[-1]
    for j in range(net.n_layers - 2, -1, -1):
        g = (g * (pre[j] > 0.0)) @ net.weights[j]
    return g


def margin_and_grad(net: Network, X: np.ndarray, A: np.ndarray, b: np.ndarray, sl: list[slice]):
    """``(score (P,), d score / d x (P, n_in))``; the gradient of a row-less polytope's score is 0."""
    s, row = scores(net, X, A, b, sl)
    if A.shape[0] == 0:
        return s, np.zeros_like(X)
    C = A[np.maximum(row, 0)] * (row >= 0)[:, None]
    return s, gradients(net, X, C)


def _search_step(net: Network, X: np.ndarray, A: np.ndarray, b: np.ndarray, sl: list[slice]):
    """``(score, gradient)`` for PGD from ONE BLAS forward: a search direction, never a decision.

    Unlike :func:`margin_and_grad` the scores are plain BLAS values (no error
    bound, no canonical re-evaluation near 0) and the activation pattern of
    the gradient is the same forward's; PGD only uses them to move and to keep
    each trajectory's best point, and its callers re-score what it returns
    with :func:`scores` and replay any witness.  About half the work per step.
    """
    with np.errstate(over="ignore", invalid="ignore"):
        pre = fast_pre_activations(net, X)
        s, row = _score_rows(pre[-1], A, b, sl)
        g = _backprop(net, pre, A[np.maximum(row, 0)] * (row >= 0)[:, None])
    return s, g


def pgd(net: Network, X: np.ndarray, lo: np.ndarray, hi: np.ndarray, A, b, sl, steps: int,
        stop=None, until_unsafe: bool = False) -> np.ndarray:
    """Sign-gradient descent on the unsafe score, projected into each point's box.

    ``lo``/``hi`` are ``(n_in,)`` or per point ``(P, n_in)``.  Step sizes go
    from 10% to 0.5% of the box width (geometric).  Returns the best point of
    each trajectory, by BLAS scores (:func:`_search_step`: callers re-score
    the points with :func:`scores` and replay a witness before using it).
    ``stop``: optional callable checked before every step; when it returns
    true the search ends early (with the best points so far).
    ``until_unsafe``: also end as soon as some trajectory has an unsafe score
    (``< 0``): a search that needs one witness has it (the caller replays it).
    """
    if steps <= 0 or X.shape[0] == 0 or A.shape[0] == 0:
        return X
    width = hi - lo
    alphas = np.geomspace(0.1, 0.005, steps)
    best_x = X.copy()
    s, g = _search_step(net, X, A, b, sl)
    best_s = s.copy()
    for a in alphas:
        if (stop is not None and stop()) or (until_unsafe and best_s.min() < 0.0):
            break
        X = np.clip(X - a * width * np.sign(g), lo, hi)
        s, g = _search_step(net, X, A, b, sl)
        imp = s < best_s
        best_x[imp] = X[imp]
        best_s[imp] = s[imp]
    return best_x


def first_replayed(net: Network, query: Query, X: np.ndarray, s: np.ndarray) -> Counterexample | None:
    """The first point of ``X`` (by increasing score ``s``) whose float64 replay is a violation."""
    for i in np.argsort(s, kind="stable"):
        if s[i] > 0:
            break
        cex, _ = replay(net, query, X[i])
        if cex is not None:
            return cex
    return None
