"""The big-M encoding of a ReLU network on a box, and the HiGHS plumbing shared by the MILP and LP bounds.

:func:`encode_network` builds the constraint matrix as COO arrays
(:class:`Builder`); :func:`pass_model` hands it to a raw HiGHS instance
(:func:`new_highs`) in one ``passModel`` call.  Used by the MILP
(:mod:`fearl.solvers.milp`) and by the LP tightening of its big-M constants
(:mod:`fearl.solvers.lp_bounds`), which relaxes the binaries.
"""

from __future__ import annotations

import numpy as np

from fearl.nn.network import Network

_INF = np.inf


def new_highs():
    """A raw HiGHS instance (the highspy.Highs wrapper adds per-instance callbacks we do not use)."""
    import highspy

    global _BANNER_DONE
    if not _BANNER_DONE:  # HiGHS prints a banner on its first construction, before output_flag applies
        import os
        import sys

        sys.stdout.flush()
        saved = os.dup(1)
        try:
            with open(os.devnull, "w") as devnull:
                os.dup2(devnull.fileno(), 1)
                h = highspy._core._Highs()
        finally:
            os.dup2(saved, 1)
            os.close(saved)
        _BANNER_DONE = True
        return h
    return highspy._core._Highs()


_BANNER_DONE = False


def pass_model(h, cost, clo, cup, rlo, rup, rows, cols, vals, integer):
    """Give HiGHS instance ``h`` the model ``min cost.v`` s.t. ``rlo <= M v <= rup``, ``clo <= v <= cup``.

    Args:
        h: a raw HiGHS instance (:func:`new_highs`).
        cost, clo, cup: ``(n,)`` per column.
        rlo, rup: ``(m,)`` per row (``-inf`` / ``inf`` where absent).
        rows, cols, vals: the COO triplets of ``M`` (duplicates summed).
        integer: ``(n,)`` flags of the integer columns, or ``None`` (an LP).
    """
    import scipy.sparse as sp

    M = sp.csc_matrix((vals, (rows, cols)), shape=(len(rlo), len(clo)))
    M.sum_duplicates()
    _pass_colwise(h, cost, clo, cup, rlo, rup, M.indptr, M.indices, M.data, integer)


def pass_dense_lp(h, cost, clo, cup, rlo, rup, M: np.ndarray):
    """:func:`pass_model` for an LP given as a dense ``M`` ``(m, n)``: its nonzeros column by column,
    without the ``scipy.sparse`` round trip (about 0.4 ms of a 1 ms region LP, :mod:`fearl.solvers.regions`)."""
    c, r = np.nonzero(M.T)  # column-major order, as HiGHS stores the matrix
    start = np.searchsorted(c, np.arange(M.shape[1] + 1))
    _pass_colwise(h, cost, clo, cup, rlo, rup, start, r, M[r, c], None)


def _pass_colwise(h, cost, clo, cup, rlo, rup, start, index, value, integer):
    import highspy

    ncol, nrow = len(clo), len(rlo)
    lp = highspy.HighsLp()
    lp.num_col_, lp.num_row_ = ncol, nrow
    lp.col_cost_ = np.asarray(cost, dtype=np.float64)
    lp.col_lower_ = np.asarray(clo, dtype=np.float64)
    lp.col_upper_ = np.asarray(cup, dtype=np.float64)
    lp.row_lower_ = np.asarray(rlo, dtype=np.float64)
    lp.row_upper_ = np.asarray(rup, dtype=np.float64)
    lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
    lp.a_matrix_.start_ = np.asarray(start).astype(np.int32)
    lp.a_matrix_.index_ = np.asarray(index).astype(np.int32)
    lp.a_matrix_.value_ = np.asarray(value, dtype=np.float64)
    lp.a_matrix_.num_col_, lp.a_matrix_.num_row_ = ncol, nrow
    if integer is not None and np.any(integer):
        lp.integrality_ = [highspy.HighsVarType.kInteger if f else highspy.HighsVarType.kContinuous for f in integer]
    h.passModel(lp)


