"""Soundness audit of the VNN-COMP front end (fearl/vnncomp.py, ``fearl run-instance(s)``).

A VNN-LIB property is a disjunction of (input box, unsafe output polytopes);
``unsat`` must mean EVERY disjunct was proved.  Ground truth comes from tiny
hand-built networks whose answer is known in closed form and from onnxruntime
(the ``sat`` file is parsed back and replayed there, independently of
``fearl.pipeline.ort_check``).  Backends are faked per disjunct (by query name)
to inject sat / timeout / error / unknown / crashes / lies next to a proved
disjunct.
"""

from __future__ import annotations

import re
from fractions import Fraction as F
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest
from typer.testing import CliRunner

from fearl import vnncomp
from fearl.cli.main import app
from fearl.nn.network import Network
from fearl.nn.onnx_io import save_onnx
from fearl.spec.vnnlib import read_vnnlib
from fearl.result import EXACT, Counterexample, Result, Status

ATOL = 1e-4  # the VNN-COMP tolerance


# --------------------------------------------------------------------------- fixtures
def _identity_net() -> Network:
    """y0 = relu(x0) - relu(-x0) = x0 exactly."""
    return Network.from_layers([(np.array([[1.0], [-1.0]]), np.zeros(2)), (np.array([[1.0, -1.0]]), np.zeros(1))])


def _two_out_net() -> Network:
    """y = (x0 + x1, x0 - x1) exactly (through +/- ReLU pairs)."""
    W1 = np.array([[1.0, 0], [-1, 0], [0, 1], [0, -1]])
    W2 = np.array([[1.0, -1, 1, -1], [1, -1, -1, 1]])
    return Network.from_layers([(W1, np.zeros(4)), (W2, np.zeros(2))])


HEADER1 = "(declare-const X_0 Real)\n(declare-const Y_0 Real)\n"
# disjunct 0: x in [0,1], y = x <= -1 : impossible (unsat)
# disjunct 1: x in [2,3], y = x >= 3  : only at x = 3 (sat, on the boundary)
UNSAT_D = "(and (>= X_0 0) (<= X_0 1) (<= Y_0 -1))"
SAT_D = "(and (>= X_0 2) (<= X_0 3) (>= Y_0 3))"
UNSAT_D2 = "(and (>= X_0 5) (<= X_0 6) (<= Y_0 4))"
UNSAT_D3 = "(and (>= X_0 -3) (<= X_0 -2) (>= Y_0 -1))"


def _files(tmp_path: Path, body: str, net: Network | None = None, header: str = HEADER1):
    onnx = save_onnx(net or _identity_net(), tmp_path / "net.onnx")
    vnn = tmp_path / "prop.vnnlib"
    vnn.write_text(header + body)
    return onnx, vnn


def _parse_sat(text: str):
    """The VNN-COMP sat file -> ({X_i}, {Y_j}); an independent reader of the format."""
    lines = text.splitlines()
    assert lines[0].strip() == "sat"
    pairs = re.findall(r"\(\s*([XY])_(\d+)\s+([-+0-9.eEinfa]+)\s*\)", "\n".join(lines[1:]))
    xs = {int(i): float(v) for k, i, v in pairs if k == "X"}
    ys = {int(i): float(v) for k, i, v in pairs if k == "Y"}
    body = "\n".join(lines[1:]).strip()
    assert body.startswith("(") and body.endswith(")") and body.count("(") == body.count(")")
    return xs, ys


def _ort_eval(onnx: Path, x: np.ndarray) -> np.ndarray:
    sess = ort.InferenceSession(str(onnx), providers=["CPUExecutionProvider"])
    inp = sess.get_inputs()[0]
    return sess.run(None, {inp.name: x.astype(np.float32).reshape(1, -1)})[0].reshape(-1).astype(np.float64)


# --------------------------------------------------------------------------- real backends
@pytest.mark.parametrize("order", ["unsat_first", "sat_first"])
def test_one_sat_disjunct_makes_the_instance_sat_and_the_file_replays(tmp_path, order):
    body = f"(assert (or {UNSAT_D} {SAT_D}))\n" if order == "unsat_first" else f"(assert (or {SAT_D} {UNSAT_D}))\n"
    onnx, vnn = _files(tmp_path, body)
    out = tmp_path / "res.txt"
    res = vnncomp.run_instance(onnx, vnn, out, timeout=30)
    assert res.word == "sat"
    xs, ys = _parse_sat(out.read_text())
    assert sorted(xs) == [0] and sorted(ys) == [0]
    x = np.array([xs[0]])
    # in the SAT disjunct's box within tolerance, and the onnxruntime output in its unsafe set
    assert 2 - ATOL <= x[0] <= 3 + ATOL
    y = _ort_eval(onnx, x)
    assert y[0] >= 3 - ATOL
    assert abs(y[0] - ys[0]) <= ATOL  # the written Y is what onnxruntime computes


