"""Fifteenth pass: the MILP's tolerance margin, LP tightening and face samples against an independent oracle.

Found: HiGHS 1.16 declared a well-scaled 19-binary MILP infeasible at FEARL's integrality tolerance
(``mip_feasibility_tolerance = 1e-9``) although a real point satisfies it with slack 5.5e-5 (the margin;
it still did with the margin raised tenfold): ``milp`` and ``exact`` answered ``holds`` on a violated property. Every HiGHS "infeasible" is now
confirmed by a second solve at HiGHS's default integrality tolerance (:data:`fearl.solvers.milp.CONFIRM_MIP_TOLERANCE`).

Ground truth here never comes from fearl: exact rational (``Fraction``) forward passes of the stored
float64 weights, and points chosen by ``scipy.optimize.linprog``, checked exactly.
"""

from __future__ import annotations

from fractions import Fraction as F

import numpy as np
import pytest

from fearl.box import Box
from fearl.nn.network import Network
from fearl.solvers import bab, milp
from fearl.solvers.query import Query
from fearl.spec.property import Polytope, UnsafeSet


def _exact_pre(weights, biases, x):
    """Every layer's pre-activations of ``x`` in exact rationals over the stored weights."""
    h = [F(float(v)) for v in x]
    out = []
    for k, (W, b) in enumerate(zip(weights, biases)):
        z = [sum((F(float(w)) * hj for w, hj in zip(row, h)), F(float(bi))) for row, bi in zip(W, b)]
        out.append(z)
        h = z if k == len(weights) - 1 else [max(v, F(0)) for v in z]
    return out


# A 4-6-7-8-3 head with dyadic weights; the forbidden action 2 ties action 1 at the box corner x0 up to
# 1.07e-15 (exactly: y2 - y1 >= 0 there, so the property is violated in real arithmetic).
W = [[[0.5, -0.125, -1.625, 0.25], [0.5, -0.125, -1.625, 0.25], [-2.375, -0.75, -0.625, 0.125],
      [-1.625, -1.375, -1.0, 0.25], [1.875, 2.0, -1.375, 0.5], [0.375, 1.5, 0.125, -0.0]],
     [[1.5, -0.75, -0.25, 0.125, 0.5, 0.125], [1.5, -0.75, -0.25, 0.125, 0.5, 0.125],
      [-0.0, -1.25, -0.75, 0.625, 1.125, -0.125], [-2.125, 1.0, 0.75, -0.5, 2.875, -0.875],
      [-0.375, 0.125, 1.875, -1.125, 0.5, -0.5], [1.0, 0.625, 0.625, -0.25, 0.625, 2.0],
      [1.125, 0.375, -0.25, -0.125, 0.375, 0.25]],
     [[0.125, 0.625, 1.375, -0.125, 0.125, 0.625, 1.75], [0.625, -0.375, -1.375, 2.5, -0.125, 0.375, -0.375],
      [1.75, 1.25, 1.625, 0.5, -2.0, 0.25, -0.125], [-0.875, 1.0, 1.375, 0.375, 1.25, 0.375, -0.25],
      [0.5, -1.125, 0.875, 1.75, -1.25, -0.75, 0.375], [-2.25, -1.375, 0.625, 0.75, -1.5, -0.125, -1.5],
      [-1.375, 0.75, -1.0, -0.125, 0.25, 1.375, 0.375], [0.125, 1.125, 0.125, 1.125, 0.875, -0.5, -0.75]],
     [[-0.25, -1.0, 1.5, -0.625, -0.125, -1.0, -0.875, -0.0], [0.75, 0.125, 0.375, -0.375, 0.0, 0.5, 2.5, 0.5],
      [0.375, -2.125, 0.5, 1.0, 0.5, -1.625, 0.875, -1.5]]]
B = [[0.375, 0.375, -0.0, -0.5, -0.125, 0.125], [-0.125, -0.125, -0.25, -0.25, 0.625, 0.125, 0.5],
     [0.125, 0.125, 0.125, 0.5, -0.125, 0.25, -0.125, 0.125], [-0.375, -0.0, -0.3994134962238274]]
LO = [-0.4834911955705484, -1.5437302645750872, 0.5730244529719827, -0.4122110948215728]
HI = [0.8945273523091334, -0.165219225849896, 0.7324739612534797, -0.11322285996003745]
X0 = [0.2734227218389473, -1.5437302645750872, 0.5730244529719827, -0.11322285996003745]


