import json

import numpy as np
import pytest

from fearl.certify.api import certify
from fearl.certify.certificate import Certificate
from fearl.certify.eprove import COVERS_FORALL_Z
from fearl.certify.recheck import recheck
from fearl.errors import CertificateError

from certify_nets import SMALL_EPROVE, halfplane_net, rederive, sliver_net, spec_of


@pytest.fixture
def enum_cert():
    net, prop = halfplane_net()
    spec = spec_of(net, prop)
    return net, spec, certify(net, spec, "enumerate", config={"max_depth": 8}, seed=0)


@pytest.fixture
def eprove_cert():
    net, prop = halfplane_net()
    spec = spec_of(net, prop)
    return net, spec, certify(net, spec, "eprove", config={**SMALL_EPROVE, "prove_boxes": False}, seed=0)


def _reload(cert: Certificate, edit) -> Certificate:
    d = json.loads(cert.dumps())
    edit(d)
    return Certificate.from_json(d)


def test_genuine_certificates_accepted(enum_cert, eprove_cert):
    for net, spec, cert in (enum_cert, eprove_cert):
        rep = recheck(cert, net, spec, timeout=60)
        assert rep.accepted, rep.reasons
        c = rep.counts
        assert c["witnesses_replayed"] == c["refuted_boxes"] > 0
        assert c["proved_rechecked"] + c["proved_not_reached"] == c["proved_boxes"]
        assert c["probabilistic_resampled"] == c["probabilistic_boxes"]
    assert enum_cert[2].properties[0].certified and eprove_cert[2].properties[0].certified
    assert recheck(eprove_cert[2], *eprove_cert[:2]).counts["probabilistic_boxes"] > 0


def test_changed_model_or_spec_refused(enum_cert):
    net, spec, cert = enum_cert
    other, _ = sliver_net()
    with pytest.raises(CertificateError, match="model digest mismatch"):
        recheck(cert, other, spec)
    with pytest.raises(CertificateError, match="spec digest mismatch"):
        recheck(cert, net, spec_of(net, spec.properties[0], digest="e" * 64))


def test_edited_digest_rejected(enum_cert):
    net, spec, cert = enum_cert

    def edit(d):
        d["model"]["digest"] = "0" * 64

    with pytest.raises(CertificateError, match="digest mismatch"):
        recheck(_reload(cert, edit), net, spec)


def test_edited_box_rejected(enum_cert):
    net, spec, cert = enum_cert

    def grow(d):  # stretch a certified box into the unsafe half
        b = d["properties"][0]["certified"][0]
        b["hi"][0] = 0.9

    with pytest.raises(CertificateError):  # stored shares no longer match the boxes
        _reload(cert, grow)

    def grow_consistently(d):
        p = d["properties"][0]
        b = max(p["certified"], key=lambda r: r["hi"][0])
        b["hi"][0] = 0.9
        recomputed = Certificate.from_json({**d, "properties": [{k: v for k, v in p.items()
                                                               if k not in ("certified_share", "refuted_share", "undecided_share", "status")}],
                                            "status": "violated"})
        q = recomputed.properties[0]
        p["certified_share"], p["refuted_share"], p["undecided_share"] = q.certified_share, q.refuted_share, q.undecided_share

    rep = recheck(_reload(cert, grow_consistently), net, spec)
    assert not rep.accepted
    text = "\n".join(rep.reasons)
    assert "overlap" in text or "add up" in text
    assert "finds a violation" in text  # the independent engine refutes the stretched box


def test_flipped_verdict_rejected(enum_cert):
    net, spec, cert = enum_cert

    def flip(d):  # refuted -> certified, with the stored summary edited to match
        p = d["properties"][0]
        r = p["refuted"].pop(0)
        r.pop("witness")
        r["guarantee"] = {"kind": "exact"}
        p["certified"].append(r)
        c = Certificate.from_json({**d, "properties": [{k: v for k, v in p.items()
                                                       if k not in ("certified_share", "refuted_share", "undecided_share", "status")}],
                                   "status": "violated"})
        q = c.properties[0]
        p["certified_share"], p["refuted_share"], p["undecided_share"] = q.certified_share, q.refuted_share, q.undecided_share
        p["status"] = q.status.value
        d["status"] = q.status.value

    rep = recheck(_reload(cert, flip), net, spec)
    assert not rep.accepted and any("finds a violation" in r for r in rep.reasons)