def test_all_disjuncts_unsat_is_unsat(tmp_path):
    onnx, vnn = _files(tmp_path, f"(assert (or {UNSAT_D} {UNSAT_D2}))\n")
    res = vnncomp.solve_instance(onnx, vnn, timeout=30)
    assert res.word == "unsat"
    assert len(res.results) == 2 and all(r.status is Status.HOLDS for r in res.results)


def test_sat_witness_on_two_outputs_replays(tmp_path):
    # y0 = x0 + x1 >= 1.9 and y1 = x0 - x1 <= -0.9 over [0,1]^2: only near x = (0.5.., 1) e.g. (0.5,1.4)?
    # over [0,1]^2: y0 >= 1.9 needs x0+x1 >= 1.9; y1 <= -0.9 needs x1 - x0 >= 0.9 -> x1 >= 1.4 impossible: unsat.
    # Second disjunct: y0 >= 1.5 and y1 <= -0.4 -> e.g. x = (0.55, 1): sat.
    header = "(declare-const X_0 Real)\n(declare-const X_1 Real)\n(declare-const Y_0 Real)\n(declare-const Y_1 Real)\n"
    box = "(>= X_0 0) (<= X_0 1) (>= X_1 0) (<= X_1 1)"
    body = (f"(assert (or (and {box} (>= Y_0 1.9) (<= Y_1 -0.9)) (and {box} (>= Y_0 1.5) (<= Y_1 -0.4))))\n")
    onnx, vnn = _files(tmp_path, body, _two_out_net(), header)
    out = tmp_path / "res.txt"
    res = vnncomp.run_instance(onnx, vnn, out, timeout=30)
    assert res.word == "sat"
    xs, ys = _parse_sat(out.read_text())
    x = np.array([xs[0], xs[1]])
    assert np.all(x >= -ATOL) and np.all(x <= 1 + ATOL)
    y = _ort_eval(onnx, x)
    assert y[0] >= 1.5 - ATOL and y[1] <= -0.4 + ATOL
    # the witness lands in the second (sat) polytope, not the infeasible first one
    assert not (y[0] >= 1.9 + ATOL and y[1] <= -0.9 - ATOL)


def test_tiny_timeout_is_never_unsat(tmp_path):
    onnx, vnn = _files(tmp_path, f"(assert (or {UNSAT_D} {UNSAT_D2}))\n")
    for t in (1e-9, 1e-6, 1e-3):
        res = vnncomp.solve_instance(onnx, vnn, timeout=t)
        assert res.word != "unsat" or len(res.results) == 2 and all(r.status is Status.HOLDS for r in res.results)
        assert res.word != "sat"


def test_tiny_timeout_scale_in_a_sweep_is_never_unsat_for_a_sat_instance(tmp_path):
    onnx, vnn = _files(tmp_path, f"(assert (or {UNSAT_D} {SAT_D}))\n")
    csv = tmp_path / "instances.csv"
    csv.write_text(f"{onnx.name},{vnn.name},10\n")
    for scale in (1e-12, 1e-6, 1.0):
        rows = vnncomp.solve_instances(vnncomp.read_instances_csv(csv), timeout_scale=scale)
        assert rows[0][1].word != "unsat"


# --------------------------------------------------------------------------- fault injection
def _fake_backend(monkeypatch, per_disjunct):
    """Make every backend decide disjunct i with ``per_disjunct[i](net, q)``."""
    def get_backend(name):
        def decide(net, q, *, config=None, deadline=None, seed=0):
            i = int(q.name.split()[-1])
            return per_disjunct[i](net, q)
        return decide
    monkeypatch.setattr(vnncomp.registry, "get_backend", get_backend)


def _holds(net, q):
    return Result(Status.HOLDS, guarantee=EXACT, backend="fake", name=q.name)


