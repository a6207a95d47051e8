"""fearl.verify / fearl.api: loading, dims, lowering, timeouts, cross-check, report JSON."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest

import fearl
from fearl.api import VerificationReport, lower_queries, verify
from fearl.pipeline import reconcile, safe_decide
from fearl.report import exit_code
from fearl.box import Box
from fearl.errors import ConfigError, ErrorList, NetworkError, VerificationError
from fearl.nn.network import Network
from fearl.result import EXACT, Counterexample, Result, Status
from fearl.solvers.query import Query
from fearl.spec.property import Property, Spec, UnsafeSet

DATA = Path(__file__).parent / "data"
SAFE, UNSAFE, SPEC = DATA / "tiny_safe.onnx", DATA / "tiny_unsafe.onnx", DATA / "tiny.spec"


def _spec(n_sensors=1, d_c=1, n_actions=2, boxes=((0.5, 1.0),), forbid=(0,), name="p") -> Spec:
    props = (Property(name, tuple(Box([lo] * n_sensors, [hi] * n_sensors) for lo, hi in boxes),
                      Box(-np.ones(d_c), np.ones(d_c)), UnsafeSet.from_forbidden_actions(forbid, n_actions)),)
    return Spec(tuple(f"s{i}" for i in range(n_sensors)), Box(np.zeros(n_sensors), np.ones(n_sensors)),
                Box(-np.ones(d_c), np.ones(d_c)), tuple(f"a{i}" for i in range(n_actions)), True, props,
                digest="test")


def _z_net():
    """(s, z): y0 = 4 relu(z - 0.5) - s, y1 = 0 -> action 0 wins iff z >= 0.5 + s / 4."""
    return Network.from_layers([(np.array([[0.0, 1.0], [1.0, 0.0]]), np.array([-0.5, 0.0])),
                                (np.array([[4.0, -1.0], [0.0, 0.0]]), np.zeros(2))])


def test_paths_and_expected_answers():
    r = fearl.verify(SAFE, SPEC)
    assert isinstance(r, VerificationReport) and r.status is Status.HOLDS and exit_code(r.status) == 0
    assert [p.status for p in r.properties] == [Status.HOLDS, Status.HOLDS]
    assert all(p.guarantee.kind.value == "exact" for p in r.properties)
    r = fearl.verify(str(UNSAFE), str(SPEC), backend="milp")
    assert r.status is Status.VIOLATED and exit_code(r.status) == 1
    edges = r.property("p_edges")
    assert [b.result.status for b in edges.boxes] == [Status.HOLDS, Status.VIOLATED]  # combine over boxes
    assert edges.status is Status.VIOLATED and edges.counterexample.s[1] >= 0.9


def test_objects_and_z_dependence():
    spec = _spec()
    r = verify(_z_net(), spec, backend="z3")
    p = r.properties[0]
    assert p.status is Status.VIOLATED
    s, z = p.counterexample.s[0], p.counterexample.z[0]
    assert 0.5 <= s <= 1 and z >= 0.5 + s / 4 - 1e-12  # only some z are unsafe: for-all-z fails


def test_dims_mismatch_lists_every_problem():
    with pytest.raises(ErrorList) as ei:
        verify(Network.random([3, 4, 3]), _spec())
    msgs = str(ei.value)
    assert "3 inputs" in msgs and "d_s + d_c = 1 + 1 = 2" in msgs and "3 outputs" in msgs
    assert all(isinstance(e, VerificationError) for e in ei.value.errors)
    with pytest.raises(VerificationError, match="inputs"):
        verify(Network.random([3, 4, 2]), _spec())


def test_usage_errors():
    with pytest.raises(ConfigError, match="known backends: exact, milp, z3, bounds"):
        verify(_z_net(), _spec(), backend="cplex")
    with pytest.raises(ConfigError, match="unknown keyword"):
        verify(_z_net(), _spec(), colour="red")
    with pytest.raises(ConfigError, match="unknown key"):
        verify(_z_net(), _spec(), backend="z3", config={"relu": "ite"})
    with pytest.raises(ConfigError, match="cross-check"):
        verify(_z_net(), _spec(), cross_check="gurobi")
    with pytest.raises(ConfigError, match="timeout"):
        verify(_z_net(), _spec(), timeout=0)
    with pytest.raises(NetworkError):
        verify(DATA / "missing.onnx", SPEC)
    with pytest.raises(VerificationError, match="model must be"):
        verify(42, SPEC)


def test_lowering_one_query_per_box():
    spec = _spec(boxes=((0.0, 0.1), (0.9, 1.0)))
    qs = lower_queries(spec.properties[0])
    assert [q.name for q in qs] == ["p[0]", "p[1]"]
    assert qs[1].box == Box([0.9, -1.0], [1.0, 1.0]) and qs[1].d_s == 1


def test_safe_decide_contract():
    net, q = _z_net(), Query(Box([0.5, -1.0], [1.0, 1.0]), UnsafeSet.from_forbidden_actions([0], 2), d_s=1)

    def crash(*a, **k):
        raise RuntimeError("solver segfault")

    r = safe_decide(crash, "x", net, q)
    assert r.status is Status.ERROR and "solver segfault" in r.reason

    def liar(net, query, **k):  # claims a witness that is not one
        x = np.array([0.5, -1.0])
        return Result(Status.VIOLATED, backend="liar", counterexample=Counterexample(x=x, outputs=net.forward(x)))

    r = safe_decide(liar, "liar", net, q)
    assert r.status is Status.UNKNOWN and "re-replay" in r.reason
    assert safe_decide(lambda *a, **k: "holds", "bad", net, q).status is Status.ERROR


def test_reconcile_flags_disagreement():
    x = np.array([1.0, 1.0])
    cex = Counterexample(x=x, outputs=np.array([1.0, 0.0]))
    holds = Result(Status.HOLDS, guarantee=EXACT, backend="exact")
    viol = Result(Status.VIOLATED, backend="z3", counterexample=cex)
    r = reconcile(holds, viol)
    assert r.status is Status.ERROR and "exact says holds" in r.reason and "z3 says violated" in r.reason
    assert reconcile(holds, Result(Status.TIMEOUT, backend="z3")) is holds
    assert reconcile(viol, Result(Status.VIOLATED, backend="milp", counterexample=cex)) is viol


def test_cross_check_runs_and_agrees():
    r = verify(UNSAFE, SPEC, backend="exact", cross_check="z3")
    assert r.status is Status.VIOLATED and r.cross_check == "z3"
    for p in r.properties:
        for b in p.boxes:
            assert b.cross_check is not None and b.cross_check.backend == "z3"
            assert b.cross_check.status is b.result.status
    doc = r.to_json()
    assert doc["config"]["cross_check.z3"]["relu_encoding"] == "disjunction"


def test_global_timeout_reports_timeout():
    net = Network.random([27, 32, 32, 3], seed=1)
    spec = _spec(n_sensors=11, d_c=16, n_actions=3, boxes=((0.0, 1.0), (0.0, 0.5), (0.5, 1.0)))
    t = time.perf_counter()
    r = verify(net, spec, backend="z3", timeout=0.6, config={"presample": 0})
    assert time.perf_counter() - t < 4.0
    assert r.status in (Status.TIMEOUT, Status.VIOLATED, Status.HOLDS)
    assert r.status is Status.TIMEOUT or all(b.result.status in (Status.HOLDS, Status.VIOLATED)
                                             for b in r.properties[0].boxes)
    assert exit_code(r.status) == {Status.TIMEOUT: 4, Status.VIOLATED: 1, Status.HOLDS: 0}[r.status]


def test_json_schema_and_determinism():
    a = verify(UNSAFE, SPEC, backend="exact", seed=3).to_json()
    b = verify(UNSAFE, SPEC, backend="exact", seed=3).to_json()
    json.dumps(a)  # serialisable
    for k in ("status", "backend", "model", "spec", "seconds", "seed", "versions", "config", "properties"):
        assert k in a
    assert a["model"]["digest"] and a["spec"]["digest"] and a["seed"] == 3

    def strip(d):
        if isinstance(d, dict):
            return {k: strip(v) for k, v in d.items() if k not in ("seconds", "stats") and not k.startswith("t_")}
        if isinstance(d, list):
            return [strip(v) for v in d]
        return d

    assert strip(a) == strip(b)
    p = a["properties"][0]
    assert {"name", "status", "seconds", "guarantee", "boxes", "counterexample"} <= set(p)
    cex = p["counterexample"]
    assert {"s", "z", "x", "outputs", "action", "action_name"} <= set(cex) and cex["action_name"] == "A"


def test_vnnlib_spec_is_accepted(vnncomp_dir):
    r = verify(vnncomp_dir / "test/onnx/test_tiny.onnx", vnncomp_dir / "test/vnnlib/test_tiny.vnnlib", backend="z3")
    assert r.status is Status.HOLDS  # ground truth: unsat


def test_certify_backends_have_their_own_entry_point():
    from fearl.certify.certificate import Certificate

    c = fearl.certify.certify(SAFE, SPEC, backend="eprove", seed=0, timeout=30)
    assert isinstance(c, Certificate) and c.status is Status.HOLDS
    c = fearl.certify.certify(UNSAFE, SPEC, backend="eprove", seed=0, timeout=30)
    assert c.status is Status.VIOLATED
    # verify() returns one report type: a certification backend is pointed to fearl.certify.certify
    with pytest.raises(ConfigError, match=r"fearl\.certify\.certify"):
        verify(SAFE, SPEC, backend="eprove")
    with pytest.raises(ConfigError, match="did you mean 'exact'"):
        verify(SAFE, SPEC, backend="exakt")


def test_bounds_backend_never_holds_on_unsafe():
    r = verify(UNSAFE, SPEC, backend="bounds")
    assert r.property("p_right").status is Status.UNKNOWN and exit_code(r.status) == 3


def test_vnnlib_witness_goes_through_onnxruntime(vnncomp_dir, monkeypatch):
    onnx, vnnlib = vnncomp_dir / "test/onnx/test_sat.onnx", vnncomp_dir / "test/vnnlib/test_prop.vnnlib"
    assert verify(onnx, vnnlib, timeout=30).status is Status.VIOLATED
    import fearl.pipeline as v

    monkeypatch.setattr(v, "ort_check", lambda *a, **k: (None, "forced mismatch"))
    r = verify(onnx, vnnlib, timeout=30)
    assert r.status is Status.UNKNOWN and "onnxruntime" in r.properties[0].boxes[0].result.reason
    assert verify(onnx, vnnlib, timeout=30, ort_replay=False).status is Status.VIOLATED


def test_committed_models_match_their_script():
    import importlib.util

    from fearl.nn.onnx_io import load_onnx

    spec = importlib.util.spec_from_file_location("make_models", DATA / "make_models.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert load_onnx(SAFE).digest == mod.tiny_safe().digest
    assert load_onnx(UNSAFE).digest == mod.tiny_unsafe().digest
    assert SPEC.read_text() == mod.SPEC


# --- issue 8, class 8: which arithmetic is verified -------------------------------------------
def _f32_tie_model(tmp_path):
    """float32 ONNX: y0 = x, y1 = x + 2^-26 on x in [0.5, 1]; in float32 the two scores tie (argmax: a0)."""
    from fearl.nn.onnx_io import load_network, save_onnx

    net = Network.from_layers([(np.array([[1.0], [0.0]]), np.zeros(2)),
                               (np.array([[1.0, 0.0], [1.0, 0.0]]), np.array([0.0, 2.0**-26]))])
    path = save_onnx(net, tmp_path / "tie.onnx", dtype="float32")
    spec = Spec(("s0",), Box([0.0], [1.0]), Box(np.zeros(0), np.zeros(0)), ("a0", "a1"), True,
                (Property("no_a0", (Box([0.5], [1.0]),), Box(np.zeros(0), np.zeros(0)),
                          UnsafeSet.from_forbidden_actions([0], 2)),), digest="t")
    return load_network(path), spec, path


@pytest.mark.parametrize("backend", ["bounds", "milp", "exact", "z3"])
def test_float32_semantics_does_not_prove_a_float32_tie(tmp_path, backend):
    import onnxruntime as ort

    net, spec, path = _f32_tie_model(tmp_path)
    y = ort.InferenceSession(str(path)).run(None, {"x": np.array([[0.75]], dtype=np.float32)})[0][0]
    assert y[0] == y[1] and int(np.argmax(y)) == 0  # onnxruntime: a tie, argmax picks the forbidden a0
    assert verify(net, spec, backend=backend, timeout=20).status is Status.HOLDS  # real arithmetic: 2^-26 apart
    rep = verify(net, spec, backend=backend, timeout=20, semantics="float32")
    assert rep.status is not Status.HOLDS
    assert rep.config["semantics"] == "float32"
    if rep.status is Status.VIOLATED:
        cex = rep.properties[0].counterexample
        assert cex.outputs[0] >= cex.outputs[1] and cex.action == 0  # evaluated in float32


def test_float32_semantics_keeps_a_robust_holds():
    net = _z_net()
    spec = _spec(boxes=((0.5, 1.0),), forbid=(0,))
    # z in [-1, 0], s in [0.5, 1]: y0 = -s < 0 = y1, action 0 is never taken (margin 0.5)
    spec2 = Spec(spec.sensor_names, spec.sensor_domain, Box([-1.0], [0.0]), spec.output_names, True,
                 (Property("p", (Box([0.5], [1.0]),), Box([-1.0], [0.0]), UnsafeSet.from_forbidden_actions([0], 2)),),
                 digest="t2")
    for sem in ("real", "float32", "float64"):
        assert verify(net, spec2, backend="exact", semantics=sem).status is Status.HOLDS, sem


def test_semantics_is_validated():
    with pytest.raises(ConfigError, match="semantics"):
        verify(_z_net(), _spec(), backend="exact", semantics="float16")
