"""LP tightening of the MILP's big-M constants (fearl/solvers/lp_bounds.py): rigorous whatever HiGHS returns."""

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import HealthCheck, given, settings

import soundness
from fearl.box import Box
from fearl.nn.network import Network
from fearl.result import Status
from fearl.solvers import bounds as bd
from fearl.solvers import milp
from fearl.solvers.lp_bounds import dual_bound, tighten
from fearl.solvers.query import Query
from fearl.spec.property import UnsafeSet


def _random_lp(rng, n=6, m=8):
    A = rng.normal(size=(m, n)) * (rng.random((m, n)) < 0.7)
    x0 = rng.uniform(-1, 1, n)  # a feasible point
    ax = A @ x0
    rlo = np.where(rng.random(m) < 0.5, ax - rng.uniform(0, 1, m), -np.inf)
    rup = np.where(rng.random(m) < 0.7, ax + rng.uniform(0, 1, m), np.inf)
    return rng.normal(size=n), -np.ones(n), np.ones(n), rlo, rup, A


def _lp_min(c, clo, cup, rlo, rup, A):
    from scipy.optimize import linprog

    fin_u, fin_l = np.isfinite(rup), np.isfinite(rlo)
    A_ub = np.vstack([A[fin_u], -A[fin_l]])
    b_ub = np.concatenate([rup[fin_u], -rlo[fin_l]])
    r = linprog(c, A_ub=A_ub, b_ub=b_ub, bounds=list(zip(clo, cup)), method="highs")
    assert r.status == 0
    return r.fun, r


@pytest.mark.parametrize("seed", range(20))
def test_dual_bound_is_a_lower_bound_for_any_multipliers(seed):
    """Garbage, huge or zero multipliers give weak bounds, never one above the LP's minimum."""
    rng = np.random.default_rng(seed)
    c, clo, cup, rlo, rup, A = _random_lp(rng)
    best, res = _lp_min(c, clo, cup, rlo, rup, A)
    for y in [np.zeros(A.shape[0]), rng.normal(size=A.shape[0]), 1e6 * rng.normal(size=A.shape[0]),
              -rng.exponential(size=A.shape[0]), np.full(A.shape[0], np.nan)]:
        for M in (A, sp.csr_matrix(A)):
            assert dual_bound(c, 0.5, clo, cup, rlo, rup, M, y) <= best + 0.5
    # the LP's own duals (either sign convention) reach the optimum
    fin_u, fin_l = np.isfinite(rup), np.isfinite(rlo)
    y = np.zeros(A.shape[0])
    y[fin_u] += res.ineqlin.marginals[: fin_u.sum()]
    y[fin_l] -= res.ineqlin.marginals[fin_u.sum():]
    got = max(dual_bound(c, 0.0, clo, cup, rlo, rup, A, y), dual_bound(c, 0.0, clo, cup, rlo, rup, A, -y))
    assert best - 1e-7 * (1 + abs(best)) <= got <= best


def _query(net, lo, hi):
    return Query(Box(lo, hi), UnsafeSet.from_forbidden_actions([0], net.output_dim))


@pytest.mark.parametrize("seed", range(6))
def test_tightened_bounds_are_tighter_and_contain_every_sampled_value(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 12))
    net = Network.random([n, 24, 24, 16, 3], rng)
    lo = rng.uniform(-1, 0.5, n)
    hi = lo + rng.uniform(0.1, 1.0, n)
    lb = [(p[0], q[0]) for p, q in bd.crown_layer_bounds(net, lo[None], hi[None])]
    new, stats = tighten(net, lo, hi, lb)
    assert stats["lps"] > 0 and stats["tightened"] > 0
    X = np.vstack([lo + rng.random((20000, n)) * (hi - lo), np.where(rng.random((512, n)) < 0.5, lo, hi)])
    Z = net.pre_activations(X)
    narrower = False
    for k, ((l0, u0), (l1, u1)) in enumerate(zip(lb, new)):
        assert np.all(l1 >= l0) and np.all(u1 <= u0)
        tol = 1e-9 * (1 + np.abs(Z[k]).max())
        assert np.all(Z[k] >= l1 - tol) and np.all(Z[k] <= u1 + tol)
        narrower |= bool(np.any(u1 - l1 < u0 - l0 - 1e-9))
        if k == 0 or k == len(lb) - 1:  # the first layer and the outputs are left alone
            assert np.array_equal(l0, l1) and np.array_equal(u0, u1)
    assert narrower


