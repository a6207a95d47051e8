"""Adversarial soundness audit of the solver backends (false proofs only).

Every test here can fail: each asserts that no backend says ``HOLDS`` (and no
bound is reported) where exact rational arithmetic shows the opposite.  Ground
truth never comes from the code under test:

* pre-activations and outputs are evaluated in exact rationals
  (:class:`fractions.Fraction`) at concrete inputs;
* the extreme points used as adversarial inputs come from brute-force
  enumeration of the ReLU activation patterns with one ``scipy`` LP per
  pattern (the point an LP returns is only a *candidate*: its value is then
  computed exactly, so an inaccurate LP can only weaken a test, never make it
  fail wrongly);
* a "violated" instance is built by moving an output bias so that the exact
  value at such a point is ``>= 0`` (a tie counts as unsafe).

Attacked: the LP tightening of big-M constants (``fearl/solvers/lp_bounds.py``)
with every neuron unstable, degenerate and 1e-9-thin boxes, weights from 1e-8
to 1e6, duplicated neurons and zero rows; non-optimal / interrupted HiGHS
statuses; cancelled and time-limited MILPs; the MILP race of the ``exact``
portfolio (thread and process), including stale answers across queries;
CROWN / IBP containment in exact arithmetic; a property violated at exactly one
vertex, or one interior point, of the box.
"""

from __future__ import annotations

import itertools
import threading
import time
from fractions import Fraction as F

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fearl.box import Box
from fearl.nn.network import Network
from fearl.result import Status
from fearl.solvers import bounds as bd
from fearl.solvers import milp, registry
from fearl.solvers.lp_bounds import dual_bound, tighten
from fearl.solvers.query import Query
from fearl.solvers.replay import replay
from fearl.spec.property import UnsafeSet

AUDIT = settings(deadline=None, derandomize=True, database=None,
                 suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much, HealthCheck.data_too_large])


# --- exact ground truth ------------------------------------------------------------------------
def exact_layers(net: Network, x) -> list[list[F]]:
    """Every layer's pre-activation at ``x`` in exact rationals (the real-arithmetic network)."""
    h = [F(float(v)) for v in np.asarray(x, dtype=np.float64).reshape(-1)]
    out = []
    for k, (W, b) in enumerate(zip(net.weights, net.biases)):
        z = [sum((F(float(W[i, j])) * h[j] for j in range(W.shape[1]) if W[i, j] != 0.0), F(float(b[i])))
             for i in range(W.shape[0])]
        out.append(z)
        h = [max(v, F(0)) for v in z]
    return out


def regions(net: Network, upto: int):
    """Activation regions of hidden layers ``0..upto-1``: ``(A_ub, b_ub, M, c)`` with layer ``upto``'s
    pre-activation ``M x + c`` on the region ``A_ub x <= b_ub`` (float64, for candidate points only)."""
    sizes = [w.shape[0] for w in net.weights[:upto]]
    n = net.input_dim
    for pat in itertools.product([False, True], repeat=sum(sizes)):
        M, c, rows, rhs, at = np.eye(n), np.zeros(n), [np.zeros((0, n))], [np.zeros(0)], 0
        for k, s in enumerate(sizes):
            M, c = net.weights[k] @ M, net.weights[k] @ c + net.biases[k]
            act = np.array(pat[at : at + s])
            at += s
            rows.append(np.where(act[:, None], -M, M))
            rhs.append(np.where(act, c, -c))
            M, c = M * act[:, None], c * act
        yield np.vstack(rows), np.concatenate(rhs), net.weights[upto] @ M, net.weights[upto] @ c + net.biases[upto]


def extreme_points(net: Network, lo, hi, layer: int, objectives) -> list[np.ndarray]:
    """Candidate maximisers in the box of each ``obj . z_layer`` (one LP per region and objective)."""
    from scipy.optimize import linprog

    best = [(-np.inf, None) for _ in objectives]
    for A_ub, b_ub, M, c in regions(net, layer):
        for i, obj in enumerate(objectives):
            r = linprog(-(obj @ M), A_ub=A_ub if A_ub.size else None, b_ub=b_ub if A_ub.size else None,
                        bounds=list(zip(lo, hi)), method="highs")
            if r.status == 0 and -r.fun + obj @ c > best[i][0]:
                best[i] = (-r.fun + obj @ c, np.clip(r.x, lo, hi))
    return [x for _, x in best if x is not None]


def corners(lo, hi, limit: int = 64) -> list[np.ndarray]:
    pts = itertools.product(*[(a,) if a == b else (a, b) for a, b in zip(lo, hi)])
    return [np.array(p, dtype=np.float64) for p in itertools.islice(pts, limit)]


