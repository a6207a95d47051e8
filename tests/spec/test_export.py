"""VNN-LIB export: files, instances.csv, read back by an independent parser and by H2's reader."""

from pathlib import Path

import numpy as np
import pytest

from fearl.errors import SpecError
from fearl.spec import load_spec, lower, parse_spec
from fearl.spec.export import export_vnnlib, property_to_vnnlib
from fearl.spec.sexpr import SAtom, read
from fearl.spec.vnnlib import read_vnnlib

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = sorted((ROOT / "specs").glob("*.spec"))
MIXED = ("(sensor s 0 1)\n(sensor t -1 1)\n(context c 2 (0 1) (-3 3))\n(actions (a 0) (b 1) (d 2))\n"
         "(property p (when (or (<= s 0.25) (and (>= t 0.5) (<= s 0.75)))) (for-context (<= c_2 0))\n"
         "  (require (and (<= (+ (* 2.5 a) (- b) 0.1) 1e-3) (or (>= d b) (<= a -7)))))\n"
         "(property q (when (>= s 0.9)) (forbid a d))")


def _mini_read(text: str):
    """Independent tiny VNN-LIB reader for the exact subset the exporter writes."""
    rr = read(text)
    assert rr.errors == ()
    lo, hi, disj = {}, {}, None
    for f in rr.forms:
        if f.head != "assert":
            continue
        body = f.items[1]
        if body.head in ("<=", ">=") and body.items[1].text.startswith("X_"):
            i, v = int(body.items[1].text[2:]), float(body.items[2].text)
            (hi if body.head == "<=" else lo)[i] = v
        else:
            assert body.head == "or" and disj is None
            disj = [[_lin(atom) for atom in conj.items[1:]] for conj in body.items[1:]]
    n = len(lo)
    return np.array([lo[i] for i in range(n)]), np.array([hi[i] for i in range(n)]), disj


def _lin(atom):
    """(a, b) with a . Y <= b for an atom written by the exporter."""
    op, l, r = atom.head, atom.items[1], atom.items[2]

    def terms(e):
        if isinstance(e, SAtom):
            return ({int(e.text[2:]): 1.0}, 0.0) if e.text.startswith("Y_") else ({}, float(e.text))
        if e.head == "*":
            return {int(e.items[2].text[2:]): float(e.items[1].text)}, 0.0
        out = {}
        for t in e.items[1:]:
            out.update(terms(t)[0])
        return out, 0.0

    cl, kl = terms(l)
    cr, kr = terms(r)
    if op == ">=":
        cl, kl, cr, kr = cr, kr, cl, kl
    a = dict(cl)
    for k, v in cr.items():
        a[k] = a.get(k, 0.0) - v
    return a, kr - kl


def _dense(a, n):
    v = np.zeros(n)
    for k, c in a.items():
        v[k] = c
    return v


MODELS = {"playground": "playground", "indoor_nav": "indoor", "outdoor_nav": "outdoor"}


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_export_writes_one_file_per_property_box(path, tmp_path):
    spec = load_spec(path)
    if path.stem in MODELS:
        model = ROOT / "models" / MODELS[path.stem] / "module_s.onnx"
    else:  # a spec without a shipped model (indoor_nav_vla): a random head of its input size
        from fearl.nn import Network
        from fearl.nn.onnx_io import save_onnx

        model = tmp_path / "module_s.onnx"
        save_onnx(Network.random([spec.d_s + spec.d_c, 32, 32, len(spec.output_names)], seed=0), model)
    files = export_vnnlib(spec, tmp_path / "out", model=str(model), timeout_s=30)
    assert len(files) == sum(len(p.sensor_boxes) for p in spec.properties)
    rows = (tmp_path / "out" / "instances.csv").read_text().splitlines()
    assert len(rows) == len(files)
    for row, f in zip(rows, files):
        onnx, vnn, t = row.split(",")
        # relative to the folder, the network shipped inside it: what the competition scripts accept
        assert vnn == f.name and t == "30" and onnx == "onnx/module_s.onnx"
    assert (tmp_path / "out" / "onnx" / "module_s.onnx").read_bytes() == model.read_bytes()


