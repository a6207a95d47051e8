"""Every registered backend against the shared conformance suite, and the backends against each other."""

from __future__ import annotations

import numpy as np
import pytest

from fearl.errors import ConfigError
from fearl.result import Status
from fearl.solvers import registry

from conformance import (  # tests/solvers is on sys.path (pytest rootdir import mode)
    DECIDED,
    EXACT,
    BackendConformance,
    assert_not_refuted,
    check_contract,
    decide,
    exact_refutes,
    hand_cases,
    random_instance,
)


PURE_Z3 = {"presample": 0}


class TestExactConformance(BackendConformance):
    backend = "exact"


class TestMilpConformance(BackendConformance):
    backend = "milp"


class TestZ3Conformance(BackendConformance):
    backend = "z3"


class TestZ3PureConformance(BackendConformance):
    """z3 without its float64 pre-sampling: every answer comes from the SMT encoding."""

    backend = "z3"
    config = {"presample": 0}


class TestBoundsConformance(BackendConformance):
    backend = "bounds"


def test_registry_lists_every_backend():
    assert set(registry.BACKENDS) == {"exact", "milp", "z3", "bounds"}
    for name in registry.BACKENDS:
        assert callable(registry.get_backend(name))
        assert registry.config_class(name) is not None
    with pytest.raises(ConfigError, match="known backends: exact, milp, z3, bounds"):
        registry.get_backend("gurobi")
    with pytest.raises(ConfigError, match="unknown key"):
        registry.resolve_config("z3", {"nope": 1})
    assert registry.resolve_config("z3", {"relu_encoding": "ite"}).relu_encoding == "ite"


def _agreement(seeds) -> tuple[int, int]:
    decided_all = 0
    for seed in seeds:
        net, q = random_instance(seed)
        # z3 without pre-sampling, so each of its answers is an independent SMT decision
        results = {b: decide(b, net, q, timeout=5.0, seed=0, config=PURE_Z3 if b == "z3" else None) for b in EXACT}
        for b, r in results.items():
            check_contract(net, q, r, b)
        decided = {b: r.status for b, r in results.items() if r.status in DECIDED}
        assert len(set(decided.values())) <= 1, f"seed {seed}: exact backends disagree: {decided}"
        decided_all += len(decided) == len(EXACT)
        # brute force referee: a sampled point strictly inside the unsafe set forces VIOLATED
        rng = np.random.default_rng(seed)
        xs = rng.uniform(q.box.lo, q.box.hi, size=(2000, q.box.dim))
        ys = net.forward(xs)
        inside = np.min([p.margin(ys) for p in q.polytopes], axis=0) < -1e-9
        if inside.any():
            assert all(st is Status.VIOLATED for st in decided.values()), f"seed {seed}: sampled witness, {decided}"
        # the sound backend never claims HOLDS where an exact backend has a witness
        rb = decide("bounds", net, q, timeout=5.0)
        check_contract(net, q, rb, "bounds")
        if Status.VIOLATED in decided.values():
            assert rb.status is not Status.HOLDS, f"seed {seed}: bounds says holds, exact found a witness"
    return decided_all, len(seeds)


def test_exact_backends_agree_on_random_tiny_instances():
    n_all, n = _agreement(range(120))
    assert n_all >= 0.9 * n, f"only {n_all} of {n} instances decided by every exact backend"


@pytest.mark.slow
def test_exact_backends_agree_on_600_random_instances():
    n_all, n = _agreement(range(120, 720))
    assert n_all >= 0.9 * n


def test_refutation_helper():
    case = next(c for c in hand_cases() if c.name == "z_dependent_violated")
    assert exact_refutes(case.net, case.query) is not None
    with pytest.raises(AssertionError, match="refutes"):
        assert_not_refuted(case.net, case.query)
    safe = next(c for c in hand_cases() if c.name == "z_restricted_holds")
    assert_not_refuted(safe.net, safe.query)
