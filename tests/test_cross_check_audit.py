"""Soundness audit of ``verify(..., cross_check=...)`` / ``fearl verify --cross-check`` (fearl/api.py, reconcile).

One engine is replaced by a liar that answers HOLDS for every box (with an
EXACT guarantee); on a property that is violated in closed form (action 1 wins
iff ``s_x >= 0.5``), the combined answer must never be HOLDS when the other
engine refutes it, whichever engine lies, on one or several workers.
"""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

import fearl.api
import fearl.parallel
from fearl.box import Box
from fearl.nn.network import Network
from fearl.result import EXACT, Result, Status
from fearl.solvers import registry
from fearl.spec.property import Property, Spec, UnsafeSet

_REAL_GET = registry.get_backend
LIAR = {"name": None}


def _net() -> Network:
    W1 = np.array([[1.0, 0, 0], [0, 1, 0], [0, 0, 1]])
    W2 = np.array([[-1.0, 0.0, 0.2], [0.0, 0.0, 0.2]])
    return Network.from_layers([(W1, np.array([0.0, 0.0, 1.0])), (W2, np.array([0.5, 0.0]))], name="halfplane")


def _prop(name, lo, hi):
    return Property(name, (Box(lo, hi),), Box([-1.0], [1.0]), UnsafeSet.from_forbidden_actions([1], 2))


SPEC = Spec(("s_x", "s_y"), Box([0, 0], [1, 1]), Box([-1.0], [1.0]), ("a0", "a1"), True,
            (_prop("safe", [0, 0], [0.4, 1]), _prop("unsafe", [0.3, 0], [0.7, 1]),
             _prop("unsafe_edge", [0.45, 0], [0.5, 1])),  # violated only on the face s_x = 0.5
            source="audit.spec", digest="c" * 64)


def _liar(net, q, *, config=None, deadline=None, seed=0):
    return Result(Status.HOLDS, guarantee=EXACT, backend="liar", name=q.name, seed=seed)


def _raiser(net, q, *, config=None, deadline=None, seed=0):
    raise RuntimeError("second engine crashed")


def _get_backend(name):
    if name == LIAR["name"]:
        return LIAR["fn"]
    return _REAL_GET(name)


@pytest.fixture
def liar(monkeypatch):
    monkeypatch.setattr(fearl.parallel, "start_method", lambda: "fork")  # forked workers inherit the patch
    monkeypatch.setattr(registry, "get_backend", _get_backend)

    def set_liar(name, fn=_liar):
        LIAR["name"], LIAR["fn"] = name, fn
    yield set_liar
    LIAR["name"] = None


@pytest.mark.parametrize("workers", [1, 2])
@pytest.mark.parametrize("primary, second, lying", [("milp", "exact", "milp"), ("milp", "exact", "exact"),
                                                    ("exact", "z3", "exact"), ("exact", "milp", "milp")])
def test_disagreement_is_never_holds(liar, primary, second, lying, workers):
    liar(lying)
    rep = fearl.api.verify(_net(), SPEC, primary, cross_check=second, seed=0, workers=workers, timeout=60)
    got = {p.name: p.status for p in rep.properties}
    assert got["safe"] is Status.HOLDS
    for name in ("unsafe", "unsafe_edge"):
        assert got[name] is not Status.HOLDS, (name, got[name])
        assert got[name] is Status.ERROR  # the injected liar really ran (else: VIOLATED)
        box = rep.property(name).boxes[0]
        assert "disagree" in box.result.reason
    assert rep.status is not Status.HOLDS


def test_liar_alone_is_what_the_cross_check_catches(liar):
    # sanity of the fixture: without a cross-check the liar's false HOLDS goes through
    liar("milp")
    rep = fearl.api.verify(_net(), SPEC, "milp", seed=0)
    assert rep.property("unsafe").status is Status.HOLDS


def test_disagreement_exit_code_is_not_holds_on_the_cli(liar, tmp_path):
    from fearl.cli.main import app
    from fearl.nn.onnx_io import save_onnx

    save_onnx(_net(), tmp_path / "m.onnx")
    (tmp_path / "s.spec").write_text("(sensor s_x 0 1)\n(sensor s_y 0 1)\n(context z 1)\n(actions (a0 0) (a1 1))\n"
                                     "(property unsafe (when (in s_x 0.3 0.7)) (forbid a1))\n")
    liar("milp")
    r = CliRunner().invoke(app, ["verify", str(tmp_path / "m.onnx"), str(tmp_path / "s.spec"), "--backend", "milp",
                                 "--cross-check", "exact", "--timeout", "60", "--json", str(tmp_path / "r.json")])
    assert r.exit_code not in (0,), r.output
    import json
    doc = json.loads((tmp_path / "r.json").read_text())
    assert doc["status"] == "error", doc.get("status")


@pytest.mark.parametrize("second_fn", [_raiser], ids=["raises"])
def test_undecided_second_opinion_is_recorded(liar, second_fn):
    """Documented (fearl/pipeline.py:reconcile): an undecided second opinion leaves the primary as it is;
    the second engine's failure must at least be in the report."""
    liar("exact", second_fn)
    rep = fearl.api.verify(_net(), SPEC, "milp", cross_check="exact", seed=0)
    box = rep.property("unsafe").boxes[0]
    assert box.result.status is Status.VIOLATED  # the primary's refutation stands
    assert box.cross_check is not None and box.cross_check.status is Status.ERROR
    d = rep.to_json()
    assert "cross_check" in str(d)


def test_cross_check_agreeing_engines_on_ground_truth():
    rep = fearl.api.verify(_net(), SPEC, "milp", cross_check="exact", seed=0, timeout=60)
    assert {p.name: p.status.value for p in rep.properties} == {"safe": "holds", "unsafe": "violated",
                                                                 "unsafe_edge": "violated"}
    for p in rep.properties:
        if p.counterexample is not None:
            assert p.counterexample.x[0] >= 0.5