def _tie_case():
    net = Network([np.array(w) for w in W], [np.array(b) for b in B])
    q = Query(Box(np.array(LO), np.array(HI)), UnsafeSet.from_forbidden_actions([2], 3))
    return net, q


def test_tie_case_is_violated_in_real_arithmetic():
    assert all(lo <= x <= hi for lo, x, hi in zip(LO, X0, HI))
    y = _exact_pre(W, B, X0)[-1]
    assert y[2] >= y[0] and y[2] >= y[1]  # action 2 is (weakly) the best: unsafe, ties count
    assert y[2] - y[1] < F(1, 10**14)  # by 1.07e-15 only


@pytest.mark.parametrize("config", [{}, {"recheck": "none"}, {"presolve": "off"}, {"lp_tighten_above": -1}])
def test_regression_highs_infeasible_at_tight_integrality_tolerance_is_not_a_proof(config):
    """HiGHS 1.16 (presolve off, the default below 25 binaries) said "infeasible" at the margin-enlarged
    unsafe set (the real point x0 satisfies it with slack 5e-5, and still at 10x the margin)."""
    net, q = _tie_case()
    r = milp.decide(net, q, config=config, deadline=None)
    assert r.status.value != "holds", r.stats


@pytest.mark.parametrize("config", [{}, {"portfolio": False}])
def test_regression_exact_on_the_tie_case_is_not_holds(config):
    net, q = _tie_case()
    assert bab.decide(net, q, config=config).status.value != "holds"


def test_regression_one_wrong_infeasible_from_highs_is_not_enough(monkeypatch):
    """Whatever HiGHS's first solve says "infeasible", HOLDS needs the confirming solve too (simulated:
    the first solve of every disjunct is forced to "infeasible" on a net violated on half its box)."""
    real = milp._solve_disjunct

    def first_says_infeasible(*args, **kwargs):
        if kwargs.get("mip_tol") is None:
            return "infeasible", None, 0
        return real(*args, **kwargs)

    monkeypatch.setattr(milp, "_solve_disjunct", first_says_infeasible)
    net, q = _tie_case()
    wide = Query(q.box, UnsafeSet((Polytope(np.array([[1.0, 0.0, 0.0]]), np.array([0.0])),), 3))  # y0 <= 0
    x = np.array(X0)
    assert net.forward(x)[0] < 0.0  # violated at x0 (by 1.2, in float64 too)
    r = milp.decide(net, wide, config={"recheck": "none"})
    assert r.status.value == "violated"
    assert r.stats["confirm_milps"] == 1 and r.stats["confirm_disagreed"] == 1


def test_holds_is_still_proved_and_the_confirming_solve_is_counted():
    net, q = _tie_case()
    # y0 >= 40 is far out of reach on the box: both solves say infeasible
    far = Query(q.box, UnsafeSet((Polytope(np.array([[-1.0, 0.0, 0.0]]), np.array([-40.0])),), 3))
    r = milp.decide(net, far, config={"lp_tighten_above": 10**9})
    if r.stats.get("milps"):  # bounds may already exclude it
        assert r.status.value == "holds"
        assert r.stats.get("confirm_milps", 0) == r.stats["milps"]


# ------------------------------------------------------------------ LP tightening, checked exactly
def _random_net(rng, sizes, scale):
    Ws, bs = [], []
    for k in range(len(sizes) - 1):
        s = scale ** rng.uniform(-1, 1)
        Ws.append(rng.standard_normal((sizes[k + 1], sizes[k])) * s)
        bs.append(0.3 * rng.standard_normal(sizes[k + 1]) * s)
    return Ws, bs


def _layer_extreme_points(Ws, bs, lo, hi, k, j, sense, x_seed):
    """A point of ``x_seed``'s activation region that extremises neuron ``(k, j)`` (scipy linprog)."""
    from scipy.optimize import linprog

    n = lo.size
    M, c = np.eye(n), np.zeros(n)
    G, h = [], []
    pre = x_seed.copy()
    for W, b in zip(Ws[:k], bs[:k]):
        M, c = W @ M, W @ c + b
        z = W @ pre + b
        act = z > 0
        for i in range(W.shape[0]):
            G.append(-M[i] if act[i] else M[i])
            h.append(c[i] if act[i] else -c[i])
        M, c = M * act[:, None], c * act
        pre = np.maximum(z, 0)
    row = Ws[k][j] @ M
    res = linprog(sense * row, A_ub=np.array(G) if G else None, b_ub=np.array(h) if h else None,
                  bounds=list(zip(lo, hi)), method="highs")
    return None if res.status != 0 else np.clip(res.x, lo, hi)


