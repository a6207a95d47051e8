import json

import numpy as np
import pytest

from fearl.box import Box
from fearl.certify.certificate import BoxRecord, Certificate, PropertyCertificate, measure
from fearl.errors import CertificateError
from fearl.report import render_certificate
from fearl.result import EXACT, SOUND, Counterexample, Guarantee, GuaranteeKind, Status

PROB = Guarantee(GuaranteeKind.PROBABILISTIC, rho=0.01, delta=0.99, n=500, covers="test")


def _wit(s, z=(0.0,)):
    x = np.array(list(s) + list(z))
    return Counterexample(x=x, outputs=np.array([0.0, 1.0]), d_s=len(s), action=1, disjunct=0, margin=-1.0)


def _cert(records, region=1.0, backend="enumerate"):
    pc = PropertyCertificate.build("p", region, records, 0.5)
    return Certificate(
        model={"path": "m.onnx", "digest": "a" * 64, "input_dim": 3, "output_dim": 2},
        spec={"path": "s.spec", "digest": "b" * 64, "d_s": 2, "d_c": 1},
        backend=backend, config={"max_depth": 3}, seed=7, versions={"numpy": "x"}, timings={"total": 0.5},
        properties=(pc,), status=pc.status, guarantee_statement="statement",
    )


def test_status_rule():
    a = BoxRecord(Box([0, 0], [0.5, 1]), "certified", EXACT)
    b = BoxRecord(Box([0.5, 0], [1, 1]), "certified", SOUND)
    c = BoxRecord(Box([0.5, 0], [1, 1]), "certified", PROB)
    d = BoxRecord(Box([0.5, 0], [1, 1]), "refuted", witness=_wit([0.7, 0.2]))
    e = BoxRecord(Box([0.5, 0], [1, 1]), "undecided")
    assert PropertyCertificate.build("p", 1, [a, b], 0).status is Status.HOLDS
    assert PropertyCertificate.build("p", 1, [a, c], 0).status is Status.UNKNOWN  # probabilistic never HOLDS
    assert PropertyCertificate.build("p", 1, [a, d], 0).status is Status.VIOLATED
    assert PropertyCertificate.build("p", 1, [a, e], 0).status is Status.UNKNOWN
    assert PropertyCertificate.build("p", 1, [a, e], 0, interrupted=Status.TIMEOUT).status is Status.TIMEOUT


def test_shares_sum_to_one_and_degenerate_measure():
    a = BoxRecord(Box([0, 0], [0.25, 1]), "certified", EXACT)
    b = BoxRecord(Box([0.25, 0], [1, 1]), "undecided")
    pc = PropertyCertificate.build("p", 1.0, [a, b], 0)
    assert pc.certified_share == pytest.approx(0.25) and pc.undecided_share == pytest.approx(0.75)
    assert pc.certified_share + pc.refuted_share + pc.undecided_share == pytest.approx(1.0)
    assert measure(Box([0.3, 0], [0.3, 2])) == 2.0  # pinned sensor: measured over the free side
    assert measure(Box([1, 1], [1, 1])) == 1.0


def test_record_invariants():
    with pytest.raises(ValueError):
        BoxRecord(Box([0], [1]), "refuted")
    with pytest.raises(ValueError):
        BoxRecord(Box([0], [1]), "certified")
    with pytest.raises(ValueError):
        BoxRecord(Box([0], [1]), "maybe")  # type: ignore[arg-type]


def test_round_trip_exact_bytes(tmp_path):
    recs = [
        BoxRecord(Box([0, 0], [0.1 + 0.2, 1]), "certified", PROB, depth=1),
        BoxRecord(Box([0.1 + 0.2, 0], [1, 0.5]), "refuted", witness=_wit([0.9, 0.25], [-0.5]), depth=2),
        BoxRecord(Box([0.1 + 0.2, 0.5], [1, 1]), "undecided", depth=2),
    ]
    c = _cert(recs, backend="eprove")
    p = c.save(tmp_path / "c.json")
    c2 = Certificate.load(p)
    assert c2.dumps() == c.dumps()
    assert c2.properties[0].certified[0].box == recs[0].box
    assert c2.properties[0].refuted[0].witness.z.tolist() == [-0.5]
    assert c2.content_digest() == c.content_digest()