def _status(st):
    return lambda net, q: Result(st, backend="fake", name=q.name, reason=f"fake {st.value}")


def _raises(net, q):
    raise RuntimeError("backend crashed")


def _not_a_result(net, q):
    return "unsat"


def _none(net, q):
    return None


def _bogus_witness_outside(net, q):
    x = q.box.hi + 10.0  # outside the input box
    y = net(x)
    return Result(Status.VIOLATED, backend="fake", name=q.name,
                  counterexample=Counterexample(x=x, outputs=np.atleast_1d(y)))


def _bogus_witness_safe(net, q):
    x = q.box.lo.copy()  # in the box but its output is safe
    y = net(x)
    return Result(Status.VIOLATED, backend="fake", name=q.name,
                  counterexample=Counterexample(x=x, outputs=np.atleast_1d(y)))


def _nan_witness(net, q):
    x = np.full_like(q.box.lo, np.nan)
    return Result(Status.VIOLATED, backend="fake", name=q.name,
                  counterexample=Counterexample(x=x, outputs=np.full(1, np.nan)))


BAD = {"nan_witness": _nan_witness, "timeout": _status(Status.TIMEOUT), "error": _status(Status.ERROR), "unknown": _status(Status.UNKNOWN),
       "raises": _raises, "not_a_result": _not_a_result, "none": _none,
       "witness_outside_box": _bogus_witness_outside, "witness_safe": _bogus_witness_safe}


@pytest.mark.parametrize("bad", sorted(BAD))
@pytest.mark.parametrize("position", [0, 1, 2])
def test_one_undecided_disjunct_is_never_unsat(tmp_path, monkeypatch, bad, position):
    onnx, vnn = _files(tmp_path, f"(assert (or {UNSAT_D} {UNSAT_D2} {UNSAT_D3}))\n")
    assert len(read_vnnlib(vnn).disjuncts) == 3
    per = [_holds, _holds, _holds]
    per[position] = BAD[bad]
    _fake_backend(monkeypatch, per)
    out = tmp_path / "res.txt"
    res = vnncomp.run_instance(onnx, vnn, out, timeout=30)
    assert res.word not in ("unsat", "sat"), (bad, position, res.word, res.reason)
    assert out.read_text().strip() not in ("unsat", "sat")
    assert res.to_json()["result"] == res.word


def test_a_lying_sat_witness_does_not_stop_the_search_for_a_real_one(tmp_path, monkeypatch):
    # disjunct 0: fake sat with a safe witness (must be discarded); disjunct 1: really sat
    onnx, vnn = _files(tmp_path, f"(assert (or {UNSAT_D} {SAT_D}))\n")
    from fearl.solvers import registry as reg
    real = reg.get_backend("exact")
    _fake_backend(monkeypatch, [_bogus_witness_safe, lambda net, q: real(net, q)])
    res = vnncomp.solve_instance(onnx, vnn, timeout=30)
    assert res.word == "sat"
    assert 2 - ATOL <= res.x[0] <= 3 + ATOL


def test_timeout_before_a_disjunct_is_timeout_not_unsat(tmp_path, monkeypatch):
    onnx, vnn = _files(tmp_path, f"(assert (or {UNSAT_D} {UNSAT_D2} {UNSAT_D3}))\n")
    import time

    def slow_holds(net, q):
        time.sleep(0.3)
        return _holds(net, q)
    _fake_backend(monkeypatch, [slow_holds, _holds, _holds])
    res = vnncomp.solve_instance(onnx, vnn, timeout=0.2)
    assert res.word == "timeout"


def test_sweep_worker_raising_is_an_error_row(tmp_path, monkeypatch):
    onnx, vnn = _files(tmp_path, f"(assert (or {UNSAT_D} {UNSAT_D2}))\n")
    csv = tmp_path / "instances.csv"
    csv.write_text(f"{onnx.name},{vnn.name},10\n{onnx.name},{vnn.name},10\n")

    def boom(*a, **k):
        raise RuntimeError("solve_instance crashed")
    monkeypatch.setattr(vnncomp, "solve_instance", boom)
    rows = vnncomp.solve_instances(vnncomp.read_instances_csv(csv), results_dir=tmp_path / "res")
    assert [r.word for _, r in rows] == ["error", "error"]
    for f in sorted((tmp_path / "res").iterdir()):
        assert f.read_text().strip() == "error"