def decide(backend, net, q, config=None, timeout=10.0):
    return registry.get_backend(backend)(net, q, config=config, deadline=time.perf_counter() + timeout, seed=0)


# --- strategies ------------------------------------------------------------------------------------
@st.composite
def nets(draw, min_layers: int = 2, max_width: int = 4, max_in: int = 3):
    """Small nets stressing the arithmetic: per-entry weight scales 1e-8..1e6, zero rows, duplicated neurons."""
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    n_hidden = draw(st.integers(min_layers, 2))
    sizes = [draw(st.integers(1, max_in))] + [draw(st.integers(2, max_width)) for _ in range(n_hidden)] + [2]
    lo_e, hi_e = draw(st.sampled_from([(0, 0), (-2, 2), (-8, 4), (2, 6), (-3, 0)]))
    ws, bs = [], []
    for a, c in zip(sizes[:-1], sizes[1:]):
        W = rng.normal(size=(c, a)) * 10.0 ** rng.integers(lo_e, hi_e + 1, size=(c, a))
        b = rng.normal(size=c) * 10.0 ** rng.integers(lo_e, hi_e + 1, size=c)
        W[rng.random((c, a)) < 0.15] = 0.0
        if draw(st.booleans()):
            W[-1] = 0.0  # a zero row (its neuron is the constant relu(b))
        if c >= 2 and draw(st.booleans()):
            W[1], b[1] = W[0], b[0]  # a duplicated neuron
        ws.append(W)
        bs.append(b)
    return Network(tuple(ws), tuple(bs), name="audit")


@st.composite
def boxes(draw, n: int):
    centre = np.array([draw(st.sampled_from([0.0, 0.3, -0.7, 1.0, 12.5])) for _ in range(n)])
    width = np.array([draw(st.sampled_from([0.0, 0.0, 1e-9, 1e-6, 0.5, 2.0])) for _ in range(n)])
    return centre - width / 2, centre + width / 2


def _in_range(net, lo, hi) -> bool:
    return bool(bd.box_magnitudes(net, lo[None], hi[None])[0] < 1e12)


# === 1. LP tightening of the big-M constants (fearl/solvers/lp_bounds.py) =========================
def _widened_crown(net, lo, hi, widen: float):
    """CROWN bounds, hidden layers widened by ``widen * (1 + |b|)``: still valid, and every neuron unstable."""
    lb = [(p[0], q[0]) for p, q in bd.crown_layer_bounds(net, lo[None], hi[None])]
    out = []
    for k, (l, u) in enumerate(lb):
        if k < len(lb) - 1:
            l, u = np.minimum(l, -widen) - widen * (1 + np.abs(l)), np.maximum(u, widen) + widen * (1 + np.abs(u))
        out.append((l, u))
    return out


def _assert_contains(bounds, net, xs, what):
    for x in xs:
        z = exact_layers(net, x)
        for k, (l, u) in enumerate(bounds):
            for j in range(len(z[k])):
                assert F(float(l[j])) <= z[k][j] <= F(float(u[j])), (
                    f"{what}: layer {k} neuron {j}: exact value {float(z[k][j])!r} at x={list(x)} outside "
                    f"[{float(l[j])!r}, {float(u[j])!r}]")


LP_CASES = dict(net=nets(), data=st.data(), widen=st.sampled_from([0.0, 1e-9, 1e-3, 1.0, 1e3]))


@settings(AUDIT, max_examples=60)
@given(**LP_CASES)
def test_lp_tightened_bounds_contain_the_exact_extremes(net, data, widen):
    """Every tightened bound contains the EXACT value at the points where each layer-2 neuron is
    smallest and largest (brute force over the layer-1 patterns), at the corners and at random points."""
    _lp_extremes(net, data, widen)


@pytest.mark.slow
@settings(AUDIT, max_examples=1500, derandomize=False)
@given(**LP_CASES)
def test_lp_tightened_bounds_contain_the_exact_extremes_long(net, data, widen):
    _lp_extremes(net, data, widen)


def _lp_extremes(net, data, widen):
    lo, hi = data.draw(boxes(net.input_dim))
    if not _in_range(net, lo, hi):
        return
    lb = _widened_crown(net, lo, hi, widen)
    new, stats = tighten(net, lo, hi, lb)
    for (l0, u0), (l1, u1) in zip(lb, new):
        assert np.all(l1 >= l0) and np.all(u1 <= u0)
    n2 = net.weights[1].shape[0]
    objs = [e for j in range(n2) for e in (np.eye(n2)[j], -np.eye(n2)[j])]
    rng = np.random.default_rng(0)
    pts = extreme_points(net, lo, hi, 1, objs) + corners(lo, hi) + [lo + rng.random(lo.size) * (hi - lo) for _ in range(4)]
    _assert_contains(new, net, pts, f"tighten (lps={stats['lps']}, tightened={stats['tightened']})")


