import dataclasses

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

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
    # the cross-check's replayed witness refutes the box it lies in: violated, not unknown (eleventh pass)
    assert c.backend == "eprove-joint-z" and c.status is Status.VIOLATED
    assert fp["violating_boxes"] == fp["checked"] == 1 and c.properties[0].refuted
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


# ------------------------------------------------------------------ issue 12: sound "try" refinement
def _halfplane_last_side(d_s: int = 5, d_c: int = 3, threshold: float = 0.5):
    """Action 0 wins iff the LAST sensor s_{d_s-1} < threshold (whatever z); action 1 is forbidden."""
    from fearl.box import Box
    from fearl.nn.network import Network
    from fearl.spec.property import Property, UnsafeSet

    n_in = d_s + d_c
    W1 = np.zeros((3, n_in))
    b1 = np.zeros(3)
    W1[0, d_s - 1] = 1.0  # relu(s_last)
    W1[1, d_s] = 1.0  # relu(z1 + 1): a z-term that cancels in y0 - y1
    b1[1] = 1.0
    W1[2, 0] = 1.0  # relu(s_0): an irrelevant sensor term that also cancels
    W3 = np.array([[-1.0, 0.3, 0.2], [0.0, 0.3, 0.2]])
    net = Network.from_layers([(W1, b1), (np.eye(3), np.zeros(3)), (W3, np.array([threshold, 0.0]))], name="hp-last")
    prop = Property("half-last", (Box(np.zeros(d_s), np.ones(d_s)),), Box(-np.ones(d_c), np.ones(d_c)),
                    UnsafeSet.from_forbidden_actions([1], 2))
    return net, prop


def test_refinement_cuts_the_side_that_matters():
    # the widest-side refinement halves s_0..s_3 first and never proves a box by depth 3; the
    # "try" split bounds both halves of every side and cuts s_4 at 0.5 at once: one proved half
    # (a proof, SOUND) and one wholly unsafe half (refuted with its witness)
    # (threshold 0.55: s_4 < 0.55 is safe, so the half s_4 <= 0.5 is provable; ties count as unsafe)
    net, prop = _halfplane_last_side(threshold=0.55)
    pc = eprove_property(net, prop, EproveConfig(n_points=500, rho=0.02, delta=0.99, max_depth=3), seed=0)
    assert pc.certified_share == pytest.approx(0.5)
    assert {r.guarantee.kind for r in pc.certified} == {GuaranteeKind.SOUND_INCOMPLETE}
    (cert,) = pc.certified
    assert cert.box.hi[4] == 0.5 and cert.box.hi[:4].tolist() == [1.0] * 4
    assert pc.refuted_share > 0.35 and pc.status is Status.VIOLATED
    for r in pc.refuted:
        assert r.box.contains(r.witness.s) and r.witness.margin <= 0 and r.box.lo[4] >= 0.5


def test_widest_refinement_still_available():
    net, prop = _halfplane_last_side(threshold=0.55)
    pc = eprove_property(net, prop, _cfg(max_depth=3, refine="widest", sample_from_depth=20, split_witness="trial"),
                         seed=0)
    assert pc.certified_share == 0.0  # s_4 is never cut within 3 levels
    # a witness box is cut along the margin's gradient (s_4) whatever ``refine`` says
    smart = eprove_property(net, prop, _cfg(max_depth=3, refine="widest", sample_from_depth=20), seed=0)
    assert smart.certified_share > 0.0


