"""LP tightening of hidden-neuron bounds, made rigorous by weak duality (the MILP's big-M constants).

The big-M MILP (:mod:`fearl.solvers.milp`) uses bounds ``l <= z <= u`` of every
hidden pre-activation on the box as big-M constants, and a neuron with
``l < 0 < u`` costs a binary.  CROWN bounds of the second and later hidden
layers are looser than the LP relaxation allows; tightening them by LP
(optimisation-based bound tightening) shrinks the constants and can make
neurons stable.  Measured on two generated 2x32 heads of
``bench_fearl_hard.py`` ("full thin", 10-11 inputs): layer-2 bounds 13-14 %
narrower, and HiGHS decided in 6.5-7.4 s what it did not decide in 20 s with
the CROWN constants.

Soundness does not rest on HiGHS solving the LP well.  The LP's rows are
those of the MILP's own encoding with the binaries relaxed to ``[0, 1]``
(:func:`fearl.solvers.encoding.encode_network`), so every real input of the box,
with its true activations and phases, satisfies them.  For *any* multipliers
``y`` of the rows ``rlo <= A v <= rup`` and any ``v`` of that polytope inside
the column bounds ``[clo, cup]``::

    c.v >= (c - A^T y').v + y+.rlo + y-.rup >= min over [clo, cup] of (c - A^T y').v + y+.rlo + y-.rup

with ``y+ = max(y, 0)`` (zero where ``rlo = -inf``), ``y- = min(y, 0)`` (zero
where ``rup = +inf``) and ``y' = y+ + y-``.  The right-hand side is evaluated
in float64 and moved down by a rounding allowance (:func:`dual_bound`).  HiGHS
only supplies a good ``y`` (its row duals, tried with both signs, so no sign
convention is assumed); a bad ``y`` gives a weak bound, never a wrong one, and
a bound is only ever tightened (``max`` with the old lower bound, ``min`` with
the old upper bound).
"""

from __future__ import annotations

import time

import numpy as np

from fearl.nn.network import Network
from fearl.solvers.numerics import rel_allowance


def dual_bound(c: np.ndarray, const: float, clo, cup, rlo, rup, A, y, absA=None) -> float:
    """Rigorous lower bound of ``c.v + const`` over ``{clo <= v <= cup, rlo <= A v <= rup}``, for any ``y``.

    Args:
        c: ``(n,)`` objective.
        const: constant added to the objective.
        clo, cup: ``(n,)`` finite column bounds.
        rlo, rup: ``(m,)`` row bounds (``-inf`` / ``+inf`` where absent).
        A: ``(m, n)`` scipy sparse (CSR) or dense row matrix.
        y: ``(m,)`` multipliers (any values; HiGHS's row duals in practice).
        absA: ``|A|`` if the caller has it (saves recomputing it per call).

    Returns:
        The bound (``-inf`` if ``y`` or the data are not finite).
    """
    y = np.asarray(y, dtype=np.float64)
    if y.shape != (len(rlo),) or not np.all(np.isfinite(y)):
        return -np.inf
    yp = np.where(np.isfinite(rlo), np.maximum(y, 0.0), 0.0)
    ym = np.where(np.isfinite(rup), np.minimum(y, 0.0), 0.0)
    yy = yp + ym
    At_y = A.T @ yy
    absAt_y = (abs(A) if absA is None else absA).T @ np.abs(yy)
    r = c - At_y
    box_min = np.minimum(r * clo, r * cup)
    side = np.where(yp != 0.0, yp * np.where(np.isfinite(rlo), rlo, 0.0), 0.0) \
        + np.where(ym != 0.0, ym * np.where(np.isfinite(rup), rup, 0.0), 0.0)
    lb = float(box_min.sum() + side.sum() + const)
    if not np.isfinite(lb):
        return -np.inf
    mag = np.maximum(np.abs(clo), np.abs(cup))
    # S bounds the absolute values of every product summed (r's entries included)
    S = float(((np.abs(c) + absAt_y) * mag).sum() + np.abs(side).sum() + abs(const))
    return lb - rel_allowance(A.shape[0] + A.shape[1]) * (1.0 + S)


