"""Sound, batched bound propagation for affine+ReLU networks (backend ``"bounds"``).

Three methods, all vectorised over ``B`` boxes (shape ``(B, n_in)`` corners):

* IBP -- interval arithmetic, layer by layer.
* CROWN-IBP -- interval bounds for the hidden layers, then one linear
  back-substitution (CROWN / DeepPoly relaxation) from the output.
* CROWN -- back-substitution for every hidden layer too, each result
  intersected with the IBP interval (neither dominates the other).

ReLU relaxation of an unstable neuron ``l < 0 < u``: upper line
``h <= u (z - l) / (u - l)``; lower line ``h >= a z`` with the adaptive slope
``a = 1`` if ``u > -l`` else ``0``.

Floating point soundness (docs/soundness.md): every computed bound is moved
outwards by ``rel * (1 + S)`` (``rel`` = :func:`fearl.solvers.numerics.round_rel`,
at least ``1e-11``) where ``S`` bounds the sum of absolute values of the terms
*before any cancellation*.  In the back-substitution this includes, for every
step, ``|Lambda_j| @ M_j`` where ``Lambda_j`` is the coefficient matrix over
layer ``j`` and ``M_j >= |W_j| |h_{j-1}| + |b_j|`` bounds the summed
magnitudes of that layer: the float64 product ``Lambda_j W_j`` may cancel
(``1e6 - 1e6``) to a tiny matrix whose round-off is still relative to
``|Lambda_j| |W_j|``.  The ReLU upper line's offset is rounded up so the line
stays above the ReLU at both ends.  A disjunct ``A y <= b`` is proved
infeasible only when some row's *sound* lower bound is strictly greater than
``b_i``, so ties (``A_i y == b_i``, e.g. equal action scores) are never
"proved" safe.  Boxes whose values could overflow
(:func:`fearl.solvers.numerics.box_magnitudes`) are never proved.
"""

from __future__ import annotations

import contextlib
import threading
import time
from typing import Literal

import numpy as np

from fearl.nn.network import Network
from fearl.parallel import TRANSIENT_THREAD
from fearl.result import SOUND, Result, Status
from fearl.solvers.numerics import MAX_MAGNITUDE, box_magnitudes, check_query, round_rel
from fearl.spec.property import UnsafeSet

#: Smallest relative outward rounding allowance (the per-network one is :func:`round_rel`).
ROUND_REL = 1e-11

Bounds = list[tuple[np.ndarray, np.ndarray]]
Method = Literal["ibp", "crown-ibp", "crown"]


_BLAS_CTL: list = []
_BLAS_LOCK = threading.Lock()
_BLAS_HELD: list = [0, None]  # [how many single_blas() blocks are open, in any thread; their limiter]


@contextlib.contextmanager
def single_blas():
    """Context manager: BLAS limited to one thread (restored on exit).

    The matrices here are small; with several BLAS threads on a shared
    machine a ``(4096, 27) @ (27, 32)`` product was measured at ~20 ms
    instead of ~0.2 ms (thread hand-off), so every public entry point runs
    under this.  Needs ``threadpoolctl``; a no-op without it.

    The limit is process-wide, so the blocks are counted across threads: the
    first to open sets it, the last to close restores it (separate
    ``threadpoolctl`` limiters restore in the wrong order when two threads
    interleave, leaving the process at the wrong thread count).  The raced
    MILP's thread (:mod:`fearl.solvers.portfolio`) leaves the setting to the
    search beside it: OpenBLAS 0.3.31 (numpy's) ignores a thread count set
    from a second thread once the first has set one (measured), so a limit
    opened there could not be restored.
    """
    if not _BLAS_CTL:
        try:
            import threadpoolctl

            _BLAS_CTL.append(threadpoolctl.ThreadpoolController())
        except Exception:  # optional dependency
            _BLAS_CTL.append(None)
    ctl = _BLAS_CTL[0]
    if ctl is None or threading.current_thread().name.startswith(TRANSIENT_THREAD):
        yield
        return
    with _BLAS_LOCK:
        if _BLAS_HELD[0] == 0:
            _BLAS_HELD[1] = ctl.limit(limits=1, user_api="blas")
        _BLAS_HELD[0] += 1
    try:
        yield
    finally:
        with _BLAS_LOCK:
            _BLAS_HELD[0] -= 1
            if _BLAS_HELD[0] == 0:
                _BLAS_HELD[1].restore_original_limits()
                _BLAS_HELD[1] = None


