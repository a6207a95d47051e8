import json

import numpy as np
import pytest

from fearl.certify.api import certify
from fearl.certify.certificate import Certificate
from fearl.certify.eprove import COVERS_FORALL_Z
from fearl.certify.recheck import recheck
from fearl.errors import CertificateError

from certify_nets import SMALL_EPROVE, halfplane_net, sliver_net, spec_of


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
