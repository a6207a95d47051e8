"""Replaying a candidate witness in float64 before anyone calls it a violation."""

from __future__ import annotations

import numpy as np

from fearl.nn.network import Network
from fearl.result import Counterexample
from fearl.solvers.query import Query

#: Inputs may be off the box by this much (solver round-off) before replay clips them.
BOX_TOL = 1e-9


def replay(net: Network, query: Query, x, *, tol: float = 0.0) -> tuple[Counterexample | None, str]:
    """Check a candidate witness ``x`` for ``query`` in float64.

    The input is clipped into the box if it is within ``BOX_TOL`` of it
    (solvers return vertices with round-off) and then run through ``net``.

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
    y = net.forward(x)
    margins = [float(p.margin(y)) for p in query.polytopes]
    if not margins:
        return None, "query has no unsafe disjunct"
    k = int(np.argmin(margins))
    if margins[k] > tol:
        return None, f"replayed output is outside every unsafe disjunct (best margin {margins[k]:.3g} > {tol:g})"
    action = int(np.argmax(y)) if query.unsafe.forbidden_actions is not None else None
    return Counterexample(x=x, outputs=y, d_s=query.d_s, action=action, disjunct=k, margin=margins[k]), ""