def test_edited_witness_rejected(enum_cert):
    net, spec, cert = enum_cert

    def edit(d):
        w = d["properties"][0]["refuted"][0]["witness"]
        w["x"][0] = 0.0  # s_x = 0: safe; and outside the box
        w["s"][0] = 0.0

    rep = recheck(_reload(cert, edit), net, spec)
    assert not rep.accepted and any("witness" in r for r in rep.reasons)


def test_probabilistic_box_resampled_with_fresh_seed():
    # a joint-z certificate of the sliver net, re-checked as a forall-z claim would fail; as a joint
    # claim its re-sampling agrees (the trap is in the claim, not in the arithmetic)
    net, prop = sliver_net()
    spec = spec_of(net, prop)
    cert = certify(net, spec, "eprove-joint-z", config=SMALL_EPROVE, seed=0)
    rep = recheck(cert, net, spec, seed=123)
    assert rep.accepted and rep.seed == 123 and rep.counts["points_resampled"] == 500

    def relabel_backend(d):
        d["backend"] = "eprove"

    rep2 = recheck(_reload(cert, relabel_backend), net, spec)
    assert not rep2.accepted and any("does not match backend" in r for r in rep2.reasons)

    def as_forall(d):  # a thorough forgery: backend, config and every box's guarantee say "for all z"
        d["backend"] = "eprove"
        d["config"]["joint_z"] = False
        for p in d["properties"]:
            for r in p["certified"]:
                if r["guarantee"]["kind"] == "probabilistic":
                    r["guarantee"]["covers"] = COVERS_FORALL_Z

    rep3 = recheck(_reload(cert, as_forall), net, spec)
    assert rep3.verdict == "rejected", rep3.reasons
    assert all("inconsistent with the guarantee" in r for r in rep3.reasons)
    box = [e for e in rep3.estimates if e["scope"] == "box"][0]
    assert box["estimate"] > 0.3 and not box["consistent"]  # about half of the box is unsafe for some z
    assert rep3.witnesses and rep3.witnesses[0]["kind"] == "probabilistic"


# --------------------------------------------------------------------------- issue 8, class 1: coverage and completeness
def _cert_of(net, spec, backend, pcs, config=None):
    from fearl.result import combine

    return Certificate(
        model={"path": None, "digest": net.digest, "input_dim": net.input_dim, "output_dim": net.output_dim},
        spec={"path": "test.spec", "digest": spec.digest, "d_s": spec.d_s, "d_c": spec.d_c},
        backend=backend, config=config or {}, seed=0, versions={}, timings={"total": 0.0},
        properties=tuple(pcs), status=combine(p.status for p in pcs), guarantee_statement="",
    )


def _with_region(prop, *boxes):
    import dataclasses

    return dataclasses.replace(prop, sensor_boxes=tuple(boxes))


def test_point_box_cannot_stand_in_for_a_refuted_region():
    # the rest [0.4, 1.4] x [0, 1] (mostly unsafe) has volume 1, as much as a point box had under the old measure
    from fearl.box import Box
    from fearl.certify.certificate import BoxRecord, PropertyCertificate
    from fearl.result import EXACT, Status

    net, prop = halfplane_net()
    prop = _with_region(prop, Box([0, 0], [1.4, 1]))
    spec = spec_of(net, prop)
    recs = [BoxRecord(Box([0, 0], [0.4, 1]), "certified", EXACT), BoxRecord(Box([0.25, 0.25], [0.25, 0.25]), "certified", EXACT)]
    pc = PropertyCertificate.build("half", 1.4, recs, 0.0)
    forged = Certificate.from_json(_cert_of(net, spec, "enumerate", [pc]).to_json())
    assert forged.status is Status.HOLDS
    rep = recheck(forged, net, spec)
    assert rep.verdict == "rejected"
    assert any("do not cover the precondition" in r for r in rep.reasons), rep.reasons
    assert pc.measure_of(recs[1].box) == 0.0  # the point carries no share


def _unknown_engine(monkeypatch):
    from fearl.certify import recheck as rc
    from fearl.result import Result, Status

    monkeypatch.setattr(rc, "_engine", lambda name: (lambda net, q, deadline=None, seed=0: Result(Status.UNKNOWN, reason="gave up")))


