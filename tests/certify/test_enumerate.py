import numpy as np
import pytest

from fearl.box import Box
from fearl.certify.configs import EnumerateConfig
from fearl.certify.enumerate import enumerate_property, prove_all_unsafe
from fearl.nn.network import Network
from fearl.result import GuaranteeKind, Status
from fearl.spec.property import Property, UnsafeSet


def test_halfplane_exact_shares(halfplane):
    net, prop = halfplane
    pc = enumerate_property(net, prop, EnumerateConfig(max_depth=12), seed=0)
    assert pc.status is Status.VIOLATED
    assert 0.49 <= pc.certified_share <= 0.5 + 1e-12
    assert pc.undecided_share == 0.0
    assert all(r.guarantee.kind in (GuaranteeKind.EXACT, GuaranteeKind.SOUND_INCOMPLETE) for r in pc.certified)
    assert all(r.box.hi[0] <= 0.5 for r in pc.certified)  # tie at s_x = 0.5 counts as unsafe
    assert pc.n_boxes < 100  # wholly unsafe boxes are not refined; splits follow the gradient


def test_sliver_exact(sliver):
    net, prop = sliver
    pc = enumerate_property(net, prop, EnumerateConfig(max_depth=14), seed=0)
    assert 0.47 <= pc.certified_share <= 0.49 + 1e-9
    for r in pc.refuted:
        assert r.box.contains(r.witness.s) and prop.z_box.contains(r.witness.z) and r.witness.margin <= 0


def test_safe_everywhere_holds():
    # y0 - y1 = 1 + relu(s) >= 1: action 1 never wins
    W1 = np.array([[1.0, 0.0], [0.0, 1.0]])
    net = Network.from_layers([(W1, np.zeros(2)), (np.array([[1.0, 0.0], [0.0, 0.0]]), np.array([1.0, 0.0]))])
    prop = Property("ok", (Box([0], [1]),), Box([-1], [1]), UnsafeSet.from_forbidden_actions([1], 2))
    pc = enumerate_property(net, prop, EnumerateConfig(max_depth=4), seed=0)
    assert pc.status is Status.HOLDS and pc.certified_share == 1.0 and pc.n_boxes == 1


def test_depth_limit_leaves_refuted_or_undecided(sliver):
    net, prop = sliver
    pc = enumerate_property(net, prop, EnumerateConfig(max_depth=0), seed=0)
    assert pc.n_boxes == 1 and pc.status is Status.VIOLATED


def test_prove_all_unsafe(halfplane):
    net, prop = halfplane
    z = np.zeros((2, 3))
    got = prove_all_unsafe(net, np.array([[0.6, 0.0], [0.4, 0.0]]), np.array([[1.0, 1.0], [0.7, 1.0]]), z, prop.unsafe)
    assert got.tolist() == [True, False]


def test_boxes_are_decided_without_the_timing_dependent_milp_race(sliver, monkeypatch):
    # the race answers with whichever engine finishes first, so its witness (along which the box
    # is then split) depends on machine load: two runs with one seed gave different Indoor shares
    from fearl.solvers import bab

    seen = []
    real = bab.decide

    def spy(net, query, *, config=None, deadline=None, seed=0):
        seen.append(config)
        return real(net, query, config=config, deadline=deadline, seed=seed)

    monkeypatch.setattr(bab, "decide", spy)
    net, prop = sliver
    enumerate_property(net, prop, EnumerateConfig(max_depth=8, exact_from_depth=0), seed=0)
    assert seen and all(c is not None and c.portfolio is False for c in seen)
