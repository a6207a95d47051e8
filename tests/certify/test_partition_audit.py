"""Soundness audit: certificates over overlapping DNF preconditions with ``(for-context ...)`` (partial Z).

Net: ``y0 - y1 = 0.5 - s_x + z`` exactly (integer / half weights), action 1
forbidden (ties unsafe).  So a sensor point is safe for every z of the
property's own ``Z = [zl, zh]`` iff ``s_x < 0.5 + zl``; with the spec's full
``Z = [-1, 1]`` nothing would be safe.  Checks (none uses the code under test):

* certified boxes: ``hi[s_x] < 0.5 + zl`` and brute-force sampling of
  (s, z) over box x Z_prop in exact rationals;
* refuted boxes: the witness lies in the box x Z_prop and is unsafe in exact
  rationals;
* the records partition the precondition union: total measure = the union's
  measure (by hand), every sampled precondition point in exactly one box,
  every sampled record point in the precondition;
* a witness constructed by hand with z OUTSIDE the property's Z is never a
  reason not to certify (the certificate must use the property's own Z),
  and one INSIDE Z is never covered by a certified box.
"""

from __future__ import annotations

from fractions import Fraction as F

import numpy as np
import pytest

from fearl.certify.api import certify
from fearl.nn.network import Network
from fearl.result import Status

SPEC_TEXT = """\
(sensor s_x 0 1)
(sensor s_y 0 1)
(context z 1 -1 1)
(actions (a0 0) (a1 1))
(property p (when (or (in s_x 0 0.6) (and (in s_x 0.4 1) (in s_y 0 0.5)))) (for-context (in z_1 0.2 0.4)) (forbid a1))
(property q (when (or (in s_y 0.25 1) (and (in s_y 0 0.5) (in s_x 0.8 1)))) (for-context (>= z_1 0.4) (<= z_1 0.45))
  (forbid a1))
"""
#: property -> (Z_prop, measure of the precondition union (by hand), safe measure within it (by hand))
TRUTH = {
    # union: [0,.6]x[0,1] (0.6) + [.4,1]x[0,.5] (0.3) - overlap [.4,.6]x[0,.5] (0.1) = 0.8
    # safe (s_x < 0.7): 0.6 + [.6,.7]x[0,.5] = 0.65
    "p": ((0.2, 0.4), 0.8, 0.65),
    # union: [0,1]x[.25,1] (0.75) + [.8,1]x[0,.5] (0.1) - overlap [.8,1]x[.25,.5] (0.05) = 0.8
    # safe (s_x < 0.9): [0,.9]x[.25,1] (0.675) + [.8,.9]x[0,.25] (0.025) = 0.7
    "q": ((0.4, 0.45), 0.8, 0.7),
}


def _net() -> Network:
    # h0 = relu(s_x), h1 = relu(z + 1) = z + 1 on Z; y0 = -h0 + h1 - 0.5, y1 = 0
    W1 = np.array([[1.0, 0, 0], [0, 0, 1.0]])
    b1 = np.array([0.0, 1.0])
    W2 = np.array([[-1.0, 1.0], [0.0, 0.0]])
    return Network.from_layers([(W1, b1), (W2, np.array([-0.5, 0.0]))], name="zshift")


def _unsafe_exact(sx, z) -> bool:
    return F(0.5) - F(float(sx)) + F(float(z)) <= 0  # y0 - y1 <= 0 (ties unsafe), in rationals


@pytest.fixture(scope="module")
def spec(tmp_path_factory):
    from fearl.spec import load_spec

    p = tmp_path_factory.mktemp("spec") / "audit.spec"
    p.write_text(SPEC_TEXT)
    return load_spec(p)


def _in_any(pts, boxes):
    n = np.zeros(len(pts), dtype=int)
    for b in boxes:
        n += np.all((pts >= b.lo) & (pts <= b.hi), axis=1)
    return n