# --------------------------------------------------------------------------- bad files
def _corrupt_instances(tmp_path):
    onnx, vnn = _files(tmp_path, f"(assert (or {UNSAT_D} {UNSAT_D2}))\n")
    (tmp_path / "bad.onnx").write_bytes(b"\x08\x07garbage" * 10)
    (tmp_path / "bad.vnnlib").write_text(HEADER1 + "(assert (or (and (>= X_0 0) (<= X_0 1) (<= Y_0 -1)\n")
    (tmp_path / "wrongdim.vnnlib").write_text(
        "(declare-const X_0 Real)\n(declare-const X_1 Real)\n(declare-const Y_0 Real)\n"
        "(assert (<= X_0 1))\n(assert (>= X_0 0))\n(assert (<= X_1 1))\n(assert (>= X_1 0))\n(assert (<= Y_0 -5))\n")
    csv = tmp_path / "instances.csv"
    csv.write_text(f"bad.onnx,{vnn.name},10\n{onnx.name},bad.vnnlib,10\n{onnx.name},wrongdim.vnnlib,10\n"
                   f"{onnx.name},{vnn.name},10\n")
    return csv


def test_files_that_fail_to_load_are_error_rows_and_files(tmp_path):
    csv = _corrupt_instances(tmp_path)
    rows = vnncomp.solve_instances(vnncomp.read_instances_csv(csv), results_dir=tmp_path / "res")
    assert [r.word for _, r in rows] == ["error", "error", "error", "unsat"]
    out = vnncomp.write_results_csv(tmp_path / "results.csv", rows)
    import csv as _csv
    got = list(_csv.reader(out.read_text().splitlines()))
    assert tuple(got[0]) == vnncomp.RESULTS_CSV_HEADER
    assert [g[3] for g in got[1:]] == ["error", "error", "error", "unsat"]
    assert all(len(g) == len(vnncomp.RESULTS_CSV_HEADER) for g in got)
    words = {f.name.split("_")[0]: f.read_text().strip() for f in (tmp_path / "res").iterdir()}
    assert words == {"1": "error", "2": "error", "3": "error", "4": "unsat"}


@pytest.mark.parametrize("which", ["bad.onnx", "bad.vnnlib", "wrongdim.vnnlib"])
def test_cli_run_instance_bad_input_writes_error_not_unsat(tmp_path, which):
    _corrupt_instances(tmp_path)
    onnx = tmp_path / ("bad.onnx" if which == "bad.onnx" else "net.onnx")
    vnn = tmp_path / (which if which.endswith(".vnnlib") else "prop.vnnlib")
    out = tmp_path / "result.txt"
    out.write_text("unsat\n")  # a stale answer from an earlier run
    r = CliRunner().invoke(app, ["run-instance", str(onnx), str(vnn), str(out), "--timeout", "10"])
    assert r.exit_code != 0
    assert not out.exists() or out.read_text().strip() == "error"


def test_cli_run_instance_sat_file_replays(tmp_path):
    onnx, vnn = _files(tmp_path, f"(assert (or {UNSAT_D} {SAT_D}))\n")
    out = tmp_path / "result.txt"
    r = CliRunner().invoke(app, ["run-instance", str(onnx), str(vnn), str(out), "--timeout", "30"])
    assert r.exit_code == 0, r.output
    xs, ys = _parse_sat(out.read_text())
    y = _ort_eval(onnx, np.array([xs[0]]))
    assert 2 - ATOL <= xs[0] <= 3 + ATOL and y[0] >= 3 - ATOL


def test_format_result_only_unsat_for_holds():
    for st in Status:
        if st is Status.VIOLATED:
            continue
        text = vnncomp.format_result(vnncomp.InstanceResult(st))
        assert (text.strip() == "unsat") == (st is Status.HOLDS)