class Builder:
    """Accumulates a sparse model as COO triplets (vectorised per block)."""

    def __init__(self) -> None:
        self.clo: list[np.ndarray] = []
        self.cup: list[np.ndarray] = []
        self.cint: list[np.ndarray] = []
        self.rlo: list[np.ndarray] = []
        self.rup: list[np.ndarray] = []
        self.r: list[np.ndarray] = []
        self.c: list[np.ndarray] = []
        self.v: list[np.ndarray] = []
        self.ncol = 0
        self.nrow = 0

    def cols(self, lo, hi, integer: bool = False) -> np.ndarray:
        lo = np.asarray(lo, dtype=np.float64)
        idx = np.arange(self.ncol, self.ncol + lo.size)
        self.clo.append(lo)
        self.cup.append(np.asarray(hi, dtype=np.float64))
        self.cint.append(np.full(lo.size, integer))
        self.ncol += lo.size
        return idx

    def rows(self, n: int, lo, hi) -> np.ndarray:
        idx = np.arange(self.nrow, self.nrow + n)
        self.rlo.append(np.broadcast_to(np.asarray(lo, dtype=np.float64), (n,)).copy())
        self.rup.append(np.broadcast_to(np.asarray(hi, dtype=np.float64), (n,)).copy())
        self.nrow += n
        return idx

    def dense(self, rows: np.ndarray, cols: np.ndarray, M: np.ndarray) -> None:
        """Add block ``M`` (len(rows) x len(cols)) at those rows/cols (zeros skipped)."""
        if M.size == 0:
            return
        rr, cc = np.nonzero(M)
        self.r.append(rows[rr])
        self.c.append(cols[cc])
        self.v.append(M[rr, cc])

    def diag(self, rows: np.ndarray, cols: np.ndarray, vals) -> None:
        vals = np.broadcast_to(np.asarray(vals, dtype=np.float64), rows.shape)
        self.r.append(rows)
        self.c.append(cols)
        self.v.append(vals.copy())

    def arrays(self):
        cat = lambda xs, dt=np.float64: np.concatenate(xs).astype(dt) if xs else np.zeros(0, dtype=dt)  # noqa: E731
        return (
            cat(self.clo), cat(self.cup), cat(self.rlo), cat(self.rup),
            cat(self.r, np.int64), cat(self.c, np.int64), cat(self.v), cat(self.cint, bool),
        )


def encode_network(net: Network, lo: np.ndarray, hi: np.ndarray, layer_bounds) -> tuple[Builder, np.ndarray, np.ndarray, dict]:
    """Big-M encoding of ``net`` on box ``[lo, hi]``.

    Returns ``(builder, x_cols, last_cols, stats)`` where ``last_cols`` are the
    columns of the last hidden layer's kept neurons (``x_cols`` for a net with
    no hidden layer) and ``last_keep`` (in stats) their neuron indices.
    """
    bld = Builder()
    xc = bld.cols(lo, hi)
    prev_cols, prev_keep = xc, np.arange(net.input_dim)
    n_unstable = n_active = n_inactive = 0
    for k in range(net.n_layers - 1):
        W = net.weights[k][:, prev_keep]
        bias = net.biases[k]
        l, u = layer_bounds[k]
        act = l >= 0.0
        uns = (l < 0.0) & (u > 0.0)
        n_active += int(act.sum())
        n_unstable += int(uns.sum())
        n_inactive += int((~act & ~uns).sum())
        ia, iu = np.flatnonzero(act), np.flatnonzero(uns)
        # active: h - W h_prev = b
        ha = bld.cols(l[ia], u[ia])
        ra = bld.rows(ia.size, bias[ia], bias[ia])
        bld.diag(ra, ha, 1.0)
        bld.dense(ra, prev_cols, -W[ia])
        # unstable
        hu = bld.cols(np.zeros(iu.size), u[iu])
        du = bld.cols(np.zeros(iu.size), np.ones(iu.size), integer=True)
        r1 = bld.rows(iu.size, bias[iu], _INF)  # h - W h_prev >= b
        bld.diag(r1, hu, 1.0)
        bld.dense(r1, prev_cols, -W[iu])
        r2 = bld.rows(iu.size, -_INF, bias[iu] - l[iu])  # h - W h_prev - l d <= b - l
        bld.diag(r2, hu, 1.0)
        bld.dense(r2, prev_cols, -W[iu])
        bld.diag(r2, du, -l[iu])
        r3 = bld.rows(iu.size, -_INF, 0.0)  # h - u d <= 0
        bld.diag(r3, hu, 1.0)
        bld.diag(r3, du, -u[iu])
        keep = np.concatenate([ia, iu])
        cols = np.concatenate([ha, hu])
        order = np.argsort(keep)
        prev_keep, prev_cols = keep[order], cols[order]
    stats = {"unstable": n_unstable, "active": n_active, "inactive": n_inactive, "last_keep": prev_keep}
    return bld, xc, prev_cols, stats