@pytest.mark.parametrize("seed", range(6))
def test_lp_tightened_bounds_contain_every_exact_value(seed):
    """Every LP-tightened bound contains the exact pre-activation at random points, box corners and the
    extremes of each point's linear region (independent LPs), evaluated in rationals."""
    from fearl.solvers import bounds as bd
    from fearl.solvers.lp_bounds import tighten

    rng = np.random.default_rng(1500 + seed)
    sizes = [int(rng.integers(2, 5)), 8, 8, 6, 2]
    Ws, bs = _random_net(rng, sizes, [1.0, 1e3, 1e-3, 1e5][seed % 4])
    net = Network(Ws, bs)
    c = rng.uniform(-1, 1, sizes[0])
    r = rng.uniform(0.05, 1.0, sizes[0]) * (1e-6 if seed == 5 else 1.0)
    lo, hi = c - r, c + r
    lb = [(p[0], u[0]) for p, u in bd.crown_layer_bounds(net, lo[None], hi[None])]
    out, st = tighten(net, lo, hi, lb)
    assert st["lps"] > 0 or not any(((l < 0) & (u > 0)).any() for l, u in lb[1:-1])
    pts = [lo + rng.random(sizes[0]) * (hi - lo) for _ in range(12)]
    pts += [np.where(rng.random(sizes[0]) < 0.5, lo, hi) for _ in range(4)]
    for k in range(1, net.n_layers - 1):
        for j in np.flatnonzero((lb[k][0] < 0) & (lb[k][1] > 0))[:4]:
            for sense in (1.0, -1.0):
                p = _layer_extreme_points(Ws, bs, lo, hi, k, j, sense, pts[int(rng.integers(0, len(pts)))])
                if p is not None:
                    pts.append(p)
    for x in pts:
        zs = _exact_pre(Ws, bs, x)
        for k in range(net.n_layers - 1):
            l, u = out[k]
            for j in range(l.size):
                assert F(float(l[j])) <= zs[k][j] <= F(float(u[j])), (k, j)


# ------------------------------------------------------------------ face samples and the falsify share
@pytest.mark.parametrize("lo,hi", [
    ([0.0, -1.0], [5e-324, 1.0]),
    ([-1e90, 3.0], [1e90, 3.0]),
    ([1.0, 2.0**-1074], [1.0 + 2.0**-52, 2.0**-1073]),
    ([-1.7e308, 0.0], [1.7e308, 1.0]),
])
def test_face_samples_never_leave_the_box(lo, hi):
    from fearl.solvers.falsify import face_samples

    lo, hi = np.array(lo), np.array(hi)
    with np.errstate(over="ignore", invalid="ignore"):
        X = face_samples(lo, hi, 2000, np.random.default_rng(0), 0.5)
    fin = np.all(np.isfinite(X), axis=1)
    assert np.all((X[fin] >= lo) & (X[fin] <= hi))
    with np.errstate(over="ignore"):
        finite_width = bool(np.all(np.isfinite(hi - lo)))
    if finite_width:
        assert fin.all()


def test_a_near_tie_head_is_never_refuted_by_a_sample_that_is_safe_in_float64():
    """``y1 - y0 = 2^-60 > 0`` in real arithmetic and float64 alike on the whole box: no sample, face sample
    or top-up of the falsify share may turn into a witness (and the answer is not ``violated``)."""
    from fearl.solvers.falsify import falsify

    W0 = np.array([[1.0, 0.0], [0.0, 1.0]])
    b0 = np.array([0.0, 0.0])
    W1 = np.array([[1.0, 0.0], [1.0, 0.0]])
    b1 = np.array([0.0, 2.0**-60])  # y1 = x0 + 2^-60 > x0 = y0 exactly; float64 ties at x0 >= 2^-8
    net = Network([W0, W1], [b0, b1])
    q = Query(Box(np.array([0.0, 0.0]), np.array([1.0, 1.0])), UnsafeSet.from_forbidden_actions([0], 2))
    for s in range(3):
        cex = falsify(net, q, rng=np.random.default_rng(s), face_pin=0.9)
        if cex is not None:  # a float64 tie is a float64 witness: it must really be one
            y = net.forward(cex.x)
            assert y[0] >= y[1]
    r = bab.decide(net, q, config={"falsify_share": 0.9, "face_pin": 0.9, "portfolio": False}, seed=1)
    if r.status.value == "violated":
        y = net.forward(r.counterexample.x)
        assert y[0] >= y[1] and np.all(r.counterexample.x >= 0) and np.all(r.counterexample.x <= 1)
