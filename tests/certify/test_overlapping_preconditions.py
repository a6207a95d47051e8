"""Issue 8, class 5: shares of DNF preconditions whose disjuncts overlap (or are lower-dimensional)."""

import dataclasses
import json

import pytest
from typer.testing import CliRunner

from fearl.box import Box
from fearl.certify.api import certify
from fearl.certify.recheck import recheck
from fearl.cli.certificate_cmd import app
from fearl.result import Status

from certify_nets import SMALL_EPROVE, halfplane_net, spec_of

#: Safe iff s_x < 0.55 for every z.
THRESHOLD = 0.55


def _overlapping():
    net, prop = halfplane_net(threshold=THRESHOLD)
    prop = dataclasses.replace(prop, sensor_boxes=(Box([0, 0], [0.5, 1]), Box([0.25, 0], [1, 1])))
    return net, spec_of(net, prop)


def test_enumerate_share_is_union_based_and_certificate_rechecks():
    net, spec = _overlapping()
    cert = certify(net, spec, "enumerate", config={"max_depth": 10}, seed=0)
    p = cert.properties[0]
    assert p.region_volume == pytest.approx(1.0)  # the union, not 0.5 + 0.75
    # the true safe share of the union [0, 1]^2 is 0.55 (a sum over disjuncts would give 0.8 / 1.25 = 0.64)
    assert THRESHOLD - 0.03 < p.certified_share <= THRESHOLD + 1e-9
    rep = recheck(cert, net, spec)
    assert rep.accepted, rep.reasons + rep.unchecked


def test_eprove_certificate_of_overlapping_dnf_rechecks():
    net, spec = _overlapping()
    cert = certify(net, spec, "eprove", config=SMALL_EPROVE, seed=0)
    assert cert.properties[0].certified_share <= THRESHOLD + 0.02
    rep = recheck(cert, net, spec)
    assert rep.accepted, rep.reasons + rep.unchecked


def test_point_disjunct_gets_no_share_but_is_decided():
    net, prop = halfplane_net(threshold=THRESHOLD)
    point_safe, point_inside = Box([0.1, 0.1], [0.1, 0.1]), Box([0.8, 0.8], [0.8, 0.8])
    prop = dataclasses.replace(prop, sensor_boxes=(point_safe, Box([0.6, 0], [1, 1]), point_inside))
    spec = spec_of(net, prop)
    cert = certify(net, spec, "enumerate", config={"max_depth": 4}, seed=0)
    p = cert.properties[0]
    assert p.region_volume == pytest.approx(0.4)
    assert p.certified_share == 0.0 and p.refuted_share == pytest.approx(1.0)
    assert p.status is Status.VIOLATED
    assert any(r.box == point_safe for r in p.certified)  # decided (and safe), measure zero
    assert not any(r.box == point_inside for r in p.records)  # inside the box: decided there
    assert recheck(cert, net, spec).accepted

    # dropping the point's box leaves a point of the precondition undecided: rejected
    d = json.loads(cert.dumps())
    d["properties"][0]["certified"] = [r for r in d["properties"][0]["certified"] if r["lo"] != [0.1, 0.1]]
    d["properties"][0]["n_boxes"] -= 1
    from fearl.certify.certificate import Certificate

    rep = recheck(Certificate.from_json(d), net, spec)
    assert not rep.accepted and any("do not cover" in r for r in rep.reasons)


SPEC = """\
(sensor s_x 0 1)
(sensor s_y 0 1)
(context z 3)
(actions (A 0) (B 1))
(property half
  (when (or (in s_x 0 0.5) (in s_x 0.25 1)))
  (forbid B))
"""


def test_cli_accepts_fearls_own_certificate_of_an_overlapping_spec(tmp_path):
    from fearl.nn.onnx_io import save_onnx

    net, _ = halfplane_net(threshold=THRESHOLD)
    model = tmp_path / "m.onnx"
    save_onnx(net, model)
    spec = tmp_path / "p.spec"
    spec.write_text(SPEC)
    cert = certify(model, spec, "eprove", config=SMALL_EPROVE, seed=0).save(tmp_path / "c.json")
    r = CliRunner().invoke(app, ["check", str(cert), "--model", str(model), "--spec", str(spec)])
    assert r.exit_code == 0, r.output
    assert "ACCEPTED" in r.output and "overlap" not in r.output
