"""Soundness audit of the scale-out paths (fearl/parallel.py; verify / certify / solve_instances with workers).

Faults are injected into the worker side (forked workers inherit the patched
functions): a worker that dies (``os._exit``), raises, or hands back a
wrong-shaped result must never turn a property into HOLDS or a box into
"certified".  Ground truth: a hand-built net whose unsafe region is known in
closed form (action 1 wins iff ``s_x >= 0.5``, whatever ``s_y`` and ``z``).
"""

from __future__ import annotations

import os

import numpy as np
import pytest

import fearl.api
import fearl.certify.api
import fearl.parallel
from fearl.box import Box
from fearl.errors import FearlError
from fearl.nn.network import Network
from fearl.result import Status
from fearl.spec.property import Property, Spec, UnsafeSet

THRESH = 0.5


def _net() -> Network:
    """y0 - y1 = 0.5 - s_x exactly; z enters both scores equally (inputs s_x, s_y, z)."""
    W1 = np.array([[1.0, 0, 0], [0, 1, 0], [0, 0, 1]])
    b1 = np.array([0.0, 0.0, 1.0])  # relu(s_x), relu(s_y), relu(z + 1)
    W2 = np.array([[-1.0, 0.0, 0.2], [0.0, 0.0, 0.2]])
    return Network.from_layers([(W1, b1), (W2, np.array([THRESH, 0.0]))], name="halfplane")


def _prop(name, *boxes) -> Property:
    return Property(name, tuple(Box(lo, hi) for lo, hi in boxes), Box([-1.0], [1.0]),
                    UnsafeSet.from_forbidden_actions([1], 2))


def _spec(*props) -> Spec:
    return Spec(("s_x", "s_y"), Box([0, 0], [1, 1]), Box([-1.0], [1.0]), ("a0", "a1"), True, tuple(props),
                source="audit.spec", digest="a" * 64)


SPEC = _spec(_prop("safe", ([0, 0], [0.4, 1])),
             _prop("unsafe", ([0.3, 0], [0.7, 1])),
             _prop("safe2", ([0, 0.5], [0.45, 1]), ([0.1, 0], [0.2, 0.3])))
TRUTH = {"safe": "holds", "unsafe": "violated", "safe2": "holds"}


@pytest.fixture
def fork(monkeypatch):
    monkeypatch.setattr(fearl.parallel, "start_method", lambda: "fork")


def _truth_unsafe(x) -> bool:
    return x[0] >= THRESH


# --------------------------------------------------------------------------- baseline
def test_verify_answers_match_ground_truth_and_do_not_depend_on_workers():
    from result_docs import strip_timing

    one = fearl.api.verify(_net(), SPEC, "milp", seed=3, workers=1)
    two = fearl.api.verify(_net(), SPEC, "milp", seed=3, workers=2)
    assert {p.name: p.status.value for p in one.properties} == TRUTH
    assert strip_timing(one.to_json()) == strip_timing(two.to_json())
    for p in two.properties:
        if p.counterexample is not None:
            assert _truth_unsafe(p.counterexample.x)


# --------------------------------------------------------------------------- verify faults
def _dies_on_safe(job, index, *a, **kw):
    if job.spec.properties[index].name == "safe":
        os._exit(7)
    return _REAL_DECIDE(job, index, *a, **kw)


def _raises_on_safe(job, index, *a, **kw):
    if job.spec.properties[index].name == "safe":
        raise RuntimeError("worker bug")
    return _REAL_DECIDE(job, index, *a, **kw)


def _none_on_unsafe(job, index, *a, **kw):
    if job.spec.properties[index].name == "unsafe":
        return None
    return _REAL_DECIDE(job, index, *a, **kw)


def _no_boxes_on_unsafe(job, index, *a, **kw):
    """A wrong-shaped report: the property's boxes are missing (as if the worker lost them)."""
    if job.spec.properties[index].name == "unsafe":
        return fearl.api._property_report(job.spec.properties[index], (), 0.0)
    return _REAL_DECIDE(job, index, *a, **kw)


def _other_property_on_unsafe(job, index, *a, **kw):
    """A wrong-shaped report: the answer for another property (``safe``) comes back for ``unsafe``."""
    if job.spec.properties[index].name == "unsafe":
        return _REAL_DECIDE(job, 0, fearl.api.lower_queries(job.spec.properties[0]), *a[1:], **kw)
    return _REAL_DECIDE(job, index, *a, **kw)


_REAL_DECIDE = fearl.api._decide_property


