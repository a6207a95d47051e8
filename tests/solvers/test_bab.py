"""Branch and bound "exact" backend (fearl.solvers.bab)."""

import time

import numpy as np
import pytest

from fearl.box import Box
from fearl.errors import ConfigError
from fearl.nn.network import Network
from fearl.result import GuaranteeKind, Status
from fearl.solvers import bab, milp
from fearl.solvers.configs import BabConfig
from fearl.solvers.query import Query
from fearl.spec.property import UnsafeSet

FORB0 = UnsafeSet.from_forbidden_actions([0], 2)


def identity_vs_zero():
    """y = [x, 0] through a hidden ReLU layer."""
    return Network.from_layers([(np.array([[1.0], [-1.0]]), np.zeros(2)), (np.array([[1.0, -1.0], [0.0, 0.0]]), np.zeros(2))])


def z_dependent():
    """Inputs (s, z): y0 = 4 relu(z - 0.5) - s, y1 = 0; unsafe iff z >= 0.5 + s/4."""
    return Network.from_layers([
        (np.array([[0.0, 1.0], [1.0, 0.0]]), np.array([-0.5, 0.0])),
        (np.array([[4.0, -1.0], [0.0, 0.0]]), np.zeros(2)),
    ])


def test_hand_checked():
    net = identity_vs_zero()
    r = bab.decide(net, Query(Box([-1.0], [-0.25]), FORB0))
    assert r.status is Status.HOLDS and r.guarantee.kind is GuaranteeKind.EXACT
    r = bab.decide(net, Query(Box([-1.0], [0.0]), FORB0))  # tie at x = 0 is unsafe
    assert r.status is Status.VIOLATED and r.counterexample.x[0] == pytest.approx(0.0)


def test_z_dependent_and_degenerate():
    net = z_dependent()
    assert bab.decide(net, Query(Box([0.1, -1.0], [0.2, 0.5]), FORB0, d_s=1)).status is Status.HOLDS
    r = bab.decide(net, Query(Box([0.1, -1.0], [0.2, 1.0]), FORB0, d_s=1))
    assert r.status is Status.VIOLATED and r.counterexample.z[0] >= 0.5 + r.counterexample.s[0] / 4 - 1e-12
    # a violation reachable only at the very edge z = 0.55 of a degenerate sensor box (a tie)
    r = bab.decide(net, Query(Box([0.2, 0.0], [0.2, 0.55]), FORB0, d_s=1))
    assert r.status is Status.VIOLATED and r.counterexample.z[0] == pytest.approx(0.55)
    assert bab.decide(net, Query(Box([0.2, 0.0], [0.2, 0.549]), FORB0, d_s=1)).status is Status.HOLDS


def _instances(n, seed0=0):
    rng = np.random.default_rng(seed0)
    for i in range(n):
        n_in = int(rng.integers(1, 4))
        net = Network.random([n_in, int(rng.integers(3, 8)), int(rng.integers(3, 8)), 3], seed0 * 1000 + i)
        c = rng.uniform(-1, 1, n_in)
        r = rng.uniform(0.0, 0.7, n_in)
        r[rng.random(n_in) < 0.15] = 0.0  # some degenerate sides
        forb = list(rng.choice(3, size=int(rng.integers(1, 3)), replace=False))
        yield i, net, Query(Box(c - r, c + r), UnsafeSet.from_forbidden_actions(forb, 3))


def _agree(n, seed0):
    counts = {}
    for i, net, q in _instances(n, seed0):
        a = bab.decide(net, q, seed=i)
        b = milp.decide(net, q)
        assert a.status in (Status.HOLDS, Status.VIOLATED), (i, a.reason)
        assert a.status is b.status, (i, a.status, b.status, a.reason, b.reason)
        if a.status is Status.VIOLATED:
            x = a.counterexample.x
            assert q.box.contains(x) and q.unsafe.contains(net.forward(x))
        counts[a.status] = counts.get(a.status, 0) + 1
    return counts


def test_agrees_with_milp_on_random_small_instances():
    counts = _agree(150, 0)
    assert counts.get(Status.HOLDS, 0) >= 20 and counts.get(Status.VIOLATED, 0) >= 20


@pytest.mark.slow
def test_agrees_with_milp_many():
    _agree(600, 1)


def test_leaves_go_to_milp_and_widest_split_is_also_exact():
    net = Network.random([3, 10, 10, 3], 7)
    rng = np.random.default_rng(3)
    qs = []
    for i in range(20):
        c, r = rng.uniform(-1, 1, 3), rng.uniform(0, 0.5, 3)
        qs.append(Query(Box(c - r, c + r), UnsafeSet.from_forbidden_actions([i % 3], 3)))
    for q in qs:
        m = milp.decide(net, q).status
        for cfg in (BabConfig(milp_unstable=64), BabConfig(split="widest", milp_unstable=0), {"max_depth": 2}, {"unstable_weight": 0.0}):
            r = bab.decide(net, q, config=cfg)
            assert r.status is m, (cfg, r.reason)
    r = bab.decide(net, qs[0], config=BabConfig(milp_unstable=64, falsify_every=0, pgd_steps=0))
    assert r.stats["nodes"] <= 1 and r.stats["milp_calls"] <= 1