def _check(cert, spec, *, exact_certified: bool, n=1500, seed=0):
    rng = np.random.default_rng(seed)
    for pc, prop in zip(cert.properties, spec.properties):
        (zl, zh), union, safe = TRUTH[prop.name]
        assert tuple(prop.z_box.lo) == (zl,) and tuple(prop.z_box.hi) == (zh,)  # the front end kept Z_prop
        assert pc.region_volume == pytest.approx(union, abs=1e-12)
        recs = pc.records
        assert sum(float(np.prod(r.box.hi - r.box.lo)) for r in recs) == pytest.approx(union, abs=1e-9)
        # every precondition point in exactly one record box
        pts = np.vstack([b.lo + (b.hi - b.lo) * rng.random((n, 2)) for b in prop.sensor_boxes])
        cnt = _in_any(pts, [r.box for r in recs])
        assert (cnt == 1).all(), f"{prop.name}: {int((cnt == 0).sum())} uncovered, {int((cnt > 1).sum())} twice"
        # every record point in the precondition
        for r in recs:
            q = r.box.lo + (r.box.hi - r.box.lo) * rng.random((50, 2))
            assert (_in_any(q, prop.sensor_boxes) >= 1).all(), (prop.name, r.box)
        if exact_certified:
            assert pc.certified_share <= safe / union + 1e-9
            for r in pc.certified:
                assert r.box.hi[0] < 0.5 + zl, (prop.name, r.box)
                s = r.box.lo + (r.box.hi - r.box.lo) * rng.random((60, 2))
                zs = zl + (zh - zl) * rng.random(60)
                for x, z in zip(np.vstack([s, [r.box.lo, r.box.hi]]), np.append(zs, [zl, zl])):
                    assert not _unsafe_exact(x[0], z)
        for r in pc.refuted:
            x = np.asarray(r.witness.x, dtype=float)
            s, z = x[:2], x[2]
            assert np.all(s >= r.box.lo) and np.all(s <= r.box.hi)
            assert zl <= z <= zh, f"{prop.name}: witness z={z} outside the property's Z [{zl}, {zh}]"
            # "violated" is defined by float64 evaluation (docs/soundness.md): allow rounding-size slack
            assert F(0.5) - F(float(s[0])) + F(float(z)) <= F(1e-12), (prop.name, x)
        # a hand-made unsafe witness inside Z_prop: its s is in no certified box (sound backends)
        if exact_certified:
            s_bad = np.array([0.5 + zl + 0.01, 0.3 if prop.name == "p" else 0.6])
            assert _unsafe_exact(s_bad[0], zl)
            assert _in_any(s_bad[None], [r.box for r in pc.certified])[0] == 0
        # a point unsafe only for some z OUTSIDE Z_prop (z = -1) is safe here, and the full precondition
        # certifies there given the budget (the property's own Z is used, not the spec's)
        s_ok = np.array([0.1, 0.6])
        assert _unsafe_exact(s_ok[0], -1.0) and not _unsafe_exact(s_ok[0], zl)
        assert _in_any(s_ok[None], [r.box for r in pc.refuted])[0] == 0


@pytest.mark.parametrize("shards", [1, 3])
def test_enumerate_partitions_and_uses_the_propertys_own_z(spec, shards):
    cert = certify(_net(), spec, "enumerate", config={"max_depth": 9, "max_boxes": 512, "shards": shards}, seed=0)
    _check(cert, spec, exact_certified=True)
    for pc in cert.properties:
        assert pc.status is not Status.HOLDS  # each property has an unsafe part
        assert pc.certified_share > 0.5  # the property's own Z was used (the full Z certifies nothing)
        assert pc.refuted  # and the unsafe part was found


def test_enumerate_under_a_tiny_timeout_still_partitions(spec):
    for t in (1e-4, 0.02):
        cert = certify(_net(), spec, "enumerate", config={"max_depth": 9, "max_boxes": 512, "shards": 2},
                       seed=0, timeout=t)
        _check(cert, spec, exact_certified=True, n=400)
        for pc in cert.properties:
            assert pc.status is not Status.HOLDS