def test_dead_worker_in_verify_is_error_not_holds(fork, monkeypatch):
    monkeypatch.setattr(fearl.api, "_decide_property", _dies_on_safe)
    rep = fearl.api.verify(_net(), SPEC, "milp", workers=2)
    got = {p.name: p.status.value for p in rep.properties}
    # "unsafe" runs beside "safe": when it is still in flight as the pool breaks it is lost with it
    # (error), else it was answered (violated); under load either happens, never "holds"
    assert got["safe"] == "error" and got["unsafe"] in ("violated", "error")
    assert rep.status.value != "holds"


def test_raising_worker_in_verify_raises_not_holds(fork, monkeypatch):
    monkeypatch.setattr(fearl.api, "_decide_property", _raises_on_safe)
    with pytest.raises(RuntimeError, match="worker bug"):
        fearl.api.verify(_net(), SPEC, "milp", workers=2)


def test_worker_returning_none_in_verify_is_never_holds(fork, monkeypatch):
    monkeypatch.setattr(fearl.api, "_decide_property", _none_on_unsafe)
    try:
        rep = fearl.api.verify(_net(), SPEC, "milp", workers=2)
    except Exception:  # noqa: BLE001 -- crashing is fine; a verdict is not
        return
    assert rep.status.value != "holds"
    assert all(p.status.value != "holds" for p in rep.properties if p.name == "unsafe")


# fixed this round: this test failed on the code before the fix
def test_worker_report_with_missing_boxes_is_never_holds(fork, monkeypatch):
    monkeypatch.setattr(fearl.api, "_decide_property", _no_boxes_on_unsafe)
    rep = fearl.api.verify(_net(), SPEC, "milp", workers=2)
    assert rep.property("unsafe").status.value != "holds"
    assert rep.status.value != "holds"


# fixed this round: this test failed on the code before the fix
def test_worker_report_for_the_wrong_property_is_never_holds(fork, monkeypatch):
    monkeypatch.setattr(fearl.api, "_decide_property", _other_property_on_unsafe)
    rep = fearl.api.verify(_net(), SPEC, "milp", workers=2)
    assert rep.status.value != "holds"


def test_verify_tiny_timeout_on_workers_never_holds_a_violated_property():
    for t in (1e-6, 1e-3, 0.05):
        rep = fearl.api.verify(_net(), SPEC, "exact", timeout=t, workers=2)
        assert rep.property("unsafe").status.value in ("timeout", "violated", "error", "unknown")
        for p in rep.properties:
            if p.counterexample is not None:
                assert _truth_unsafe(p.counterexample.x)


# --------------------------------------------------------------------------- certify faults
ENUM = {"max_boxes": 64, "max_depth": 6}


def _sample_in(box: Box, n: int, rng) -> np.ndarray:
    return box.lo + (box.hi - box.lo) * rng.random((n, box.lo.size))


def _check_certificate_against_truth(cert, spec, rng, n=400):
    """Brute force: certified boxes hold at every sampled (s, z); the records cover the precondition."""
    for pc, prop in zip(cert.properties, spec.properties):
        for r in pc.certified:
            s = _sample_in(r.box, n, rng)
            corners = np.array([r.box.lo, r.box.hi])
            for x in np.vstack([s, corners]):
                assert not _truth_unsafe(x), (prop.name, r.box)
        # coverage: points of the precondition lie in some record box
        for sb in prop.sensor_boxes:
            pts = _sample_in(sb, n, rng)
            inside = np.zeros(len(pts), dtype=bool)
            for r in pc.records:
                inside |= np.all((pts >= r.box.lo - 1e-12) & (pts <= r.box.hi + 1e-12), axis=1)
            assert inside.all(), f"{prop.name}: {int((~inside).sum())} precondition points in no record box"


@pytest.mark.parametrize("shards", [1, 3])
def test_certify_shards_workers_1_vs_2_identical_and_sound(shards):
    from fearl.certify import certify

    cfg = dict(ENUM, shards=shards)
    one = certify(_net(), SPEC, "enumerate", config=cfg, seed=5, workers=1)
    two = certify(_net(), SPEC, "enumerate", config=cfg, seed=5, workers=2)
    assert one.content_digest() == two.content_digest()
    assert {p.name: p.status.value for p in one.properties}["unsafe"] != "holds"
    _check_certificate_against_truth(two, SPEC, np.random.default_rng(0))


_REAL_PART = fearl.certify.api.certify_part


def _part_dies_on_shard1(job, index, shard, *a, **kw):
    if shard == 1:
        os._exit(7)
    return _REAL_PART(job, index, shard, *a, **kw)


def _part_empty_on_shard1(job, index, shard, *a, **kw):
    """A wrong-shaped shard part: its records are missing (the shard's boxes were lost)."""
    from fearl.certify.certificate import PropertyCertificate

    part = _REAL_PART(job, index, shard, *a, **kw)
    if shard == 1:
        return PropertyCertificate.build(part.name, part.region_volume, [], part.seconds)
    return part


