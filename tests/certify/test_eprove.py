import dataclasses

import numpy as np
import pytest

from fearl.certify.api import certify
from fearl.certify.configs import EproveConfig
from fearl.certify.eprove import Node, eprove_property, split_distr
from fearl.result import GuaranteeKind, Status

from certify_nets import SMALL_EPROVE, spec_of


def _cfg(**kw):
    return EproveConfig(**{**SMALL_EPROVE, **kw})


def test_halfplane_share_close_to_analytic(halfplane):
    net, prop = halfplane
    pc = eprove_property(net, prop, _cfg(), seed=0)
    assert pc.status is Status.VIOLATED
    assert pc.certified_share == pytest.approx(0.5, abs=0.02)
    assert pc.certified_share <= 0.5 + 1e-12  # never more than the true safe share (s_x < 0.5)
    for r in pc.refuted:  # every refuted box holds a replayed witness inside it
        assert r.box.contains(r.witness.s) and r.witness.margin <= 0


def test_halfplane_without_box_proofs_uses_sampling(halfplane):
    net, prop = halfplane
    pc = eprove_property(net, prop, _cfg(prove_boxes=False), seed=0)
    kinds = {r.guarantee.kind for r in pc.certified}
    assert kinds == {GuaranteeKind.PROBABILISTIC}
    assert pc.certified_share == pytest.approx(0.5, abs=0.03)
    # every certified box really is forall-z safe here (the boundary is exactly s_x = 0.5)
    assert all(r.box.hi[0] <= 0.5 + 1e-9 for r in pc.certified)


def test_forall_z_sees_the_sliver_joint_z_does_not(sliver):
    net, prop = sliver
    fz = eprove_property(net, prop, _cfg(), seed=0)
    jz = eprove_property(net, prop, _cfg(joint_z=True), seed=0)
    assert fz.status is Status.VIOLATED
    assert fz.certified_share == pytest.approx(0.49, abs=0.02)  # unsafe for some z iff s_x >= 0.49
    assert jz.certified_share == 1.0  # fooled: the violating z are a 1e-4-thin sliver
    assert all(r.guarantee.covers.startswith("share of the joint") for r in jz.certified)


def test_joint_z_fooled_and_cross_check_says_so(sliver):
    net, prop = sliver
    spec = spec_of(net, prop)
    c = certify(net, spec, "eprove-joint-z", config=SMALL_EPROVE, seed=0, cross_check="exact")
    fp = c.properties[0].false_positive_check
    assert c.backend == "eprove-joint-z" and c.status is Status.UNKNOWN
    assert fp["violating_boxes"] == fp["checked"] == 1
    assert fp["violating_volume_estimate"] > 0.3 > fp["promised_rho"]  # ~half the sensor volume violates
    assert "NOT a guarantee for all z" in c.guarantee_statement


def test_deterministic_per_seed(sliver):
    net, prop = sliver
    spec = spec_of(net, prop)
    cfg = {**SMALL_EPROVE, "prove_boxes": False}
    a = certify(net, spec, "eprove", config=cfg, seed=3)
    b = certify(net, spec, "eprove", config=cfg, seed=3)
    c = certify(net, spec, "eprove", config=cfg, seed=4)
    assert a.content_json() == b.content_json()
    assert a.content_digest() == b.content_digest()
    assert a.content_digest() != c.content_digest()  # the seed is recorded and drives sampling


def test_budget_exhaustion_leaves_undecided(halfplane):
    net, prop = halfplane
    cfg = _cfg(n_points=None, max_boxes=1, prove_boxes=False, rho=0.02, delta=0.99)
    pc = eprove_property(net, prop, cfg, seed=0)
    # the root (half unsafe) is sampled and split; its children exceed the union-bound budget
    assert pc.undecided_share == 1.0 and pc.n_boxes == 2 and pc.status is Status.UNKNOWN


def test_timeout_gives_timeout_status(halfplane):
    import time

    net, prop = halfplane
    pc = eprove_property(net, prop, _cfg(), seed=0, deadline=time.perf_counter() - 1)
    assert pc.status is Status.TIMEOUT and pc.undecided_share == 1.0


def test_distr_split_cuts_where_safe_samples_end():
    nd = Node(np.zeros(2), np.ones(2), 0, np.ones(2))
    safe = np.random.default_rng(0).random((300, 2)) * np.array([0.3, 1.0])
    a, b = split_distr(nd, safe)
    assert a.hi[0] == pytest.approx(safe[:, 0].max()) and a.hi[1] == 1.0
    assert b.lo[0] == a.hi[0] and a.depth == b.depth == 1