@pytest.mark.parametrize("seed", range(6))
def test_lp_tightening_of_a_point_box_is_exact_up_to_round_off_and_never_beyond(seed):
    """On a degenerate box (lo == hi) the LP pins every neuron: the bound is the value itself minus the
    rounding allowance.  Too little allowance would cut the exact value off."""
    rng = np.random.default_rng(seed)
    n = 3
    ws = (rng.normal(size=(5, n)) * 1e3, rng.normal(size=(5, 5)) * 1e-3, rng.normal(size=(2, 5)))
    bs = (rng.normal(size=5) * 1e3, rng.normal(size=5) * 1e-3, np.zeros(2))
    net = Network(ws, bs)
    x = rng.uniform(-1, 1, n) * 10.0 ** rng.integers(-3, 3)
    lb = [(p[0], q[0]) for p, q in bd.crown_layer_bounds(net, x[None], x[None])]
    lb[1] = (np.minimum(lb[1][0], -1.0) - 1.0, np.maximum(lb[1][1], 1.0) + 1.0)  # layer 2: all unstable, loose
    new, stats = tighten(net, x, x, lb)
    assert stats["tightened"] > 0
    _assert_contains(new, net, [x], "point box")
    z = exact_layers(net, x)[1]
    l, u = new[1]
    for j in range(5):  # layer 1 is pinned, so the LP is exact: tight up to the (tiny) rounding allowance
        scale = 1.0 + float(abs(z[j])) + 1e3
        assert float(z[j]) - l[j] <= 1e-6 * scale and u[j] - float(z[j]) <= 1e-6 * scale


def _status_patch(monkeypatch, status_name: str):
    import highspy

    S = highspy.HighsModelStatus
    monkeypatch.setattr(highspy._core._Highs, "getModelStatus", lambda self: getattr(S, status_name))


@pytest.mark.parametrize("status", ["kTimeLimit", "kInfeasible", "kUnbounded", "kUnboundedOrInfeasible",
                                    "kInterrupt", "kSolveError", "kNotset", "kIterationLimit"])
def test_lp_tightening_keeps_the_given_bounds_unless_the_lp_is_optimal(monkeypatch, status):
    rng = np.random.default_rng(1)
    net = Network.random([4, 8, 8, 2], rng)
    lo, hi = -np.ones(4), np.ones(4)
    lb = _widened_crown(net, lo, hi, 0.0)
    _status_patch(monkeypatch, status)
    new, stats = tighten(net, lo, hi, lb)
    assert stats["lps"] > 0 and stats["tightened"] == 0
    for (l0, u0), (l1, u1) in zip(lb, new):
        assert np.array_equal(l0, l1) and np.array_equal(u0, u1)


@pytest.mark.parametrize("dual", ["nan", "inf", "huge", "zero", "wrong_length"])
def test_lp_tightening_with_broken_duals_stays_valid(monkeypatch, dual):
    """HiGHS says optimal but hands back garbage duals: every bound must stay valid (exact check)."""
    import highspy

    rng = np.random.default_rng(2)
    net = Network.random([3, 6, 6, 2], rng)
    lo, hi = -np.ones(3), np.ones(3)
    lb = _widened_crown(net, lo, hi, 0.0)
    real = highspy._core._Highs.getSolution

    class Sol:
        def __init__(self, s):
            self.col_value = s.col_value
            y = np.asarray(s.row_dual, dtype=np.float64)
            self.row_dual = list({"nan": np.full_like(y, np.nan), "inf": np.full_like(y, np.inf),
                                  "huge": np.sign(y + 0.5) * 1e150, "zero": np.zeros_like(y),
                                  "wrong_length": np.ones(y.size + 1)}[dual])

    monkeypatch.setattr(highspy._core._Highs, "getSolution", lambda self: Sol(real(self)))
    with np.errstate(over="ignore", invalid="ignore"):
        new, _ = tighten(net, lo, hi, lb)
    pts = corners(lo, hi) + [lo + rng.random(3) * (hi - lo) for _ in range(30)]
    _assert_contains(new, net, pts, f"broken duals ({dual})")


def test_dual_bound_on_an_lp_whose_optimum_is_attained_exactly_at_a_vertex():
    """min x0 + x1 s.t. x0 + x1 >= 1/3 (float), 0 <= x <= 1: the bound must not exceed the float rhs."""
    third = 1.0 / 3.0
    A = np.array([[1.0, 1.0]])
    y_opt = np.array([1.0])
    for y in (y_opt, y_opt * (1 + 1e-15), y_opt * (1 - 1e-15), -y_opt):
        b = dual_bound(np.ones(2), 0.0, np.zeros(2), np.ones(2), np.array([third]), np.array([np.inf]), A, y)
        assert F(b) <= F(third)


