"""Real external check: VNN-COMP instances with ground truth (tests/conftest.py fixture ``vnncomp_dir``).

Every instance the exact backend finishes must match ground_truth.csv, and
every ``sat`` witness written to the result file must pass an independent
onnxruntime check against the VNN-LIB property (VNN-COMP tolerance 1e-4).
Fast instances (well under a couple of seconds each here) run by default;
more are ``slow``; the full sweep is benchmarks/bench_vnncomp.py.
"""

from __future__ import annotations

import csv
import re

import numpy as np
import pytest

from fearl.result import Status
from fearl.vnncomp import VNNCOMP_ATOL, InstanceResult, OrtModel, format_result, run_instance, solve_instance

FAST = [
    ("test/onnx/test_nano.onnx", "test/vnnlib/test_nano.vnnlib"),
    ("test/onnx/test_tiny.onnx", "test/vnnlib/test_tiny.vnnlib"),
    ("test/onnx/test_small.onnx", "test/vnnlib/test_small.vnnlib"),
    ("test/onnx/test_sat.onnx", "test/vnnlib/test_prop.vnnlib"),
    ("test/onnx/test_unsat.onnx", "test/vnnlib/test_prop.vnnlib"),
    ("rl_benchmarks/onnx/cartpole.onnx", "rl_benchmarks/vnnlib/cartpole_case_unsafe_36.vnnlib"),
    ("rl_benchmarks/onnx/cartpole.onnx", "rl_benchmarks/vnnlib/cartpole_case_safe_76.vnnlib"),
    ("rl_benchmarks/onnx/cartpole.onnx", "rl_benchmarks/vnnlib/cartpole_case_unsafe_4.vnnlib"),
    ("rl_benchmarks/onnx/lunarlander.onnx", "rl_benchmarks/vnnlib/lunarlander_case_safe_8.vnnlib"),
    ("rl_benchmarks/onnx/lunarlander.onnx", "rl_benchmarks/vnnlib/lunarlander_case_safe_74.vnnlib"),
    ("safenlp/onnx/medical/perturbations_0.onnx", "safenlp/vnnlib/medical/hyperrectangle_2652.vnnlib"),
    ("safenlp/onnx/medical/perturbations_0.onnx", "safenlp/vnnlib/medical/hyperrectangle_1590.vnnlib"),
    ("tllverifybench/onnx/tllBench_n=2_N=M=8_m=1_instance_0_0.onnx", "tllverifybench/vnnlib/property_N=8_0.vnnlib"),
    ("tllverifybench/onnx/tllBench_n=2_N=M=8_m=1_instance_0_1.onnx", "tllverifybench/vnnlib/property_N=8_1.vnnlib"),
    ("acasxu/onnx/ACASXU_run2a_1_7_batch_2000.onnx", "acasxu/vnnlib/prop_3.vnnlib"),
    ("acasxu/onnx/ACASXU_run2a_3_5_batch_2000.onnx", "acasxu/vnnlib/prop_4.vnnlib"),
    ("reach_prob_density/onnx/vdp.onnx", "reach_prob_density/vnnlib/vdp_11.vnnlib"),
]
SLOW = [
    ("acasxu/onnx/ACASXU_run2a_1_1_batch_2000.onnx", "acasxu/vnnlib/prop_1.vnnlib"),
    ("reach_prob_density/onnx/vdp.onnx", "reach_prob_density/vnnlib/vdp_3.vnnlib"),
    ("reach_prob_density/onnx/vdp.onnx", "reach_prob_density/vnnlib/vdp_10.vnnlib"),
    ("reach_prob_density/onnx/vdp.onnx", "reach_prob_density/vnnlib/vdp_9.vnnlib"),
    ("acasxu/onnx/ACASXU_run2a_4_2_batch_2000.onnx", "acasxu/vnnlib/prop_3.vnnlib"),
    ("acasxu/onnx/ACASXU_run2a_1_1_batch_2000.onnx", "acasxu/vnnlib/prop_3.vnnlib"),
]


@pytest.fixture(scope="module")
def truth(vnncomp_dir):
    with open(vnncomp_dir / "ground_truth.csv", newline="") as f:
        return {(r["onnx"], r["vnnlib"]): r["expected"] for r in csv.DictReader(f)}


def parse_result_file(text: str, n_in: int, n_out: int):
    word = text.split("\n", 1)[0].strip()
    if word != "sat":
        return word, None, None
    vals = dict(re.findall(r"\(\s*([XY]_\d+)\s+(\S+?)\s*\)", text))
    x = np.array([float(vals[f"X_{i}"]) for i in range(n_in)])
    y = np.array([float(vals[f"Y_{j}"]) for j in range(n_out)])
    return word, x, y


