"""``--workers`` / ``--ray`` of ``fearl verify`` and ``fearl run-instances`` (issue 12 item 5)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from fearl.cli.main import app

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "tests" / "data"
UNSAFE, SPEC = DATA / "tiny_unsafe.onnx", DATA / "tiny.spec"
VNN = DATA / "vnncomp" / "test"
runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


@pytest.mark.parametrize("value", ["0", "-1", "-3"])
@pytest.mark.parametrize("argv", [
    ["verify", "{d}/missing.onnx", SPEC, "--json", "{d}/r.json"],
    ["verify", "{d}/missing.onnx", SPEC, "--backend", "enumerate", "--out", "{d}/r.json"],
    ["run-instances", VNN / "instances.csv", "--out", "{d}/r.json"],
])
def test_workers_below_one_is_a_usage_error_before_any_work(tmp_path, argv, value):
    r = run(*[str(a).replace("{d}", str(tmp_path)) for a in argv], "--workers", value)
    assert r.exit_code == 2, r.output
    assert "--workers must be an integer >= 1" in r.stderr
    assert "missing.onnx" not in r.stderr  # nothing was loaded: the usage check came first
    assert not (tmp_path / "r.json").exists()


def test_verify_exit_code_and_json_do_not_depend_on_workers(tmp_path):
    docs = []
    for w in ("1", "2"):
        out = tmp_path / f"w{w}.json"
        r = run("verify", UNSAFE, SPEC, "--backend", "milp", "--workers", w, "--json", out, "-q")
        assert r.exit_code == 1, r.output  # violated, whatever the number of workers
        d = json.loads(out.read_text())
        docs.append([(p["name"], p["status"], [b.get("counterexample", {}).get("x") for b in p["boxes"]])
                     for p in d["properties"]])
    assert docs[0] == docs[1]


def test_ray_without_ray_installed_is_a_usage_error(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "ray", None)  # as if it were not installed
    r = run("verify", UNSAFE, SPEC, "--backend", "milp", "--ray", "auto", "-q")
    assert r.exit_code == 2 and "fearl[distributed]" in r.stderr