def _dense_violation(net, prop, box, rng, k=4000):
    """Some (s, z) in box x Z with an unsafe output among k random points and corners of Z (brute force)."""
    from fearl.certify.forall_z import unsafe_margin

    Z = prop.z_box
    s = box.lo + rng.random((k, box.dim)) * (box.hi - box.lo)
    u = rng.random((k, Z.dim))
    u[: k // 2] = np.round(u[: k // 2])
    z = Z.lo + u * (Z.hi - Z.lo)
    return bool(np.any(unsafe_margin(net, np.concatenate([s, z], axis=1), prop.unsafe) <= 0))


def _random_case(seed):
    from fearl.box import Box
    from fearl.nn.network import Network
    from fearl.spec.property import Property, UnsafeSet

    net = Network.random([3 + 2, 8, 8, 2], seed=seed)
    worse = int(np.argmin(net.forward(np.array([0.5, 0.5, 0.5, 0.0, 0.0]))))  # forbid the losing action
    prop = Property("p", (Box(np.zeros(3), np.ones(3)),), Box(-0.5 * np.ones(2), 0.5 * np.ones(2)),
                    UnsafeSet.from_forbidden_actions([worse], 2))
    spec = spec_of(net, prop)
    cfg = {"n_points": 300, "rho": 0.05, "delta": 0.99, "max_depth": 8}
    return net, prop, spec, certify(net, spec, "eprove", config=cfg, seed=seed)


@pytest.mark.parametrize("seed", [2, 4, 6, 9, 10, 12])  # seeds whose heads are partly safe, partly not
def test_sound_boxes_have_no_violation(seed):
    # random 2x8 heads: every box certified SOUND holds no violating (s, z) under brute force, every
    # refuted box holds its replayed witness inside it
    net, prop, spec, cert = _random_case(seed)
    rng = np.random.default_rng(seed)
    pc = cert.properties[0]
    sound = [r for r in pc.certified if r.guarantee.kind is not GuaranteeKind.PROBABILISTIC]
    assert sound and pc.certified_share > 0.1  # the check below is not vacuous
    for r in sound:
        assert not _dense_violation(net, prop, r.box, rng, k=500)
    for r in pc.refuted:
        assert r.box.contains(r.witness.s) and r.witness.margin <= 0


@pytest.mark.slow
@pytest.mark.parametrize("seed", [2, 9])
def test_refined_certificate_passes_the_check(seed):
    # the certificate of the refinement loop (sound, probabilistic and refuted boxes) passes the
    # independent check (fearl certificate check), which re-tests the probabilistic boxes statistically
    from fearl.certify.recheck import recheck

    net, prop, spec, cert = _random_case(seed)
    # the MILP re-decides the proved boxes (the default z3 engine ran out of its time budget on 49 of them)
    rep = recheck(cert, net, spec, engine="milp", box_timeout=10.0)
    assert rep.verdict == "accepted", rep.reasons[:3] + rep.unchecked[:3]


def test_points_in_proved_halves_are_safe():
    # the reuse of the trial split's bounds: a point counted proved because it lies in a proved half
    # really has no violating z (brute force over z)
    from fearl.certify.eprove import _proved_by_halves, _trial_halves
    from fearl.certify.forall_z import unsafe_margin
    from fearl.box import Box
    from fearl.nn.network import Network
    from fearl.spec.property import Property, UnsafeSet

    hits = 0
    for seed in range(8):
        net = Network.random([3 + 2, 8, 8, 2], seed=100 + seed)
        worse = int(np.argmin(net.forward(np.array([0.5, 0.5, 0.5, 0.0, 0.0]))))  # forbid the losing action
        prop = Property("p", (Box(np.zeros(3), np.ones(3)),), Box(-0.5 * np.ones(2), 0.5 * np.ones(2)),
                        UnsafeSet.from_forbidden_actions([worse], 2))
        rng = np.random.default_rng(seed)
        los = rng.random((40, 3)) * 0.8
        nodes = [Node(lo, lo + 0.2, 3, np.ones(3)) for lo in los]
        tr = _trial_halves(net, nodes, prop.z_box, prop.unsafe)
        s = np.concatenate([nd.lo + rng.random((50, 3)) * 0.2 for nd in nodes])
        ok = np.concatenate([_proved_by_halves(s[50 * i : 50 * (i + 1)], tr, i) for i in range(len(nodes))])
        hits += int(ok.sum())
        for p in s[ok][:20]:
            z = -0.5 + rng.random((2000, 2))
            z[:4] = [[-0.5, -0.5], [-0.5, 0.5], [0.5, -0.5], [0.5, 0.5]]
            assert np.all(unsafe_margin(net, np.concatenate([np.tile(p, (len(z), 1)), z], axis=1), prop.unsafe) > 0)
    assert hits > 0  # the check above ran on some points


def test_deterministic_per_seed_refinement_loop(halfplane):
    net, prop = halfplane
    spec = spec_of(net, prop)
    a = certify(net, spec, "eprove", config=SMALL_EPROVE, seed=5)
    b = certify(net, spec, "eprove", config=SMALL_EPROVE, seed=5)
    assert a.content_json() == b.content_json()


@pytest.mark.parametrize("mode", ["smart", "trial"])
def test_witness_boxes_are_split_as_configured(monkeypatch, mode):
    # split_witness="smart": a box with a witness is cut along the margin's gradient at the witness
    # (split_smart; the trial's cut only where the margin is flat in s there); "trial" cuts every box
    # by the trial.  Both stay sound.
    import fearl.certify.eprove as ep

    net, prop, spec, _ = _random_case(6)  # partly unsafe: boxes with witnesses get split
    by = {"trial": [], "smart": []}
    trial_split, smart_split = ep._split_chosen, ep.split_smart
    monkeypatch.setattr(ep, "_split_chosen", lambda nd, *a: by["trial"].append(ep._x_of(nd) is not None)
                        or trial_split(nd, *a))
    monkeypatch.setattr(ep, "split_smart",
                        lambda net_, nd, *a, **k: by["smart"].append(True) or smart_split(net_, nd, *a, **k))
    pc = eprove_property(net, prop, EproveConfig(n_points=300, rho=0.05, delta=0.99, max_depth=8,
                                                 split_witness=mode), seed=6)
    if mode == "smart":
        assert by["smart"] and sum(by["trial"]) < len(by["smart"])  # witness boxes went to split_smart
    else:
        assert not by["smart"] and any(by["trial"])
    rng = np.random.default_rng(0)
    sound = [r for r in pc.certified if r.guarantee.kind is not GuaranteeKind.PROBABILISTIC]
    assert sound
    for r in sound:
        assert not _dense_violation(net, prop, r.box, rng, k=500)
    for r in pc.refuted:
        assert r.box.contains(r.witness.s) and r.witness.margin <= 0
    with pytest.raises(ValueError, match="split_witness"):
        EproveConfig(split_witness="gradient")


def test_smart_split_falls_back_where_the_margin_is_flat(sliver):
    # the sliver's margin does not depend on s where s_x >= 0.5 (a ReLU is off): the gradient names no
    # side, so eprove keeps the trial's cut there and still finds the boundary at s_x = 0.49
    net, prop = sliver
    pc = eprove_property(net, prop, _cfg(split_witness="smart"), seed=0)
    assert pc.certified_share == pytest.approx(0.49, abs=0.002)


def test_exact_boxes_auto_follows_the_width_of_z():
    from fearl.box import Box
    from fearl.certify.configs import EproveConfig

    narrow, wide = Box(-np.ones(2), np.ones(2)), Box(-np.ones(12), np.ones(12))
    pinned = Box(np.r_[-np.ones(2), np.zeros(10)], np.r_[np.ones(2), np.zeros(10)])  # 10 dims of zero width
    auto = EproveConfig()
    assert (auto.exact_boxes_for(narrow), auto.exact_boxes_for(wide), auto.exact_boxes_for(pinned)) == (
        "on", "stalled", "on")
    assert EproveConfig(exact_boxes="on").exact_boxes_for(wide) == "on"
    assert EproveConfig(exact_boxes="off").exact_boxes_for(narrow) == "off"
    assert EproveConfig(exact_boxes="stalled").exact_boxes_for(narrow) == "stalled"
    with pytest.raises(ValueError, match="stall_ratio"):
        EproveConfig(stall_ratio=0.0)
    with pytest.raises(ValueError, match="exact_boxes"):
        EproveConfig(exact_boxes="sometimes")


@pytest.mark.parametrize("seed", [2, 9])
def test_exact_box_stage_proves_boxes_that_bounds_leave_open(seed):
    # with the exact stage, eprove certifies boxes EXACT that CROWN alone leaves open; every such box
    # holds no violation under brute force, the share is not below the run without it, and the
    # independent check accepts the certificate
    from fearl.certify.recheck import recheck
    from fearl.result import EXACT

    net, prop, spec, _ = _random_case(seed)
    cfg = {"n_points": 300, "rho": 0.05, "delta": 0.99, "max_depth": 8}
    on = certify(net, spec, "eprove", config={**cfg, "exact_boxes": "on", "exact_from_depth": 2}, seed=seed)
    off = certify(net, spec, "eprove", config={**cfg, "exact_boxes": "off"}, seed=seed)
    exact = [r for r in on.properties[0].certified if r.guarantee.kind is EXACT.kind]
    assert exact, "the exact stage certified no box"
    rng = np.random.default_rng(seed)
    for r in exact:
        assert not _dense_violation(net, prop, r.box, rng, k=500)
    assert on.properties[0].certified_share >= off.properties[0].certified_share - 1e-9
    rep = recheck(on, net, spec, engine="milp", box_timeout=10.0)
    assert rep.verdict == "accepted", rep.reasons[:3] + rep.unchecked[:3]


@pytest.mark.parametrize("seed", [9, 10, 12])
def test_stalled_exact_stage_decides_only_stalled_boxes(monkeypatch, seed):
    # exact_boxes = "stalled": the exact backend sees only boxes whose trial split proved no half and
    # left the best half's margin at >= stall_ratio of the box's own; what it certifies is EXACT and
    # holds no violation under brute force; the independent check accepts the certificate
    import fearl.certify.eprove as ep
    from fearl.certify.recheck import recheck
    from fearl.result import EXACT

    net, prop, spec, _ = _random_case(seed)
    seen = []
    stalled, exact_box = ep._stalled, ep._exact_box
    monkeypatch.setattr(ep, "_stalled", lambda nd, trial, i, r: seen.append(stalled(nd, trial, i, r)) or seen[-1])
    calls = []
    monkeypatch.setattr(ep, "_exact_box", lambda run, nd: calls.append(nd.depth) or exact_box(run, nd))
    cfg = {"n_points": 300, "rho": 0.05, "delta": 0.99, "max_depth": 8, "exact_boxes": "stalled",
           "exact_from_depth": 2}
    c = certify(net, spec, "eprove", config=cfg, seed=seed, workers=1)
    assert calls and len(calls) == sum(seen) < len(seen)  # some boxes stalled, not all
    exact = [r for r in c.properties[0].certified if r.guarantee.kind is EXACT.kind]
    rng = np.random.default_rng(seed)
    for r in exact:
        assert not _dense_violation(net, prop, r.box, rng, k=500)
    rep = recheck(c, net, spec, engine="milp", box_timeout=10.0)
    assert rep.verdict == "accepted", rep.reasons[:3] + rep.unchecked[:3]


def test_stalled_without_a_trial_is_on():
    # refine = "widest" has no trial split to see a stall in: "stalled" then decides every open box
    # exactly, as "on" does (same records; a box_timeout no exact call reaches, so a loaded machine
    # cannot leave a box undecided in one run and decided in the other)
    net, prop, spec, _ = _random_case(10)
    cfg = dict(n_points=300, rho=0.05, delta=0.99, max_depth=6, refine="widest", exact_from_depth=2,
               box_timeout=60.0)
    on = eprove_property(net, prop, EproveConfig(**cfg, exact_boxes="on"), seed=1)
    stalled = eprove_property(net, prop, EproveConfig(**cfg, exact_boxes="stalled"), seed=1)
    assert [(r.verdict, tuple(r.box.lo), tuple(r.box.hi)) for r in on.records] == [
        (r.verdict, tuple(r.box.lo), tuple(r.box.hi)) for r in stalled.records]
    assert any(r.guarantee is not None and r.guarantee.kind.value == "exact" for r in on.records)


def test_stall_rule():
    from fearl.certify.eprove import _Trial, _stalled

    def trial(s1, s2):
        s1, s2 = np.array([s1], float), np.array([s2], float)
        z = np.zeros_like(s1)
        return _Trial(z, s1, s2, s1 + s2, np.zeros(1, int))

    nd = Node(np.zeros(2), np.ones(2), 3, np.ones(2), margin=-1.0)
    assert _stalled(nd, trial([-0.9, -0.8], [-0.95, -0.7]), 0, 0.5)  # best half -0.7: 70 % of the slack left
    assert not _stalled(nd, trial([-0.9, -0.3], [-0.95, -0.7]), 0, 0.5)  # -0.3: cutting s pays
    assert not _stalled(nd, trial([-0.9, 0.1], [-0.95, -0.7]), 0, 0.5)  # a proved half
    assert _stalled(nd, trial([-0.9, -np.inf], [-0.95, -np.inf]), 0, 0.5)  # untried side ignored
    assert _stalled(Node(np.zeros(2), np.ones(2), 3, np.ones(2)), trial([-0.2, -0.1], [-0.2, -0.1]), 0, 0.5)


def test_refinement_chunks_shrink_to_what_fits_before_the_deadline():
    # a chunk is never interrupted: near the deadline only as many boxes as fit at the last chunk's cost
    import time as _time

    from fearl.certify import eprove as ep

    run = ep._Run(None, None, None, None, None, None, None, 0, {})
    assert run.chunk_size() == ep.NODES_PER_CHUNK  # no deadline: always the same chunks (same boxes, same seed)
    run.deadline = _time.perf_counter() + 1.0
    assert run.chunk_size() == ep.NODES_PER_CHUNK  # no cost measured yet
    run.node_s = 0.01
    assert 90 <= run.chunk_size() <= 100  # ~1 s / 10 ms
    run.node_s = 1e-6
    assert run.chunk_size() == ep.NODES_PER_CHUNK
    run.deadline = _time.perf_counter() - 1.0
    run.node_s = 0.01
    assert run.chunk_size() == ep.MIN_NODES_PER_CHUNK


@settings(max_examples=12, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), mode=st.sampled_from(["on", "stalled", "off"]),
       split=st.sampled_from(["smart", "trial"]), d_c=st.sampled_from([2, 6]))