def test_timeout_or_unknown_engine_is_not_acceptance(enum_cert, monkeypatch):
    net, spec, cert = enum_cert
    rep = recheck(cert, net, spec, timeout=0.0)
    assert rep.verdict == "incomplete" and not rep.accepted
    assert rep.counts["proved_rechecked"] < rep.counts["proved_boxes"] and rep.unchecked
    _unknown_engine(monkeypatch)
    rep = recheck(cert, net, spec, timeout=60)
    assert rep.verdict == "incomplete" and not rep.accepted
    assert rep.counts["proved_engine_unknown"] == rep.counts["proved_boxes"] > 0
    assert any("not re-decided" in u and "gave up" in u for u in rep.unchecked)


def test_undecided_proved_box_is_decided_on_its_halves(enum_cert, monkeypatch):
    # an engine that only decides boxes narrower than each proved box (as MILP inside its soundness
    # margin on a wide box): the re-check halves the box and accepts when every piece holds
    from fearl.certify import recheck as rc
    from fearl.result import Result, Status
    net, spec, cert = enum_cert
    d_s = spec.d_s
    real = rc._engine("milp")
    widest = max(float(np.max(r.box.hi - r.box.lo)) for pc in cert.properties for r in pc.certified)
    seen = []

    def narrow_only(net_, q, deadline=None, seed=0):
        w = float(np.max(q.box.hi[:d_s] - q.box.lo[:d_s]))
        seen.append(w)
        if w > 0.6 * widest:
            return Result(Status.UNKNOWN, reason="answer within the MILP soundness margin")
        return real(net_, q, deadline=deadline, seed=seed)

    monkeypatch.setattr(rc, "_engine", lambda name: narrow_only)
    rep = recheck(cert, net, spec, timeout=120, box_timeout=5.0)
    assert rep.accepted, (rep.reasons, rep.unchecked)
    assert rep.counts["proved_rechecked_by_split"] > 0 and min(seen) < 0.6 * widest
    # every piece must be decided: one piece the engine never decides leaves the certificate incomplete
    corners = {tuple(r.box.lo[:d_s]) for pc in cert.properties for r in pc.certified}

    def one_piece_open(net_, q, deadline=None, seed=0):
        if tuple(q.box.lo[:d_s]) in corners:  # the whole box and, at every depth, its first piece
            return Result(Status.UNKNOWN, reason="gave up")
        return real(net_, q, deadline=deadline, seed=seed)

    monkeypatch.setattr(rc, "_engine", lambda name: one_piece_open)
    rep = recheck(cert, net, spec, timeout=120, box_timeout=5.0)
    assert rep.verdict == "incomplete" and rep.counts["proved_rechecked_by_split"] == 0


def _relabel(d, frm, to, guarantee=None):
    """Move the first box of ``frm`` to ``to`` and recompute the derived fields."""
    p = d["properties"][0]
    r = p[frm].pop(0)
    r.pop("witness", None)
    r.pop("guarantee", None)
    if guarantee is not None:
        r["guarantee"] = guarantee
    p[to].append(r)
    rederive(d)
    return r


def test_relabelled_violation_caught_without_the_engine(enum_cert, monkeypatch):
    # refuted -> certified (sound): even when the engine cannot decide the box, re-sampling finds the violation
    net, spec, cert = enum_cert
    _unknown_engine(monkeypatch)
    d = json.loads(cert.dumps())
    p = d["properties"][0]
    p["refuted"].sort(key=lambda r: -(r["hi"][0] - r["lo"][0]) * (r["hi"][1] - r["lo"][1]))  # the biggest one
    _relabel(d, "refuted", "certified", {"kind": "sound-incomplete"})
    rep = recheck(Certificate.from_json(d), net, spec)
    assert rep.verdict == "rejected"
    assert any("re-sampling finds a replayed violation" in r for r in rep.reasons), rep.reasons


def test_violation_in_undecided_box_is_reported(enum_cert):
    net, spec, cert = enum_cert
    d = json.loads(cert.dumps())
    d["properties"][0]["refuted"].sort(key=lambda r: -(r["hi"][0] - r["lo"][0]) * (r["hi"][1] - r["lo"][1]))
    _relabel(d, "refuted", "undecided")
    rep = recheck(Certificate.from_json(d), net, spec)
    assert any(w["verdict"] == "undecided" and "property is violated" in w["note"] for w in rep.witnesses)


