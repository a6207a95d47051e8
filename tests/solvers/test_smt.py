"""The z3 backend (fearl.solvers.smt): exact rational encoding, timeouts, witnesses."""

from __future__ import annotations

import time
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fearl.box import Box
from fearl.nn.network import Network
from fearl.result import GuaranteeKind, Status
from fearl.solvers import smt
from fearl.solvers.query import Query
from fearl.spec.property import Polytope, UnsafeSet

FORB0 = UnsafeSet.from_forbidden_actions([0], 2)


def _identity():
    return Network.from_layers([(np.array([[1.0], [-1.0]]), np.zeros(2)), (np.array([[1.0, -1.0], [0.0, 0.0]]), np.zeros(2))])


def test_hand_checked_holds_and_tie():
    net = _identity()
    r = smt.decide(net, Query(Box([-1.0], [-1e-3]), FORB0))
    assert r.status is Status.HOLDS and r.guarantee.kind is GuaranteeKind.EXACT and r.backend == "z3"
    r = smt.decide(net, Query(Box([-1.0], [0.0]), FORB0))
    assert r.status is Status.VIOLATED and r.counterexample.x[0] == 0.0  # the tie is the only witness


def test_exact_rationals_not_float_rounding():
    # y0 = (0.1 + 0.2) x computed as two weights, y1 = 0.3 x: exactly, Fraction(0.1)+Fraction(0.2) > Fraction(0.3),
    # so at x = 1 action 0 strictly wins; at x in [-1, -0.5] it strictly loses.
    assert Fraction(0.1) + Fraction(0.2) > Fraction(0.3)
    net = Network.from_layers([(np.array([[1.0], [1.0]]), np.zeros(2)), (np.array([[0.1, 0.2], [0.3, 0.0]]), np.zeros(2))])
    assert smt.decide(net, Query(Box([1.0], [1.0]), FORB0)).status is Status.VIOLATED
    assert smt.decide(net, Query(Box([-1.0], [-0.5]), FORB0)).status is Status.VIOLATED  # relu(x) = 0: tie 0 = 0
    net2 = Network.from_layers([(np.array([[1.0]]), np.zeros(1)), (np.array([[0.3], [0.3 + 1e-12]]), np.zeros(2))])
    assert smt.decide(net2, Query(Box([0.5], [1.0]), FORB0)).status is Status.HOLDS


def test_failed_replay_is_unknown_never_violated(monkeypatch):
    monkeypatch.setattr(smt, "replay", lambda net, q, x, tol=0.0: (None, "forced failure"))
    r = smt.decide(_identity(), Query(Box([0.0], [1.0]), FORB0))
    assert r.status is Status.UNKNOWN and "forced failure" in r.reason
    assert r.stats["checks"] == 2  # retried with the robust margin first


def test_exception_becomes_error(monkeypatch):
    def boom(*a, **k):
        raise RuntimeError("encoder exploded")

    monkeypatch.setattr(smt, "_encode", boom)
    r = smt.decide(_identity(), Query(Box([0.0], [1.0]), FORB0), config={"presample": 0})
    assert r.status is Status.ERROR and "encoder exploded" in r.reason


def test_deadline_in_the_past_is_timeout():
    r = smt.decide(_identity(), Query(Box([0.0], [1.0]), FORB0), deadline=time.perf_counter() - 1)
    assert r.status is Status.TIMEOUT


def test_timeout_is_honoured_on_a_hard_query():
    net = Network.random([27, 32, 32, 3], seed=1)
    q = Query(Box(np.zeros(27), np.ones(27)), UnsafeSet.from_forbidden_actions([0], 3))
    t = time.perf_counter()
    r = smt.decide(net, q, deadline=t + 0.5, config={"presample": 0})
    took = time.perf_counter() - t
    assert r.status in (Status.TIMEOUT, Status.HOLDS, Status.VIOLATED)
    assert took < 3.0, f"z3 overran its 0.5 s deadline: {took:.2f} s"


def test_config_timeout_and_cap():
    net = Network.random([27, 32, 32, 3], seed=1)
    q = Query(Box(np.zeros(27), np.ones(27)), UnsafeSet.from_forbidden_actions([0], 3))
    r = smt.decide(net, q, config={"max_unstable": 3, "presample": 0})
    assert r.status is Status.UNKNOWN and "max_unstable" in r.reason
    t = time.perf_counter()
    r = smt.decide(net, q, config=smt.SmtConfig(timeout_s=0.3, presample=0))
    assert r.status is Status.TIMEOUT and time.perf_counter() - t < 3.0, (r.status, r.reason, time.perf_counter() - t)


def test_bad_config_is_error_result_and_dataclass_validates():
    r = smt.decide(_identity(), Query(Box([0.0], [1.0]), FORB0), config={"relu": "ite"})
    assert r.status is Status.ERROR and "unknown key" in r.reason
    with pytest.raises(ValueError):
        smt.SmtConfig(relu_encoding="max")


def test_empty_unsafe_set_and_empty_box_hold():
    net = _identity()
    assert smt.decide(net, Query(Box([0.0], [1.0]), UnsafeSet((), 2))).status is Status.HOLDS
    assert smt.decide(net, Query(Box([1.0], [0.0]), FORB0)).status is Status.HOLDS


def test_dimension_mismatch_is_error():
    r = smt.decide(_identity(), Query(Box([0.0, 0.0], [1.0, 1.0]), FORB0))
    assert r.status is Status.ERROR


