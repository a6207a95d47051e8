"""Replaying a candidate witness in float64 before anyone calls it a violation."""

from __future__ import annotations

from fractions import Fraction

import numpy as np

from fearl.nn.network import Network
from fearl.result import Counterexample
from fearl.solvers.query import Query

#: Inputs may be off the box by this much (solver round-off) before replay clips them.
BOX_TOL = 1e-9

_U = np.finfo(np.float64).eps / 2.0


def _inside_exactly(A: np.ndarray, b: np.ndarray, y: np.ndarray, tol: float) -> bool:
    """Whether ``A y - b <= tol`` row by row, decided in exact rationals (``y``, ``A``, ``b`` finite)."""
    fy = [Fraction(float(v)) for v in y]
    t = Fraction(float(tol))
    for i in range(A.shape[0]):
        s = -Fraction(float(b[i]))
        for j in np.flatnonzero(A[i]):
            s += Fraction(float(A[i, j])) * fy[j]
        if s > t:
            return False
    return True


def replay(net: Network, query: Query, x, *, tol: float = 0.0) -> tuple[Counterexample | None, str]:
    """Check a candidate witness ``x`` for ``query`` in float64.

    The input is clipped into the box if it is within ``BOX_TOL`` of it
    (solvers return vertices with round-off) and then run through ``net``.
    Whether the float64 outputs ``y`` lie in an unsafe polytope is decided
    **exactly** (``A y <= b`` in rationals over the float64 values of ``y``):
    the float64 residual ``fl(A y - b)`` can round a point just outside the
    polytope onto its boundary (``y = (1, 2^-60)``, ``y0 + y1 <= 1``).  Outputs
    that are not finite (overflow, ``inf - inf``) are never a witness.

    Args:
        net: the network.
        query: the question the witness claims to answer "yes" to.
        x: candidate input, shape ``(n_inputs,)``.
        tol: how far outside a polytope (``A y - b <= tol``) still counts; 0 by default.

    Returns:
        ``(counterexample, "")`` when the replay confirms it, else
        ``(None, reason)``.
    """
    x = np.asarray(x, dtype=np.float64).reshape(-1)
    box = query.box
    if x.shape != box.lo.shape:
        return None, f"witness has {x.size} inputs, box has {box.dim}"
    if not np.all(np.isfinite(x)):
        return None, "witness is not finite"
    if np.any(x < box.lo - BOX_TOL) or np.any(x > box.hi + BOX_TOL):
        worst = float(np.max(np.maximum(box.lo - x, x - box.hi)))
        return None, f"witness lies outside the input box by {worst:.3g}"
    x = np.clip(x, box.lo, box.hi)
    with np.errstate(over="ignore", invalid="ignore"):
        y = net.forward(x)
    hit, why = unsafe_disjunct(query.polytopes, y, tol=tol)
    if hit is None:
        return None, why
    k, margin = hit
    action = int(np.argmax(y)) if query.unsafe.forbidden_actions is not None else None
    return Counterexample(x=x, outputs=y, d_s=query.d_s, action=action, disjunct=k, margin=margin), ""


def unsafe_disjunct(polytopes, y, *, tol: float = 0.0) -> tuple[tuple[int, float] | None, str]:
    """The first unsafe polytope that ``y`` lies in (``A y - b <= tol``), decided exactly.

    The float64 residual ``fl(A y - b)`` is within ``gamma_{n+2} (|A| |y| + |b|)``
    of the exact one: a residual above ``tol`` by more than that is outside for
    sure; anything closer is decided in rationals over the float64 values of
    ``y``, ``A`` and ``b`` (the rounded residual can put a point just outside a
    polytope onto its face: ``y = (1, 2^-60)``, ``y0 + y1 <= 1``).

    Args:
        polytopes: the unsafe disjuncts (``.A (m, n)``, ``.b (m,)``, ``.margin(y)``).
        y: output vector ``(n,)``.
        tol: how far outside a polytope still counts.

    Returns:
        ``((index, margin), "")`` with the margin capped at ``tol`` (the point is inside
        exactly), or ``(None, reason)``; outputs that are not finite never count.
    """
    y = np.asarray(y, dtype=np.float64).reshape(-1)
    if not np.all(np.isfinite(y)):
        return None, "replayed output is not finite"
    if not polytopes:
        return None, "query has no unsafe disjunct"
    with np.errstate(over="ignore", invalid="ignore"):
        margins = [float(p.margin(y)) for p in polytopes]
    best = min(margins)
    for k in np.argsort(margins, kind="stable"):
        p = polytopes[int(k)]
        if p.A.shape[0]:
            n = p.A.shape[1] + 2
            with np.errstate(over="ignore", invalid="ignore"):
                slack = 2.0 * (n * _U / (1.0 - n * _U)) * float(np.max(np.abs(p.A) @ np.abs(y) + np.abs(p.b)))
            if margins[k] - slack > tol and np.isfinite(margins[k] - slack):
                continue
            if not _inside_exactly(p.A, p.b, y, tol):
                continue
        return (int(k), margins[k] if margins[k] <= tol else float(tol)), ""
    if best <= tol:
        return None, (f"replayed output is outside every unsafe disjunct (its float64 residual rounds to "
                      f"{best:.3g}, but A y - b > {tol:g} in exact arithmetic)")
    return None, f"replayed output is outside every unsafe disjunct (best margin {best:.3g} > {tol:g})"
