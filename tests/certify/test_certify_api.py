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


# --- the time limit, shared by the properties' weights ------------------------------------------
def test_time_weights_follow_the_overall_share_half_and_half():
    from pathlib import Path

    from fearl.certify.api import time_weights
    from fearl.pipeline import load_spec

    spec, _ = load_spec(Path(__file__).resolve().parents[2] / "specs" / "indoor_nav.spec")
    w = time_weights(spec.properties)  # p2 and p4 (two rays <= 0.2) have 15x the others' volume
    assert sum(w) == pytest.approx(1.0)
    assert w[1] == w[3] == pytest.approx(0.5 * 15 / 33 + 0.1) and w[0] == pytest.approx(0.5 / 33 + 0.1)
    assert time_weights([]) == []


def test_each_property_gets_the_time_of_its_weight(monkeypatch):
    # tiny.spec: p_right (s_x in [0.9, 1]: volume 0.1) and p_edges (volume 0.2). Of the time left p_right
    # gets 0.5 x 1/3 + 0.25 = 5/12; equal shares gave it half.
    import time
    from pathlib import Path

    import fearl.certify.api as api

    got = []
    real = api.certify_part

    def spy(job, index, shard, seed, deadline, *a, **k):
        got.append((time.perf_counter(), deadline))
        return real(job, index, shard, seed, deadline, *a, **k)

    monkeypatch.setattr(api, "certify_part", spy)
    data = Path(__file__).resolve().parents[1] / "data"
    api.certify(data / "tiny_unsafe.onnx", data / "tiny.spec", "enumerate", timeout=10.0, workers=1)
    (t1, d1), (_, end) = got  # the last property gets all that is left: its deadline is the boxes' end
    assert (d1 - t1) / (end - t1) == pytest.approx(5 / 12, abs=0.02)