def _batch(lo, hi) -> tuple[np.ndarray, np.ndarray]:
    lo = np.atleast_2d(np.asarray(lo, dtype=np.float64))
    hi = np.atleast_2d(np.asarray(hi, dtype=np.float64))
    if lo.shape != hi.shape:
        raise ValueError(f"lo {lo.shape} and hi {hi.shape} differ in shape")
    return lo, hi


# --------------------------------------------------------------------------- IBP
def _ibp(net: Network, lo: np.ndarray, hi: np.ndarray) -> Bounds:
    out: Bounds = []
    l, u = lo, hi
    last = net.n_layers - 1
    for k, (w, b) in enumerate(zip(net.weights, net.biases)):
        c = 0.5 * (l + u)
        r = 0.5 * (u - l)
        wa = np.abs(w)
        mid = c @ w.T + b
        rad = r @ wa.T
        # |c| @ |W|^T + rad <= max_i(|c_i| + r_i) * rowsum|W|: a cheap bound on the summed magnitudes
        big = np.max(np.abs(c) + r, axis=1, keepdims=True)
        slack = round_rel(net) * (1.0 + big * wa.sum(axis=1) + np.abs(b))
        zl, zu = mid - rad - slack, mid + rad + slack
        out.append((zl, zu))
        if k < last:
            l, u = np.maximum(zl, 0.0), np.maximum(zu, 0.0)
    return out


def interval_bounds(net: Network, lo, hi, *, chunk: int = 8192) -> Bounds:
    """Sound interval (IBP) bounds of every layer's pre-activation.

    Args:
        net: the network.
        lo, hi: box corners, shape ``(B, n_in)`` (or ``(n_in,)``).
        chunk: boxes per vectorised chunk.

    Returns:
        One ``(l, u)`` pair per layer (hidden layers, then the output), each
        of shape ``(B, n_k)``: ``l <= W_k h + b_k <= u`` for every input in
        the box.
    """
    lo, hi = _batch(lo, hi)
    return _guarded(net, lo, hi, lambda l, h: _cat([_ibp(net, l[i : i + chunk], h[i : i + chunk])
                                                    for i in range(0, l.shape[0], chunk)], net.n_layers))


def _guarded(net: Network, lo: np.ndarray, hi: np.ndarray, compute) -> Bounds:
    """``compute(lo, hi)`` on the boxes whose values stay in range; ``(-inf, inf)`` bounds for the others."""
    fine = box_magnitudes(net, lo, hi) <= MAX_MAGNITUDE
    with single_blas():
        if fine.all():
            return compute(lo, hi)
        out = [(np.full((lo.shape[0], w.shape[0]), -np.inf), np.full((lo.shape[0], w.shape[0]), np.inf))
               for w in net.weights]
        idx = np.flatnonzero(fine)
        if idx.size:
            for (l, u), (pl, pu) in zip(out, compute(lo[idx], hi[idx])):
                l[idx], u[idx] = pl, pu
        return out


def _cat(parts: list[Bounds], n: int) -> Bounds:
    if len(parts) == 1:
        return parts[0]
    return [(np.concatenate([p[k][0] for p in parts]), np.concatenate([p[k][1] for p in parts])) for k in range(n)]


# ----------------------------------------------------------------------- CROWN
def _relax(l: np.ndarray, u: np.ndarray):
    """Slopes of the ReLU relaxation: lower ``a z``; upper ``s z + t``."""
    active = l >= 0.0
    unstable = (l < 0.0) & (u > 0.0)
    denom = np.where(unstable, u - l, 1.0)
    s = np.where(unstable, u / denom, active.astype(np.float64))
    # offset rounded up: s l + t >= 0 and s u + t >= u hold for the float values used
    t = np.where(unstable, -s * l + 8.0 * _U * (u - l), 0.0)
    a = np.where(unstable, (u > -l).astype(np.float64), active.astype(np.float64))
    return a, s, t


_U = np.finfo(np.float64).eps / 2.0
_TCACHE: dict = {}
#: floats per sub-batch of a layer's back-substitution tensor (2 MB, near the cache): on the 27-32-32-3
#: bench net 2^18 was the fastest of 2^15 .. 2^20 and of the whole 4096-box chunk (shared machine, noisy)
_LAM_FLOATS = 1 << 18
_GEMM_FIRST = True


