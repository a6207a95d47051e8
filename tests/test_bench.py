"""The benchmark harness (fearl.bench) and that every benchmark writes through it."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from fearl.bench import BenchRun, machine
from fearl.versions import versions

ROOT = Path(__file__).resolve().parents[1]
BENCHES = sorted((ROOT / "benchmarks").glob("bench_*.py"))


def test_report_records_versions_machine_and_args(tmp_path):
    run = BenchRun("demo", {"n": 3, "out": tmp_path / "x.json"})
    path = run.write(tmp_path / "sub" / "demo.json", results=[1, 2])
    doc = json.loads(path.read_text())
    assert doc["benchmark"] == "demo" and doc["results"] == [1, 2]
    assert doc["args"] == {"n": 3, "out": str(tmp_path / "x.json")}
    assert doc["versions"] == versions() and doc["versions"]["numpy"]
    assert doc["machine"]["cpu_count"] == os.cpu_count()
    assert {"python", "platform", "load_avg_start", "load_avg_end"} <= set(doc["machine"])
    assert doc["seconds"] >= 0 and doc["started_at"].endswith("+00:00")
    assert set(machine()) <= set(doc["machine"])


def test_reserved_keys_are_refused():
    with pytest.raises(ValueError, match="machine"):
        BenchRun("demo").report(machine="mine")


@pytest.mark.parametrize("path", BENCHES, ids=lambda p: p.name)
def test_every_benchmark_uses_the_harness(path):
    src = path.read_text()
    assert "from fearl.bench import BenchRun" in src and "BenchRun(" in src
    # no private copies of the metadata or the writer
    for banned in ("platform.python_version", "os.getloadavg", "write_text(json.dumps"):
        assert banned not in src, f"{path.name} still has its own {banned}"


def test_a_benchmark_runs_end_to_end(tmp_path):
    out = tmp_path / "parse.json"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "bench_vnnlib_parse.py"), "--mb", "0.05", "--inputs", "4",
         "--outputs", "2", "--out", str(out)],
        capture_output=True, text=True, timeout=120, env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert proc.returncode == 0, proc.stderr[-1500:]
    doc = json.loads(out.read_text())
    assert doc["benchmark"] == "vnnlib_parse" and doc["versions"]["fearl"] and doc["plain"]
    assert doc["args"]["mb"] == 0.05