# --------------------------------------------------------------------------- ground truth, several VNN-LIB shapes
#: (body, answer) on y = x; the answer is known in closed form.
SHAPES = [
    # a top-level output disjunction crossed with an input disjunction: 4 disjuncts, only (x in [2,3], y >= 3) sat
    ("(assert (or (and (>= X_0 0) (<= X_0 1)) (and (>= X_0 2) (<= X_0 3))))\n(assert (or (<= Y_0 -1) (>= Y_0 3)))\n",
     "sat"),
    ("(assert (or (and (>= X_0 0) (<= X_0 1)) (and (>= X_0 2) (<= X_0 3))))\n(assert (or (<= Y_0 -1) (>= Y_0 3.01)))\n",
     "unsat"),
    # the same input box twice with different output sets (merged per box): one is sat at x = 1
    (f"(assert (or (and (>= X_0 0) (<= X_0 1) (<= Y_0 -1)) (and (>= X_0 0) (<= X_0 1) (>= Y_0 1))))\n", "sat"),
    # an output conjunction that is empty on the box, and a thin sat sliver at the end of a wide box
    ("(assert (>= X_0 -5))\n(assert (<= X_0 5))\n(assert (>= Y_0 4.9999))\n", "sat"),
    ("(assert (>= X_0 -5))\n(assert (<= X_0 5))\n(assert (>= Y_0 5.001))\n", "unsat"),
    # equality-like sliver: y = x in [0.3, 0.3] exactly
    ("(assert (>= X_0 0))\n(assert (<= X_0 1))\n(assert (>= Y_0 0.3))\n(assert (<= Y_0 0.3))\n", "sat"),
]


@pytest.mark.parametrize("k", range(len(SHAPES)))
def test_vnnlib_shapes_match_closed_form(tmp_path, k):
    body, want = SHAPES[k]
    onnx, vnn = _files(tmp_path, body)
    out = tmp_path / "r.txt"
    res = vnncomp.run_instance(onnx, vnn, out, timeout=30)
    assert res.word == want, (body, res.word, res.reason)
    if want == "sat":
        xs, _ = _parse_sat(out.read_text())
        inst = read_vnnlib(vnn)
        y = _ort_eval(onnx, np.array([xs[0]]))
        hit = any(b.lo[0] - ATOL <= xs[0] <= b.hi[0] + ATOL and any(p.contains(y, ATOL) for p in polys)
                  for b, polys in inst.disjuncts)
        assert hit


# fixed this round: this test failed on the code before the fix
@pytest.mark.parametrize("args", [["--timeout", "0"], ["--timeout", "nan"], ["--seed", "-1"]],
                         ids=["timeout0", "timeout_nan", "seed_neg"])
def test_cli_usage_error_never_leaves_a_stale_unsat_behind(tmp_path, args):
    onnx, vnn = _files(tmp_path, f"(assert (or {UNSAT_D} {SAT_D}))\n")  # really sat
    out = tmp_path / "result.txt"
    out.write_text("unsat\n")  # an earlier run's answer (e.g. of another instance)
    r = CliRunner().invoke(app, ["run-instance", str(onnx), str(vnn), str(out), *args])
    assert r.exit_code == 2
    assert not out.exists() or out.read_text().strip() != "unsat"


@pytest.mark.parametrize("k", range(len(SHAPES)))
@pytest.mark.parametrize("backend", ["exact", "milp"])
def test_verify_on_a_vnnlib_file_agrees_with_closed_form(tmp_path, k, backend):
    """``fearl verify MODEL.onnx PROP.vnnlib`` lowers the disjuncts to boxes: the same closed-form answers."""
    from fearl.api import verify

    body, want = SHAPES[k]
    onnx, vnn = _files(tmp_path, body)
    rep = verify(onnx, vnn, backend, timeout=30)
    assert rep.status.value == {"sat": "violated", "unsat": "holds"}[want], (body, rep.status)
    for p in rep.properties:
        if p.counterexample is not None:
            y = _ort_eval(onnx, np.asarray(p.counterexample.x))
            assert any(b.lo[0] - ATOL <= p.counterexample.x[0] <= b.hi[0] + ATOL and
                       any(pp.contains(y, ATOL) for pp in polys) for b, polys in read_vnnlib(vnn).disjuncts)


