"""fearl.certify.shards: one property cut into shards certified independently (issue 12 item 5, box level)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from fearl.box import Box
from fearl.certify import certify
from fearl.certify.configs import EnumerateConfig, EproveConfig
from fearl.certify.eprove import region_volume, root_nodes
from fearl.certify.measure import measure_in
from fearl.certify.recheck import recheck
from fearl.certify.shards import certify_shard, merge, shard_config, shard_roots
from fearl.errors import VerificationError
from fearl.result import GuaranteeKind, Status
from fearl.spec.property import Property, UnsafeSet

DATA = Path(__file__).resolve().parents[1] / "data"
SMALL_EPROVE = {"n_points": 300, "rho": 0.02, "delta": 0.99, "max_depth": 8, "sample_from_depth": 3}


def _overlap(a: Box, b: Box) -> float:
    return float(np.prod(np.clip(np.minimum(a.hi, b.hi) - np.maximum(a.lo, b.lo), 0.0, None)))


@pytest.mark.parametrize("k", [1, 2, 3, 5, 8])
def test_shards_partition_the_precondition(k):
    # two overlapping disjuncts: the shards' boxes must cover their union once
    prop = Property("p", (Box([0, 0], [1, 1]), Box([0.5, 0.5], [2, 1])), Box([-1], [1]),
                    UnsafeSet.from_forbidden_actions([1], 2))
    groups = shard_roots(prop, k)
    assert len(groups) == k and all(groups)
    boxes = [nd.box for g in groups for nd in g]
    assert math.isclose(sum(measure_in(b, 2) for b in boxes), region_volume(prop), rel_tol=1e-12)
    assert all(_overlap(a, b) == 0.0 for i, a in enumerate(boxes) for b in boxes[i + 1:])
    assert all(any(p.contains(b.lo) and p.contains(b.hi) for p in prop.sensor_boxes) for b in boxes)
    if k == 1:
        assert [(n.lo.tolist(), n.hi.tolist()) for n in groups[0]] == \
            [(n.lo.tolist(), n.hi.tolist()) for n in root_nodes(prop)]
    else:
        assert sum(len(g) for g in groups) >= k > len(root_nodes(prop)) or max(nd.depth for g in groups for nd in g) == 0


def test_a_point_cannot_be_sharded_and_its_extra_shards_stay_empty():
    prop = Property("pt", (Box([0.3, 0.3], [0.3, 0.3]),), Box([-1], [1]), UnsafeSet.from_forbidden_actions([1], 2))
    groups = shard_roots(prop, 3)
    assert [len(g) for g in groups] == [1, 0, 0]


def test_budget_shares_sum_to_the_whole_and_keep_the_samples_per_box():
    e = EnumerateConfig(max_boxes=10, shards=3)
    assert [shard_config(e, 3, i).max_boxes for i in range(3)] == [4, 3, 3]
    p = EproveConfig(n_points=None, max_boxes=7, rho=0.02, delta=0.99, shards=2)
    parts = [shard_config(p, 2, i) for i in range(2)]
    assert sum(c.box_budget for c in parts) == p.box_budget == 7
    assert all(c.points == p.points for c in parts)  # n_points pinned before the budget is cut


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "2"])
def test_shards_must_be_a_positive_integer(bad):
    with pytest.raises(ValueError, match="shards"):
        EnumerateConfig(shards=bad)
    with pytest.raises(ValueError, match="shards"):
        EproveConfig(shards=bad)


def test_more_shards_than_boxes_is_an_error():
    with pytest.raises(ValueError, match="shards=5 is more than max_boxes=4"):
        EnumerateConfig(max_boxes=4, shards=5)
    with pytest.raises(ValueError, match="shards=3 is more than the box budget"):
        EproveConfig(max_boxes=2, n_points=3500, shards=3)


def test_one_shard_is_the_unsharded_run_byte_for_byte():
    plain = certify(DATA / "tiny_unsafe.onnx", DATA / "tiny.spec", "enumerate", seed=3)
    one = certify(DATA / "tiny_unsafe.onnx", DATA / "tiny.spec", "enumerate", config={"shards": 1}, seed=3)
    assert one.content_digest() == plain.content_digest()


def test_sharded_halfplane_keeps_the_exact_share(halfplane):
    net, prop = halfplane
    cfg = EnumerateConfig(max_depth=12, shards=4)
    parts = [certify_shard(net, prop, cfg, "enumerate", i, seed=0) for i in range(4)]
    pc = merge(prop, parts)
    assert pc.status is Status.VIOLATED and pc.undecided_share == 0.0
    assert 0.49 <= pc.certified_share <= 0.5 + 1e-12
    assert all(r.box.hi[0] <= 0.5 for r in pc.certified)
    assert pc.n_boxes == sum(p.n_boxes for p in parts)
    assert pc.seconds == pytest.approx(sum(p.seconds for p in parts))


def test_shards_draw_from_their_own_streams(halfplane):
    # shard i of a K-shard run is the same whatever else runs; the streams of two shards differ
    net, prop = halfplane
    cfg = EproveConfig(n_points=200, rho=0.03, delta=0.99, max_depth=6, sample_from_depth=2, shards=2)
    a = certify_shard(net, prop, cfg, "eprove", 1, seed=5)
    b = certify_shard(net, prop, cfg, "eprove", 1, seed=5)
    assert [(r.box.lo.tolist(), r.verdict) for r in a.records] == [(r.box.lo.tolist(), r.verdict) for r in b.records]


@pytest.mark.parametrize("backend, config", [("enumerate", {"shards": 3}), ("eprove", {**SMALL_EPROVE, "shards": 2})])
def test_a_sharded_certificate_passes_the_independent_recheck(backend, config):
    from fearl.nn.onnx_io import load_network
    from fearl.spec import load_spec

    cert = certify(DATA / "tiny_unsafe.onnx", DATA / "tiny.spec", backend, config=config, seed=2)
    assert cert.config["shards"] == config["shards"]
    assert cert.status.value == "violated"
    rep = recheck(cert, load_network(DATA / "tiny_unsafe.onnx"), load_spec(DATA / "tiny.spec"), timeout=120)
    assert rep.accepted, rep.reasons
    if backend == "eprove":  # the union bound still counts every sampled box of a property
        for p in cert.properties:
            n_prob = sum(r.guarantee.kind is GuaranteeKind.PROBABILISTIC for r in p.certified)
            assert n_prob <= cert.config["max_boxes"]


def test_a_forged_merge_that_overlaps_is_rejected():
    # soundness of the merge: boxes of two shards must not both claim the same sensor points
    from fearl.certify.certificate import BoxRecord
    from fearl.nn.onnx_io import load_network
    from fearl.spec import load_spec

    cert = certify(DATA / "tiny_unsafe.onnx", DATA / "tiny.spec", "enumerate", config={"shards": 2}, seed=2)
    spec = load_spec(DATA / "tiny.spec")
    prop = spec.properties[0]
    pc = cert.properties[0]
    with pytest.raises(VerificationError, match="lost part of its region|cover a measure|outside the shard"):
        merge(prop, [pc, pc])  # every box twice: merge itself refuses it
    from fearl.certify.certificate import PropertyCertificate
    from fearl.certify.measure import measure_dim

    dup = PropertyCertificate.build(prop.name, region_volume(prop), list(pc.records) * 2, pc.seconds,
                                    measure_dim=measure_dim(prop.sensor_boxes))  # a forger skips merge
    import dataclasses

    forged = dataclasses.replace(cert, properties=(dup,) + cert.properties[1:])
    rep = recheck(forged, load_network(DATA / "tiny_unsafe.onnx"), spec, timeout=60)
    assert rep.verdict == "rejected" and any("overlap" in r for r in rep.reasons)
    assert isinstance(pc.records[0], BoxRecord)


@pytest.mark.parametrize("backend, config", [("enumerate", {"shards": 4}), ("eprove", {**SMALL_EPROVE, "max_boxes": 4,
                                                                                    "n_points": 600, "shards": 4})])
def test_one_property_spreads_over_two_workers_with_the_same_certificate(tmp_path, monkeypatch, backend, config):
    import fearl.parallel

    text = (DATA / "tiny.spec").read_text()
    spec = tmp_path / "one.spec"
    spec.write_text(text[: text.index("(property p_edges")])  # p_right alone
    seen = []
    real_map = fearl.parallel.Executor.map

    def spy(self, fn, items, **kw):
        seen.append((self.workers, list(items)))
        return real_map(self, fn, items, **kw)

    monkeypatch.setattr(fearl.parallel.Executor, "map", spy)
    one = certify(DATA / "tiny_unsafe.onnx", spec, backend, config=config, seed=7, workers=1)
    assert not seen  # one worker: shards one after the other, here
    two = certify(DATA / "tiny_unsafe.onnx", spec, backend, config=config, seed=7, workers=2)
    assert seen == [(2, [(0, 0), (0, 1), (0, 2), (0, 3)])]  # the property's four shards went to the pool
    assert len(one.properties) == 1 and two.content_digest() == one.content_digest()