# === 2. the MILP (with and without LP tightening), z3, bounds: violated by a hair ===============
BACKENDS = [
    ("milp", {"lp_tighten_above": -1}),
    ("milp", {"lp_tighten_above": -1, "bounds": "ibp"}),
    ("milp", None),
    ("exact", {"portfolio_engine": "thread", "root_pgd_starts": 0}),
    ("exact", {"portfolio": False, "max_depth": 2, "milp_unstable": 0, "split": "widest", "pgd_steps": 0,
               "root_pgd_starts": 0, "falsify_every": 0, "milp": {"lp_tighten_above": -1}}),
    ("z3", None),
    ("z3", {"relu_encoding": "ite", "fix_stable": False, "presample": 0}),
    ("bounds", None),
    ("bounds", {"method": "crown-ibp"}),
]


def _violate_at_optimum(net, lo, hi, delta_rel):
    """Move the output bias so that y0 - y1 is exactly >= 0 (by delta_rel * magnitude) at the brute-force
    maximiser of y0 - y1 (a tie at most).  Returns ``(net', x*)`` or ``None``."""
    xs = extreme_points(net, lo, hi, net.n_layers - 1, [np.array([1.0, -1.0])])
    if not xs:
        return None
    x = xs[0]
    y = exact_layers(net, x)[-1]
    mag = 1.0 + float(abs(y[0])) + float(abs(y[1]))
    b = net.biases[-1].copy()
    b[0] = float(F(float(b[0])) - (y[0] - y[1]) + F(delta_rel * mag))
    net2 = Network(net.weights, net.biases[:-1] + (b,), name="hair")
    y2 = exact_layers(net2, x)[-1]
    if not y2[0] >= y2[1]:  # the float bias rounded it safe: try again with a larger delta
        b[0] = np.nextafter(b[0], np.inf)
        net2 = Network(net.weights, net.biases[:-1] + (b,), name="hair")
        y2 = exact_layers(net2, x)[-1]
        if not y2[0] >= y2[1]:
            return None
    return net2, x


HAIR_CASES = dict(net=nets(max_width=3), data=st.data(), delta=st.sampled_from([0.0, 1e-13, 1e-10, 1e-8, 1e-6]))


@settings(AUDIT, max_examples=30)
@given(**HAIR_CASES)
def test_never_holds_when_violated_by_a_hair_at_the_exact_optimum(net, data, delta):
    _hair(net, data, delta)


@pytest.mark.slow
@settings(AUDIT, max_examples=400, derandomize=False)
@given(**HAIR_CASES)
def test_never_holds_when_violated_by_a_hair_at_the_exact_optimum_long(net, data, delta):
    _hair(net, data, delta)


def _hair(net, data, delta):
    lo, hi = data.draw(boxes(net.input_dim))
    if not _in_range(net, lo, hi):
        return
    got = _violate_at_optimum(net, lo, hi, delta)
    if got is None:
        return
    net2, x = got
    q = Query(Box(lo, hi), UnsafeSet.from_forbidden_actions([0], 2), name="hair")
    if data.draw(st.booleans()):  # a third output duplicating the second: two identical unsafe rows
        W, b = net2.weights[-1], net2.biases[-1]
        net2 = Network(net2.weights[:-1] + (np.vstack([W, W[1:2]]),), net2.biases[:-1] + (np.append(b, b[1]),))
        q = Query(Box(lo, hi), UnsafeSet.from_forbidden_actions([0], 3), name="hair3")
    for backend, cfg in BACKENDS:
        r = decide(backend, net2, q, cfg)
        assert r.status is not Status.ERROR, (backend, r.reason)
        assert r.status is not Status.HOLDS, (
            f"{backend} {cfg}: HOLDS, but x={x.tolist()} is unsafe in exact arithmetic; "
            f"weights={[w.tolist() for w in net2.weights]} biases={[b.tolist() for b in net2.biases]} "
            f"box={lo.tolist()}..{hi.tolist()} stats={r.stats}")
        if r.status is Status.VIOLATED:
            assert replay(net2, q, r.counterexample.x)[0] is not None


def _corner_net(n: int, slack: float) -> Network:
    """y0 - y1 = sum_i x_i - n + slack on [-1, 1]^n through two all-unstable hidden layers:
    layer 1: relu(x_i), relu(-x_i); layer 2: relu(h_i - g_i), relu(g_i - h_i); the only point with
    y0 >= y1 when slack = 0 is the vertex (1, ..., 1) (a tie)."""
    I = np.eye(n)
    W1 = np.vstack([I, -I])
    W2 = np.vstack([np.hstack([I, -I]), np.hstack([-I, I])])
    W3 = np.vstack([np.concatenate([np.ones(n), -np.ones(n)]), np.zeros(2 * n)])
    return Network((W1, W2, W3), (np.zeros(2 * n), np.zeros(2 * n), np.array([slack - n, 0.0])), name="corner")


