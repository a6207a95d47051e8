"""`fearl run-instances` over a VNN-COMP instances.csv, and the vnncomp_scripts/ the competition runs."""

from __future__ import annotations

import csv
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from fearl.cli.instances_cmd import summary_rows
from fearl.cli.main import app
from fearl.errors import ConfigError, ErrorList
from fearl.vnncomp import RESULTS_CSV_HEADER, read_instances_csv

ROOT = Path(__file__).resolve().parents[2]
VNN = ROOT / "tests" / "data" / "vnncomp" / "test"  # copied from the VNN-COMP "test" benchmark
SCRIPTS = ROOT / "vnncomp_scripts"
#: VNN-COMP ground truth for the copied instances (../shared/bench/vnncomp/ground_truth.csv)
EXPECTED = {"test_nano": "unsat", "test_tiny": "unsat", "test_small": "unsat", "test_sat": "sat",
            "test_unsat": "unsat"}
runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def test_run_instances_answers_match_ground_truth(tmp_path):
    out = tmp_path / "res" / "results.csv"
    r = run("run-instances", VNN / "instances.csv", "--out", out, "--results-dir", tmp_path / "files")
    assert r.exit_code == 0, r.output
    rows = list(csv.reader(out.read_text().splitlines()))
    assert tuple(rows[0]) == RESULTS_CSV_HEADER
    got = {Path(row[0]).stem: row[3] for row in rows[1:]}
    assert got == EXPECTED
    assert all(row[0].startswith("onnx/") and row[2] == "60" for row in rows[1:])  # paths as in the input CSV
    # summary table: every result word with its count, and the total
    assert "sat" in r.stdout and "unsat" in r.stdout and "100%" in r.stdout and "5 instances" in r.stdout
    files = sorted(p.name for p in (tmp_path / "files").iterdir())
    assert len(files) == 5 and (tmp_path / "files" / "4_test_sat_test_prop.txt").read_text().startswith("sat\n((X_0")


def test_timeout_scale_and_errors_per_instance(tmp_path):
    bench = tmp_path / "bench"
    shutil.copytree(VNN, bench)
    (bench / "onnx" / "broken.onnx").write_bytes(b"not onnx")
    (bench / "instances.csv").write_text("onnx/test_nano.onnx,vnnlib/test_nano.vnnlib,60\n"
                                         "onnx/broken.onnx,vnnlib/test_nano.vnnlib,60\n")
    out = tmp_path / "r.csv"
    r = run("run-instances", bench / "instances.csv", "--out", out, "--timeout-scale", "0.5", "-q")
    assert r.exit_code == 0, r.output
    rows = list(csv.DictReader(out.read_text().splitlines()))
    assert [row["result"] for row in rows] == ["unsat", "error"]
    assert "broken.onnx" in rows[1]["reason"]  # one bad instance is an error row, not a lost run
    assert "error" in r.stdout and "50%" in r.stdout


def test_order_of_dispatch_never_changes_the_answers(tmp_path):
    outs = {}
    for order in ("estimate", "file"):
        outs[order] = tmp_path / f"{order}.csv"
        r = run("run-instances", VNN / "instances.csv", "--out", outs[order], "--workers", "2", "--order", order, "-q")
        assert r.exit_code == 0, r.output
    rows = {k: [(row["onnx"], row["result"]) for row in csv.DictReader(p.read_text().splitlines())] for k, p in outs.items()}
    assert rows["estimate"] == rows["file"] and {Path(o).stem: w for o, w in rows["file"]} == EXPECTED
    r = run("run-instances", VNN / "instances.csv", "--out", tmp_path / "x.csv", "--order", "size")
    assert r.exit_code == 2 and "--order" in r.output and not (tmp_path / "x.csv").exists()


def test_bad_instances_csv_lists_every_problem_located(tmp_path):
    bench = tmp_path / "bench"
    shutil.copytree(VNN, bench)
    p = bench / "instances.csv"
    p.write_text("onnx/test_nano.onnx,vnnlib/test_nano.vnnlib,60\n"
                 "onnx/none.onnx,vnnlib/test_nano.vnnlib,60\n"
                 "onnx/test_nano.onnx,vnnlib/test_nano.vnnlib\n"
                 "onnx/test_nano.onnx,vnnlib/test_nano.vnnlib,inf\n"
                 "onnx/test_nano.onnx,vnnlib/test_nano.vnnlib,soon\n")
    with pytest.raises(ErrorList) as ei:
        read_instances_csv(p)
    text = str(ei.value)
    assert f"{p}:2:1: onnx file not found" in text
    assert f"{p}:3:1: expected 3 columns" in text
    assert f"{p}:4:" in text and "finite number" in text
    assert f"{p}:5:" in text and "'soon' is not a number" in text
    assert len(ei.value.errors) == 4
    r = run("run-instances", p, "--out", tmp_path / "r.csv")
    assert r.exit_code == 2 and "4 problems found" in r.stderr and not (tmp_path / "r.csv").exists()
    (bench / "empty.csv").write_text("\n")
    with pytest.raises(ConfigError, match="no instances"):
        read_instances_csv(bench / "empty.csv")


