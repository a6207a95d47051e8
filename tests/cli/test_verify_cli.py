"""`fearl verify` / `fearl run-instance`: the exit-code contract, JSON, counterexample files."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from fearl.cli.main import app
from fearl.nn.network import Network
from fearl.result import Status

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "tests" / "data"
SAFE, UNSAFE, SPEC = DATA / "tiny_safe.onnx", DATA / "tiny_unsafe.onnx", DATA / "tiny.spec"
runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def test_holds_exit_0_and_json(tmp_path):
    out = tmp_path / "res" / "r.json"
    r = run("verify", SAFE, SPEC, "--json", out)
    assert r.exit_code == 0, r.output
    assert "p_right" in r.stdout and "holds" in r.stdout
    doc = json.loads(out.read_text())
    assert doc["status"] == "holds" and doc["backend"] == "exact" and doc["seed"] == 0
    assert doc["model"]["path"] == str(SAFE) and len(doc["model"]["digest"]) == 64
    assert doc["spec"]["path"] == str(SPEC) and doc["config"]["exact"]["split"]
    assert [p["status"] for p in doc["properties"]] == ["holds", "holds"]
    assert not (tmp_path / "res" / "counterexamples").exists()


def test_violated_exit_1_writes_counterexamples(tmp_path):
    out = tmp_path / "r.json"
    r = run("verify", UNSAFE, SPEC, "--json", out, "--backend", "milp", "--cross-check", "z3",
            "--cex-dir", tmp_path / "counterexamples")
    assert r.exit_code == 1, r.output
    files = sorted(p.name for p in (tmp_path / "counterexamples").iterdir())
    assert files == ["p_edges.json", "p_right.json"]
    cex = json.loads((tmp_path / "counterexamples" / "p_right.json").read_text())["counterexample"]
    assert cex["s"][0] >= 0.9 and cex["action_name"] == "A"
    y = np.array(cex["outputs"])
    assert y[0] >= y[1] and y[0] >= y[2]  # action A (forbidden) wins or ties
    cdir = tmp_path / "elsewhere"
    r = run("verify", UNSAFE, SPEC, "--cex-dir", cdir, "--quiet")
    assert r.exit_code == 1 and r.stdout == "" and (cdir / "p_right.json").exists()


def test_unknown_exit_3_with_bounds(tmp_path):
    r = run("verify", UNSAFE, SPEC, "-b", "bounds", "--cex-dir", tmp_path)
    assert r.exit_code == 3, r.output


def test_timeout_exit_4(tmp_path):
    from fearl.nn.onnx_io import save_onnx

    save_onnx(Network.random([27, 32, 32, 3], seed=1), tmp_path / "big.onnx")
    (tmp_path / "big.spec").write_text(
        "(sensors lidar 11 0 3)\n(context z 16)\n(actions (L 0) (R 1) (F 2))\n"
        "(property p (when (<= lidar_1 3)) (forbid F))\n")
    (tmp_path / "c.toml").write_text("[z3]\npresample = 0\n")  # z3 itself, no sampling shortcut
    r = run("verify", tmp_path / "big.onnx", tmp_path / "big.spec", "-b", "z3", "--timeout", "0.5",
            "--json", tmp_path / "r.json", "--config", tmp_path / "c.toml")
    # 64 unstable ReLUs over a wide box: z3 ran > 300 s on this query when measured
    assert r.exit_code == 4, r.output
    assert json.loads((tmp_path / "r.json").read_text())["status"] == "timeout"


def test_backend_error_exit_5(tmp_path, monkeypatch):
    from fearl.solvers import smt

    def boom(*a, **k):
        raise RuntimeError("kaput")

    monkeypatch.setattr(smt, "decide", boom)
    r = run("verify", SAFE, SPEC, "-b", "z3", "--json", tmp_path / "r.json")
    assert r.exit_code == 5, r.output
    doc = json.loads((tmp_path / "r.json").read_text())
    assert doc["status"] == "error" and "kaput" in doc["properties"][0]["boxes"][0]["reason"]


@pytest.mark.parametrize("args, needle", [
    (["-b", "cplex"], "unknown backend 'cplex'"),
    (["--cross-check", "bounds"], "--cross-check must be"),
    (["--out", "c.json"], "--out and --plot need a certification backend"),
    (["--timeout", "-1"], "--timeout must be > 0"),
    (["--shards", "2"], "--shards needs a certification backend"),
    (["-b", "enumerate", "--shards", "0"], "--shards must be an integer >= 1"),
    (["-b", "enumerate", "--shards", "9", "--config", DATA / "enumerate_max_boxes_4.toml"], "shards=9 is more than"),
])
def test_usage_errors_exit_2(args, needle):
    r = run("verify", SAFE, SPEC, *args)
    assert r.exit_code == 2 and needle in r.stderr and "Traceback" not in r.output


def test_shards_spread_one_certification_with_the_same_certificate(tmp_path):
    docs = []
    for workers in ("1", "2"):
        out = tmp_path / f"w{workers}.json"
        r = run("verify", UNSAFE, SPEC, "-b", "enumerate", "--shards", "3", "--workers", workers, "--out", out, "-q")
        assert r.exit_code == 1, r.output  # violated
        docs.append(json.loads(out.read_text()))
    assert docs[0]["config"]["shards"] == docs[1]["config"]["shards"] == 3
    strip = [[{k: v for k, v in p.items() if k != "seconds"} for p in d["properties"]] for d in docs]
    assert strip[0] == strip[1]


def test_bad_inputs_exit_2_without_traceback(tmp_path):
    r = run("verify", SAFE, ROOT / "specs" / "playground.spec")
    assert r.exit_code == 2 and "d_s + d_c = 2 + 64 = 66" in r.stderr and "2 problems found" in r.stderr
    r = run("verify", tmp_path / "nope.onnx", SPEC)
    assert r.exit_code == 2 and "Traceback" not in r.output
    bad = tmp_path / "bad.toml"
    bad.write_text("[exact]\nsplit = 'widest'\n[nonsense]\nx = 1\n")
    r = run("verify", SAFE, SPEC, "--config", bad)
    assert r.exit_code == 2 and "unknown table [nonsense]" in r.stderr
    bad.write_text("[exact]\nsplitt = 'widest'\n")
    r = run("verify", SAFE, SPEC, "--config", bad)
    assert r.exit_code == 2 and "unknown key 'splitt'" in r.stderr and "did you mean 'split'" in r.stderr
    bad.write_text("[exact\n")
    r = run("verify", SAFE, SPEC, "--config", bad)
    assert r.exit_code == 2 and f"{bad}:1:" in r.stderr


def test_config_file_is_used_and_recorded(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text('[z3]\nrelu_encoding = "ite"\n[exact]\nsplit = "widest"\n')
    r = run("verify", SAFE, SPEC, "-b", "z3", "--config", cfg, "--json", tmp_path / "r.json", "-q")
    assert r.exit_code == 0, r.output
    assert json.loads((tmp_path / "r.json").read_text())["config"]["z3"]["relu_encoding"] == "ite"


def test_certify_backend_writes_certificate_and_plot(tmp_path):
    r = run("verify", UNSAFE, SPEC, "-b", "eprove", "--out", tmp_path / "cert.json", "--plot", tmp_path / "p.png",
            "--json", tmp_path / "r.json", "--timeout", "30")
    assert r.exit_code == 1, r.output
    assert (tmp_path / "cert.json").exists() and (tmp_path / "p.png").exists()
    doc = json.loads((tmp_path / "r.json").read_text())
    assert doc["status"] == "violated" and "certified_share" in doc
    assert not (tmp_path / "counterexamples").exists()  # only where asked (--cex-dir)


def test_vnnlib_instead_of_spec(vnncomp_dir):
    r = run("verify", vnncomp_dir / "test/onnx/test_small.onnx", vnncomp_dir / "test/vnnlib/test_small.vnnlib", "-b", "z3", "-q")
    assert r.exit_code == 0, r.output


def test_run_instance_sat_and_unsat(tmp_path, vnncomp_dir):
    res = tmp_path / "out" / "res.txt"
    r = run("run-instance", vnncomp_dir / "test/onnx/test_sat.onnx", vnncomp_dir / "test/vnnlib/test_prop.vnnlib", res,
            "--timeout", "60", "--json", tmp_path / "d.json")
    assert r.exit_code == 0, r.output
    lines = res.read_text().splitlines()
    assert lines[0] == "sat" and lines[1].startswith("((X_0 ") and lines[-1].endswith("))")
    assert sum(l.strip(" (").startswith("X_") for l in lines[1:]) == 5
    assert sum(l.strip(" (").startswith("Y_") for l in lines[1:]) == 5
    r = run("run-instance", vnncomp_dir / "test/onnx/test_nano.onnx", vnncomp_dir / "test/vnnlib/test_nano.vnnlib", res)
    assert r.exit_code == 0 and res.read_text() == "unsat\n"


def test_run_instance_bad_input_writes_error(tmp_path, vnncomp_dir):
    res = tmp_path / "res.txt"
    r = run("run-instance", tmp_path / "none.onnx", vnncomp_dir / "test/vnnlib/test_nano.vnnlib", res)
    assert r.exit_code == 2 and res.read_text() == "error\n" and "Traceback" not in r.output
    r = run("run-instance", vnncomp_dir / "test/onnx/test_sat.onnx", vnncomp_dir / "test/vnnlib/test_nano.vnnlib", res)
    assert r.exit_code == 2 and "inputs" in r.stderr


def test_verify_does_not_import_torch():
    code = ("import sys; from typer.testing import CliRunner; from fearl.cli.main import app; "
            f"r = CliRunner().invoke(app, ['verify', {str(SAFE)!r}, {str(SPEC)!r}, '-q']); "
            "assert r.exit_code == 0, r.output; "
            "bad = [m for m in ('torch', 'gymnasium', 'mujoco') if m in sys.modules]; assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


def test_semantics_float32_option(tmp_path):
    """issue 8 class 8: a float32 model whose two scores differ by 2^-26 holds in real arithmetic only
    (onnxruntime rounds them to a tie and its argmax picks the forbidden action A)."""
    from fearl.nn.onnx_io import save_onnx

    net = Network.from_layers([(np.array([[1.0], [0.0]]), np.zeros(2)),
                               (np.array([[1.0, 0.0], [1.0, 0.0]]), np.array([0.0, 2.0**-26]))])
    model = save_onnx(net, tmp_path / "tie.onnx")
    spec = tmp_path / "tie.spec"
    spec.write_text("(sensor s 0 1)\n(actions (A 0) (B 1))\n(property no_a (when (in s 0.5 1)) (forbid A))\n")
    r = run("verify", model, spec, "-q", "--json", tmp_path / "real.json")
    assert r.exit_code == 0, r.output
    assert json.loads((tmp_path / "real.json").read_text())["config"]["semantics"] == "real"
    r = run("verify", model, spec, "-q", "--semantics", "float32", "--json", tmp_path / "f32.json")
    assert r.exit_code in (1, 3), r.output
    doc = json.loads((tmp_path / "f32.json").read_text())
    assert doc["config"]["semantics"] == "float32"
    if doc["status"] == "violated":  # the witness is confirmed by onnxruntime, the deployment runtime
        box = doc["properties"][0]["boxes"][0]
        assert box["stats"]["witness_evaluated_by"] == "onnxruntime"
        y = box["counterexample"]["outputs"]
        assert y[0] >= y[1] and box["counterexample"]["action"] == 0
    r = run("verify", model, spec, "--semantics", "float16")
    assert r.exit_code == 2 and "semantics" in r.output
