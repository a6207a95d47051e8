"""Audit of the CLI exit-code contract (docs/cli.md, docs/spec-language.md) on a hand-built sliver net.

Net (inputs [s, z], d_s = d_c = 1, Z = [-1, 1]; outputs (A, B), A = action 0, B = action 1 forbidden):

    y_B - y_A = w - |z - c| - M relu(s - s0),   w = 2^-20, c = 0.3125, s0 = 0.5, M = 64   (all dyadic)

so B wins or ties (unsafe) for some z iff s <= s0 + w / M = 0.5 + 2^-26: on [0.5, 1] the property is VIOLATED
(only on a z sliver of width 2^-19 at s = 0.5), on [0.6, 1] it HOLDS.  Ground truth: this formula.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from fearl.cli.main import app
from fearl.nn.network import Network
from fearl.nn.onnx_io import save_onnx

runner = CliRunner()
W, C, S0, M = 2.0**-20, 0.3125, 0.5, 64.0
EXIT = {"holds": 0, "violated": 1, "unknown": 3, "timeout": 4, "error": 5}


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def _net() -> Network:
    W1 = np.array([[0.0, 1.0], [0.0, -1.0], [1.0, 0.0]])
    b1 = np.array([-C, C, -S0])
    W2 = np.array([[0.0, 0.0, 0.0], [-1.0, -1.0, -M]])
    b2 = np.array([0.0, W])
    return Network.from_layers([(W1, b1), (W2, b2)], name="sliver")


SPEC = """\
(sensor s 0 1)
(context z 1 -1 1)
(actions (A 0) (B 1))
(property p
  (when (in s {lo} 1))
  (forbid B))