def test_deterministic_for_seed_and_stats():
    net = Network.random([4, 12, 12, 3], 11)
    q = Query(Box(-0.6 * np.ones(4), 0.6 * np.ones(4)), UnsafeSet.from_forbidden_actions([1], 3))
    # the portfolio's winner depends on timing: bit-reproducible statistics need it off
    a = bab.decide(net, q, seed=5, config={"portfolio": False})
    b = bab.decide(net, q, seed=5, config={"portfolio": False})
    assert a.status is b.status is bab.decide(net, q, seed=5).status
    for k in ("nodes", "proved", "max_depth", "milp_calls", "levels"):
        assert a.stats[k] == b.stats[k]
    if a.counterexample is not None:
        assert a.counterexample.x.tobytes() == b.counterexample.x.tobytes()
    for k in ("nodes", "max_depth", "milp_calls", "t_bounds", "t_falsify", "t_milp", "seconds"):
        assert k in a.stats


def test_timeout_and_errors():
    net = Network.random([27, 32, 32, 3], 0)
    lo = np.concatenate([np.zeros(11), -np.ones(16)])
    q = Query(Box(lo, lo + np.concatenate([np.full(11, 3 / 64), 2 * np.ones(16)])), UnsafeSet.from_forbidden_actions([0, 1], 3))
    assert bab.decide(net, q, deadline=time.perf_counter() - 1).status is Status.TIMEOUT
    t0 = time.perf_counter()
    r = bab.decide(net, q, deadline=time.perf_counter() + 0.3)
    assert r.status in (Status.TIMEOUT, Status.VIOLATED)
    assert time.perf_counter() - t0 < 3.0
    with pytest.raises(ConfigError):
        bab.decide(net, q, config={"splitt": "smart"})
    with pytest.raises(ConfigError):
        bab.decide(net, q, config={"split": "random"})
    r = bab.decide(identity_vs_zero(), Query(Box([0.0, 0.0], [1.0, 1.0]), FORB0))
    assert r.status is Status.ERROR and "inputs" in r.reason


def test_general_polytopes_shallow_and_deep_nets_agree_with_milp():
    from fearl.spec.property import Polytope

    rng = np.random.default_rng(0)
    for i in range(30):
        sizes = [[3, 3], [2, 4, 4, 4, 4, 3], [4, 5, 2]][i % 3]
        net = Network.random(sizes, i)
        c, r = rng.uniform(-1, 1, sizes[0]), rng.uniform(0, 0.6, sizes[0])
        no = sizes[-1]
        polys = (Polytope(rng.normal(size=(2, no)), rng.normal(size=2)), Polytope(rng.normal(size=(1, no)), [0.0]))
        q = Query(Box(c - r, c + r), UnsafeSet(polys, no))
        a, m = bab.decide(net, q, seed=i), milp.decide(net, q)
        assert a.status is m.status and a.status in (Status.HOLDS, Status.VIOLATED), (i, a.reason, m.reason)


def test_one_slow_level_does_not_cap_every_later_batch(monkeypatch):
    """Issue 12: the deadline cap on a level's size used the WORST seconds per node ever seen.

    One level slowed by a busy machine (here: a 2 s stall on a level of 8 nodes) then kept every
    later level small until the deadline; with the raced MILP beside it, ACAS Xu 1_9 prop 2 ran
    150 levels instead of 48 and timed out.  Now the last level of >= 64 nodes sets the rate.
    """
    from fearl.solvers import bounds as bd

    net = Network.random([6, 16, 16, 3], 14)
    q = Query(Box(-np.ones(6), np.ones(6)), UnsafeSet.from_forbidden_actions([1], 3))
    sizes = []
    real = bd._margins_chunk

    def spy(net_, lo, *a, **k):
        sizes.append(lo.shape[0])
        if len(sizes) == 4:
            time.sleep(2.0)  # 8 nodes: 0.25 s per node, which capped later levels at ~110 nodes
        return real(net_, lo, *a, **k)

    monkeypatch.setattr(bd, "_margins_chunk", spy)
    quiet = {"root_pgd_starts": 0, "pgd_steps": 0, "falsify_every": 0, "samples_per_node": 0, "portfolio": False}
    r = bab.decide(net, q, config=dict(quiet, batch=512), deadline=time.perf_counter() + 60)
    assert r.status is Status.HOLDS
    assert sizes[3] == 8 and max(sizes[4:]) > 200