def test_pickle_round_trip_is_the_same_certificate():
    # what a worker of a parallel certification sends back (PropertyCertificate.__reduce__, stacked arrays)
    import pickle

    recs = [
        BoxRecord(Box([0, 0], [0.1 + 0.2, 1]), "certified", PROB, depth=1),
        BoxRecord(Box([0.1 + 0.2, 0], [1, 0.5]), "refuted", witness=_wit([0.9, 0.25], [-0.5]), depth=2),
        BoxRecord(Box([0.1 + 0.2, 0.5], [1, 0.75]), "undecided", depth=3),
        BoxRecord(Box([0.1 + 0.2, 0.75], [1, 1]), "certified", SOUND, depth=3),
    ]
    c = _cert(recs, backend="eprove")
    pc = c.properties[0]
    back = pickle.loads(pickle.dumps(pc))
    assert back.to_json() == pc.to_json() and back.status is pc.status and back.measure_dim == pc.measure_dim
    assert [r.verdict for r in back.records] == [r.verdict for r in pc.records]
    assert [r.depth for r in back.records] == [1, 3, 2, 3]
    assert pickle.loads(pickle.dumps(c)).content_digest() == c.content_digest()
    empty = PropertyCertificate.build("e", 1.0, [], 0.0)
    assert pickle.loads(pickle.dumps(empty)).to_json() == empty.to_json()


def test_gzip_round_trip_same_bytes_and_a_truncated_file_is_a_located_error(tmp_path):
    import gzip

    recs = [BoxRecord(Box([0, 0], [0.5, 1]), "certified", PROB, depth=1),
            BoxRecord(Box([0.5, 0], [1, 1]), "refuted", witness=_wit([0.9, 0.25], [-0.5]), depth=1)]
    c = _cert(recs, backend="eprove")
    p = c.save(tmp_path / "c.json.gz")
    assert p.read_bytes()[:2] == b"\x1f\x8b" and gzip.decompress(p.read_bytes()).decode() == c.dumps() + "\n"
    assert c.save(tmp_path / "again.json.gz").read_bytes() == p.read_bytes()  # deterministic (mtime 0)
    assert Certificate.load(p).content_digest() == c.content_digest()
    (tmp_path / "cut.json.gz").write_bytes(p.read_bytes()[:-10])
    with pytest.raises(CertificateError, match="cut.json.gz: cannot read certificate"):
        Certificate.load(tmp_path / "cut.json.gz")


def test_result_json_contract():
    recs = [BoxRecord(Box([0, 0], [0.5, 1]), "certified", EXACT),
            BoxRecord(Box([0.5, 0], [1, 1]), "refuted", witness=_wit([0.7, 0.2]))]
    r = _cert(recs).to_result_json()
    for k in ("status", "backend", "seconds", "certified_share", "refuted_share", "undecided_share", "n_boxes", "properties"):
        assert k in r
    assert r["status"] == "violated" and r["n_boxes"] == 2 and len(r["properties"][0]["boxes"]) == 2
    p = r["properties"][0]
    assert p["counterexample"]["s"] == [0.7, 0.2]
    assert p["certified_share"] == pytest.approx(0.5)
    json.dumps(r)


def test_weighted_shares_by_region_volume():
    big = PropertyCertificate.build("big", 3.0, [BoxRecord(Box([0, 0], [3, 1]), "certified", EXACT)], 0)
    small = PropertyCertificate.build("small", 1.0, [BoxRecord(Box([0, 0], [1, 1]), "undecided")], 0)
    c = Certificate({}, {}, "enumerate", {}, 0, {}, {}, (big, small), Status.UNKNOWN, "")
    assert c.weighted_shares() == pytest.approx((0.75, 0.0, 0.25))


def test_malformed_lists_every_problem(tmp_path):
    recs = [BoxRecord(Box([0, 0], [0.5, 1]), "certified", EXACT),
            BoxRecord(Box([0.5, 0], [1, 1]), "refuted", witness=_wit([0.7, 0.2]))]
    d = _cert(recs).to_json()
    del d["seed"]
    d["backend"] = "magic"
    d["properties"][0]["certified"][0]["lo"] = [0, "x"]
    d["properties"][0]["refuted"][0].pop("witness")
    with pytest.raises(CertificateError) as ei:
        Certificate.from_json(d)
    msg = str(ei.value)
    for frag in ("seed: missing", "unknown backend 'magic'", "certified[0].lo", "refuted box without a witness"):
        assert frag in msg
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(CertificateError, match="bad.json:1:2: not valid JSON"):
        Certificate.load(tmp_path / "bad.json")


def test_flipped_verdict_is_inconsistent():
    recs = [BoxRecord(Box([0, 0], [0.5, 1]), "certified", EXACT),
            BoxRecord(Box([0.5, 0], [1, 1]), "undecided")]
    d = _cert(recs).to_json()
    rec = d["properties"][0]["undecided"].pop(0)
    rec["guarantee"] = EXACT.to_json()
    d["properties"][0]["certified"].append(rec)  # undecided -> certified, stored shares/status unchanged
    with pytest.raises(CertificateError, match="certified_share"):
        Certificate.from_json(d)


def test_render_table_prints_statement():
    from rich.console import Console

    con = Console(record=True, width=200)
    render_certificate(_cert([BoxRecord(Box([0, 0], [1, 1]), "certified", EXACT)]), con)
    text = con.export_text()
    assert "statement" in text and "100.00" in text and "holds" in text