# --------------------------------------------------------------------------- issue 8, class 9: probabilistic boxes
def _prob_cert(threshold, n=300, rho=0.05, delta=0.99, g_edit=None):
    """One probabilistic box over [0, 1]^2 of a net that is unsafe where s_x >= threshold."""
    from fearl.box import Box
    from fearl.certify import stats
    from fearl.certify.certificate import BoxRecord, PropertyCertificate
    from fearl.certify.configs import EproveConfig
    from fearl.certify.eprove import COVERS_FORALL_Z
    from fearl.result import Guarantee, GuaranteeKind

    net, prop = halfplane_net(threshold=threshold)
    spec = spec_of(net, prop)
    g = {"rho": rho, "delta": delta, "n": n, "covers": COVERS_FORALL_Z, **(g_edit or {})}
    rec = BoxRecord(Box([0, 0], [1, 1]), "certified", Guarantee(GuaranteeKind.PROBABILISTIC, **g))
    pc = PropertyCertificate.build("half", 1.0, [rec], 0.0)
    cfg = EproveConfig(rho=rho, delta=delta, n_points=n).resolved()
    assert cfg["max_boxes"] == stats.max_boxes_covered(rho, delta, n)
    return net, spec, Certificate.from_json(_cert_of(net, spec, "eprove", [pc], cfg).to_json())


def test_probabilistic_box_with_a_small_violating_share_is_accepted_with_a_witness():
    net, spec, cert = _prob_cert(threshold=0.98)  # 2 % of the box is unsafe, rho = 5 %
    rep = recheck(cert, net, spec, seed=5)
    assert rep.verdict == "accepted", rep.reasons
    est = [e for e in rep.estimates if e["scope"] == "box"][0]
    assert est["violations"] > 0 and est["consistent"] and 0 < est["estimate"] < 0.05
    assert rep.witnesses and rep.witnesses[0]["s"][0] >= 0.98 - 1e-12


def test_probabilistic_box_inconsistent_with_rho_is_rejected():
    net, spec, cert = _prob_cert(threshold=0.7)  # 30 % unsafe, rho = 5 %
    rep = recheck(cert, net, spec, seed=5)
    assert rep.verdict == "rejected"
    assert any("inconsistent with the guarantee" in r for r in rep.reasons)
    est = [e for e in rep.estimates if e["scope"] == "box"][0]
    assert est["estimate"] == pytest.approx(0.3, abs=0.1) and est["p_value"] < est["alpha"]


@pytest.mark.parametrize("edit, frag", [
    ({"rho": 0.2}, "states rho=0.2"),
    ({"n": 3000}, "n=3000"),
    ({"delta": 0.5}, "delta=0.5"),
    ({"covers": "anything"}, "covers='anything'"),
])
def test_probabilistic_guarantee_must_match_the_config(edit, frag):
    net, spec, cert = _prob_cert(threshold=1.5, g_edit=edit)  # the box is truly safe: only the stated numbers are wrong
    rep = recheck(cert, net, spec)
    assert rep.verdict == "rejected" and any(frag in r for r in rep.reasons), rep.reasons


def test_config_must_back_its_confidence():
    net, spec, cert = _prob_cert(threshold=1.5)
    d = json.loads(cert.dumps())
    d["config"]["max_boxes"] = 10 ** 9  # 300 points cannot cover that many boxes at rho 5 %, delta 99 %
    rep = recheck(Certificate.from_json(d), net, spec)
    assert rep.verdict == "rejected" and any("too few" in r or "fewer than" in r for r in rep.reasons), rep.reasons
    d = json.loads(cert.dumps())
    d["backend"] = "enumerate"
    rep = recheck(Certificate.from_json(d), net, spec)
    assert any("'enumerate' certificate holds 1 probabilistic" in r for r in rep.reasons)


def test_indoor_eprove_certificate_accepted():
    # the shipped Indoor model's own eprove certificate: its probabilistic boxes contain violating points
    # (allowed up to rho); they are reported as witnesses, not rejected
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    from fearl.certify.api import load_net, load_spec_arg

    net, _ = load_net(root / "models/indoor/module_s.onnx", None)
    spec = load_spec_arg(root / "specs/indoor_nav.spec")
    # box_falsify 0: boxes holding violations are sampled too (with the box falsifier they are split instead)
    cert = certify(net, spec, "eprove", config={"n_points": 300, "rho": 0.05, "delta": 0.99, "max_depth": 6,
                                                "box_falsify": 0}, seed=0)
    rep = recheck(cert, net, spec, timeout=120)
    assert rep.verdict == "accepted", rep.reasons[:3] + rep.unchecked[:3]
    assert rep.counts["probabilistic_with_violations"] > 0 and rep.witnesses
    assert all(e["consistent"] for e in rep.estimates)