def test_proofs_hold_in_every_exact_box_and_split_mode(seed, mode, split, d_c):
    # property-based soundness of the refinement for all z: whatever the exact stage's mode and the
    # split of witness boxes, no box certified by a proof (SOUND / EXACT) holds a violating (s, z)
    # under brute force, and every refuted box holds its replayed witness
    from fearl.box import Box
    from fearl.nn.network import Network
    from fearl.spec.property import Property, UnsafeSet

    net = Network.random([3 + d_c, 8, 8, 2], seed=seed)
    worse = int(np.argmin(net.forward(np.r_[0.5, 0.5, 0.5, np.zeros(d_c)])))
    prop = Property("p", (Box(np.zeros(3), np.ones(3)),), Box(-0.5 * np.ones(d_c), 0.5 * np.ones(d_c)),
                    UnsafeSet.from_forbidden_actions([worse], 2))
    cfg = EproveConfig(n_points=300, rho=0.05, delta=0.99, max_depth=6, exact_boxes=mode, exact_from_depth=1,
                       split_witness=split)
    pc = eprove_property(net, prop, cfg, seed=seed)
    rng = np.random.default_rng(seed)
    for r in pc.certified:
        if r.guarantee.kind is not GuaranteeKind.PROBABILISTIC:
            assert not _dense_violation(net, prop, r.box, rng, k=400)
    for r in pc.refuted:
        assert r.box.contains(r.witness.s) and r.witness.margin <= 0
    # the records partition the precondition: no box twice, shares add up
    keys = [(tuple(r.box.lo), tuple(r.box.hi)) for r in pc.records]
    assert len(keys) == len(set(keys))
    assert pc.certified_share + pc.refuted_share + pc.undecided_share == pytest.approx(1.0)


