"""Property-based soundness checks shared by every backend (used by conformance.py and test_soundness.py).

Random tiny networks built to stress the arithmetic: weights from 1e-6 to 1e6,
neurons that cancel (the same neuron twice with opposite output weights),
exact ties between action scores, degenerate coordinates (``lo == hi``), huge
(1e6) and tiny (1e-9) intervals.  For every answer:

* ``HOLDS`` must be confirmed by an exact rational referee: z3 over the
  rationals with an encoding independent of the backends' float64 pre-fixing
  (``If``-ReLUs, no interval bounds), which must answer ``unsat``;
* ``VIOLATED`` must replay in float64 (:func:`conformance.check_contract`).

A referee that cannot decide in its time limit makes the example
inconclusive (not a pass of the backend's claim: ``hypothesis.assume``).
"""

from __future__ import annotations

import time
from fractions import Fraction

import numpy as np
from hypothesis import assume
from hypothesis import strategies as st

from fearl.box import Box
from fearl.nn.network import Network
from fearl.result import Status
from fearl.solvers import registry
from fearl.solvers.query import Query
from fearl.solvers.replay import replay
from fearl.spec.property import UnsafeSet


def _q(z3, v, ctx):
    f = Fraction(float(v))
    return z3.RealVal(f"{f.numerator}/{f.denominator}", ctx)


def rational_referee(net: Network, query: Query, timeout_s: float = 10.0) -> str:
    """``"unsat"`` (no real input of the box is unsafe), ``"sat"`` or ``"unknown"``, in exact rationals."""
    import z3

    ctx = z3.Context()
    s = z3.Solver(ctx=ctx)
    s.set("timeout", int(timeout_s * 1000))
    box = query.box
    h = [z3.Real(f"x{i}", ctx) for i in range(box.dim)]
    for i, v in enumerate(h):
        s.add(v >= _q(z3, box.lo[i], ctx), v <= _q(z3, box.hi[i], ctx))
    zero = z3.RealVal(0, ctx)
    for li, (w, b) in enumerate(zip(net.weights, net.biases)):
        pre = [z3.Sum([_q(z3, w[j, k], ctx) * h[k] for k in range(w.shape[1])] + [_q(z3, b[j], ctx)])
               for j in range(w.shape[0])]
        h = pre if li == net.n_layers - 1 else [z3.If(p >= 0, p, zero) for p in pre]
    disj = []
    for p in query.polytopes:
        rows = [z3.Sum([_q(z3, p.A[i, k], ctx) * h[k] for k in range(p.A.shape[1])]) <= _q(z3, p.b[i], ctx)
                for i in range(p.A.shape[0])]
        disj.append(z3.And(*rows) if rows else z3.BoolVal(True, ctx))
    s.add(z3.Or(*disj))
    ans = s.check()
    if ans == z3.sat:
        return "sat"
    return "unsat" if ans == z3.unsat else "unknown"


# --- strategies -------------------------------------------------------------------
def _weight(draw) -> float:
    kind = draw(st.sampled_from(["scaled", "scaled", "zero", "one", "half"]))
    if kind == "zero":
        return 0.0
    if kind == "one":
        return draw(st.sampled_from([1.0, -1.0]))
    if kind == "half":
        return draw(st.sampled_from([0.5, -0.5, 0.25, 0.1]))
    mant = draw(st.floats(0.1, 1.0, allow_nan=False))
    exp = draw(st.integers(-6, 6))
    return float(draw(st.sampled_from([1.0, -1.0])) * mant * 10.0**exp)


@st.composite
def instances(draw):
    """``(net, query)``: 1-2 inputs, one or two hidden layers of 2-3, 2-3 outputs."""
    n_in = draw(st.integers(1, 2))
    depth = draw(st.integers(1, 2))
    sizes = [n_in] + [draw(st.integers(2, 3)) for _ in range(depth)] + [draw(st.integers(2, 3))]
    ws, bs = [], []
    for a, c in zip(sizes[:-1], sizes[1:]):
        W = np.array([[_weight(draw) for _ in range(a)] for _ in range(c)])
        b = np.array([_weight(draw) for _ in range(c)])
        ws.append(W)
        bs.append(b)
    if draw(st.booleans()) and sizes[-2] >= 2 and depth >= 1:
        # cancellation: hidden neuron 1 := neuron 0 (scaled copy); outputs use them with opposite signs
        big = 10.0 ** draw(st.integers(3, 6))
        ws[-2][1] = ws[-2][0]
        bs[-2][1] = bs[-2][0]
        ws[-1][0, 0], ws[-1][0, 1] = big, -big
    if draw(st.booleans()):
        # exact tie: output 1 is a copy of output 0
        ws[-1][1] = ws[-1][0]
        bs[-1][1] = bs[-1][0]
    net = Network(tuple(ws), tuple(bs), name="hyp")
    lo, hi = [], []
    for _ in range(n_in):
        c = draw(st.sampled_from([0.0, 0.5, -1.0, 1.0, 1e3]))
        width = draw(st.sampled_from([0.0, 1e-9, 1e-3, 1.0, 2.0, 1e6]))
        lo.append(c - width / 2)
        hi.append(c + width / 2)
    n_out = sizes[-1]
    forb = draw(st.lists(st.integers(0, n_out - 1), min_size=1, max_size=n_out - 1, unique=True))
    if draw(st.booleans()):
        # near-tie: move another action's score so the best sampled gap to a forbidden one is +-tiny
        # (decision boundary at the edge of the box: stresses every round-off allowance)
        f = forb[0]
        j = next(i for i in range(n_out) if i not in forb)
        rng = np.random.default_rng(draw(st.integers(0, 2**16)))
        X = rng.uniform(lo, hi, size=(256, n_in))
        gap = net.forward(X)[:, f] - net.forward(X)[:, j]
        g = float(np.max(gap))
        scale = max(1.0, float(np.max(np.abs(net.forward(X)))))
        tiny = draw(st.sampled_from([0.0, 1e-12, -1e-12, 1e-9, -1e-9, 1e-6, -1e-6])) * scale
        b = net.biases[-1].copy()
        b[j] += g - tiny
        if np.isfinite(b[j]):
            net = Network(net.weights, net.biases[:-1] + (b,), name="hyp-near-tie")
    return net, Query(Box(lo, hi), UnsafeSet.from_forbidden_actions(sorted(forb), n_out), name="hyp")


def check_sound(backend: str, net: Network, query: Query, config=None, timeout: float = 5.0) -> Status:
    """Decide with ``backend`` and confirm the answer (HOLDS: rational referee; VIOLATED: replay)."""
    r = registry.get_backend(backend)(net, query, config=config, deadline=time.perf_counter() + timeout, seed=0)
    assert r.status is not Status.ERROR, f"{backend} error: {r.reason}"
    if r.status is Status.VIOLATED:
        cex, why = replay(net, query, r.counterexample.x)
        assert cex is not None, f"{backend} witness does not replay: {why}"
    if r.status is Status.HOLDS:
        ref = rational_referee(net, query)
        assume(ref != "unknown")
        assert ref == "unsat", (f"{backend} says HOLDS ({r.guarantee.kind.value}) but exact rational arithmetic "
                                f"has an unsafe input: weights={[w.tolist() for w in net.weights]} "
                                f"biases={[b.tolist() for b in net.biases]} box={query.box}")
    return r.status