def _point_net(c: np.ndarray, slack: float) -> Network:
    """y0 - y1 = slack - sum_i |x_i - c_i| (two hidden layers): unsafe only at x = c when slack = 0."""
    n = c.size
    I = np.eye(n)
    W1 = np.vstack([I, -I])
    b1 = np.concatenate([-c, c])  # relu(x - c), relu(c - x)
    W2 = np.hstack([I, I])  # |x_i - c_i| (>= 0: stably active, but the bounds do not know it exactly)
    W3 = np.vstack([-np.ones(n), np.zeros(n)])
    return Network((W1, W2, W3), (b1, np.zeros(n), np.array([slack, 0.0])), name="point")


CORNER_BACKENDS = [
    ("milp", {"lp_tighten_above": -1}),
    ("milp", None),
    ("exact", {"portfolio_engine": "thread", "root_pgd_starts": 0, "pgd_steps": 0}),
    ("exact", {"portfolio_engine": "process", "root_pgd_starts": 0, "pgd_steps": 0}),
    ("exact", {"portfolio": False}),
    ("exact", {"portfolio_share": 0.5, "root_pgd_starts": 0, "pgd_steps": 0}),
    ("exact", {"portfolio_nice": 19, "root_pgd_starts": 0, "pgd_steps": 0}),
    ("bounds", None),
]


@pytest.mark.parametrize("backend,cfg", CORNER_BACKENDS, ids=lambda v: str(v))
@pytest.mark.parametrize("n", [2, 5])
def test_violation_at_exactly_one_vertex_is_never_proved_safe(backend, cfg, n):
    net = _corner_net(n, 0.0)
    q = Query(Box(-np.ones(n), np.ones(n)), UnsafeSet.from_forbidden_actions([0], 2), name="corner")
    assert exact_layers(net, np.ones(n))[-1][0] == exact_layers(net, np.ones(n))[-1][1]
    r = decide(backend, net, q, cfg)
    assert r.status is not Status.HOLDS, (backend, cfg, r.stats)
    if backend != "bounds":  # complete backends: the tie is representable, so it must be found
        assert r.status is Status.VIOLATED, (backend, cfg, r.status, r.reason)
    # safe by 1e-9: an exact backend may prove it, and must never call it violated
    r = decide(backend, _corner_net(n, -1e-9), q, cfg)
    assert r.status is not Status.VIOLATED, (backend, cfg, r.counterexample)


@pytest.mark.parametrize("backend,cfg", CORNER_BACKENDS + [("z3", None)], ids=lambda v: str(v))
def test_violation_at_exactly_one_interior_point_is_never_proved_safe(backend, cfg):
    c = np.array([0.3, -0.7, 0.1])
    net = _point_net(c, 0.0)
    q = Query(Box(-np.ones(3), np.ones(3)), UnsafeSet.from_forbidden_actions([0], 2), name="point")
    y = exact_layers(net, c)[-1]
    assert y[0] == y[1]
    r = decide(backend, net, q, cfg)
    assert r.status is not Status.HOLDS, (backend, cfg, r.stats)


@pytest.mark.parametrize("scale", [1e4, 1e-4])
def test_scaled_corner_net_with_lp_tightening(scale):
    """Huge / tiny weights in the layer whose bounds the LP tightens: still never HOLDS."""
    n = 4
    base = _corner_net(n, 0.0)
    ws = (base.weights[0], base.weights[1] * scale, base.weights[2] / scale)
    net = Network(ws, base.biases)
    q = Query(Box(-np.ones(n), np.ones(n)), UnsafeSet.from_forbidden_actions([0], 2))
    y = exact_layers(net, np.ones(n))[-1]
    assert y[0] >= y[1]
    for cfg in ({"lp_tighten_above": -1}, {"lp_tighten_above": -1, "bounds": "ibp"}):
        r = decide("milp", net, q, cfg)
        assert r.status is not Status.HOLDS, (cfg, r.stats)


# === 3. HiGHS statuses, cancellation, time limits ================================================
def _hard_violated():
    """A violated query the falsifier-free MILP must work on (single-vertex tie, 2 x 12 unstable)."""
    n = 6
    return _corner_net(n, 0.0), Query(Box(-np.ones(n), np.ones(n)), UnsafeSet.from_forbidden_actions([0], 2))