def _subspec():
    # the violated property only on its safe side, and a property that straddles the threshold
    return _spec(_prop("straddle", ([0.0, 0], [0.8, 1])))


def test_dead_shard_worker_gives_no_certificate(fork, monkeypatch):
    from fearl.certify import certify

    monkeypatch.setattr(fearl.certify.api, "certify_part", _part_dies_on_shard1)
    with pytest.raises(FearlError, match="died"):
        certify(_net(), _subspec(), "enumerate", config=dict(ENUM, shards=2), workers=2)


# fixed this round: this test failed on the code before the fix
def test_a_shard_part_missing_its_boxes_is_never_certified_in_full(fork, monkeypatch):
    from fearl.certify import certify

    # shard 1 holds the unsafe half [0.5, 0.8] of s_x (the widest side is halved at 0.4; round-robin)
    spec = _spec(_prop("straddle", ([0.0, 0], [0.8, 1])))
    monkeypatch.setattr(fearl.certify.api, "certify_part", _part_empty_on_shard1)
    # half the precondition was never examined: once reported 100 % certified / HOLDS, now refused
    with pytest.raises(FearlError, match="lost part of its region"):
        certify(_net(), spec, "enumerate", config=dict(ENUM, shards=2), workers=2)


# twelfth pass: these three failed on the code before the fix (the merge checked only the summed measure)
def _part_of_shard0(job, index, shard, *a, **kw):
    """A worker that answers with shard 0's part whatever shard it was given (an index mix-up)."""
    return _REAL_PART(job, index, 0, *a, **kw)


def test_a_shard_answering_for_another_shard_is_refused(fork, monkeypatch):
    from fearl.certify import certify

    spec = _spec(_prop("straddle", ([0.0, 0], [0.8, 1])))  # shards [0, 0.4] and [0.4, 0.8]: the same measure
    monkeypatch.setattr(fearl.certify.api, "certify_part", _part_of_shard0)
    # was: HOLDS, 100 % certified, two copies of [0, 0.4] and s_x >= 0.5 (unsafe) in no box
    with pytest.raises(FearlError, match="shard 1 of 2: its boxes do not cover"):
        certify(_net(), spec, "enumerate", config=dict(ENUM, shards=2), workers=2)


@pytest.mark.parametrize("backend", ["enumerate", "eprove"])
def test_a_lost_shard_of_measure_zero_is_refused(fork, monkeypatch, backend):
    from fearl.certify import certify

    # a box and an unsafe point: the point is shard 1 on its own; losing it loses no measure
    spec = _spec(_prop("box_and_point", ([0.0, 0], [0.4, 1]), ([0.6, 0.5], [0.6, 0.5])))
    honest = certify(_net(), spec, backend, config=dict(ENUM, shards=2), workers=1, seed=0)
    assert honest.properties[0].status is Status.VIOLATED
    monkeypatch.setattr(fearl.certify.api, "certify_part", _part_empty_on_shard1)
    # was: HOLDS, the replayed counterexample at (0.6, 0.5) gone
    with pytest.raises(FearlError, match="shard 1 of 2: its boxes do not cover"):
        certify(_net(), spec, backend, config=dict(ENUM, shards=2), workers=2, seed=0)


def _answer_for_property0(job, index, shard, *a, **kw):
    return _REAL_PART(job, 0, shard, *a, **kw)


def test_an_unsharded_worker_answering_for_another_property_is_refused(fork, monkeypatch):
    from fearl.certify import certify

    spec = _spec(_prop("safe", ([0, 0], [0.4, 1])), _prop("unsafe", ([0.3, 0], [0.7, 1])))
    monkeypatch.setattr(fearl.certify.api, "certify_part", _answer_for_property0)
    # was: HOLDS with two properties named "safe" (the worker's result was used unchecked without shards)
    with pytest.raises(FearlError, match="property 'unsafe': the result is for property 'safe'"):
        certify(_net(), spec, "enumerate", config=ENUM, workers=2)


def test_check_parts_accepts_honest_parts_of_every_shard_count():
    from fearl.certify.shards import certify_shard, check_parts
    from fearl.certify.configs import EnumerateConfig

    net = _net()
    for prop in SPEC.properties + (_prop("box_and_point", ([0.0, 0], [0.4, 1]), ([0.6, 0.5], [0.6, 0.5])),):
        for k in (1, 2, 3, 5):
            cfg = EnumerateConfig(max_boxes=64, max_depth=6, shards=k)
            parts = [certify_shard(net, prop, cfg, "enumerate", j, seed=0) for j in range(k)]
            check_parts(prop, parts)  # no error


