"""Which arithmetic a verdict is about: ``real`` (default), ``float32`` or ``float64``.

Every backend decides the network in *real* arithmetic over the stored weights
(docs/soundness.md).  A deployed controller evaluates it in floating point
(onnxruntime: float32), whose outputs differ from the real ones by rounding.
Under ``semantics="float32"`` (or ``"float64"``) a query is decided with every
unsafe row *enlarged* by a sound a-priori bound on that rounding error
(:func:`evaluation_error_bound`), so a ``HOLDS`` survives evaluation in that
format whatever the summation order (BLAS, FMA, onnxruntime); a witness
counts only if its evaluation *in that format* lands in the original unsafe
set (:func:`forward_in`).

Error bound (standard forward analysis, Higham ch. 3): with ``e_j`` bounding
``|h_j^fl - h_j|`` (``e_{-1} = 0``: the runtime input is itself a point of the
box) and ``H_j`` the sound interval magnitude of ``h_j`` on the box::

    e_{j+1} = |W| e_j + gamma_{n+2} (|W| (H_j + e_j) + |b|) + u |W| (H_j + e_j)

(the last term when the weights are not representable in the format and are
rounded on conversion); ReLU is 1-Lipschitz so it does not increase ``e``.
"""

from __future__ import annotations

import numpy as np

from fearl.nn.network import Network
from fearl.solvers.query import Query
from fearl.spec.property import Polytope, UnsafeSet

SEMANTICS = ("real", "float32", "float64")
_UNIT = {"float32": 2.0**-24, "float64": 2.0**-53}
_DTYPE = {"float32": np.float32, "float64": np.float64}
_MAX = {"float32": 1e36, "float64": 1e100}


class SemanticsRangeError(ValueError):
    """The values on the box are too large for the format (overflow possible)."""


def check_semantics(semantics: str) -> str:
    if semantics not in SEMANTICS:
        raise ValueError(f"semantics must be one of {', '.join(SEMANTICS)}, got {semantics!r}")
    return semantics


def evaluation_error_bound(net: Network, lo, hi, semantics: str) -> np.ndarray:
    """Per output ``(n_out,)``: ``|f_fmt(x) - f_real(x)|`` is at most this for every ``x`` in the box.

    Raises:
        SemanticsRangeError: magnitudes on the box could overflow the format, or the network's
            source rounds between operations this layer-by-layer model does not see
            (:attr:`Network.unmodelled_rounding`).
    """
    from fearl.solvers.bounds import interval_bounds

    if check_semantics(semantics) == "real":
        return np.zeros(net.output_dim)
    if getattr(net, "unmodelled_rounding", ""):
        # e.g. (x + 128) - 128 folded into x: onnxruntime rounds x to a multiple of 2^-16 there, which a
        # bound for one product and one bias per layer does not cover (it once gave a false float32 HOLDS)
        raise SemanticsRangeError(net.unmodelled_rounding)
    u = _UNIT[semantics]
    dt = _DTYPE[semantics]
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    layers = interval_bounds(net, lo[None], hi[None])
    H = np.maximum(np.abs(lo), np.abs(hi))
    e = np.zeros_like(H)
    with np.errstate(over="ignore", invalid="ignore"):
        for j, (w, b) in enumerate(zip(net.weights, net.biases)):
            wa = np.abs(w)
            n = w.shape[1] + 2
            gamma = n * u / (1.0 - n * u)
            exact_w = np.array_equal(w.astype(dt).astype(np.float64), w) and np.array_equal(
                b.astype(dt).astype(np.float64), b)
            he = H + e
            e = wa @ e + gamma * (wa @ he + np.abs(b)) + (0.0 if exact_w else 2.0 * u * (wa @ he + np.abs(b)))
            e = e * (1.0 + 1e-12) + 1e-300  # this computation's own float64 round-off
            l, h = layers[j][0][0], layers[j][1][0]
            H = np.maximum(np.abs(l), np.abs(h)) if j == net.n_layers - 1 else np.maximum(h, 0.0)
            if not (np.all(np.isfinite(e)) and np.max(H + e, initial=0.0) <= _MAX[semantics]):
                raise SemanticsRangeError(
                    f"layer {j}: values may reach {float(np.max(H + e, initial=0.0)):.3g}, too close to the "
                    f"{semantics} range for a sound rounding bound")
    return e


def enlarge(query: Query, err: np.ndarray) -> Query:
    """``query`` with every unsafe row ``A_i y <= b_i`` relaxed to ``A_i y <= b_i + |A_i| err``."""
    polys = []
    for p in query.polytopes:
        A = np.asarray(p.A, dtype=np.float64).reshape(-1, query.unsafe.n_outputs)
        b = np.asarray(p.b, dtype=np.float64)
        slack = (np.abs(A) @ err) * (1.0 + 1e-12)
        polys.append(Polytope(A, np.nextafter(b + slack, np.inf) if A.shape[0] else b))
    slack_ok = tuple(polys)
    unsafe = UnsafeSet(slack_ok, query.unsafe.n_outputs, forbidden_actions=query.unsafe.forbidden_actions)
    return Query(query.box, unsafe, name=query.name, d_s=query.d_s)


def forward_in(net: Network, x, semantics: str) -> np.ndarray:
    """``f(x)`` evaluated in the format of ``semantics`` (numpy, layer by layer), as float64."""
    if check_semantics(semantics) in ("real", "float64"):
        return net.forward(x)
    dt = _DTYPE[semantics]
    h = np.asarray(x, dtype=np.float64).astype(dt)
    last = net.n_layers - 1
    with np.errstate(over="ignore", invalid="ignore"):
        for i, (w, b) in enumerate(zip(net.weights, net.biases)):
            h = (w.astype(dt) @ h + b.astype(dt)).astype(dt)
            if i < last:
                h = np.maximum(h, dt(0.0))
    return h.astype(np.float64)