# fixed this round: this test failed on the code before the fix
def test_interrupted_sweep_never_leaves_a_stale_unsat_result_file(tmp_path, monkeypatch):
    # run 1: both instances unsat, files written
    onnx, vnn = _files(tmp_path, f"(assert (or {UNSAT_D} {UNSAT_D2}))\n")
    csv = tmp_path / "instances.csv"
    csv.write_text(f"{onnx.name},{vnn.name},10\n{onnx.name},{vnn.name},10\n")
    res_dir = tmp_path / "res"
    vnncomp.solve_instances(vnncomp.read_instances_csv(csv), results_dir=res_dir)
    assert sorted(f.read_text().strip() for f in res_dir.iterdir()) == ["unsat", "unsat"]
    # the property file changes (now sat), and run 2 is interrupted during its second instance
    vnn.write_text(HEADER1 + f"(assert (or {UNSAT_D} {SAT_D}))\n")
    real = vnncomp.solve_instance
    calls = []

    def interrupted(*a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*a, **k)
    monkeypatch.setattr(vnncomp, "solve_instance", interrupted)
    with pytest.raises(KeyboardInterrupt):
        vnncomp.solve_instances(vnncomp.read_instances_csv(csv), results_dir=res_dir)
    words = {f.name: f.read_text().split()[0] for f in res_dir.iterdir()}
    assert words[next(n for n in words if n.startswith("1_"))] == "sat"
    # the second instance (really sat) was never decided in this run: its file must not say unsat
    assert all(w != "unsat" for w in words.values()), words


# --------------------------------------------------------------------------- exact ground truth on random 1-D nets
def _rand_net_1d(seed: int, hidden: int = 6):
    """A 1-hidden-layer net with float32-representable weights (what the float32 ONNX stores)."""
    rng = np.random.default_rng(seed)
    f32 = lambda a: np.asarray(a, dtype=np.float32).astype(np.float64)  # noqa: E731
    W1, b1 = f32(rng.normal(size=(hidden, 1))), f32(rng.normal(scale=0.5, size=hidden))
    W2, b2 = f32(rng.normal(size=(1, hidden))), f32(rng.normal(scale=0.1, size=1))
    return Network.from_layers([(W1, b1), (W2, b2)]), (W1, b1, W2, b2)


def _exact_extrema(params, lo: float, hi: float):
    """max and min of the piecewise-linear net over [lo, hi], in exact rationals (breakpoints + ends)."""
    W1, b1, W2, b2 = params
    cands = {F(lo), F(hi)}
    for w, b in zip(W1[:, 0], b1):
        if w != 0:
            t = -F(float(b)) / F(float(w))
            if F(lo) < t < F(hi):
                cands.add(t)

    def f(x):
        h = [max(F(float(w)) * x + F(float(b)), F(0)) for w, b in zip(W1[:, 0], b1)]
        return sum((F(float(v)) * hj for v, hj in zip(W2[0], h)), F(float(b2[0])))
    vals = [f(x) for x in cands]
    return max(vals), min(vals)


@pytest.mark.parametrize("seed", range(12))
def test_random_1d_instances_match_exact_rational_ground_truth(tmp_path, seed):
    net, params = _rand_net_1d(seed)
    rng = np.random.default_rng(1000 + seed)
    boxes = []
    for _ in range(3):
        a = float(np.round(rng.uniform(-2, 1), 3))
        boxes.append((a, float(np.round(a + rng.uniform(0.1, 1.5), 3))))
    # thresholds just above the exact max of every box (unsat) -- then one box's just below its max (sat)
    gap = [F(1, 10**3), F(1, 10**5)][seed % 2]
    ex = [_exact_extrema(params, a, b) for a, b in boxes]
    sat_box = seed % 3

    def body(make_sat: bool) -> str:
        ds = []
        for i, ((a, b), (mx, _)) in enumerate(zip(boxes, ex)):
            c = mx - gap if (make_sat and i == sat_box) else mx + gap
            ds.append(f"(and (>= X_0 {a!r}) (<= X_0 {b!r}) (>= Y_0 {float(c)!r}))")
        return f"(assert (or {' '.join(ds)}))\n"

    for make_sat in (False, True):
        sub = tmp_path / ("sat" if make_sat else "unsat")
        sub.mkdir()
        onnx, vnn = _files(sub, body(make_sat), net)
        # the float threshold keeps the exact answer (the gap dwarfs the decimal rounding)
        res = vnncomp.run_instance(onnx, vnn, sub / "r.txt", timeout=30)
        if make_sat:
            assert res.word != "unsat", (seed, res.reason)
            assert res.word == "sat", (seed, res.word, res.reason)
            xs, _ = _parse_sat((sub / "r.txt").read_text())
            (a, b), (mx, _) = boxes[sat_box], ex[sat_box]
            y = _ort_eval(onnx, np.array([xs[0]]))
            assert any(a2 - ATOL <= xs[0] <= b2 + ATOL for a2, b2 in boxes)
            assert y[0] >= float(mx - gap) - ATOL
        else:
            assert res.word == "unsat", (seed, res.word, res.reason)