def test_bad_duals_from_highs_cannot_make_bounds_wrong(monkeypatch):
    """Rigour does not rest on HiGHS: with corrupted row duals every bound stays valid."""
    import highspy

    rng = np.random.default_rng(3)
    net = Network.random([5, 16, 16, 3], rng)
    lo, hi = -np.ones(5), np.ones(5)
    lb = [(p[0], q[0]) for p, q in bd.crown_layer_bounds(net, lo[None], hi[None])]
    real = highspy._core._Highs.getSolution

    class Sol:
        def __init__(self, s):
            self.col_value = s.col_value
            self.row_dual = list(np.asarray(s.row_dual) * rng.uniform(-3, 3, len(s.row_dual)) + rng.normal(size=len(s.row_dual)))

    monkeypatch.setattr(highspy._core._Highs, "getSolution", lambda self: Sol(real(self)))
    new, _ = tighten(net, lo, hi, lb)
    Z = net.pre_activations(lo + rng.random((50000, 5)) * (hi - lo))
    for k, (l1, u1) in enumerate(new):
        assert np.all(Z[k] >= l1 - 1e-9) and np.all(Z[k] <= u1 + 1e-9)


@pytest.mark.parametrize("seed", range(12))
def test_milp_answers_the_same_with_and_without_tightening(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 8))
    net = Network.random([n, 12, 12, 3], rng)
    lo = rng.uniform(-1, 0, n)
    q = _query(net, lo, lo + rng.uniform(0.2, 1.0, n))
    off = milp.decide(net, q, config={"lp_tighten_above": 10**9})
    on = milp.decide(net, q, config={"lp_tighten_above": -1})
    assert on.status is off.status and on.status in (Status.HOLDS, Status.VIOLATED)
    assert ("lp_tighten" in on.stats) == (on.stats["milps"] > 0) and "lp_tighten" not in off.stats


def test_small_models_are_not_tightened():
    """At most ``lp_tighten_above`` binaries (default 24): no LP is spent."""
    net = Network.random([3, 4, 4, 2], 0)
    r = milp.decide(net, _query(net, -np.ones(3), np.ones(3)))
    assert "lp_tighten" not in r.stats


def test_bad_lp_tighten_config_is_refused():
    from fearl.errors import ConfigError

    net = Network.random([3, 4, 4, 2], 0)
    with pytest.raises(ConfigError):
        milp.decide(net, _query(net, -np.ones(3), np.ones(3)), config={"lp_tighten_above": -2})


SOUND = settings(max_examples=80, deadline=None, derandomize=True,
                 suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])


@SOUND
@given(inst=soundness.instances())
def test_tightened_milp_is_sound(inst):
    """The shared stress suite (weights 1e-6..1e6, cancelling neurons, ties, degenerate boxes), tightening forced on."""
    net, q = inst
    with np.errstate(over="raise", invalid="raise", divide="raise", under="ignore"):
        soundness.check_sound("milp", net, q, config={"lp_tighten_above": -1})


@pytest.mark.slow
@settings(SOUND, max_examples=600, derandomize=False, suppress_health_check=list(HealthCheck))
@given(inst=soundness.instances())
def test_tightened_milp_is_sound_long(inst):
    net, q = inst
    with np.errstate(over="raise", invalid="raise", divide="raise", under="ignore"):
        soundness.check_sound("milp", net, q, config={"lp_tighten_above": -1})


def test_tightening_stops_at_the_deadline():
    import time

    net = Network.random([6, 32, 32, 3], 1)
    lo, hi = -np.ones(6), np.ones(6)
    lb = [(p[0], q[0]) for p, q in bd.crown_layer_bounds(net, lo[None], hi[None])]
    _, stats = tighten(net, lo, hi, lb, deadline=time.perf_counter() - 1.0)
    assert stats["lps"] == 0
    _, stats = tighten(net, lo, hi, lb, max_lps=3)
    assert stats["lps"] == 3
