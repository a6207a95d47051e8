"""Violations where the spec itself forbids every action are labelled "spec conflict" (issue 9)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from rich.console import Console

import fearl
from fearl.nn.network import Network
from fearl.report import render_certificate, render_report
from fearl.result import Status
from fearl.spec import load_spec

DATA = Path(__file__).parent / "data"

CONFLICT_SPEC = """
(sensors s 2 0 1)
(context z 1)
(actions (A 0) (B 1))
(option conflicts warn)
(property pa (when (<= s_1 0.5)) (forbid A))
(property pb (when (<= s_2 0.5)) (forbid B))
"""


@pytest.fixture
def conflict_spec(tmp_path):
    p = tmp_path / "conflict.spec"
    p.write_text(CONFLICT_SPEC)
    return load_spec(p)


def test_conflict_at(conflict_spec):
    assert conflict_spec.conflict_at([0.2, 0.3, 0.0]) == ("pa", "pb")  # both active: A and B forbidden
    assert conflict_spec.conflict_at([0.2, 0.8, 0.0]) == ()  # only pa: B is allowed
    assert conflict_spec.conflict_at([0.8, 0.8, 0.0]) == ()


def _text(render, obj) -> str:
    con = Console(record=True, width=300)
    render(obj, con)
    return con.export_text()


def test_verify_labels_conflict_witnesses(conflict_spec):
    r = fearl.verify(Network.random([3, 4, 2], seed=0), conflict_spec, backend="z3")
    assert r.status is Status.VIOLATED
    # every witness of this spec lies where both properties hold (pa's unsafe set is A, so s_1 <= 0.5; ...)
    for p in r.properties:
        assert p.counterexample is not None
        expected = conflict_spec.conflict_at(p.counterexample.x)
        assert p.spec_conflict == expected
        d = p.to_json()
        assert d["spec_conflict"] == list(expected) and d["boxes"][0]["spec_conflict"] == list(expected)
    assert any(p.spec_conflict == ("pa", "pb") for p in r.properties)
    assert "spec conflict (pa, pb forbid every action)" in _text(render_report, r)
    json.dumps(r.to_json())


def test_ordinary_violation_is_not_a_conflict():
    r = fearl.verify(DATA / "tiny_unsafe.onnx", DATA / "tiny.spec")
    assert r.status is Status.VIOLATED
    assert all(p.spec_conflict == () for p in r.properties)
    assert all(p["spec_conflict"] == [] for p in r.to_json()["properties"])
    assert "spec conflict" not in _text(render_report, r)


def test_certificate_labels_conflict_boxes(conflict_spec):
    c = fearl.certify.certify(Network.random([3, 4, 2], seed=0), conflict_spec, "enumerate",
                              config={"max_depth": 3}, seed=0, timeout=60)
    assert c.status is Status.VIOLATED
    labelled = [p for p in c.properties if p.spec_conflict]
    assert labelled and all(p.spec_conflict == ("pa", "pb") and 0 < p.conflict_boxes <= len(p.refuted)
                            for p in labelled)
    for p in labelled:
        n = sum(1 for r in p.refuted if conflict_spec.conflict_at(r.witness.x))
        assert p.conflict_boxes == n
    doc = c.to_result_json()
    assert any(p["spec_conflict"] == ["pa", "pb"] for p in doc["properties"])
    text = _text(render_certificate, c)
    for p in labelled:
        assert f"* {p.name}: spec conflict in {p.conflict_boxes} of {len(p.refuted)} refuted boxes" in text