def test_exported_folder_is_a_valid_benchmark(tmp_path):
    from fearl.vnncomp import read_instances_csv

    out = tmp_path / "bench"
    model = ROOT / "models" / "playground" / "module_s.onnx"
    files = export_vnnlib(load_spec(ROOT / "specs" / "playground.spec"), out, model=str(model), timeout_s=12.5)
    insts = read_instances_csv(out / "instances.csv")  # every path exists, relative to the CSV, timeout checked
    assert [i.vnnlib for i in insts] == files and {i.timeout for i in insts} == {12.5}
    assert all(not Path(i.onnx_text).is_absolute() and ".." not in i.onnx_text for i in insts)


def test_export_model_inside_the_folder_is_not_copied(tmp_path):
    out = tmp_path / "bench"
    (out / "nets").mkdir(parents=True)
    model = out / "nets" / "m.onnx"
    model.write_bytes((ROOT / "models" / "playground" / "module_s.onnx").read_bytes())
    export_vnnlib(load_spec(ROOT / "specs" / "playground.spec"), out, model=str(model))
    assert {r.split(",")[0] for r in (out / "instances.csv").read_text().splitlines()} == {"nets/m.onnx"}
    assert not (out / "onnx").exists()


@pytest.mark.parametrize("timeout", [0, -1, float("inf"), float("nan"), True])
def test_export_checks_the_timeout(tmp_path, timeout):
    with pytest.raises(SpecError, match="timeout"):
        export_vnnlib(load_spec(ROOT / "specs" / "playground.spec"), tmp_path, model=None, timeout_s=timeout)
    assert not list(tmp_path.iterdir())  # nothing written


def test_export_names_an_existing_onnx_or_writes_no_csv(tmp_path):
    spec = load_spec(ROOT / "specs" / "playground.spec")
    with pytest.raises(SpecError, match="no such ONNX file"):
        export_vnnlib(spec, tmp_path / "a", model=str(tmp_path / "missing.onnx"))
    with pytest.raises(SpecError, match="needs an ONNX network"):
        export_vnnlib(spec, tmp_path / "a", model=str(ROOT / "specs" / "playground.spec"))
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "instances.csv").write_text("old.onnx,x.vnnlib,1\n")
    files = export_vnnlib(spec, tmp_path / "b")
    assert files and not (tmp_path / "b" / "instances.csv").exists()  # no csv without its network


@pytest.mark.parametrize("text_or_path", SHIPPED + [MIXED], ids=lambda p: getattr(p, "name", "mixed"))
def test_exported_text_has_the_property_exactly(text_or_path, tmp_path):
    spec = load_spec(text_or_path) if isinstance(text_or_path, Path) else lower(parse_spec(text_or_path))
    for prop in spec.properties:
        for k, box in enumerate(prop.input_boxes()):
            lo, hi, disj = _mini_read(property_to_vnnlib(spec, prop, k))
            assert np.array_equal(lo, box.lo) and np.array_equal(hi, box.hi)
            assert len(disj) == len(prop.unsafe.polytopes)
            for conj, poly in zip(disj, prop.unsafe.polytopes):
                A = np.array([_dense(a, spec.n_outputs) for a, _ in conj])
                b = np.array([b for _, b in conj])
                assert np.array_equal(A, poly.A) and np.array_equal(b, poly.b)


@pytest.mark.parametrize("text_or_path", SHIPPED + [MIXED], ids=lambda p: getattr(p, "name", "mixed"))
def test_export_round_trips_through_the_vnnlib_reader(text_or_path, tmp_path, rng):
    spec = load_spec(text_or_path) if isinstance(text_or_path, Path) else lower(parse_spec(text_or_path))
    files = iter(export_vnnlib(spec, tmp_path))
    for prop in spec.properties:
        for box in prop.input_boxes():
            inst = read_vnnlib(next(files))
            assert inst.n_inputs == spec.n_inputs and inst.n_outputs == spec.n_outputs
            ((ibox, polys),) = inst.disjuncts
            assert ibox == box
            # same unsafe set: compare on random outputs and on the polytopes' own rows
            ys = rng.normal(size=(300, spec.n_outputs)) * 3
            x = (box.lo + box.hi) / 2
            for y in ys:
                assert inst.is_violated_by(x, y) == bool(prop.unsafe.contains(y))
            assert len(polys) == len(prop.unsafe.polytopes)
            for p, q in zip(polys, prop.unsafe.polytopes):
                assert np.array_equal(p.A, q.A) and np.array_equal(p.b, q.b)


def test_export_to_unwritable_place_is_a_spec_error(tmp_path):
    from fearl.errors import SpecError

    spec = load_spec(SHIPPED[0])
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(SpecError, match="cannot create export directory"):
        export_vnnlib(spec, blocker / "sub")