def test_a_violation_only_on_a_face_is_cut_around_not_refuted_whole():
    """y1 - y0 = -4 |s0 - 0.5|: the forbidden B ties only on the face s0 = 0.5.  The trial split's keys for
    s0 and s1 differed only by the bounds' outward rounding (~1e-10), which a 1e-12 tie tolerance took for a
    difference: every box was cut along s1 (which the net ignores) and 100 % of S was refuted."""
    from fearl.nn.network import Network
    from fearl.spec import lower, parse_spec

    W1 = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0]])
    b1 = np.array([-0.5, 0.5, 0])
    W2 = np.array([[0, 0, 0.1], [-4.0, -4.0, 0.1]])
    net = Network.from_layers([(W1, b1), (W2, np.zeros(2))])
    spec = lower(parse_spec("(sensor s0 0 1)\n(sensor s1 0 1)\n(context z 1)\n(actions (A 0) (B 1))\n"
                            "(property p (forbid B))"))
    p = certify(net, spec, "eprove", config={"n_points": 500, "rho": 0.02, "delta": 0.99, "max_depth": 6},
                seed=0).properties[0]
    assert p.status is Status.VIOLATED
    assert p.refuted_share <= 0.25 and p.certified_share >= 0.75
    assert all(r.box.lo[0] <= 0.5 <= r.box.hi[0] for r in p.refuted)  # only boxes on the face are refuted