def test_the_first_root_attack_stage_leaves_the_full_attacks_stream_as_it_was():
    """The eighth-size root attack draws from a side stream: the full attack's draws do not change."""
    rng, ref = np.random.default_rng(7), np.random.default_rng(7)
    side = bab._side_stream(rng)
    side.random(1000)
    assert rng.random(8).tobytes() == ref.random(8).tobytes()
    again = bab._side_stream(np.random.default_rng(7))
    assert again.random(4).tobytes() == bab._side_stream(np.random.default_rng(7)).random(4).tobytes()


def test_the_root_attack_runs_the_small_stage_first(monkeypatch):
    """A root violation that 32 starts find is answered without the 256-start attack."""
    from fearl.solvers import falsify as fz

    net = Network.random([6, 16, 16, 3], 0)
    q = Query(Box(-np.ones(6), np.ones(6)), UnsafeSet.from_forbidden_actions([0], 3))
    seen = []
    real = fz.falsify

    def spy(net_, query, **kw):
        seen.append(kw.get("pgd_starts"))
        return real(net_, query, **kw)

    monkeypatch.setattr(fz, "falsify", spy)
    r = bab.decide(net, q, config={"portfolio": False, "pgd_steps": 0, "root_pgd_starts": 256, "face_pin": 0.0,
                                   "region_lps": 0})  # the region walk would find it first
    assert r.status is Status.VIOLATED
    assert seen == [8, 32]  # the first falsifier, then the small stage, which finds it: no 256-start attack


@pytest.mark.slow
def test_a_leaf_answer_within_the_margin_is_split_again_not_unknown():
    """ACAS Xu 3_3 prop 9 (unsat): since the eleventh pass's larger MILP margin, a leaf MILP found points
    within the margin that neither replay nor are ruled out; the z3 re-check timed out and the answer was
    UNKNOWN at 116 s (5.5 s before).  Such a leaf is now split again (``BabConfig.margin_splits``)."""
    import os
    from pathlib import Path

    from fearl.vnncomp import solve_instance

    kit = Path(os.environ.get("FEARL_SHARED", Path(__file__).resolve().parents[3] / "shared")) / "bench" / "vnncomp"
    onnx_p = kit / "acasxu" / "onnx" / "ACASXU_run2a_3_3_batch_2000.onnx"
    if not onnx_p.is_file():
        pytest.skip("the VNN-COMP kit (../shared/bench/vnncomp) is not here")
    r = solve_instance(onnx_p, kit / "acasxu" / "vnnlib" / "prop_9.vnnlib", backend="exact", timeout=116)
    assert r.word == "unsat", r.reason



def test_top_up_samples_are_uniform_over_the_open_boxes_union(monkeypatch):
    """``falsify_share``'s samples: boxes drawn by volume, so the union of the open boxes is sampled evenly
    (a violation in a part the depth-first search has not reached yet is sampled as often as anywhere)."""
    from fearl.solvers import bounds as bd

    net = Network.random([2, 4, 2], 0)
    q = Query(Box(np.zeros(2), np.array([3.0, 1.0])), UnsafeSet.from_forbidden_actions([0], 2))
    A, b, sl = bd.unsafe_rows(q.unsafe)
    lo, hi = np.array([[0.0, 0.0], [1.0, 0.0]]), np.array([[1.0, 1.0], [3.0, 1.0]])
    seen = []
    real = bab.scores

    def spy(net_, X, *a):
        seen.append(X.copy())
        return real(net_, X, *a)

    monkeypatch.setattr(bab, "scores", spy)
    monkeypatch.setattr(bab, "first_replayed", lambda *a: None)  # count every sample, witness or not
    cex, rate, drawn = bab._sample_open(net, q, A, b, sl, lo, hi, 1.0, 20000.0, np.array([3.0, 1.0]),
                                        np.random.default_rng(0), 0.0)
    X = np.vstack(seen)
    assert cex is None and drawn == X.shape[0] == 20000 and rate > 0
    assert abs(np.mean(X[:, 0] > 1.0) - 2 / 3) < 0.02  # the second box holds 2/3 of the union's volume
    assert np.all((X >= 0) & (X <= [3.0, 1.0]))


def test_falsify_share_finds_what_the_per_node_samples_miss():
    """A violated query (the MILP's answer) that the per-node samples of a one-box-per-level search do not
    find in seconds; the uniform top-ups over the open region find it at once."""
    net = Network.random([6, 16, 16, 3], 0)
    q = Query(Box(-np.ones(6), np.ones(6)), UnsafeSet.from_forbidden_actions([0], 3))
    assert milp.decide(net, q).status is Status.VIOLATED
    base = {"portfolio": False, "batch": 1, "root_pgd_starts": 0, "pgd_steps": 0, "face_pin": 0.0, "region_lps": 0}
    r = bab.decide(net, q, config=dict(base, falsify_share=0.5), deadline=time.perf_counter() + 20)
    assert r.status is Status.VIOLATED and r.stats["uniform_samples"] > 0
    r0 = bab.decide(net, q, config=dict(base, falsify_share=0.0), deadline=time.perf_counter() + 1.5)
    assert r0.status is Status.TIMEOUT and "uniform_samples" not in r0.stats