"""


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("exitcodes")
    onnx = save_onnx(_net(), d / "sliver.onnx")
    (d / "bad.spec").write_text(SPEC.format(lo="0.5"))   # violated on a sliver
    (d / "good.spec").write_text(SPEC.format(lo="0.6"))  # holds
    (d / "three.spec").write_text(SPEC.format(lo="0.5").replace("(actions (A 0) (B 1))", "(actions (A 0) (B 1) (C 2))"))
    return d, onnx


def _verify(tmp_path, onnx, spec, *extra):
    out = tmp_path / "r.json"
    r = run("verify", onnx, spec, "--json", out, "-q", *extra)
    doc = json.loads(out.read_text()) if out.exists() else None
    return r, doc


def test_ground_truth_of_net():
    net = _net()
    y = net.forward(np.array([[0.5, C], [0.6, C], [0.5, C + 2 * W]]))
    d = y[:, 1] - y[:, 0]
    assert d[0] >= 0 and d[1] < 0 and d[2] < 0


@pytest.mark.parametrize("backend", ["exact", "milp", "z3"])
def test_query_backends_sliver_never_exit0(tmp_path, files, backend):
    d, onnx = files
    r, doc = _verify(tmp_path, onnx, d / "bad.spec", "--backend", backend, "--timeout", "30")
    assert r.exit_code != 0, r.output
    assert doc is not None and EXIT[doc["status"]] == r.exit_code
    assert doc["status"] in ("violated", "unknown", "timeout")


@pytest.mark.parametrize("backend", ["exact", "milp", "bounds"])
def test_query_backends_holds_exit0(tmp_path, files, backend):
    d, onnx = files
    r, doc = _verify(tmp_path, onnx, d / "good.spec", "--backend", backend, "--timeout", "30")
    assert r.exit_code == 0 and doc["status"] == "holds", r.output


def test_bounds_unknown_exit3(tmp_path, files):
    d, onnx = files
    r, doc = _verify(tmp_path, onnx, d / "bad.spec", "--backend", "bounds")
    assert r.exit_code == 3 and doc["status"] == "unknown", r.output


def test_timeout_never_exit0(tmp_path, files):
    d, onnx = files
    r, doc = _verify(tmp_path, onnx, d / "bad.spec", "--timeout", "0.000001")
    assert r.exit_code in (1, 3, 4), r.output
    assert doc is not None and EXIT[doc["status"]] == r.exit_code


def test_json_stdout_status_matches_exit(tmp_path, files):
    d, onnx = files
    for spec in ("bad.spec", "good.spec"):
        r = run("verify", onnx, d / spec, "--json", "-", "-q")
        doc = json.loads(r.stdout)
        assert EXIT[doc["status"]] == r.exit_code, (spec, r.exit_code, doc["status"])


def test_dimension_mismatch_exit2(tmp_path, files):
    d, onnx = files
    r, doc = _verify(tmp_path, onnx, d / "three.spec")
    assert r.exit_code == 2, r.output


# ------------------------------------------------------------------ certification backends
EP_CFG = """\
[eprove]
n_points = 300
rho = 0.05
delta = 0.9
max_depth = 6
"""
EN_CFG = """\
[enumerate]
max_depth = 3
"""


@pytest.mark.parametrize("backend,cfg", [("eprove", EP_CFG), ("eprove-joint-z", EP_CFG.replace("[eprove]", "[eprove-joint-z]")),
                                         ("enumerate", EN_CFG)])
def test_certify_sliver_never_exit0(tmp_path, files, backend, cfg):
    d, onnx = files
    c = tmp_path / "c.toml"
    c.write_text(cfg)
    r, doc = _verify(tmp_path, onnx, d / "bad.spec", "--backend", backend, "--config", c, "--out", tmp_path / "cert.json")
    assert r.exit_code != 0, r.output
    assert doc is not None and EXIT[doc["status"]] == r.exit_code, (r.exit_code, doc["status"])
    if any(b.get("guarantee") and "prob" in json.dumps(b.get("guarantee")).lower() for p in doc["properties"]
           for b in p["boxes"]):
        assert r.exit_code in (1, 3)


def test_certify_probabilistic_is_not_holds(tmp_path, files):
    """Region [0.5, 1]: eprove certifies it probabilistically at best -> exit 3 or 1, never 0."""
    d, onnx = files
    c = tmp_path / "c.toml"
    c.write_text(EP_CFG + "prove_boxes = false\n")
    r, doc = _verify(tmp_path, onnx, d / "bad.spec", "--backend", "eprove", "--config", c)
    assert r.exit_code in (1, 3), r.output
    assert doc["status"] != "holds"


def _cert(tmp_path, files, spec="good.spec", extra=""):
    d, onnx = files
    c = tmp_path / "c.toml"
    c.write_text(EP_CFG + "prove_boxes = false\n" + extra)
    out = tmp_path / "cert.json"
    r = run("verify", onnx, d / spec, "--backend", "eprove", "--config", c, "--out", out, "-q")
    assert out.exists(), r.output
    return out


def test_certificate_check_codes(tmp_path, files):
    d, onnx = files
    cert = _cert(tmp_path, files)
    r = run("certificate", "check", cert, "--model", onnx, "--spec", d / "good.spec", "--json", "--timeout", "60")
    rep = json.loads(r.stdout)
    assert rep["exit_code"] == r.exit_code
    assert (r.exit_code == 0) == (rep["verdict"] == "accepted"), (r.exit_code, rep["verdict"])
    # the wrong spec (digest mismatch): bad input, 2
    r = run("certificate", "check", cert, "--model", onnx, "--spec", d / "bad.spec")
    assert r.exit_code == 2, r.output
    # tampered config (too few points for the stated guarantee): rejected, 1
    doc = json.loads(cert.read_text())
    doc["config"]["n_points"] = 5
    for p in doc["properties"]:
        for b in p.get("certified", []):
            g = b.get("guarantee")
            if isinstance(g, dict) and "n" in g:
                g["n"] = 5
    bad = tmp_path / "bad_cert.json"
    bad.write_text(json.dumps(doc))
    for extra in ((), ("--partial",)):
        r = run("certificate", "check", bad, "--model", onnx, "--spec", d / "good.spec", "--json", *extra)
        assert r.exit_code == 1, r.output
        rep = json.loads(r.stdout)
        assert rep["verdict"] == "rejected" and rep["exit_code"] == 1


def test_certificate_check_incomplete(tmp_path, files):
    d, onnx = files
    cert = _cert(tmp_path, files)
    args = ("certificate", "check", cert, "--model", onnx, "--spec", d / "good.spec", "--json", "--timeout", "0.000001")
    r = run(*args)
    rep = json.loads(r.stdout)
    assert rep["verdict"] != "accepted" and r.exit_code == 1 and rep["exit_code"] == 1, (r.exit_code, rep["verdict"])
    r = run(*args, "--partial")
    rep = json.loads(r.stdout)
    assert r.exit_code == (3 if rep["verdict"] == "incomplete" else 1) and rep["exit_code"] == r.exit_code


# ------------------------------------------------------------------ run-instance
VNNLIB = """\
(declare-const X_0 Real)
(declare-const X_1 Real)
(declare-const Y_0 Real)
(declare-const Y_1 Real)
(assert (>= X_0 {lo}))
(assert (<= X_0 1.0))
(assert (>= X_1 -1.0))
(assert (<= X_1 1.0))
(assert (>= Y_1 Y_0))
"""


LO_THIN = repr(0.5 + 2.0**-27)  # still unsafe: s <= 0.5 + 2^-26


@pytest.mark.parametrize("lo,word", [("0.5", "sat"), ("0.6", "unsat"), (LO_THIN, "sat")])
def test_run_instance(tmp_path, files, lo, word):
    d, onnx = files
    v = tmp_path / "p.vnnlib"
    v.write_text(VNNLIB.format(lo=lo))
    res = tmp_path / "out.txt"
    r = run("run-instance", onnx, v, res, "--timeout", "30")
    assert r.exit_code == 0, r.output
    got = res.read_text().split()[0]
    assert got == word or (word == "sat" and got in ("unknown", "timeout")), got
    assert not (word == "sat" and got == "unsat"), "false unsat on the sliver"


def test_run_instance_bad_input_exit2(tmp_path, files):
    d, onnx = files
    v = tmp_path / "p.vnnlib"
    v.write_text(VNNLIB.format(lo="0.5").replace("(declare-const X_1 Real)\n", "").replace(
        "(assert (>= X_1 -1.0))\n(assert (<= X_1 1.0))\n", ""))
    res = tmp_path / "out.txt"
    r = run("run-instance", onnx, v, res)
    assert r.exit_code == 2, r.output
    if res.exists():
        assert res.read_text().split()[0] == "error"


# ------------------------------------------------------------------ fearl-spec check
def _spec_cli(*args):
    from fearl.cli.spec_cmd import app as spec_app
    return runner.invoke(spec_app, [str(a) for a in args])


def test_spec_check_codes(tmp_path, files):
    d, onnx = files
    r = _spec_cli("check", d / "good.spec", "--model", onnx)
    assert r.exit_code == 0, r.output
    r = _spec_cli("check", d / "three.spec", "--model", onnx)
    assert r.exit_code == 2, r.output
    broken = tmp_path / "broken.spec"
    broken.write_text("(sensor s 0 1)\n(property p (when (in s 0.5 1)) (forbid Q))\n")
    r = _spec_cli("check", broken)
    assert r.exit_code == 2, r.output
    r = _spec_cli("check", d / "good.spec", broken)
    assert r.exit_code == 2, r.output
    j = tmp_path / "o.json"
    r = _spec_cli("check", d / "good.spec", "--json", j)
    assert r.exit_code == 0 and json.loads(j.read_text())["specs"]


# ------------------------------------------------------------------ the thinnest sliver and combinations


@pytest.mark.parametrize("backend", ["exact", "milp", "bounds"])
def test_thin_sliver_not_holds(tmp_path, files, backend):
    d, onnx = files
    sp = tmp_path / "thin.spec"
    sp.write_text(SPEC.format(lo=LO_THIN))
    r, doc = _verify(tmp_path, onnx, sp, "--backend", backend, "--timeout", "30")
    assert r.exit_code != 0 and doc["status"] != "holds", r.output
    assert EXIT[doc["status"]] == r.exit_code




TWO = """\
(sensor s 0 1)
(context z 1 -1 1)
(actions (A 0) (B 1))
(property ok (when (in s 0.6 1)) (forbid B))
(property bad (when (in s 0.5 1)) (forbid B))
"""


@pytest.mark.parametrize("backend,expect", [("exact", 1), ("bounds", 3), ("enumerate", 1)])
def test_most_severe_status_wins(tmp_path, files, backend, expect):
    d, onnx = files
    sp = tmp_path / "two.spec"
    sp.write_text(TWO)
    extra = ()
    if backend == "enumerate":
        c = tmp_path / "c.toml"
        c.write_text(EN_CFG)
        extra = ("--config", c)
    r, doc = _verify(tmp_path, onnx, sp, "--backend", backend, *extra)
    assert r.exit_code == expect and EXIT[doc["status"]] == expect, (r.exit_code, doc["status"])
    st = {p["name"]: p["status"] for p in doc["properties"]}
    assert st["ok"] == "holds" and st["bad"] != "holds"


def test_certificate_check_catches_lying_sampler(tmp_path, files, monkeypatch):
    """A certificate whose probabilistic boxes came from a point decider that lied ('safe' everywhere) on a net that
    is unsafe for EVERY s (only on the z sliver |z - c| <= 2^-20): `certificate check` must not exit 0."""
    d, _ = files
    W1 = np.array([[0.0, 1.0], [0.0, -1.0], [1.0, 0.0]])
    net = Network.from_layers([(W1, np.array([-C, C, -2.0])), (np.array([[0.0, 0, 0], [-1.0, -1.0, -M]]),
                                                                np.array([0.0, W]))], name="all_unsafe")
    onnx = save_onnx(net, tmp_path / "all_unsafe.onnx")
    sp = tmp_path / "s.spec"
    sp.write_text(SPEC.format(lo="0.5"))
    from fearl.certify import eprove as ep

    def liar(net_, s, k, n, Z_, unsafe, cfg, rng, deadline, tm, pre=None):
        return np.ones(k * n, dtype=bool), np.zeros(k * n, dtype=bool), np.zeros((k * n, Z_.dim))

    c = tmp_path / "c.toml"
    c.write_text(EP_CFG + "prove_boxes = false\n")
    cert = tmp_path / "cert.json"
    with monkeypatch.context() as mp_:
        mp_.setattr(ep, "_decide_chunk", liar)
        r = run("verify", onnx, sp, "--backend", "eprove", "--config", c, "--out", cert, "-q", "-j", "1")
    assert cert.exists(), r.output
    doc = json.loads(cert.read_text())
    assert doc["properties"][0]["certified"], "the liar produced no probabilistic box"
    for extra in ((), ("--partial",)):
        r = run("certificate", "check", cert, "--model", onnx, "--spec", sp, "--json", *extra)
        rep = json.loads(r.stdout)
        assert r.exit_code != 0 and rep["verdict"] != "accepted", (r.exit_code, rep["verdict"], rep["reasons"])
        assert rep["exit_code"] == r.exit_code


@pytest.mark.parametrize("entry", ["fearl.cli.main", "fearl.cli.spec_cmd"])
def test_regression_an_internal_crash_exits_70_not_1(entry, monkeypatch, capsys):
    """Python exits 1 on an uncaught exception, and 1 is ``fearl verify``'s "a violation was found"
    (``fearl regress``: "a check failed"): a bug must not read as a verdict (thirteenth pass)."""
    import importlib

    from fearl.report import EXIT_INTERNAL

    mod = importlib.import_module(entry)

    def crash(*a, **k):
        raise RuntimeError("boom")

    monkeypatch.setattr(mod, "app", crash)
    with pytest.raises(SystemExit) as e:
        mod.main()
    assert e.value.code == EXIT_INTERNAL == 70
    assert "boom" in capsys.readouterr().err
