import numpy as np
import pytest

from fearl.certify.api import certify
from fearl.errors import ConfigError, VerificationError
from fearl.nn.network import Network
from fearl.result import Status

from certify_nets import SMALL_EPROVE, halfplane_net, sliver_net, spec_of


def test_unknown_backend_and_keys():
    net, prop = halfplane_net()
    spec = spec_of(net, prop)
    with pytest.raises(ConfigError, match="known certify backends: eprove"):
        certify(net, spec, "magic")
    with pytest.raises(ConfigError, match="unknown key 'depth'"):
        certify(net, spec, "enumerate", config={"depth": 3})
    with pytest.raises(ConfigError):
        certify(net, spec, "eprove", config={**SMALL_EPROVE}, cross_check="z4")


def test_dimension_mismatch():
    net, prop = halfplane_net(d_c=3)
    with pytest.raises(VerificationError, match="4 inputs but the spec declares d_s \\+ d_c = 2 \\+ 3 = 5") as ei:
        certify(Network.random([4, 4, 3], seed=0), spec_of(net, prop), "enumerate")
    assert "3 outputs but the spec declares 2" in str(ei.value)  # both problems at once


def test_multi_property_weighting_and_progress(capsys):
    net, prop = halfplane_net()
    from fearl.box import Box
    from fearl.spec.property import Property

    left = Property("left", (Box([0, 0], [0.25, 1]),), prop.z_box, prop.unsafe)  # wholly safe
    spec = spec_of(net, prop, left)
    c = certify(net, spec, "enumerate", config={"max_depth": 8}, seed=0, progress=True)
    assert c.property("left").status is Status.HOLDS and c.status is Status.VIOLATED
    cs, rs, us = c.weighted_shares()
    half = c.property("half")
    assert cs == pytest.approx(0.8 * half.certified_share + 0.2 * 1.0)
    r = c.to_result_json()
    assert r["n_boxes"] == sum(p.n_boxes for p in c.properties)
    assert "exact" in c.guarantee_statement or "proofs" in c.guarantee_statement


def test_timeout_reports_timeout():
    net, prop = sliver_net()
    c = certify(net, spec_of(net, prop), "enumerate", config={"max_depth": 30}, seed=0, timeout=1e-9)
    assert c.status is Status.TIMEOUT


def test_guarantee_statement_states_union_bound():
    net, prop = sliver_net()
    c = certify(net, spec_of(net, prop), "eprove", config=SMALL_EPROVE, seed=0)
    st = c.guarantee_statement
    assert "NOT proofs" in st and "500 uniform points" in st and "243 sampled boxes" in st and "ANY violating z" in st