def check_instance(vnncomp_dir, truth, onnx, vnnlib, tmp_path, timeout):
    from fearl.spec.vnnlib import read_vnnlib

    expected = truth[(onnx, vnnlib)]
    res_file = tmp_path / "result.txt"
    res = run_instance(vnncomp_dir / onnx, vnncomp_dir / vnnlib, res_file, timeout=timeout)
    if res.status in (Status.TIMEOUT, Status.UNKNOWN):
        pytest.fail(f"{onnx} {vnnlib}: not decided in {timeout} s ({res.word}: {res.reason})")
    assert res.word == expected, f"{onnx} {vnnlib}: got {res.word}, ground truth {expected}"
    inst = read_vnnlib(vnncomp_dir / vnnlib)
    word, x, y = parse_result_file(res_file.read_text(), inst.n_inputs, inst.n_outputs)
    assert word == expected
    if word == "sat":  # independent re-check of the written witness, as the VNN-COMP scorer does
        y_ort = OrtModel(vnncomp_dir / onnx)(x)
        np.testing.assert_allclose(y, y_ort, atol=VNNCOMP_ATOL, rtol=0)
        assert inst.is_violated_by(x, y_ort, tol=VNNCOMP_ATOL)


@pytest.mark.parametrize("onnx, vnnlib", FAST, ids=[f"{a.split('/')[-1]}:{b.split('/')[-1]}" for a, b in FAST])
def test_fast_instances_match_ground_truth(vnncomp_dir, truth, onnx, vnnlib, tmp_path):
    check_instance(vnncomp_dir, truth, onnx, vnnlib, tmp_path, timeout=20)


@pytest.mark.slow
@pytest.mark.parametrize("onnx, vnnlib", SLOW, ids=[f"{a.split('/')[-1]}:{b.split('/')[-1]}" for a, b in SLOW])
def test_slow_instances_match_ground_truth(vnncomp_dir, truth, onnx, vnnlib, tmp_path):
    check_instance(vnncomp_dir, truth, onnx, vnnlib, tmp_path, timeout=120)


def test_z3_agrees_on_the_tiny_test_nets(vnncomp_dir, truth):
    for onnx, vnnlib in FAST[:3]:
        res = solve_instance(vnncomp_dir / onnx, vnncomp_dir / vnnlib, backend="z3", timeout=20)
        assert res.word == truth[(onnx, vnnlib)]


def test_witness_failing_onnxruntime_is_unknown(vnncomp_dir, monkeypatch):
    import fearl.vnncomp as v

    monkeypatch.setattr(v, "ort_check", lambda *a, **k: (None, "forced mismatch"))
    res = solve_instance(vnncomp_dir / "test/onnx/test_sat.onnx", vnncomp_dir / "test/vnnlib/test_prop.vnnlib",
                         timeout=20)
    assert res.status is Status.UNKNOWN and "forced mismatch" in res.reason
    assert format_result(res) == "unknown\n"


def test_result_file_format():
    res = InstanceResult(Status.VIOLATED, x=np.array([0.5, -1.0]), y=np.array([2.0]))
    assert format_result(res) == "sat\n((X_0 0.5)\n (X_1 -1.0)\n (Y_0 2.0))\n"
    for st, word in ((Status.HOLDS, "unsat"), (Status.TIMEOUT, "timeout"), (Status.ERROR, "error")):
        assert format_result(InstanceResult(st)) == word + "\n"


def test_timeout_is_reported(vnncomp_dir):
    res = solve_instance(vnncomp_dir / "acasxu/onnx/ACASXU_run2a_4_2_batch_2000.onnx",
                         vnncomp_dir / "acasxu/vnnlib/prop_2.vnnlib", timeout=1.0)
    assert res.status is Status.TIMEOUT and res.seconds < 5.0


@pytest.mark.slow
def test_seeded_sample_has_no_wrong_answer(vnncomp_dir, truth):
    """3 instances per family (seed 0): a timeout is allowed, a wrong answer never."""
    by: dict[str, list] = {}
    for (onnx, vnnlib) in sorted(truth):
        by.setdefault(onnx.split("/")[0], []).append((onnx, vnnlib))
    rng = np.random.default_rng(0)
    for fam, items in sorted(by.items()):
        for i in rng.choice(len(items), size=min(3, len(items)), replace=False):
            onnx, vnnlib = items[i]
            res = solve_instance(vnncomp_dir / onnx, vnncomp_dir / vnnlib, timeout=30)
            if res.word in ("sat", "unsat"):
                assert res.word == truth[(onnx, vnnlib)], f"{onnx} {vnnlib}"