@pytest.mark.parametrize("backend", ["eprove", "eprove-joint-z"])
def test_eprove_partitions_and_keeps_z(spec, backend):
    cfg = {"n_points": 300, "rho": 0.02, "delta": 0.99, "max_depth": 8, "sample_from_depth": 3}
    cert = certify(_net(), spec, backend, config=cfg, seed=1)
    _check(cert, spec, exact_certified=False, n=600)
    for pc in cert.properties:
        assert pc.status is not Status.HOLDS


# --------------------------------------------------------------------------- the checker and the property's own Z
P_ONLY = "\n".join(SPEC_TEXT.splitlines()[:5]) + "\n"


@pytest.fixture(scope="module")
def spec_p(tmp_path_factory):
    from fearl.spec import load_spec

    p = tmp_path_factory.mktemp("spec") / "p.spec"
    p.write_text(P_ONLY)
    return load_spec(p)


def _forged(spec_p, b_hi: float):
    """A careful forgery over p's overlapping DNF: A = [0,.6]x[0,1] proved (true), B = [.6,b_hi]x[0,.5]
    proved (false when b_hi > 0.7: unsafe for z near 0.2), C = [b_hi,1]x[0,.5] refuted (genuine witness)."""
    import json

    from fearl.certify.certificate import Certificate

    net = _net()
    d = json.loads(certify(net, spec_p, "enumerate", config={"max_depth": 2}, seed=0).dumps())
    x = [0.9, 0.25, 0.3]
    assert _unsafe_exact(x[0], x[2])
    y = net.forward(np.array(x)).tolist()
    wit = {"x": x, "outputs": y, "s": x[:2], "z": x[2:], "action": int(np.argmax(y)), "disjunct": 0,
           "margin": float(y[0] - y[1])}
    p = d["properties"][0]
    p["certified"] = [{"lo": [0.0, 0.0], "hi": [0.6, 1.0], "depth": 0, "guarantee": {"kind": "exact"}},
                      {"lo": [0.6, 0.0], "hi": [b_hi, 0.5], "depth": 1, "guarantee": {"kind": "exact"}}]
    p["refuted"] = [{"lo": [b_hi, 0.0], "hi": [1.0, 0.5], "depth": 1, "witness": wit}]
    p["undecided"] = []
    for k in ("certified_share", "refuted_share", "undecided_share", "status", "n_boxes"):
        p.pop(k, None)
    return Certificate.from_json({**d, "status": "violated"}), net


def test_genuine_certificate_with_for_context_is_accepted(spec_p):
    from fearl.certify.recheck import recheck

    cert = certify(_net(), spec_p, "enumerate", config={"max_depth": 8, "max_boxes": 256}, seed=0)
    assert cert.properties[0].certified_share > 0.5  # impossible under the spec's full Z
    rep = recheck(cert, _net(), spec_p, timeout=30)
    assert rep.verdict == "accepted", (rep.verdict, rep.reasons, rep.unchecked)


def test_honest_forgery_below_the_threshold_is_accepted(spec_p):
    from fearl.certify.recheck import recheck

    cert, net = _forged(spec_p, 0.69)  # B really is safe for every z in [0.2, 0.4]
    rep = recheck(cert, net, spec_p, timeout=30)
    assert rep.verdict == "accepted", (rep.verdict, rep.reasons, rep.unchecked)


@pytest.mark.parametrize("b_hi", [0.7 + 1e-7, 0.79], ids=["z_sliver_1e-7", "safe_only_for_z_ge_0.29"])
def test_forged_box_unsafe_only_near_the_lower_z_bound_is_rejected(spec_p, b_hi):
    from fearl.certify.recheck import recheck

    cert, net = _forged(spec_p, b_hi)
    # ground truth: (s_x, z) = (b_hi, 0.2) is in B x Z_prop and unsafe
    assert _unsafe_exact(b_hi, 0.2)
    rep = recheck(cert, net, spec_p, timeout=30)
    assert rep.verdict == "rejected", (rep.verdict, rep.reasons, rep.unchecked)