def tighten(net: Network, lo: np.ndarray, hi: np.ndarray, layer_bounds, *, deadline: float | None = None,
            cancel=None, max_lps: int = 4096) -> tuple[list, dict]:
    """Tighter bounds of the unstable neurons of hidden layers 2..L-1, by LP over the relaxed big-M encoding.

    Args:
        net: the network.
        lo, hi: ``(n_in,)`` the input box.
        layer_bounds: ``[(l, u)]`` per layer (hidden layers, then the
            output), valid pre-activation bounds on the box (CROWN / IBP).
        deadline: absolute ``time.perf_counter()`` limit; tightening stops
            there and keeps what it has.
        cancel: an optional ``threading.Event``; once set, tightening stops.
        max_lps: at most this many LP solves.

    Returns:
        ``(bounds, stats)``: the bounds (each at least as tight as the
        input's, every one still valid on the box) and ``{"lps",
        "tightened", "stabilised", "seconds"}``.
    """
    import highspy
    import scipy.sparse as sp

    from fearl.solvers.encoding import encode_network, new_highs, pass_model

    t0 = time.perf_counter()
    out = [(np.array(l, dtype=np.float64), np.array(u, dtype=np.float64)) for l, u in layer_bounds]
    stats = {"lps": 0, "tightened": 0, "stabilised": 0, "seconds": 0.0}
    S = highspy.HighsModelStatus
    for k in range(1, net.n_layers - 1):
        l_k, u_k = out[k]
        targets = np.flatnonzero((l_k < 0.0) & (u_k > 0.0))
        if targets.size == 0:
            continue
        sub = Network(net.weights[: k + 1], net.biases[: k + 1], name=net.name)
        bld, _xc, last_cols, st = encode_network(sub, lo, hi, out[:k])
        clo, cup, rlo, rup, r, c, v, _cint = bld.arrays()
        A = sp.csr_matrix((v, (r, c)), shape=(rlo.size, clo.size))
        A.sum_duplicates()
        if A.shape[0] * A.shape[1] <= 1 << 20:  # dense products cost ~10 us here, scipy.sparse's ~50 us
            A = A.toarray()
        absA = abs(A)
        h = new_highs()
        h.setOptionValue("output_flag", False)
        h.setOptionValue("threads", 1)
        h.setOptionValue("presolve", "off")  # re-solves warm-start from the last basis
        pass_model(h, np.zeros(clo.size), clo, cup, rlo, rup, r, c, v, None)
        W = net.weights[k][:, st["last_keep"]]
        idx = last_cols.astype(np.int32)
        every_col = np.arange(clo.size, dtype=np.int32)
        for j in targets:
            for sense in (1.0, -1.0):  # 1: lower bound of z_j; -1: upper bound (as -min(-z_j))
                if stats["lps"] >= max_lps or (cancel is not None and cancel.is_set()) or \
                        (deadline is not None and time.perf_counter() >= deadline):
                    stats["seconds"] = round(time.perf_counter() - t0, 6)
                    return out, stats
                cost = np.zeros(clo.size)
                cost[idx] = sense * W[j]
                h.changeColsCost(int(clo.size), every_col, cost)
                if deadline is not None:
                    h.setOptionValue("time_limit", max(1e-3, deadline - time.perf_counter()))
                h.run()
                stats["lps"] += 1
                if h.getModelStatus() != S.kOptimal:
                    continue
                y = np.asarray(h.getSolution().row_dual, dtype=np.float64)
                const = sense * float(net.biases[k][j])
                lb = max(dual_bound(cost, const, clo, cup, rlo, rup, A, y, absA),
                         dual_bound(cost, const, clo, cup, rlo, rup, A, -y, absA))
                if not np.isfinite(lb):
                    continue
                if sense > 0 and lb > l_k[j]:
                    l_k[j] = lb
                    stats["tightened"] += 1
                elif sense < 0 and -lb < u_k[j]:
                    u_k[j] = -lb
                    stats["tightened"] += 1
            if not (l_k[j] < 0.0 < u_k[j]):
                stats["stabilised"] += 1
        out[k] = (l_k, u_k)
    stats["seconds"] = round(time.perf_counter() - t0, 6)
    return out, stats