@pytest.mark.parametrize("status", ["kTimeLimit", "kInterrupt", "kSolveError", "kNotset", "kUnboundedOrInfeasible",
                                    "kIterationLimit", "kSolutionLimit", "kObjectiveBound", "kUnknown"])
def test_milp_never_holds_on_a_non_decisive_highs_status(monkeypatch, status):
    net, q = _hard_violated()
    _status_patch(monkeypatch, status)
    for cfg in ({"lp_tighten_above": -1}, {"lp_tighten_above": 10**9}):
        r = milp.decide(net, q, config=cfg)
        assert r.status is not Status.HOLDS, (status, r.reason)


def test_cancelled_milp_is_never_read_as_infeasible(monkeypatch):
    """A cancelled solve that HiGHS reports as "infeasible" (the race's loser) must stay UNKNOWN."""
    net, q = _hard_violated()
    _status_patch(monkeypatch, "kInfeasible")
    ev = threading.Event()
    ev.set()
    from fearl.solvers.configs import MilpConfig

    st_, _, why, _ = milp.decide_box(net, q, MilpConfig(lp_tighten_above=-1), None, cancel=ev)
    assert st_ is Status.UNKNOWN and "cancel" in why


def test_cancel_during_the_solve_never_holds():
    from fearl.solvers.configs import MilpConfig

    net, q = _hard_violated()
    for delay in (0.0, 0.001, 0.003, 0.01, 0.03):
        ev = threading.Event()
        t = threading.Timer(delay, ev.set)
        t.start()
        st_, cex, _, _ = milp.decide_box(net, q, MilpConfig(lp_tighten_above=-1), None, cancel=ev)
        t.cancel()
        assert st_ in (Status.UNKNOWN, Status.VIOLATED), (delay, st_)
        if st_ is Status.VIOLATED:
            assert replay(net, q, cex.x)[0] is not None


@pytest.mark.parametrize("backend,cfg", [("milp", {"lp_tighten_above": -1}), ("milp", None),
                                         ("exact", {"portfolio_engine": "thread", "root_pgd_starts": 0, "pgd_steps": 0}),
                                         ("exact", {"portfolio_engine": "process", "root_pgd_starts": 0, "pgd_steps": 0}),
                                         ("z3", {"presample": 0})], ids=str)
def test_tiny_deadlines_never_hold(backend, cfg):
    net, q = _point_net(np.array([0.3, -0.7, 0.1, 0.55]), 0.0), Query(Box(-np.ones(4), np.ones(4)),
                                                                      UnsafeSet.from_forbidden_actions([0], 2))
    for t in (1e-5, 1e-4, 1e-3, 5e-3, 2e-2):
        r = decide(backend, net, q, cfg, timeout=t)
        assert r.status is not Status.HOLDS, (backend, t, r.stats)


def test_lp_tightening_at_its_deadline_keeps_valid_bounds():
    rng = np.random.default_rng(4)
    net = Network.random([4, 10, 10, 2], rng)
    lo, hi = -np.ones(4), np.ones(4)
    lb = _widened_crown(net, lo, hi, 0.0)
    for dl in (0.0, 1e-4, 1e-3, 5e-3):
        new, _ = tighten(net, lo, hi, lb, deadline=time.perf_counter() + dl)
        pts = corners(lo, hi) + [lo + rng.random(4) * (hi - lo) for _ in range(20)]
        _assert_contains(new, net, pts, f"deadline {dl}")


# === 4. the portfolio: one answer per query, nothing stale ========================================
@pytest.mark.parametrize("engine", ["thread", "process"])
def test_race_answers_are_never_stale_across_queries(engine):
    """Alternate safe and violated (one interior point) queries on the same process: a raced MILP of an
    earlier query must never answer a later one."""
    c = np.array([0.3, -0.7, 0.1])
    q = Query(Box(-np.ones(3), np.ones(3)), UnsafeSet.from_forbidden_actions([0], 2))
    cfg = {"portfolio_engine": engine, "root_pgd_starts": 0, "pgd_steps": 0, "falsify_every": 0,
           "samples_per_node": 0, "portfolio_after": 0.0, "portfolio_wait_attack": 0.0}
    for i in range(6):
        slack = 0.0 if i % 2 else -1e-3  # violated at c / safe by 1e-3 everywhere
        net = _point_net(c, slack)
        r = decide("exact", net, q, cfg)
        if slack == 0.0:
            assert r.status is not Status.HOLDS, (i, r.stats)
        else:
            assert r.status is not Status.VIOLATED, (i, r.stats)