def test_shard_roots_partition_the_precondition():
    from fearl.certify.measure import measure_dim, measure_in
    from fearl.certify.shards import shard_roots

    prop = SPEC.properties[2]
    k = measure_dim(prop.sensor_boxes)
    total = sum(measure_in(b, k) for b in prop.sensor_boxes)
    rng = np.random.default_rng(1)
    for shards in (1, 2, 3, 5, 8):
        roots = [nd for part in shard_roots(prop, shards) for nd in part]
        assert abs(sum(measure_in(nd.box, k) for nd in roots) - total) <= 1e-12
        for sb in prop.sensor_boxes:
            pts = _sample_in(sb, 300, rng)
            hits = np.zeros(len(pts), dtype=int)
            for nd in roots:
                hits += np.all((pts >= nd.box.lo) & (pts <= nd.box.hi), axis=1)
            assert (hits >= 1).all()


def test_certify_tiny_timeout_on_workers_never_certifies_unsafe_boxes():
    from fearl.certify import certify

    rng = np.random.default_rng(2)
    for t in (1e-4, 0.05, 0.3):
        for shards in (1, 3):
            cert = certify(_net(), SPEC, "enumerate", config=dict(ENUM, shards=shards), timeout=t, workers=2)
            assert {pc.name: pc.status for pc in cert.properties}["unsafe"] is not Status.HOLDS
            _check_certificate_against_truth(cert, SPEC, rng, n=100)


# --------------------------------------------------------------------------- sweeps
def test_sweep_worker_returning_garbage_is_not_unsat(fork, monkeypatch, tmp_path):
    import fearl.vnncomp as vnncomp
    from fearl.nn.onnx_io import save_onnx

    net = Network.from_layers([(np.array([[1.0], [-1.0]]), np.zeros(2)), (np.array([[1.0, -1.0]]), np.zeros(1))])
    save_onnx(net, tmp_path / "n.onnx")
    (tmp_path / "p.vnnlib").write_text("(declare-const X_0 Real)\n(declare-const Y_0 Real)\n"
                                       "(assert (>= X_0 0))\n(assert (<= X_0 1))\n(assert (>= Y_0 0.5))\n")
    (tmp_path / "i.csv").write_text("n.onnx,p.vnnlib,10\nn.onnx,p.vnnlib,10\n")
    monkeypatch.setattr(vnncomp, "solve_instance", lambda *a, **k: "unsat")
    try:
        rows = vnncomp.solve_instances(vnncomp.read_instances_csv(tmp_path / "i.csv"), workers=2,
                                       results_dir=tmp_path / "res")
    except Exception:  # noqa: BLE001 -- a crash is fine; an "unsat" row is not
        rows = []
    assert all(getattr(r, "word", None) != "unsat" for _, r in rows)
    for f in (tmp_path / "res").glob("*.txt") if (tmp_path / "res").exists() else []:
        assert f.read_text().strip() != "unsat"


# --------------------------------------------------------------------------- the raced MILP child
def _forward(net, x):
    """Our own float64 forward pass (batch), independent of Network.__call__."""
    h = x
    for i, (W, b) in enumerate(zip(net.weights, net.biases)):
        h = h @ W.T + b
        if i < len(net.weights) - 1:
            h = np.maximum(h, 0.0)
    return h


def test_a_dying_raced_milp_child_never_makes_holds(monkeypatch):
    """``exact`` races the root MILP in a forked child (portfolio_engine = process); the child dies."""
    from fearl.solvers import milp

    parent = os.getpid()
    real = milp.decide_box

    def dying(*a, **k):
        if os.getpid() != parent:
            os._exit(3)  # the raced child dies without answering
        return real(*a, **k)

    monkeypatch.setattr(milp, "decide_box", dying)
    cfg = {"portfolio": True, "portfolio_engine": "process", "portfolio_after": 0.0, "portfolio_wait_attack": 0.0}
    rng = np.random.default_rng(0)
    raced = 0
    for seed in (0,):
        net = Network.random([3, 24, 24, 2], seed=seed)
        rep = fearl.api.verify(net, SPEC, "exact", config=cfg, seed=0, timeout=20)
        ref = fearl.api.verify(net, SPEC, "milp", seed=0, timeout=20)
        for p, pr, prop in zip(rep.properties, ref.properties, SPEC.properties):
            raced += sum(dict(b.result.stats).get("race_milp") == "error" for b in p.boxes)
            assert p.status is pr.status or Status.HOLDS not in (p.status, pr.status), (seed, p.name)
            if p.status is Status.HOLDS:  # brute force: no sampled point of box x Z is unsafe
                for sb in prop.sensor_boxes:
                    s = sb.lo + (sb.hi - sb.lo) * rng.random((4000, 2))
                    x = np.hstack([s, rng.uniform(-1, 1, (4000, 1))])
                    y = _forward(net, x)
                    assert not np.any(y[:, 1] >= y[:, 0]), (seed, p.name)
    assert raced >= 1  # the injected death really happened