def _first_step_tensor(C: np.ndarray, net: Network, k: int, *, tensor: bool = True):
    """Precomputed ``T`` so that one GEMM ``[a, s] @ T`` gives the first back-substitution step.

    For shared ``C`` and ``lam = C W_k`` (fixed signs), the step through
    ReLU layer ``k-1`` and affine layer ``k-1`` is
    ``(lam+ * a + lam- * s) @ W_{k-1}`` = ``[a, s] @ [T+; T-]`` with
    ``T+[j, (i, p)] = lam+[i, j] W_{k-1}[j, p]``.  Returns ``(T, Tb, Tbabs, ln, |lam|)``
    with the bias terms ``Tb[j, i] = lam+-[i, j] b_{k-1}[j]`` kept apart so the
    coefficient tensor comes out contiguous.  ``tensor=False``: ``T`` is not built
    (``None``; the halved step of :func:`_pm_tensors` does without it).
    """
    # cache keyed by the network object (kept alive by the entry, checked by identity) and C
    key = (id(net), k, C.shape, C.tobytes())
    hit = _TCACHE.get(key)
    if hit is None or hit[0] is not net:
        lam = C @ net.weights[k]
        lp, ln = np.maximum(lam, 0.0), np.minimum(lam, 0.0)
        bb = net.biases[k - 1]
        Tb = np.concatenate([lp.T * bb[:, None], ln.T * bb[:, None]])
        if len(_TCACHE) > 64:
            _TCACHE.clear()
        hit = _TCACHE[key] = [net, None, Tb, np.abs(Tb), ln, np.abs(lam), lp]
    if tensor and hit[1] is None:
        lp, ln, W = hit[6], hit[4], net.weights[k - 1]
        hit[1] = np.concatenate([lp.T[:, :, None] * W[:, None, :], ln.T[:, :, None] * W[:, None, :]]).reshape(2 * lp.shape[1], -1)
    return tuple(hit[1:6])


def _pm_tensors(net: Network, k: int, rows: np.ndarray):
    """``(T_W, T_A)`` for the first step of ``C = [E; -E]`` (``E`` = identity rows ``rows`` of layer ``k``).

    The lower lines of rows ``E`` and ``-E`` over layer ``k-1`` are ``P = W+ a + W- s`` and
    ``Q = -(W- a + W+ s)`` (``W`` = layer ``k``'s rows), so ``P = H + D`` and ``Q = D - H`` with
    ``H = W (a+s)/2`` and ``D = |W| (a-s)/2``: two products with ``T_W[j, (i, p)] = W[i, j] W_{k-1}[j, p]``
    and ``T_A[j, (i, p)] = |W[i, j]| W_{k-1}[j, p]`` instead of one twice their size.
    """
    key = (id(net), "pm", k, rows.tobytes())
    hit = _TCACHE.get(key)
    if hit is not None and hit[0] is net:
        return hit[1:]
    W, Wp = net.weights[k][rows], net.weights[k - 1]
    T_W = (W.T[:, :, None] * Wp[:, None, :]).reshape(W.shape[1], -1)
    T_A = (np.abs(W).T[:, :, None] * Wp[:, None, :]).reshape(W.shape[1], -1)
    if len(_TCACHE) > 64:
        _TCACHE.clear()
    _TCACHE[key] = (net, T_W, T_A)
    return T_W, T_A


