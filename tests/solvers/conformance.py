"""Backend conformance suite shared by every query backend (in the style of dnnv's VerifierTests).

Subclass :class:`BackendConformance` with ``backend = "<registry name>"`` (see
tests/solvers/test_conformance.py) to run every rule below on that backend:

* hand-computed tiny nets: the exact answer is known, incl. z-dependent cases
  (safe for some z, not for all: must be VIOLATED), ties (count as unsafe),
  degenerate boxes (``lo == hi``) and multi-disjunct unsafe sets;
* every VIOLATED carries a counterexample that replays in float64 and lands in
  the disjunct it names;
* exact backends (``EXACT``) give exactly the known answer; the sound
  incomplete ``bounds`` backend may say UNKNOWN but never HOLDS where a witness
  exists.

Helpers for other suites (H5a's probabilistic certifier): :func:`exact_refutes`
and :func:`assert_not_refuted` check "never certifies a box an exact backend
refutes".
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings

from fearl.box import Box
from fearl.nn.network import Network
from fearl.result import Counterexample, GuaranteeKind, Result, Status
from fearl.solvers import registry
from fearl.solvers.query import Query
from fearl.solvers.replay import replay
from fearl.spec.property import Polytope, UnsafeSet

import soundness  # tests/solvers is on sys.path (pytest rootdir import mode)

EXACT = registry.EXACT_BACKENDS
ALL = tuple(registry.BACKENDS)
DECIDED = (Status.HOLDS, Status.VIOLATED)


# --- tiny nets with hand-computed answers -------------------------------------------
def identity_net(n: int = 1, extra_zero_outputs: int = 1) -> Network:
    """``y = [x_1..x_n, 0 x extra]`` through one hidden layer ``relu(x), relu(-x)``."""
    W1 = np.vstack([np.eye(n), -np.eye(n)])
    W2 = np.vstack([np.hstack([np.eye(n), -np.eye(n)]), np.zeros((extra_zero_outputs, 2 * n))])
    return Network((W1, W2), (np.zeros(2 * n), np.zeros(n + extra_zero_outputs)), name=f"identity{n}")


def z_dependent_net() -> Network:
    """Inputs ``(s, z)``: ``y0 = 4 relu(z - 0.5) - s``, ``y1 = 0``; action 0 wins iff ``z >= 0.5 + s/4``."""
    return Network.from_layers([
        (np.array([[0.0, 1.0], [1.0, 0.0]]), np.array([-0.5, 0.0])),
        (np.array([[4.0, -1.0], [0.0, 0.0]]), np.zeros(2)),
    ], name="z_dependent")


def constant_net(n_in: int = 2, n_out: int = 3, value: float = 0.25) -> Network:
    """Every output equals ``value`` everywhere (all actions tie)."""
    return Network.from_layers([
        (np.zeros((2, n_in)), np.ones(2)),
        (np.zeros((n_out, 2)), np.full(n_out, value)),
    ], name="constant")


@dataclass(frozen=True)
class Case:
    """A query with its known answer (``Status.HOLDS`` or ``Status.VIOLATED``)."""

    name: str
    net: Network
    query: Query
    expected: Status
    disjunct: int | None = None  # the only disjunct a witness can land in, if unique


def _forbid(actions, n) -> UnsafeSet:
    return UnsafeSet.from_forbidden_actions(actions, n)


def hand_cases() -> list[Case]:
    idn = identity_net(1)
    zd = z_dependent_net()
    id2 = identity_net(2)
    # union of {y0 >= 1} and {y1 <= -1} over y = [x0, x1, 0]
    two = UnsafeSet((Polytope([[-1.0, 0.0, 0.0]], [-1.0]), Polytope([[0.0, 1.0, 0.0]], [-1.0])), 3)
    cases = [
        Case("identity_negative_box_holds", idn, Query(Box([-1.0], [-0.25]), _forbid([0], 2)), Status.HOLDS),
        Case("identity_tie_at_zero_violated", idn, Query(Box([-1.0], [0.0]), _forbid([0], 2)), Status.VIOLATED, 0),
        Case("identity_positive_violated", idn, Query(Box([0.25], [1.0]), _forbid([0], 2)), Status.VIOLATED, 0),
        Case("degenerate_point_violated", idn, Query(Box([0.5], [0.5]), _forbid([0], 2)), Status.VIOLATED, 0),
        Case("degenerate_point_holds", idn, Query(Box([-0.5], [-0.5]), _forbid([0], 2)), Status.HOLDS),
        Case("degenerate_point_tie", idn, Query(Box([0.0], [0.0]), _forbid([0], 2)), Status.VIOLATED, 0),
        # s in [0.5, 1]: safe for z <= 0.5 + s/4, unsafe near z = 1 -> for-all-z fails
        Case("z_dependent_violated", zd, Query(Box([0.5, -1.0], [1.0, 1.0]), _forbid([0], 2), d_s=1),
             Status.VIOLATED, 0),
        Case("z_restricted_holds", zd, Query(Box([0.5, -1.0], [1.0, 0.55]), _forbid([0], 2), d_s=1), Status.HOLDS),
        Case("z_degenerate_s_violated", zd, Query(Box([0.5, -1.0], [0.5, 1.0]), _forbid([0], 2), d_s=1),
             Status.VIOLATED, 0),
        Case("multi_disjunct_holds", id2, Query(Box([-0.5, -0.5], [0.5, 0.5]), two), Status.HOLDS),
        Case("multi_disjunct_first", id2, Query(Box([0.9, -0.5], [1.2, 0.5]), two), Status.VIOLATED, 0),
        Case("multi_disjunct_second", id2, Query(Box([-0.5, -1.5], [0.5, -0.9]), two), Status.VIOLATED, 1),
        Case("multi_disjunct_touching", id2, Query(Box([0.0, -0.5], [1.0, 0.5]), two), Status.VIOLATED, 0),
        Case("all_actions_tie_violated", constant_net(), Query(Box([-1.0, -1.0], [1.0, 1.0]), _forbid([1], 3)),
             Status.VIOLATED, 0),
        Case("two_forbidden_of_three", identity_net(2, 1),
             Query(Box([-1.0, -1.0], [-0.5, -0.5]), _forbid([0, 1], 3)), Status.HOLDS),
        Case("two_forbidden_second_wins", identity_net(2, 1),
             Query(Box([-1.0, 0.5], [-0.5, 1.0]), _forbid([0, 1], 3)), Status.VIOLATED, 1),
        Case("every_output_unsafe", idn, Query(Box([-1.0], [1.0]), UnsafeSet((Polytope(np.zeros((0, 2)), []),), 2)),
             Status.VIOLATED, 0),
    ]
    return cases


# --- random tiny instances ---------------------------------------------------------------
def random_instance(seed: int, sizes=None) -> tuple[Network, Query]:
    """A seeded random tiny net (2-3 inputs, 2 hidden layers of 3-4) and box query."""
    rng = np.random.default_rng(seed)
    if sizes is None:
        n_in = int(rng.integers(2, 4))
        sizes = [n_in, int(rng.integers(3, 5)), int(rng.integers(3, 5)), int(rng.integers(2, 4))]
    net = Network.random(sizes, seed=rng)
    c = rng.uniform(-1, 1, sizes[0])
    w = rng.uniform(0.0, 0.8, sizes[0])
    w[rng.random(sizes[0]) < 0.15] = 0.0  # some degenerate coordinates
    n_out = sizes[-1]
    forb = sorted(rng.choice(n_out, size=int(rng.integers(1, n_out)), replace=False).tolist())
    return net, Query(Box(c - w, c + w), _forbid(forb, n_out), name=f"random{seed}")


# --- the result contract -------------------------------------------------------------------
def check_contract(net: Network, query: Query, r: Result, backend: str) -> None:
    """Rules every result obeys, whatever its status."""
    assert isinstance(r, Result), f"{backend} returned {type(r).__name__}"
    assert isinstance(r.status, Status)
    if r.status is Status.VIOLATED:
        cex = r.counterexample
        assert cex is not None
        again, why = replay(net, query, cex.x)
        assert again is not None, f"{backend} witness does not replay: {why}"
        assert query.box.contains(cex.x), "witness outside the box"
        assert np.array_equal(net.forward(cex.x), cex.outputs), "reported outputs are not the float64 replay"
        assert query.polytopes[cex.disjunct].contains(cex.outputs)
    if r.status is Status.HOLDS:
        kind = r.guarantee.kind
        if backend in EXACT:
            assert kind is GuaranteeKind.EXACT
        else:
            assert kind in (GuaranteeKind.EXACT, GuaranteeKind.SOUND_INCOMPLETE)
    else:
        assert r.guarantee.kind is GuaranteeKind.NONE


def decide(backend: str, net: Network, query: Query, timeout: float = 10.0, seed: int = 0, config=None) -> Result:
    return registry.get_backend(backend)(net, query, config=config, deadline=time.perf_counter() + timeout, seed=seed)


# --- helpers for other suites ---------------------------------------------------------------
def exact_refutes(net: Network, query: Query, *, backend: str = "milp", timeout: float = 10.0) -> Counterexample | None:
    """A replayed witness if the exact ``backend`` refutes ``query``, else ``None``.

    Raises ``AssertionError`` if the exact backend cannot decide in ``timeout``
    (a test must not pass because the referee gave up).
    """
    r = decide(backend, net, query, timeout)
    assert r.status in DECIDED, f"exact referee {backend} did not decide {query.name}: {r.status} {r.reason}"
    return r.counterexample if r.status is Status.VIOLATED else None


def assert_not_refuted(net: Network, query: Query, *, claim: str = "certified", backend: str = "milp",
                       timeout: float = 10.0) -> None:
    """Fail if a box that was ``claim``-ed safe is refuted by an exact backend."""
    cex = exact_refutes(net, query, backend=backend, timeout=timeout)
    assert cex is None, f"box {query.box} was {claim} but {backend} refutes it at x={cex.x.tolist()}"


# --- the suite ----------------------------------------------------------------------------
class BackendConformance:
    """Subclass with ``backend = "<name>"``; pytest collects the subclass."""

    backend: str = ""
    config = None  # backend config (mapping) used by every call of the suite
    n_random: int = 30

    @property
    def exact(self) -> bool:
        return self.backend in EXACT

    @pytest.mark.parametrize("case", hand_cases(), ids=lambda c: c.name)
    def test_hand_case(self, case: Case) -> None:
        r = decide(self.backend, case.net, case.query, config=self.config)
        check_contract(case.net, case.query, r, self.backend)
        if self.exact:
            assert r.status is case.expected, f"{case.name}: {r.status} ({r.reason})"
        elif case.expected is Status.VIOLATED:
            assert r.status in (Status.VIOLATED, Status.UNKNOWN), f"{case.name}: {r.status} ({r.reason})"
        else:
            assert r.status in (Status.HOLDS, Status.UNKNOWN), f"{case.name}: {r.status} ({r.reason})"
        if r.status is Status.VIOLATED and case.disjunct is not None:
            assert r.counterexample.disjunct == case.disjunct

    def test_z_dependent_witness_is_in_the_unsafe_z_range(self) -> None:
        case = next(c for c in hand_cases() if c.name == "z_dependent_violated")
        r = decide(self.backend, case.net, case.query, config=self.config)
        if r.status is Status.VIOLATED:
            s, z = r.counterexample.s[0], r.counterexample.z[0]
            assert z >= 0.5 + s / 4 - 1e-12

    def test_random_contract(self) -> None:
        for seed in range(self.n_random):
            net, q = random_instance(1000 + seed)
            r = decide(self.backend, net, q, timeout=5.0, config=self.config)
            check_contract(net, q, r, self.backend)
            assert r.status is not Status.ERROR, r.reason

    def test_passed_deadline_is_timeout_or_decided(self) -> None:
        # a deadline already in the past: never HOLDS without work, never an exception
        net, q = random_instance(7, sizes=[3, 8, 8, 3])
        r = registry.get_backend(self.backend)(net, q, config=self.config, deadline=time.perf_counter() - 1.0)
        check_contract(net, q, r, self.backend)
        assert r.status is not Status.ERROR

    def test_deterministic_per_seed(self) -> None:
        net, q = random_instance(11)
        a = decide(self.backend, net, q, seed=3, config=self.config)
        b = decide(self.backend, net, q, seed=3, config=self.config)
        assert a.status is b.status
        if a.status is Status.VIOLATED:
            assert np.array_equal(a.counterexample.x, b.counterexample.x)

    @settings(max_examples=30, deadline=None, derandomize=True,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much, HealthCheck.differing_executors])
    @given(inst=soundness.instances())
    def test_soundness_property_based(self, inst) -> None:
        """Extreme weights, cancellations, ties, degenerate / huge / tiny boxes: every HOLDS is
        confirmed in exact rationals, every VIOLATED replays (tests/solvers/soundness.py)."""
        net, q = inst
        with np.errstate(over="raise", invalid="raise", divide="raise", under="ignore"):
            soundness.check_sound(self.backend, net, q, config=self.config)
