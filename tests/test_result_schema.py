"""One ``fearl verify --json`` schema (fearl/data/result-schema.json) for every backend and mode (issue 9)."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

import fearl
from fearl.cli.main import app

jsonschema = pytest.importorskip("jsonschema")

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(__file__).parent / "data"
SAFE, UNSAFE, SPEC = DATA / "tiny_safe.onnx", DATA / "tiny_unsafe.onnx", DATA / "tiny.spec"
SCHEMA = json.loads((ROOT / "fearl" / "data" / "result-schema.json").read_text())
SMALL_EPROVE = {"rho": 0.2, "delta": 0.9, "max_depth": 4}


def _valid(doc: dict) -> dict:
    jsonschema.Draft202012Validator.check_schema(SCHEMA)
    jsonschema.validate(json.loads(json.dumps(doc)), SCHEMA)
    return doc


@pytest.mark.parametrize("backend", ["exact", "milp", "z3", "bounds"])
@pytest.mark.parametrize("model", [SAFE, UNSAFE], ids=["safe", "unsafe"])
def test_query_reports_follow_the_schema(backend, model):
    doc = _valid(fearl.verify(model, SPEC, backend=backend, timeout=30).to_json())
    assert doc["mode"] == "query" and doc["schema"] == "fearl-result/1"
    for p in doc["properties"]:
        assert isinstance(p["boxes"], list) and p["n_boxes"] == len(p["boxes"])
        assert isinstance(p["guarantee"], dict)


def test_cross_check_and_timeout_follow_the_schema():
    _valid(fearl.verify(UNSAFE, SPEC, backend="exact", cross_check="z3").to_json())
    _valid(fearl.verify(UNSAFE, SPEC, backend="z3", timeout=1e-9).to_json())


@pytest.mark.parametrize("backend, config", [("eprove", SMALL_EPROVE), ("eprove-joint-z", SMALL_EPROVE),
                                             ("enumerate", {"max_depth": 4})])
@pytest.mark.parametrize("model", [SAFE, UNSAFE], ids=["safe", "unsafe"])
def test_certificate_results_follow_the_same_schema(backend, config, model):
    c = fearl.certify.certify(model, SPEC, backend, config=config, seed=0, timeout=30)
    doc = _valid(c.to_result_json())
    assert doc["mode"] == "certify" and doc["schema"] == "fearl-result/1"
    assert doc["n_boxes"] == sum(p["n_boxes"] for p in doc["properties"])
    for p in doc["properties"]:
        assert len(p["boxes"]) == p["n_boxes"] and isinstance(p["guarantee"], dict)
    # the certificate's resolved config records the time budget
    assert c.config["timeout"] == 30 and doc["config"]["timeout"] == 30


def test_schema_rejects_the_old_shapes():
    doc = fearl.verify(UNSAFE, SPEC, backend="exact").to_json()
    old = copy.deepcopy(doc)
    old["properties"][0]["boxes"] = 1  # boxes as a count (the old certify shape)
    with pytest.raises(jsonschema.ValidationError):
        _valid(old)
    old = copy.deepcopy(doc)
    old["properties"][0]["guarantee"] = "exact"  # guarantee as a string
    with pytest.raises(jsonschema.ValidationError):
        _valid(old)
    old = copy.deepcopy(doc)
    del old["versions"]
    with pytest.raises(jsonschema.ValidationError):
        _valid(old)


@pytest.mark.parametrize("backend", ["exact", "enumerate"])
def test_json_dash_writes_the_document_to_stdout(backend):
    r = CliRunner().invoke(app, ["verify", str(UNSAFE), str(SPEC), "--backend", backend, "--json", "-",
                                 "--timeout", "30"])
    assert r.exit_code == 1, r.output
    doc = _valid(json.loads(r.stdout))  # stdout holds the document and nothing else
    assert doc["status"] == "violated" and doc["backend"] == backend