def test_summary_rows_order():
    from fearl.result import Status
    from fearl.vnncomp import InstanceResult

    rows = [(None, InstanceResult(Status.TIMEOUT, seconds=2.0)), (None, InstanceResult(Status.HOLDS, seconds=1.0)),
            (None, InstanceResult(Status.TIMEOUT, seconds=3.0))]
    assert summary_rows(rows) == [("unsat", 1, 1.0), ("timeout", 2, 5.0)]


# --- vnncomp_scripts/ as the competition calls them ------------------------------------------
def _env():
    return {**os.environ, "FEARL_PYTHON": sys.executable, "PYTHONPATH": str(ROOT)}


def _sh(*args, timeout=120):
    return subprocess.run(["bash", *map(str, args)], capture_output=True, text=True, timeout=timeout, env=_env())


def test_scripts_are_valid_bash_and_executable():
    for name in ("install_tool.sh", "prepare_instance.sh", "run_instance.sh"):
        path = SCRIPTS / name
        assert os.access(path, os.X_OK), name
        assert subprocess.run(["bash", "-n", str(path)]).returncode == 0, name
    assert _sh(SCRIPTS / "install_tool.sh", "v2").returncode == 1  # wrong version string: refused


def test_prepare_instance(tmp_path):
    ok = _sh(SCRIPTS / "prepare_instance.sh", "v1", "test", VNN / "onnx/test_nano.onnx", VNN / "vnnlib/test_nano.vnnlib")
    assert ok.returncode == 0, ok.stderr
    assert _sh(SCRIPTS / "prepare_instance.sh", "v1", "test", tmp_path / "x.onnx", VNN / "vnnlib/test_nano.vnnlib"
               ).returncode == 1
    assert _sh(SCRIPTS / "prepare_instance.sh", "v0", "test", "a", "b").returncode == 1


def test_run_instance_script_writes_the_result(tmp_path):
    res = tmp_path / "out" / "result.txt"
    r = _sh(SCRIPTS / "run_instance.sh", "v1", "test", VNN / "onnx/test_sat.onnx", VNN / "vnnlib/test_prop.vnnlib",
            res, "60")
    assert r.returncode == 0, r.stderr[-1500:]
    lines = res.read_text().splitlines()
    assert lines[0] == "sat" and lines[1].startswith("((X_0 ")
    res.write_text("sat\n")  # a stale answer must not survive the next run
    r = _sh(SCRIPTS / "run_instance.sh", "v1", "test", VNN / "onnx/test_nano.onnx", VNN / "vnnlib/test_nano.vnnlib",
            res, "60")
    assert r.returncode == 0 and res.read_text() == "unsat\n"
    # fearl refuses a bad timeout: the result file says "error", never the stale answer
    r = _sh(SCRIPTS / "run_instance.sh", "v1", "test", VNN / "onnx/test_nano.onnx", VNN / "vnnlib/test_nano.vnnlib",
            res, "inf")
    assert r.returncode == 2 and res.read_text() == "error\n"
    assert _sh(SCRIPTS / "run_instance.sh", "v1", "test", "a", "b", res).returncode == 1  # 5 arguments


# twelfth pass: both failed on the code before (a quoted "#..." path was a silently skipped "comment";
# a quoted field's line break was dropped, so "a\nb.onnx" named the existing ab.onnx, and lines shifted)
def test_only_an_unquoted_hash_starts_a_comment(tmp_path):
    bench = tmp_path / "bench"
    shutil.copytree(VNN, bench)
    shutil.copy(bench / "onnx" / "test_nano.onnx", bench / "#n.onnx")
    p = bench / "instances.csv"
    p.write_text('  # a comment, with a "quote\n'
                 '"#n.onnx",vnnlib/test_nano.vnnlib,60\n'
                 'onnx/test_nano.onnx,vnnlib/test_nano.vnnlib,60\n')
    got = read_instances_csv(p)
    assert [(i.line, i.onnx.name) for i in got] == [(2, "#n.onnx"), (3, "test_nano.onnx")]


def test_a_field_with_a_line_break_is_an_error_and_lines_stay_physical(tmp_path):
    bench = tmp_path / "bench"
    shutil.copytree(VNN, bench)
    shutil.copy(bench / "onnx" / "test_nano.onnx", bench / "onnx" / "ab.onnx")
    p = bench / "instances.csv"
    p.write_text('"onnx/a\nb.onnx",vnnlib/test_nano.vnnlib,60\n'
                 'onnx/test_nano.onnx,vnnlib/test_nano.vnnlib,soon\n')
    with pytest.raises(ErrorList) as ei:
        read_instances_csv(p)
    text = str(ei.value)
    assert f"{p}:1:1: a field holds a line break" in text
    assert f"{p}:3:" in text and "soon" in text  # the physical line of the second row
