import json

import pytest
from typer.testing import CliRunner

from fearl.cli.certificate_cmd import app

from certify_nets import halfplane_net, write_model_and_spec

SPEC = """\
(sensor s_x 0 1)
(sensor s_y 0 1)
(context z 3)
(actions (A 0) (B 1))
(property half
  (when (in s_x 0 1))
  (forbid B))
"""


@pytest.fixture
def files(tmp_path):
    model, spec, cert = write_model_and_spec(tmp_path, halfplane_net()[0], SPEC, max_depth=6)
    return model, spec, cert.save(tmp_path / "cert.json")


def test_check_accepts(files):
    model, spec, cert = files
    r = CliRunner().invoke(app, ["check", str(cert), "--model", str(model), "--spec", str(spec), "--json"])
    assert r.exit_code == 0, r.output
    rep = json.loads(r.output)
    assert rep["accepted"] and rep["counts"]["witnesses_replayed"] >= 1


def test_check_rejects_tampered(files, tmp_path):
    model, spec, cert = files
    d = json.loads(cert.read_text())
    w = d["properties"][0]["refuted"][0]["witness"]
    w["x"][2] = 5.0  # z outside Z
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(d))
    r = CliRunner().invoke(app, ["check", str(bad), "--model", str(model), "--spec", str(spec)])
    assert r.exit_code == 1 and "REJECTED" in r.output and "witness" in r.output


def test_check_refuses_changed_spec(files, tmp_path):
    model, spec, cert = files
    other = tmp_path / "q.spec"
    other.write_text(SPEC.replace("(in s_x 0 1)", "(in s_x 0 0.5)"))
    r = CliRunner().invoke(app, ["check", str(cert), "--model", str(model), "--spec", str(other)])
    assert r.exit_code == 2 and "spec digest mismatch" in r.output


def test_check_malformed_certificate(files, tmp_path):
    model, spec, _ = files
    bad = tmp_path / "bad.json"
    bad.write_text('{"schema_version": "fearl-certificate/0"}')
    r = CliRunner().invoke(app, ["check", str(bad), "--model", str(model), "--spec", str(spec)])
    assert r.exit_code == 2 and "unsupported 'fearl-certificate/0'" in r.output and "problems found" in r.output


def test_incomplete_recheck_exit_codes(files):
    # issue 8: a re-check that reaches no proved box is NOT accepted; --partial reports it with exit 3
    model, spec, cert = files
    args = ["check", str(cert), "--model", str(model), "--spec", str(spec), "--timeout", "1e-9"]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 1 and "NOT ACCEPTED (incomplete" in r.output and "ACCEPTED\n" not in r.output
    r = CliRunner().invoke(app, args + ["--partial"])
    assert r.exit_code == 3 and "INCOMPLETE" in r.output, r.output
    r = CliRunner().invoke(app, args + ["--partial", "--json"])
    rep = json.loads(r.output)
    assert r.exit_code == 3 and rep["verdict"] == "incomplete" and rep["exit_code"] == 3 and rep["unchecked"]
    r = CliRunner().invoke(app, ["check", str(cert), "--model", str(model), "--spec", str(spec), "--partial"])
    assert r.exit_code == 0 and "ACCEPTED" in r.output