def _fake_race(monkeypatch, answer):
    """Replace the raced MILP by one that answers ``answer`` at once (a wrong or stale engine)."""
    from fearl.solvers import portfolio

    calls = []

    class Fake:
        sliced, given = False, 0.0

        def __init__(self, *a, **k):
            self.started = time.perf_counter()
            self.answer = answer
            calls.append(a)

        running = property(lambda self: False)

        def poll(self, wait=0.0):
            return self.answer

        give = poll

        def resume(self):
            pass

        def cancel(self):
            pass

    monkeypatch.setattr(portfolio, "race", lambda *a, **k: Fake(*a, **k))
    return calls


@pytest.mark.parametrize("witness", ["stale", "outside", "nan"])
def test_a_race_witness_that_does_not_replay_on_this_query_is_never_violated(monkeypatch, witness):
    """The raced engine claims VIOLATED with a witness of another query (stale), one outside the box,
    or garbage: the search must replay it against its own query and ignore it (the query is safe)."""
    net = Network.random([3, 10, 10, 3], 0)
    q = Query(Box(-0.2 * np.ones(3), 0.2 * np.ones(3)), UnsafeSet.from_forbidden_actions([0], 3))
    assert milp.decide(net, q).status is Status.HOLDS  # safe, but not by the root bounds
    other = Network.random([3, 10, 10, 3], 1)  # "stale": a witness of the same property on another net
    stale = registry.get_backend("milp")(other, Query(q.box, q.unsafe)).counterexample.x
    x = {"stale": stale, "outside": np.array([5.0, 0.0, 0.0]), "nan": np.full(3, np.nan)}[witness]
    calls = _fake_race(monkeypatch, (Status.VIOLATED, x, "", {}))
    r = decide("exact", net, q, {"portfolio_after": 0.0, "portfolio_wait_attack": 0.0, "root_pgd_starts": 0})
    assert calls, "the race was not started: the test does not exercise it"
    assert r.status is not Status.VIOLATED, r.counterexample


def test_the_root_falsifier_answers_before_any_race_is_asked(monkeypatch):
    """A (wrong) raced HOLDS is never consulted before the search's own root falsifier has looked."""
    _fake_race(monkeypatch, (Status.HOLDS, None, "", {}))
    net = _corner_net(3, 0.5)  # violated on a large region
    q = Query(Box(-np.ones(3), np.ones(3)), UnsafeSet.from_forbidden_actions([0], 2))
    r = decide("exact", net, q, {"portfolio_after": 0.0, "portfolio_wait_attack": 0.0})
    assert r.status is Status.VIOLATED


# === 5. CROWN / IBP / linear bounds in exact arithmetic ===========================================
@settings(AUDIT, max_examples=80)
@given(net=nets(min_layers=1, max_width=4), data=st.data())
def test_bound_propagation_contains_exact_values(net, data):
    lo, hi = data.draw(boxes(net.input_dim))
    if not _in_range(net, lo, hi):
        return
    rng = np.random.default_rng(1)
    pts = corners(lo, hi) + [lo + rng.random(lo.size) * (hi - lo) for _ in range(4)]
    if net.n_layers == 3:
        n2 = net.weights[1].shape[0]
        pts += extreme_points(net, lo, hi, 1, [np.eye(n2)[0], -np.eye(n2)[0]])
    for name, fn in (("ibp", bd.interval_bounds), ("crown", bd.crown_layer_bounds)):
        B = [(p[0], q[0]) for p, q in fn(net, lo[None], hi[None])]
        _assert_contains(B, net, pts, name)
    C = np.array([[1.0, -1.0], [-1.0, 1.0], [1e6, 1e-6]])
    lb = bd.linear_lower_bounds(net, lo[None], hi[None], C)[0]
    for x in pts:
        y = exact_layers(net, x)[-1]
        for i in range(C.shape[0]):
            assert F(float(lb[i])) <= F(float(C[i, 0])) * y[0] + F(float(C[i, 1])) * y[1], (i, x)
    # the margin sign: a disjunct proved infeasible must be infeasible at every point
    us = UnsafeSet.from_forbidden_actions([0], 2)
    if bd.prove_safe(net, lo[None], hi[None], us)[0]:
        for x in pts:
            y = exact_layers(net, x)[-1]
            assert y[0] < y[1], ("prove_safe", x)