def _lin_terms(lam: np.ndarray, c: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(lam @ c, |lam| @ r, |lam| @ |c|)`` per box, ``(B, m)`` each (batched matrix-vector
    products: faster than ``einsum`` or one product with the vectors stacked, measured)."""
    la = np.abs(lam)
    return (np.matmul(lam, c[:, :, None])[:, :, 0], np.matmul(la, r[:, :, None])[:, :, 0],
            np.matmul(la, np.abs(c)[:, :, None])[:, :, 0])


def _backward(net: Network, bounds: Bounds, k: int, C: np.ndarray, lo: np.ndarray, hi: np.ndarray,
              pm_rows: np.ndarray | None = None):
    """Sound lower bounds of ``C @ z_k`` over each box, by back-substitution.

    ``z_k`` is layer ``k``'s pre-activation; ``bounds[j]`` for ``j < k`` gives
    the hidden-layer bounds used by the relaxation.  ``C`` is ``(m, n_k)``
    (shared) or ``(B, m, n_k)``.  Returns ``(lb (B, m), lam (B, m, n_in))``
    where ``lam`` is the input coefficient matrix of the linear lower bound.

    Round-off: ``cabs`` accumulates the absolute values of every term added
    into the constant; the final allowance is ``ROUND_REL * (1 + S)``.

    ``pm_rows``: ``C`` is ``[E; -E]`` for these rows of layer ``k`` (both bounds of those neurons);
    the first step then takes half the multiplications (:func:`_pm_tensors`), with the same
    round-off allowance (the coefficients it sums are bounded by ``|C W_k|`` as before).
    """
    B = lo.shape[0]
    w, b = net.weights[k], net.biases[k]
    M = _magnitudes(net, bounds, k, lo, hi)
    if C.ndim == 2:
        err = M[k] @ np.abs(C).T
    else:
        err = np.matmul(np.abs(C), M[k][:, :, None])[:, :, 0]
    if C.ndim == 2 and k >= 1 and _GEMM_FIRST:
        # first step as one GEMM over the batch (signs of C W_k are shared)
        m = C.shape[0]
        T, Tb, Tbabs, ln, lam_abs = _first_step_tensor(C, net, k, tensor=pm_rows is None)
        a, s, t = _relax(*bounds[k - 1])
        As = np.hstack([a, s])
        if pm_rows is not None:
            T_W, T_A = _pm_tensors(net, k, pm_rows)
            r_ = pm_rows.size
            H = (0.5 * (a + s) @ T_W).reshape(B, r_, -1)
            D = (0.5 * (a - s) @ T_A).reshape(B, r_, -1)
            lam = np.empty((B, m, H.shape[2]))
            np.add(D, H, out=lam[:, :r_])
            np.subtract(D, H, out=lam[:, r_:])
        else:
            lam = (As @ T).reshape(B, m, -1)
        const = (C @ b)[None, :] + t @ ln.T + As @ Tb
        cabs = (np.abs(C) @ np.abs(b))[None, :] + np.abs(t) @ np.abs(ln).T + As @ Tbabs
        err = err + M[k - 1] @ lam_abs.T  # |lam| over layer k-1, before cancellation in As @ T
        j0 = k - 2
    else:
        if C.ndim == 2:
            C = np.broadcast_to(C, (B,) + C.shape)
        m = C.shape[1]
        lam = (C.reshape(B * m, -1) @ w).reshape(B, m, -1)
        const = C @ b
        cabs = np.abs(C) @ np.abs(b)
        j0 = k - 1
    for j in range(j0, -1, -1):
        err = err + np.matmul(np.abs(lam), M[j][:, :, None])[:, :, 0]
        a, s, t = _relax(*bounds[j])
        ln = np.minimum(lam, 0.0)
        const = const + np.matmul(ln, t[:, :, None])[:, :, 0]
        cabs = cabs - np.matmul(ln, np.abs(t)[:, :, None])[:, :, 0]
        lam = np.maximum(lam, 0.0)
        lam *= a[:, None, :]
        ln *= s[:, None, :]
        lam += ln
        w, b = net.weights[j], net.biases[j]
        m = lam.shape[1]
        const = const + lam @ b
        cabs = cabs + np.abs(lam) @ np.abs(b)
        lam = (lam.reshape(B * m, -1) @ w).reshape(B, m, -1)
    c = 0.5 * (lo + hi)
    r = 0.5 * (hi - lo)
    lin, rad, spread = _lin_terms(lam, c, r)
    mag = cabs + np.abs(const) + spread + rad + err
    lb = const + lin - rad - round_rel(net) * (1.0 + mag)
    lb = np.where(np.isfinite(lb), lb, -np.inf)  # a non-finite bound proves nothing
    return lb, lam


def _magnitudes(net: Network, bounds: Bounds, k: int, lo: np.ndarray, hi: np.ndarray) -> list[np.ndarray]:
    """``M_j (B, n_j)`` for ``j <= k``: bounds on ``|W_j| |h_{j-1}| + |b_j|`` and on ``|z_j|``.

    These are the magnitudes *before cancellation* that the round-off of every
    back-substitution step is relative to (``h_{-1}`` is the input).
    """
    hm = np.maximum(np.abs(lo), np.abs(hi))
    out = []
    for j in range(k + 1):
        m = hm @ np.abs(net.weights[j]).T + np.abs(net.biases[j])
        if j < k:
            l, u = bounds[j]
            m = np.maximum(m, np.maximum(np.abs(l), np.abs(u)))
            hm = np.maximum(u, 0.0)
        out.append(m)
    return out


def _ibp_step(w: np.ndarray, b: np.ndarray, l: np.ndarray, u: np.ndarray):
    """Interval bounds of ``W relu(z) + b`` given ``l <= z <= u`` (with outward rounding)."""
    l, u = np.maximum(l, 0.0), np.maximum(u, 0.0)
    c, r = 0.5 * (l + u), 0.5 * (u - l)
    wa = np.abs(w)
    mid, rad = c @ w.T + b, r @ wa.T
    big = np.max(np.abs(c) + r, axis=1, keepdims=True)
    n = max(w.shape) + 4
    slack = max(ROUND_REL, 8.0 * n * _U) * (1.0 + big * wa.sum(axis=1) + np.abs(b))
    return mid - rad - slack, mid + rad + slack


def _crown_chunk(net: Network, lo: np.ndarray, hi: np.ndarray, ibp: Bounds | None = None, output: bool = True) -> Bounds:
    """CROWN bounds per layer; only neurons unstable (in some box) under intervals are back-substituted.

    Layer ``k``'s interval is first recomputed from layer ``k-1``'s CROWN
    bounds (cheap, and tighter than plain IBP); back-substitution then runs
    only for the rows (neurons) that are still unstable in at least one box
    of the chunk -- a stable neuron's relaxation is exact whatever its bounds.
    With ``output=False`` the last layer keeps its interval bounds (callers
    that back-substitute the output with their own coefficients).
    """
    ibp = _ibp(net, lo, hi) if ibp is None else ibp
    out: Bounds = [ibp[0]]  # first layer: IBP is exact (up to rounding) for an affine map
    last = net.n_layers - 1
    for k in range(1, net.n_layers):
        il, iu = _ibp_step(net.weights[k], net.biases[k], *out[k - 1])
        l, u = np.maximum(ibp[k][0], il), np.minimum(ibp[k][1], iu)
        if k == last and not output:
            out.append((l, u))
            break
        rows = np.flatnonzero(np.any((l < 0.0) & (u > 0.0), axis=0)) if k < last else np.arange(l.shape[1])
        if rows.size:
            n = net.weights[k].shape[0]
            E = np.eye(n)[rows]
            C = np.vstack([E, -E])
            # sub-batches whose coefficient tensor (boxes x 2 rows x inputs) stays in cache
            step = max(16, _LAM_FLOATS // (2 * rows.size * lo.shape[1]))
            lb = np.concatenate([_backward(net, [(p[i : i + step], q[i : i + step]) for p, q in out], k, C,
                                           lo[i : i + step], hi[i : i + step], pm_rows=rows)[0]
                                 for i in range(0, lo.shape[0], step)])
            l = l.copy()
            u = u.copy()
            l[:, rows] = np.maximum(l[:, rows], lb[:, : rows.size])
            u[:, rows] = np.minimum(u[:, rows], -lb[:, rows.size :])
        out.append((l, u))
    return out


def crown_layer_bounds(net: Network, lo, hi, *, chunk: int = 4096) -> Bounds:
    """Sound CROWN bounds of every layer's pre-activation, intersected with IBP.

    Args:
        net: the network.
        lo, hi: box corners, shape ``(B, n_in)`` (or ``(n_in,)``).
        chunk: boxes per vectorised chunk (peak memory ~ ``chunk * n_k * n_in`` floats).

    Returns:
        ``[(l_k, u_k)]`` per layer (hidden layers then output), each ``(B, n_k)``.
    """
    lo, hi = _batch(lo, hi)
    return _guarded(net, lo, hi, lambda l, h: _cat([_crown_chunk(net, l[i : i + chunk], h[i : i + chunk])
                                                    for i in range(0, l.shape[0], chunk)], net.n_layers))


def linear_lower_bounds(net: Network, lo, hi, C, *, layer_bounds: Bounds | None = None, chunk: int = 4096) -> np.ndarray:
    """Sound lower bounds of ``C @ f(x)`` over each box.

    Args:
        net: the network.
        lo, hi: box corners, ``(B, n_in)``.
        C: output coefficients, ``(m, n_out)`` or ``(B, m, n_out)``.
        layer_bounds: hidden-layer bounds to relax with (e.g. from
            :func:`crown_layer_bounds`); CROWN bounds are computed if omitted.
        chunk: boxes per vectorised chunk.

    Returns:
        ``lb`` of shape ``(B, m)`` with ``lb[i, j] <= (C f(x))_j`` for all ``x``
        in box ``i`` (after outward rounding).
    """
    lo, hi = _batch(lo, hi)
    C = np.asarray(C, dtype=np.float64)
    fine = box_magnitudes(net, lo, hi) <= MAX_MAGNITUDE
    if not fine.all():  # out-of-range boxes: the trivial bound -inf (never computed on)
        res = np.full((lo.shape[0], C.shape[-2]), -np.inf)
        idx = np.flatnonzero(fine)
        if idx.size:
            res[idx] = linear_lower_bounds(
                net, lo[idx], hi[idx], C if C.ndim == 2 else C[idx], chunk=chunk,
                layer_bounds=None if layer_bounds is None else [(p[idx], q[idx]) for p, q in layer_bounds])
        return res
    out = []
    with single_blas():
        for i in range(0, lo.shape[0], chunk):
            l, h = lo[i : i + chunk], hi[i : i + chunk]
            lb_layers = _crown_chunk(net, l, h) if layer_bounds is None else [(p[i : i + chunk], q[i : i + chunk]) for p, q in layer_bounds]
            Ci = C if C.ndim == 2 else C[i : i + chunk]
            out.append(_backward(net, lb_layers, net.n_layers - 1, Ci, l, h)[0])
    return np.concatenate(out) if out else np.zeros((0, C.shape[-2]))


# ------------------------------------------------------------------ prove safe
def unsafe_rows(unsafe: UnsafeSet) -> tuple[np.ndarray, np.ndarray, list[slice]]:
    """All polytope rows stacked: ``(A_all, b_all, slice per polytope)``."""
    As, bs, sl, at = [], [], [], 0
    for p in unsafe.polytopes:
        As.append(p.A.reshape(-1, unsafe.n_outputs))
        bs.append(p.b)
        sl.append(slice(at, at + p.b.shape[0]))
        at += p.b.shape[0]
    A = np.vstack(As) if As else np.zeros((0, unsafe.n_outputs))
    b = np.concatenate(bs) if bs else np.zeros(0)
    return A, b, sl




def _group(row_margin: np.ndarray, sl: list[slice]) -> np.ndarray:
    """Per-polytope margin = best row margin (``-inf`` for a row-less polytope)."""
    B = row_margin.shape[0]
    out = np.full((B, len(sl)), -np.inf)
    for k, s in enumerate(sl):
        if s.stop > s.start:
            out[:, k] = row_margin[:, s].max(axis=1)
    return out


def _interval_row_lb(A: np.ndarray, yl: np.ndarray, yu: np.ndarray) -> np.ndarray:
    """Sound lower bound of ``A y`` for ``y`` in ``[yl, yu]`` (per box)."""
    Ap, An = np.maximum(A, 0.0), np.minimum(A, 0.0)
    lb = yl @ Ap.T + yu @ An.T
    mag = np.abs(yl) @ Ap.T - np.abs(yu) @ An.T
    lb = lb - max(ROUND_REL, 8.0 * (A.shape[1] + 4) * _U) * (1.0 + mag)
    return np.where(np.isfinite(lb), lb, -np.inf)


#: Relative allowance of :func:`pair_margins` for its own float operations (a few ulps of the
#: magnitudes involved: 1e-9 is far above them, and far below any margin that matters).
PAIR_REL = 1e-9

#: The weights ``t`` of :func:`pair_margins` (each gives a sound bound; on ACAS Xu 1_1 prop 3 these
#: three reached 18,941 nodes, a ternary search for the best ``t`` 18,445, none 22,931).
PAIR_WEIGHTS = (0.25, 0.5, 0.75)


def pair_margins(lam: np.ndarray, lb: np.ndarray, lo: np.ndarray, hi: np.ndarray, b: np.ndarray,
                 sl: list[slice], weights=PAIR_WEIGHTS) -> np.ndarray:
    """Sound per-polytope margins from convex combinations of two rows' linear lower bounds.

    A polytope ``A_k y <= b_k`` is unreachable from a box if, for some
    ``mu >= 0`` summing to 1, ``sum_r mu_r (A_r y - b_r) > 0`` on the whole
    box: then some row is positive everywhere, whichever it is.  CROWN gives
    each row a linear lower bound ``A_r y >= lam_r . (x - c) + lb_r + |lam_r| . rad``
    on the box (centre ``c``, radius ``rad``), so the combination's minimum
    over the box is at least ``sum_r mu_r (lb_r + |lam_r| . rad - b_r) -
    |sum_r mu_r lam_r| . rad``.  Proving row by row needs one row positive on
    the whole box; a box where two actions take turns being the better one is
    proved by the pair without being split at the boundary between them.
    Each pair of rows is tried with the weights ``t`` of ``weights``
    (``mu = (t, 1 - t)``); any ``t`` gives a sound bound, evaluated with an
    outward allowance of :data:`PAIR_REL` times the magnitudes involved.

    Args:
        lam: ``(N, M, n_in)`` input coefficients of the rows' lower bounds.
        lb: ``(N, M)`` their sound lower bounds of ``A_r y`` over each box
            (the same stage as ``lam``).
        lo, hi: ``(N, n_in)`` box corners.
        b: ``(M,)`` right-hand sides; ``sl``: rows of each polytope.

    Returns:
        ``(N, K)``: ``> 0`` where polytope ``k`` is proved unreachable by a
        pair; ``-inf`` for polytopes of fewer than two rows.
    """
    N = lam.shape[0]
    out = np.full((N, len(sl)), -np.inf)
    if N == 0:
        return out
    r = 0.5 * (hi - lo)
    rad = np.einsum("nmi,ni->nm", np.abs(lam), r)
    m = lb + rad - b[None, :]
    mag = np.abs(lb) + rad + np.abs(b)[None, :]
    w = np.asarray(weights, dtype=np.float64)
    for k, s in enumerate(sl):
        ia, ic = np.triu_indices(s.stop - s.start, 1)
        if ia.size == 0:
            continue
        ia, ic = ia + s.start, ic + s.start
        # every pair and weight at once: (N, pairs, weights, n_in); numpy's per-call cost dominates here
        t = w[None, None, :]
        g = np.abs(t[..., None] * lam[:, ia, None, :] + (1.0 - t)[..., None] * lam[:, ic, None, :])
        gr = np.einsum("npwi,ni->npw", g, r)
        v = t * m[:, ia, None] + (1.0 - t) * m[:, ic, None] - gr
        v = v - PAIR_REL * (1.0 + t * mag[:, ia, None] + (1.0 - t) * mag[:, ic, None] + gr)
        v = np.where(np.isfinite(v), v, -np.inf)
        out[:, k] = v.reshape(N, -1).max(axis=1)
    return out


def _margins_chunk(net: Network, lo, hi, A, b, sl, method: str, pairs: bool | dict = False):
    """Per-polytope margins (``> 0``: that disjunct is proved infeasible), cascaded.

    Returns ``(marg (B, K), layer_bounds, lam_idx, lam, row)``: the tightest
    layer bounds computed per box, the boxes that reached the last stage run
    and their output-row input coefficients ``lam (len(lam_idx), M, n_in)``
    (used for split heuristics), and the per-row margins ``(B, M)``.
    ``pairs``: after each linear stage, also try :func:`pair_margins` on the
    boxes that stage left unproved; a dict is counted into (``"pair_tried"``:
    boxes tried, ``"pair_proved"``: boxes it completed), ``True`` counts nowhere.
    """
    ibp = _ibp(net, lo, hi)
    row = _interval_row_lb(A, *ibp[-1]) - b
    marg = _group(row, sl)
    none = np.zeros(0, dtype=np.int64), None
    if method == "ibp" or A.shape[0] == 0:
        return marg, ibp, *none, row
    idx = np.flatnonzero(~np.all(marg > 0, axis=1))
    if idx.size == 0:
        return marg, ibp, *none, row
    lb, lam = _backward(net, [(p[idx], q[idx]) for p, q in ibp], net.n_layers - 1, A, lo[idx], hi[idx])
    row[idx] = np.maximum(row[idx], lb - b)
    marg = _group(row, sl)
    if pairs is not False:
        _pairs_into(marg, idx, lam, lb, lo, hi, b, sl, pairs)
    if method == "crown-ibp" or net.n_layers <= 2:  # one hidden layer: CROWN == CROWN-IBP
        return marg, ibp, idx, lam, row
    idx2 = idx[~np.all(marg[idx] > 0, axis=1)]
    if idx2.size == 0:
        return marg, ibp, idx2, lam[:0], row
    cb = _crown_chunk(net, lo[idx2], hi[idx2], [(p[idx2], q[idx2]) for p, q in ibp], output=False)
    lb2, lam2 = _backward(net, cb, net.n_layers - 1, A, lo[idx2], hi[idx2])
    row[idx2] = np.maximum(row[idx2], lb2 - b)
    marg = np.maximum(_group(row, sl), marg)  # a polytope proved by pairs at the CROWN-IBP stage stays proved
    if pairs is not False:
        _pairs_into(marg, idx2, lam2, lb2, lo, hi, b, sl, pairs)
    for k in range(net.n_layers):
        ibp[k][0][idx2] = cb[k][0]
        ibp[k][1][idx2] = cb[k][1]
    return marg, ibp, idx2, lam2, row


def _pairs_into(marg, idx, lam, lb, lo, hi, b, sl, count) -> None:
    """``marg[idx] = max(marg[idx], pair_margins(...))`` on the boxes of ``idx`` still unproved."""
    open_ = np.flatnonzero(~np.all(marg[idx] > 0, axis=1))
    if open_.size == 0 or not any(s.stop - s.start >= 2 for s in sl):
        return
    j = idx[open_]
    marg[j] = np.maximum(marg[j], pair_margins(lam[open_], lb[open_], lo[j], hi[j], b, sl))
    if isinstance(count, dict):
        count["pair_tried"] = count.get("pair_tried", 0) + int(j.size)
        count["pair_proved"] = count.get("pair_proved", 0) + int(np.all(marg[j] > 0, axis=1).sum())


def margins(net: Network, lo, hi, unsafe: UnsafeSet, *, method: Method = "crown", chunk: int = 4096) -> np.ndarray:
    """Proved margins per box and unsafe polytope.

    ``margins[i, k] = max_rows (lb(A_k,r y) - b_k,r)`` over box ``i`` with
    sound lower bounds ``lb``; ``> 0`` means polytope ``k`` (an *unsafe*
    disjunct) is proved unreachable from box ``i``; ``<= 0`` means not proved
    (not that it is reachable).

    Args:
        net: the network.
        lo, hi: box corners ``(B, n_in)``.
        unsafe: the unsafe output set.
        method: ``"ibp"``, ``"crown-ibp"`` or ``"crown"`` (tries the cheaper
            ones first per box).
        chunk: boxes per vectorised chunk.

    Returns:
        Array of shape ``(B, K)`` (``K`` = number of polytopes).
    """
    lo, hi = _batch(lo, hi)
    A, b, sl = unsafe_rows(unsafe)
    res = np.full((lo.shape[0], len(sl)), -np.inf)  # not proved
    empty = np.any(lo > hi, axis=1)
    res[empty] = np.inf  # an empty box reaches nothing
    # boxes whose values could overflow float64 are never proved (and never computed on)
    fine = (~empty) & (box_magnitudes(net, lo, hi) <= MAX_MAGNITUDE)
    if np.all(np.isfinite(A)) and np.all(np.isfinite(b)) and fine.any():
        idx = np.flatnonzero(fine)
        lo, hi = lo[idx], hi[idx]
        with single_blas():
            out = [_margins_chunk(net, lo[i : i + chunk], hi[i : i + chunk], A, b, sl, method)[0]
                   for i in range(0, lo.shape[0], chunk)]
        m = np.concatenate(out)
        res[idx] = np.where(np.isnan(m), -np.inf, m)
    return res


def prove_safe(net: Network, lo, hi, unsafe: UnsafeSet, *, method: Method = "crown", chunk: int = 4096) -> np.ndarray:
    """Which boxes are proved SAFE: no input maps into any unsafe polytope.

    Args:
        net: the network.
        lo, hi: box corners ``(B, n_in)``.
        unsafe: the unsafe output set (union of ``A y <= b``; ties are unsafe).
        method: see :func:`margins`.
        chunk: boxes per vectorised chunk.

    Returns:
        Boolean ``(B,)``: ``True`` = proved safe (sound), ``False`` = not proved.
    """
    m = margins(net, lo, hi, unsafe, method=method, chunk=chunk)
    return np.all(m > 0, axis=1)


# ---------------------------------------------------------------------- backend
def decide(net: Network, query, *, config=None, deadline: float | None = None, seed: int = 0) -> Result:
    """Backend ``"bounds"``: HOLDS (guarantee SOUND) when bounds prove the box safe, else UNKNOWN.

    Never reports VIOLATED: bound propagation cannot show reachability.
    """
    from fearl.solvers.configs import BoundsConfig, resolve

    t0 = time.perf_counter()
    try:
        cfg = resolve(BoundsConfig, config, "bounds")
        if deadline is not None and time.perf_counter() >= deadline:
            return Result(Status.TIMEOUT, backend="bounds", name=query.name, seed=seed, reason="deadline passed before start")
        with single_blas():
            why = check_query(net, query)
        if why is not None:
            return Result(Status.UNKNOWN, backend="bounds", name=query.name, seed=seed,
                          seconds=time.perf_counter() - t0, reason=f"numeric range: {why}")
        m = margins(net, query.box.lo, query.box.hi, query.unsafe, method=cfg.method, chunk=cfg.chunk)[0]
        dt = time.perf_counter() - t0
        stats = {"method": cfg.method, "margins": [float(v) for v in m]}
        if np.all(m > 0):
            return Result(Status.HOLDS, SOUND, backend="bounds", name=query.name, seconds=dt, seed=seed, stats=stats)
        return Result(
            Status.UNKNOWN, backend="bounds", name=query.name, seconds=dt, seed=seed, stats=stats,
            reason=f"{cfg.method} bounds could not exclude {int(np.sum(m <= 0))} unsafe disjunct(s)",
        )
    except Exception as exc:  # a backend never lets an exception become a verdict
        from fearl.errors import FearlError

        if isinstance(exc, FearlError):
            raise
        return Result(Status.ERROR, backend="bounds", name=query.name, seconds=time.perf_counter() - t0, seed=seed, reason=f"{type(exc).__name__}: {exc}")