@pytest.mark.parametrize("seed", range(12))
def test_encodings_and_stable_fixing_agree(seed):
    rng = np.random.default_rng(seed)
    net = Network.random([2, 4, 4, 2], seed=rng)
    c = rng.uniform(-1, 1, 2)
    q = Query(Box(c - 0.4, c + 0.4), FORB0)
    answers = {smt.decide(net, q, config=cfg, deadline=time.perf_counter() + 10).status
               for cfg in ({"presample": 0}, {"relu_encoding": "ite", "presample": 0},
                           {"fix_stable": False, "presample": 0}, {})}
    assert len(answers) == 1 and answers <= {Status.HOLDS, Status.VIOLATED}


def test_multi_disjunct_witness_names_its_polytope():
    net = Network.from_layers([(np.eye(2), np.zeros(2)), (np.eye(2), np.zeros(2))])  # y = relu(x)
    unsafe = UnsafeSet((Polytope([[-1.0, 0.0]], [-2.0]), Polytope([[0.0, -1.0]], [-0.5])), 2)  # y0>=2 or y1>=0.5
    r = smt.decide(net, Query(Box([0.0, 0.0], [1.0, 1.0]), unsafe), config={"presample": 0})
    assert r.stats["witness_from"] == "z3"
    assert r.status is Status.VIOLATED and r.counterexample.disjunct == 1 and r.counterexample.x[1] >= 0.5


def test_same_seed_same_witness():
    net = Network.random([3, 5, 5, 2], seed=4)
    q = Query(Box(-np.ones(3), np.ones(3)), FORB0)
    a, b = smt.decide(net, q, seed=5, config={"presample": 0}), smt.decide(net, q, seed=5, config={"presample": 0})
    assert a.status is b.status
    if a.status is Status.VIOLATED:
        assert np.array_equal(a.counterexample.x, b.counterexample.x)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), width=st.floats(0.0, 2.0))
def test_outward_intervals_contain_samples(seed, width):
    rng = np.random.default_rng(seed)
    net = Network.random([3, 6, 5, 2], seed=rng)
    c = rng.uniform(-1, 1, 3)
    lo, hi = c - width, c + width
    bounds = smt.interval_bounds_outward(net, lo, hi)
    xs = np.vstack([rng.uniform(lo, hi, size=(200, 3)), lo, hi])
    for (bl, bh), pre in zip(bounds, net.pre_activations(xs)):
        assert np.all(pre >= bl) and np.all(pre <= bh)


def test_presampling_only_refutes():
    net = _identity()
    r = smt.decide(net, Query(Box([0.0], [1.0]), FORB0))
    assert r.status is Status.VIOLATED and r.stats["witness_from"] == "sampling"
    r = smt.decide(net, Query(Box([-1.0], [-0.1]), FORB0))
    assert r.status is Status.HOLDS and "witness_from" not in r.stats
    with pytest.raises(ValueError):
        smt.SmtConfig(presample=-1)


def test_ctrl_c_inside_z3_stops_the_run():
    # z3 handles SIGINT inside check() and answers "unknown: interrupted from keyboard"; that must not be
    # taken as one undecided box while the run goes on (issue 9: Ctrl-C stops z3 too, exit 130)
    import os
    import signal
    import threading

    from fearl.box import Box
    from fearl.nn.network import Network
    from fearl.solvers import smt
    from fearl.solvers.query import Query
    from fearl.spec.property import UnsafeSet

    net = Network.random([8, 48, 48, 2], seed=3)  # ~100 unstable ReLUs: z3 needs far more than 1.5 s
    q = Query(Box(-np.ones(8), np.ones(8)), UnsafeSet.from_forbidden_actions([0], 2), name="hard")
    timer = threading.Timer(1.5, lambda: os.kill(os.getpid(), signal.SIGINT))
    timer.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            smt.decide(net, q, config={"presample": 0, "max_unstable": 10000})
    finally:
        timer.cancel()


# --- thirteenth pass -------------------------------------------------------------------
def test_regression_subnormal_box_is_not_halved_into_a_false_holds():
    # A box of subnormal width: the centre/radius form rounded (lo + hi) / 2 and (hi - lo) / 2 to 0 (ties to
    # even), so the neuron relu(1e20 sum x - 23.5e20 hi) -- active near the corner (hi, ..., hi) -- was fixed
    # inactive and z3 answered HOLDS.  24 inputs: the presampling never hits the corner.
    hi, d = 5e-324, 24
    net = Network([np.full((1, d), 1e20), np.array([[1.0]])], [np.array([-(d - 0.5) * 1e20 * hi]), np.zeros(1)])
    q = Query(Box(np.zeros(d), np.full(d, hi)), UnsafeSet((Polytope([[-1.0]], [-1e-306]),), 1))
    assert net.forward(np.full(d, hi))[0] >= 1e-306  # violated, in float64 too
    lo_b, hi_b = smt.interval_bounds_outward(net, q.box.lo, q.box.hi)[0]
    exact_hi = Fraction(1e20) * d * Fraction(hi) + Fraction(float(net.biases[0][0]))
    assert Fraction(float(hi_b[0])) >= exact_hi > 0
    assert smt.decide(net, q).status is not Status.HOLDS
    assert smt.decide(net, q, config={"presample": 0}).status is not Status.HOLDS
    one = Network([np.array([[1e20]]), np.array([[1.0]])], [np.array([-1e-305]), np.zeros(1)])
    q1 = Query(Box([0.0], [hi]), UnsafeSet((Polytope([[-1.0]], [-1e-305]),), 1))
    assert smt.decide(one, q1, config={"presample": 0}).status is not Status.HOLDS