# === 6. the default LP-tightening path (more than 24 binaries), violated by a hair =================
def candidate_argmax(net: Network, lo, hi, c) -> np.ndarray | None:
    """A CANDIDATE maximiser of ``c . f(x)`` over the box: an independent big-M MILP (scipy's HiGHS) with
    padded interval bounds.  Only the exact value at the point it returns is trusted."""
    from scipy.optimize import Bounds, LinearConstraint, milp as sp_milp

    n = net.input_dim
    clo, chi, integ, rows, rl, ru = list(lo), list(hi), [0] * n, [], [], []
    prev, L, U = list(range(n)), np.asarray(lo, float), np.asarray(hi, float)

    def col(a, b, i):
        clo.append(a)
        chi.append(b)
        integ.append(i)
        return len(clo) - 1

    for k in range(net.n_layers - 1):
        W, b = net.weights[k], net.biases[k]
        zl = np.maximum(W, 0) @ L + np.minimum(W, 0) @ U + b
        zu = np.maximum(W, 0) @ U + np.minimum(W, 0) @ L + b
        pad = 1e-6 * (1 + np.abs(W) @ np.maximum(np.abs(L), np.abs(U)) + np.abs(b))
        zl, zu = zl - pad, zu + pad
        cur = []
        for j in range(W.shape[0]):
            if zu[j] <= 0:
                cur.append(None)
                continue
            h = col(max(zl[j], 0.0), zu[j], 0)
            r = {h: 1.0}
            for i, p in enumerate(prev):
                if p is not None and W[j, i] != 0:
                    r[p] = -W[j, i]
            if zl[j] >= 0:
                rows.append(r), rl.append(b[j]), ru.append(b[j])
            else:
                d = col(0.0, 1.0, 1)
                rows.append(dict(r)), rl.append(b[j]), ru.append(np.inf)
                rows.append({**r, d: -zl[j]}), rl.append(-np.inf), ru.append(b[j] - zl[j])
                rows.append({h: 1.0, d: -zu[j]}), rl.append(-np.inf), ru.append(0.0)
            cur.append(h)
        prev, L, U = cur, np.maximum(zl, 0), np.maximum(zu, 0)
    g = c @ net.weights[-1]
    obj = np.zeros(len(clo))
    for i, p in enumerate(prev):
        if p is not None:
            obj[p] -= g[i]
    A = np.zeros((len(rows), len(clo)))
    for ri, r in enumerate(rows):
        for cc, v in r.items():
            A[ri, cc] = v
    res = sp_milp(obj, constraints=LinearConstraint(A, rl, ru), integrality=integ, bounds=Bounds(clo, chi),
                  options={"time_limit": 20})
    return None if res.x is None else np.clip(res.x[:n], lo, hi)


def _hair_big(seed: int, delta_rel: float):
    rng = np.random.default_rng(seed)
    n, w = int(rng.integers(2, 6)), int(rng.integers(14, 19))
    sc = 10.0 ** rng.integers(-1, 3, size=3)
    ws = [rng.normal(size=(w, n)) * sc[0], rng.normal(size=(w, w)) * sc[1], rng.normal(size=(2, w)) * sc[2]]
    bs = [rng.normal(size=w) * sc[0] * 0.3, rng.normal(size=w) * sc[1] * 0.3, np.zeros(2)]
    net = Network(tuple(ws), tuple(bs))
    lo = rng.uniform(-1, 0, n)
    hi = lo + rng.choice([0.5, 1.0, 2.0], size=n)
    x = candidate_argmax(net, lo, hi, np.array([1.0, -1.0]))
    assert x is not None
    y = exact_layers(net, x)[-1]
    b = net.biases[-1].copy()
    b[0] = float(F(float(b[0])) - (y[0] - y[1]) + F(delta_rel * (1 + float(abs(y[0])) + float(abs(y[1])))))
    while True:
        net2 = Network(net.weights, net.biases[:-1] + (b,), name="hair-big")
        y2 = exact_layers(net2, x)[-1]
        if y2[0] >= y2[1]:
            return net2, Query(Box(lo, hi), UnsafeSet.from_forbidden_actions([0], 2)), x
        b[0] = np.nextafter(b[0], np.inf)


def _check_big(seed, delta):
    net, q, x = _hair_big(seed, delta)
    r = milp.decide(net, q)
    assert r.status is not Status.HOLDS, (seed, delta, x.tolist(), r.stats)
    for cfg in ({"portfolio_engine": "thread"}, {"portfolio_engine": "process", "root_pgd_starts": 0, "pgd_steps": 0}):
        r2 = decide("exact", net, q, cfg, timeout=20)
        assert r2.status is not Status.HOLDS, (seed, delta, cfg, r2.stats)
    return r


@pytest.mark.parametrize("seed,delta", [(6, 0.0), (11, 1e-9)])
def test_default_lp_tightening_path_never_holds_when_violated_by_a_hair(seed, delta):
    r = _check_big(seed, delta)
    assert "lp_tighten" in r.stats and r.stats["lp_tighten"]["tightened"] > 0  # the path under attack ran


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(40))
def test_default_lp_tightening_path_never_holds_when_violated_by_a_hair_long(seed):
    _check_big(100 + seed, [0.0, 1e-12, 1e-9, 1e-7][seed % 4])
