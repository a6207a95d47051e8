"""fearl.spec.vnnlib: the VNN-LIB reader (normal form, subset, errors, speed paths) and vnnlib_to_spec."""

import csv
import gzip
import hashlib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import fearl.spec.vnnlib as vnnlib_mod
from fearl.box import Box
from fearl.errors import ErrorList, VnnlibError
from fearl.spec.property import Spec
from fearl.spec.vnnlib import read_vnnlib, vnnlib_to_spec

HEAD = "(declare-const X_0 Real)\n(declare-const X_1 Real)\n(declare-const Y_0 Real)\n(declare-const Y_1 Real)\n"


def polys(inst, k=0):
    return [(p.A.tolist(), p.b.tolist()) for p in inst.disjuncts[k][1]]


# ---------------------------------------------------------------------------
# the VNN-COMP kit
def _instances(vnncomp_dir):
    rows = []
    for csv_path in sorted(vnncomp_dir.glob("*/instances.csv")):
        with open(csv_path) as fh:
            for row in csv.reader(fh):
                if row:
                    rows.append((csv_path.parent / row[0].strip(), csv_path.parent / row[1].strip()))
    return rows


def test_every_kit_property_parses_with_the_network_dims(vnncomp_dir):
    from fearl.nn.onnx_io import load_onnx

    rows = _instances(vnncomp_dir)
    assert len(rows) == 563
    dims, parsed = {}, {}
    for onnx_path, vnnlib_path in rows:
        if onnx_path not in dims:
            net = load_onnx(onnx_path, check_ort=False)
            dims[onnx_path] = (net.input_dim, net.output_dim)
        n_in, n_out = dims[onnx_path]
        inst = read_vnnlib(vnnlib_path, n_inputs=n_in, n_outputs=n_out)
        assert (inst.n_inputs, inst.n_outputs) == (n_in, n_out)
        assert inst.disjuncts and all(not b.is_empty for b, _ in inst.disjuncts)
        parsed[vnnlib_path] = inst
    assert len(parsed) == 386  # every .vnnlib file of the kit is used by some instance
    assert {p for p in vnncomp_dir.glob("*/vnnlib/**/*.vnnlib")} == set(parsed)


def test_acas_prop_1(vnncomp_dir):
    inst = read_vnnlib(vnncomp_dir / "acasxu/vnnlib/prop_1.vnnlib")
    assert (inst.n_inputs, inst.n_outputs, len(inst.disjuncts)) == (5, 5, 1)
    box, (poly,) = inst.disjuncts[0]
    np.testing.assert_array_equal(box.lo, [0.6, -0.5, -0.5, 0.45, -0.5])
    np.testing.assert_array_equal(box.hi, [0.679857769, 0.5, 0.5, 0.5, -0.45])
    # unsafe iff COC >= 3.991125645861615, as  -Y_0 <= -3.99...
    np.testing.assert_array_equal(poly.A, [[-1.0, 0, 0, 0, 0]])
    np.testing.assert_array_equal(poly.b, [-3.991125645861615])
    assert inst.locations[0].line == 16  # the first assert
    assert inst.digest == hashlib.sha256((vnncomp_dir / "acasxu/vnnlib/prop_1.vnnlib").read_bytes()).hexdigest()


def test_acas_prop_3_4_and_output_disjunctions(vnncomp_dir):
    inst = read_vnnlib(vnncomp_dir / "acasxu/vnnlib/prop_3.vnnlib")
    (box, ps), = inst.disjuncts
    np.testing.assert_array_equal(box.lo, [-0.303531156, -0.009549297, 0.493380324, 0.3, 0.3])
    np.testing.assert_array_equal(box.hi, [-0.298552812, 0.009549297, 0.5, 0.5, 0.5])
    # COC is minimal: Y_0 <= Y_j for j = 1..4, one polytope with 4 rows
    assert len(ps) == 1
    np.testing.assert_array_equal(ps[0].A, [[1, -1, 0, 0, 0], [1, 0, -1, 0, 0], [1, 0, 0, -1, 0], [1, 0, 0, 0, -1]])
    np.testing.assert_array_equal(ps[0].b, np.zeros(4))
    # prop 7: one box, two unsafe polytopes (strong right / strong left is minimal... 3 rows each)
    inst7 = read_vnnlib(vnncomp_dir / "acasxu/vnnlib/prop_7.vnnlib")
    (box7, ps7), = inst7.disjuncts
    np.testing.assert_array_equal(box7.lo, [-0.328422877, -0.499999896, -0.499999896, -0.5, -0.5])
    assert [p.A.tolist() for p in ps7] == [
        [[-1, 0, 0, 1, 0], [0, -1, 0, 1, 0], [0, 0, -1, 1, 0]],
        [[-1, 0, 0, 0, 1], [0, -1, 0, 0, 1], [0, 0, -1, 0, 1]],
    ]


def test_acas_prop_6_has_two_input_boxes(vnncomp_dir):
    inst = read_vnnlib(vnncomp_dir / "acasxu/vnnlib/prop_6.vnnlib")
    assert len(inst.disjuncts) == 2
    (b1, p1), (b2, p2) = inst.disjuncts
    np.testing.assert_array_equal(b1.lo, [-0.129289109, 0.11140846, -0.499999896, -0.5, -0.5])
    np.testing.assert_array_equal(b1.hi, [0.700434925, 0.499999896, -0.499204121, 0.5, 0.5])
    np.testing.assert_array_equal(b2.lo[1], -0.499999896)
    np.testing.assert_array_equal(b2.hi[1], -0.11140846)
    # the output disjunction (4 single-row polytopes) applies to both boxes
    assert len(p1) == len(p2) == 4
    assert [p.A.tolist() for p in p1] == [p.A.tolist() for p in p2]
    assert p1[0].A.tolist() == [[-1, 1, 0, 0, 0]]  # Y_1 <= Y_0


def test_rl_reach_safenlp_tll_spot_checks(vnncomp_dir):
    cp = read_vnnlib(vnncomp_dir / "rl_benchmarks/vnnlib/cartpole_case_unsafe_0.vnnlib")
    (box, ps), = cp.disjuncts
    np.testing.assert_array_equal(box.lo, [0.05381735414854336, 0.9329833541485433, -0.20433929585145663,
                                           -1.6417829458514566])
    assert polys(cp) == [([[1.0, -1.0]], [0.0])]  # (<= Y_0 Y_1) over four lines
    ll = read_vnnlib(vnncomp_dir / "rl_benchmarks/vnnlib/lunarlander_case_safe_14.vnnlib")
    assert ll.n_inputs == 8 and ll.disjuncts[0][0].hi[0] == 0.06621772706103922
    assert polys(ll) == [([[-1.0, 0.0, 0.0, 1.0]], [0.0])]
    vdp = read_vnnlib(vnncomp_dir / "reach_prob_density/vnnlib/vdp_0.vnnlib")
    (box, (p,)), = vdp.disjuncts
    np.testing.assert_array_equal(box.lo, [-2.5, -2.5, 0.0])
    np.testing.assert_array_equal(box.hi, [2.5, 2.5, 5.0])
    a = 0.6589935021747955
    np.testing.assert_array_equal(p.A, [[0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1], [-1, 0, 0]])
    np.testing.assert_array_equal(p.b, [a, a, a, a, -0.2033159137005948])
    nlp = read_vnnlib(vnncomp_dir / "safenlp/vnnlib/medical/hyperrectangle_981.vnnlib")
    assert (nlp.n_inputs, nlp.n_outputs) == (30, 2)
    b = nlp.disjuncts[0][0]
    assert (b.lo[0], b.hi[0]) == (-0.19666826161943285, 0.03248412375325021)
    assert (b.lo[29], b.hi[29]) == (0.03513939768769671, 0.07338415122421439)
    tll = read_vnnlib(vnncomp_dir / "tllverifybench/vnnlib/property_N=8_0.vnnlib")
    assert polys(tll) == [([[-1.0]], [3.4817830765699664])]
    assert tll.disjuncts[0][0] == Box([-2, -2], [2, 2])


def test_test_small_mixes_input_and_output_in_one_conjunction(vnncomp_dir):
    inst = read_vnnlib(vnncomp_dir / "test/vnnlib/test_small.vnnlib")
    (box, ps), = inst.disjuncts
    assert box == Box([-1.0], [1.0])
    assert polys(inst) == [([[-1.0]], [-100.0])]


# ---------------------------------------------------------------------------
# the supported subset
def test_text_input_and_syntax_variants():
    text = HEAD + """
    ; comment (with parens) and ; nested semicolons
    (assert (<=   X_0
        1.5e0))        (assert(>= X_0 -1.5E-0))
    (assert (<= -2 X_1)) (assert (>= 2.0 X_1))   ; constants on the left
    (assert (and (< Y_0 Y_1) (> Y_0 -1e+2)))
    """
    inst = read_vnnlib(text)
    assert inst.source is None and inst.n_strict == 2
    (box, (p,)), = inst.disjuncts
    assert box == Box([-1.5, -2.0], [1.5, 2.0])
    np.testing.assert_array_equal(p.A, [[1, -1], [-1, 0]])
    np.testing.assert_array_equal(p.b, [0, 100.0])


def test_linear_terms_and_equalities():
    text = HEAD + """
    (assert (= X_0 0.25))
    (assert (<= (* 2 X_1) 3)) (assert (<= (* -4 X_1) 4))
    (assert (<= (+ Y_0 (* 2 Y_1) (- 1)) (- Y_1 0.5)))
    (assert (= (- Y_0) (/ Y_1 4)))
    """
    inst = read_vnnlib(text)
    (box, (p,)), = inst.disjuncts
    assert box == Box([0.25, -1.0], [0.25, 1.5])  # -4 X_1 <= 4  ->  X_1 >= -1;  2 X_1 <= 3
    # Y_0 + 2 Y_1 - 1 <= Y_1 - 0.5   ->   Y_0 + Y_1 <= 0.5
    # -Y_0 = Y_1 / 4                 ->   -Y_0 - 0.25 Y_1 <= 0  and  Y_0 + 0.25 Y_1 <= 0
    np.testing.assert_array_equal(p.A, [[1, 1], [-1, -0.25], [1, 0.25]])
    np.testing.assert_array_equal(p.b, [0.5, 0, 0])


def test_x1_bounds_from_scaled_atoms():
    inst = read_vnnlib(HEAD + "(assert (<= X_0 1))(assert (>= X_0 0))(assert (<= (* -4 X_1) 4))"
                              "(assert (<= (* 2 X_1) 3))(assert (<= Y_0 0))")
    assert inst.disjuncts[0][0] == Box([0, -1], [1, 1.5])


def test_nested_and_or_distribute_to_dnf():
    text = HEAD + """
    (assert (or (and (<= X_0 0) (>= X_0 -1)) (and (<= X_0 1) (>= X_0 0.5))))
    (assert (and (<= X_1 1) (or (>= X_1 0) (and (>= X_1 -1) (<= X_1 -0.5)))))
    (assert (or (<= Y_0 0) (and (<= Y_1 0) (or (<= Y_0 1) (<= Y_0 2)))))
    """
    inst = read_vnnlib(text)
    boxes = [b for b, _ in inst.disjuncts]
    assert boxes == [Box([-1, 0], [0, 1]), Box([-1, -1], [0, -0.5]), Box([0.5, 0], [1, 1]),
                     Box([0.5, -1], [1, -0.5])]
    for _, ps in inst.disjuncts:  # three unsafe polytopes for every box
        assert [(p.A.tolist(), p.b.tolist()) for p in ps] == [
            ([[1, 0]], [0]), ([[0, 1], [1, 0]], [0, 1]), ([[0, 1], [1, 0]], [0, 2])]


def test_input_constraints_inside_output_disjunction_and_dropping():
    text = HEAD + """
    (assert (<= X_1 1)) (assert (>= X_1 0))
    (assert (or (and (>= X_0 0) (<= X_0 1) (<= Y_0 Y_1))
                (and (>= X_0 2) (<= X_0 3) (<= Y_1 Y_0))
                (and (>= X_0 5) (<= X_0 4) (<= Y_1 0))      ; empty box: dropped
                (and (>= X_0 0) (<= X_0 1) (<= 1 0))        ; false constant: dropped
                (and (>= X_0 0) (<= X_0 1) (<= 0 1) (>= Y_0 7))))
    """
    inst = read_vnnlib(text)
    assert inst.n_dropped == 2
    assert [b for b, _ in inst.disjuncts] == [Box([0, 0], [1, 1]), Box([2, 0], [3, 1])]
    # same box -> merged, in file order
    assert polys(inst, 0) == [([[1.0, -1.0]], [0.0]), ([[-1.0, 0.0]], [-7.0])]
    assert polys(inst, 1) == [([[-1.0, 1.0]], [0.0])]
    assert inst.is_violated_by([0.5, 0.5], [0.0, 1.0])
    assert not inst.is_violated_by([0.5, 0.5], [1.0, 0.0])
    assert not inst.is_violated_by([1.5, 0.5], [0.0, 1.0])


def test_no_output_constraint_means_every_output_is_unsafe():
    inst = read_vnnlib(HEAD + "(assert (<= X_0 1))(assert (>= X_0 0))(assert (<= X_1 1))(assert (>= X_1 0))")
    (box, (p,)), = inst.disjuncts
    assert p.A.shape == (0, 2) and p.contains([123.0, -4.0])


def test_redundant_parentheses_true_false_and_ignored_commands():
    text = HEAD + """
    (set-logic QF_LRA)
    (assert ((<= X_0 1)))
    (assert (and (and ((>= X_0 0))) true))
    (assert (and (<= X_1 1) (>= X_1 0)))
    (assert (or false (and (<= Y_0 0))))
    (check-sat) (exit)
    """
    inst = read_vnnlib(text)
    assert inst.disjuncts[0][0] == Box([0, 0], [1, 1])
    assert polys(inst) == [([[1.0, 0.0]], [0.0])]


def test_long_runs_take_the_vectorised_path_and_agree_with_short_ones():
    rng = np.random.default_rng(0)
    n = 40
    lo, hi = (-rng.uniform(0, 1, n)).tolist(), rng.uniform(0, 1, n).tolist()
    decl = "".join(f"(declare-const X_{i} Real)\n" for i in range(n)) + "(declare-const Y_0 Real)\n"
    # one run of 80 atoms in an and (vectorised), mixed with output atoms and "number op var"
    atoms = " ".join(f"(>= X_{i} {lo[i]!r}) (<= X_{i} {hi[i]!r})" for i in range(n))
    long_run = decl + f"(assert (and {atoms} (<= Y_0 3) (<= 1e-3 X_0) (< X_3 0.001)))"
    # the same, one atom per assert (scalar path)
    short = decl + "".join(f"(assert (>= X_{i} {lo[i]!r}))(assert (<= X_{i} {hi[i]!r}))" for i in range(n))
    short += "(assert (<= Y_0 3))(assert (<= 1e-3 X_0))(assert (< X_3 0.001))"
    a, b = read_vnnlib(long_run), read_vnnlib(short)
    assert a.disjuncts[0][0] == b.disjuncts[0][0]
    assert a.disjuncts[0][0].lo[0] == max(lo[0], 1e-3) and a.disjuncts[0][0].hi[3] == min(hi[3], 0.001)
    assert polys(a) == polys(b) == [([[1.0]], [3.0])]
    assert a.n_strict == b.n_strict == 1


def test_gzip_file_bytes_and_magic(tmp_path):
    text = HEAD + "(assert (<= X_0 1))(assert (>= X_0 0))(assert (<= X_1 1))(assert (>= X_1 0))(assert (<= Y_0 Y_1))"
    plain = tmp_path / "p.vnnlib"
    plain.write_text(text)
    gz = tmp_path / "p.vnnlib.gz"
    gz.write_bytes(gzip.compress(text.encode()))
    disguised = tmp_path / "q.vnnlib"  # gzipped without the suffix: found by magic bytes
    disguised.write_bytes(gzip.compress(text.encode()))
    ref = read_vnnlib(plain)
    for src in (gz, disguised, str(gz), gzip.compress(text.encode()), text.encode(), text):
        inst = read_vnnlib(src)
        assert inst.disjuncts[0][0] == ref.disjuncts[0][0] and polys(inst) == polys(ref)
    assert read_vnnlib(gz).digest == hashlib.sha256(gz.read_bytes()).hexdigest() != ref.digest
    assert read_vnnlib(gz).source == str(gz)


def test_chunk_boundaries_do_not_change_the_result(tmp_path, monkeypatch):
    """Tokens, atoms and comments straddling chunk ends (tiny chunks) parse the same."""
    rng = np.random.default_rng(1)
    n = 6
    decl = "".join(f"(declare-const X_{i} Real)\n" for i in range(n)) + "(declare-const Y_0 Real)(declare-const Y_1 Real)\n"
    terms = []
    for k in range(12):
        c = rng.uniform(-1, 1, n).tolist()
        atoms = " ".join(f"(>=  X_{i}\n {c[i] - 0.1!r}) ; c(o)mment {k}\n(<= X_{i} {c[i] + 0.1!r})" for i in range(n))
        terms.append(f"(and {atoms} (<= Y_{k % 2} Y_{1 - k % 2}) (<= (+ Y_0 Y_1) {k}))")
    text = decl + "(assert (or\n" + "\n".join(terms) + "))\n"
    p = tmp_path / "c.vnnlib"
    p.write_text(text)
    ref = read_vnnlib(p)
    assert len(ref.disjuncts) == 12
    for chunk in (1, 7, 64, 1000):
        monkeypatch.setattr(vnnlib_mod, "_CHUNK", chunk)
        for src in (p, text):
            inst = read_vnnlib(src)
            assert [b for b, _ in inst.disjuncts] == [b for b, _ in ref.disjuncts]
            assert [polys(inst, k) for k in range(12)] == [polys(ref, k) for k in range(12)]
            assert [loc.line for loc in inst.locations] == [loc.line for loc in ref.locations]


# ---------------------------------------------------------------------------
# errors
def _errors(text, **kw):
    with pytest.raises(VnnlibError) as ei:
        read_vnnlib(text, **kw)
    e = ei.value
    return list(e.errors) if isinstance(e, ErrorList) else [e]


def test_errors_are_located_and_all_listed(tmp_path):
    p = tmp_path / "bad.vnnlib"
    p.write_text(HEAD + "(assert (<= X_0 1))\n(assert (<= X_0 Z_9))\n  (assert (not (<= X_1 1)))\n"
                        "(assert (<= (+ X_0 X_1) 1))\n(assert (<= X_0 Y_0))\n")
    errs = _errors(p)
    msgs = [str(e) for e in errs]
    assert len(errs) == 4
    assert msgs[0].startswith(f"{p}:6:9: unknown symbol 'Z_9'")
    assert msgs[1].startswith(f"{p}:7:11: unsupported operator 'not'")
    assert msgs[2].startswith(f"{p}:8:9: an input constraint must bound a single input")
    assert msgs[3].startswith(f"{p}:9:9: an atom mixes inputs X and outputs Y")
    assert all(e.location is not None for e in errs)


@pytest.mark.parametrize("body, fragment", [
    ("(assert (<= X_0 1)", "unclosed '('"),
    ("(assert (<= X_0 1)))", "unbalanced ')'"),
    ("(assert (<= X_0 1))(assert (>= X_0 0))(assert (<= X_1 1))", "unbounded: no lower and upper bound for X_1"),
    ("(declare-const X_0 Real)", "declared twice"),
    ("(declare-const W_0 Real)", "unsupported variable name 'W_0'"),
    ("(declare-const X_5 Int)", "expected (declare-const X_i Real)"),
    ("(assert (<= X_0 inf))", "unknown symbol 'inf'"),
    ("(assert (<= X_0 -inf))", "'-inf' is not a finite number"),
    ("(assert (<= X_0 1 2))", "takes exactly two arguments"),
    ("(assert (<= (* X_0 X_1) 1))", "non-linear product"),
    ("(push 1)", "unknown command 'push'"),
    ("(assert (<= X_0 1)) (declare-const X_2 Real)", "declared after the first assert"),
    ("(assert (or))", "no disjunct"),
    ("X_0", "outside parentheses"),
])
def test_error_messages(body, fragment):
    errs = _errors(HEAD + body)
    assert any(fragment in str(e) for e in errs), [str(e) for e in errs]
    assert all(str(e).startswith("<text>:") for e in errs if e.location is not None)


def test_dimension_checks():
    text = HEAD + "(assert (<= X_0 1))(assert (>= X_0 0))(assert (<= X_1 1))(assert (>= X_1 0))"
    assert read_vnnlib(text, n_inputs=2, n_outputs=2).n_inputs == 2
    errs = _errors(text, n_inputs=3, n_outputs=1)
    assert {"declares 2 inputs" in str(e) for e in errs} == {True, False}
    assert any("declares 2 outputs (Y_0..) but the network has 1" in str(e) for e in errs)
    assert any("missing X_1" in str(e) for e in _errors("(declare-const X_0 Real)(declare-const X_2 Real)"
                                                       "(assert (<= X_0 1))"))


def test_error_flood_is_capped():
    text = HEAD + "(assert (<= X_0 1))(assert (>= X_0 0))(assert (<= X_1 1))(assert (>= X_1 0))"
    text += "(assert (<= Y_0 Q))" * 1000
    errs = _errors(text)
    assert len(errs) == vnnlib_mod._MAX_ERRORS + 1 and "stopped after" in str(errs[-1])


def test_missing_file():
    with pytest.raises(VnnlibError, match="no such VNN-LIB file"):
        read_vnnlib("/nonexistent/prop.vnnlib")


# ---------------------------------------------------------------------------
# vnnlib_to_spec
def test_to_spec(vnncomp_dir):
    path = vnncomp_dir / "acasxu/vnnlib/prop_6.vnnlib"
    inst = read_vnnlib(path)
    spec = vnnlib_to_spec(inst)
    assert isinstance(spec, Spec)
    assert spec.sensor_names == tuple(f"X_{i}" for i in range(5)) and spec.d_c == 0
    assert spec.output_names == tuple(f"Y_{j}" for j in range(5)) and not spec.discrete_actions
    assert spec.digest == hashlib.sha256(path.read_bytes()).hexdigest()
    assert spec.source == str(path)
    # both boxes share the unsafe polytopes -> one property with two sensor boxes
    (prop,) = spec.properties
    assert prop.name == "prop_6" and len(prop.sensor_boxes) == 2 and prop.z_box.dim == 0
    assert len(prop.unsafe.polytopes) == 4 and prop.unsafe.n_outputs == 5
    np.testing.assert_array_equal(spec.sensor_domain.lo, np.minimum(inst.boxes[0].lo, inst.boxes[1].lo))
    np.testing.assert_array_equal(spec.sensor_domain.hi, np.maximum(inst.boxes[0].hi, inst.boxes[1].hi))
    assert prop.input_boxes()[0] == inst.boxes[0]
    assert prop.location is not None and prop.location.line == 29


def test_to_spec_groups_by_polytopes():
    text = HEAD + """
    (assert (or (and (>= X_0 0) (<= X_0 1) (>= X_1 0) (<= X_1 1) (<= Y_0 Y_1))
                (and (>= X_0 2) (<= X_0 3) (>= X_1 0) (<= X_1 1) (<= Y_1 Y_0))
                (and (>= X_0 4) (<= X_0 5) (>= X_1 0) (<= X_1 1) (<= Y_0 Y_1))))
    """
    spec = vnnlib_to_spec(read_vnnlib(text), source="mine.vnnlib")
    assert [p.name for p in spec.properties] == ["mine[0]", "mine[1]"]
    assert [len(p.sensor_boxes) for p in spec.properties] == [2, 1]
    assert spec.sensor_domain == Box([0, 0], [5, 1])
    assert spec.source == "mine.vnnlib"


# ---------------------------------------------------------------------------
# property-based: random boxes/polytopes written in random VNN-LIB style parse back equal
_num = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False, width=64)


@st.composite
def _instance(draw):
    n_in, n_out = draw(st.integers(1, 4)), draw(st.integers(1, 3))
    disj = []
    for _ in range(draw(st.integers(1, 3))):
        lo = [draw(_num) for _ in range(n_in)]
        hi = [l + draw(st.floats(0, 10, allow_nan=False)) for l in lo]
        ps = []
        for _ in range(draw(st.integers(1, 3))):
            rows = []
            for _ in range(draw(st.integers(0, 3))):
                coef = [draw(st.sampled_from([0.0, 1.0, -1.0, 2.5, -0.125])) for _ in range(n_out)]
                if not any(coef):
                    coef[draw(st.integers(0, n_out - 1))] = 1.0
                rows.append((coef, draw(_num)))
            ps.append(rows)
        disj.append((lo, hi, ps))
    return n_in, n_out, disj


def _fmt(draw, v):
    style = draw(st.sampled_from(["repr", "e", "E"]))
    return repr(v) if style == "repr" else f"{v:.17e}" if style == "e" else f"{v:.17E}"


def _ws(draw):
    return draw(st.sampled_from([" ", "  ", "\n", "\t", " \r\n  ", " ; note (x) ;\n ", "\n;c\n"]))


def _write(draw, n_in, n_out, disj):
    w = lambda: _ws(draw)  # noqa: E731
    out = [f"(declare-const X_{i} Real){w()}" for i in range(n_in)]
    out += [f"(declare-const Y_{j} Real){w()}" for j in range(n_out)]
    n_strict = 0
    terms = []
    for lo, hi, ps in disj:
        atoms = []
        for i in range(n_in):
            if lo[i] == hi[i] and draw(st.booleans()):
                atoms.append(f"(={w()}X_{i}{w()}{_fmt(draw, lo[i])})")
                continue
            ge = draw(st.sampled_from([">=", ">"]))
            le = draw(st.sampled_from(["<=", "<"]))
            if draw(st.booleans()):
                atoms.append(f"({ge} X_{i}{w()}{_fmt(draw, lo[i])})")
                n_strict += ge == ">"
            else:
                atoms.append(f"({le}{w()}{_fmt(draw, lo[i])} X_{i})")
                n_strict += le == "<"
            if draw(st.booleans()):
                atoms.append(f"({le} X_{i} {_fmt(draw, hi[i])})")
                n_strict += le == "<"
            else:
                atoms.append(f"({ge} {_fmt(draw, hi[i])}{w()}X_{i})")
                n_strict += ge == ">"
        alts = []
        for rows in ps:
            ratoms = []
            for coef, b in rows:
                nz = [(j, c) for j, c in enumerate(coef) if c != 0.0]
                if len(nz) == 1 and nz[0][1] == 1.0 and draw(st.booleans()):
                    lhs = f"Y_{nz[0][0]}"
                else:
                    lhs = "(+ " + " ".join(f"(* {c!r} Y_{j})" for j, c in nz) + ")"
                ratoms.append(f"(<= {lhs} {_fmt(draw, b)})" if draw(st.booleans())
                              else f"(>={w()}{_fmt(draw, b)} {lhs})")
            alt = f"(and {w().join(ratoms)})"
            if draw(st.booleans()):
                alt = f"(and {alt})" if draw(st.booleans()) else f"({alt})"
            alts.append(alt)
        body = w().join(atoms)
        terms.append(f"(and {body}{w()}(or {w().join(alts)}))")
    out.append(f"(assert{w()}(or {w().join(terms)}){w()})")
    return "".join(out), n_strict


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_random_instances_round_trip(data):
    n_in, n_out, disj = data.draw(_instance())
    text, n_strict = _write(data.draw, n_in, n_out, disj)
    inst = read_vnnlib(text, n_inputs=n_in, n_outputs=n_out)
    # expected normal form: equal boxes merged in first-seen order
    expected: list = []
    for lo, hi, ps in disj:
        box = Box(lo, hi)
        for eb, eps in expected:
            if eb == box:
                eps.extend(ps)
                break
        else:
            expected.append((box, list(ps)))
    assert len(inst.disjuncts) == len(expected)
    assert inst.n_strict == n_strict
    for (box, polys_), (eb, eps) in zip(inst.disjuncts, expected):
        assert box == eb
        assert len(polys_) == len(eps)
        for p, rows in zip(polys_, eps):
            assert p.A.shape == (len(rows), n_out)
            for r, (coef, b) in enumerate(rows):
                np.testing.assert_array_equal(p.A[r], coef)
                assert p.b[r] == b


def test_dnf_blow_up_is_refused(monkeypatch):
    monkeypatch.setattr(vnnlib_mod, "MAX_DISJUNCTS", 100)
    text = HEAD + "(assert (<= X_0 1))(assert (>= X_0 0))(assert (<= X_1 1))(assert (>= X_1 0))"
    text += "(assert (or (<= Y_0 0) (<= Y_1 0)))" * 8  # 2^8 = 256 conjunctions
    errs = _errors(text)
    assert any("expands to 128" in str(e) or "expands to 256" in str(e) for e in errs)
    monkeypatch.setattr(vnnlib_mod, "MAX_DISJUNCTS", 1000)
    assert len(read_vnnlib(text).disjuncts[0][1]) == 256  # one box, 256 unsafe polytopes


_PIECES = ["(", ")", "assert", "and", "or", "<=", ">=", "<", "=", "+", "-", "*", "/", "X_0", "X_1", "Y_0",
           "Y_9", "1", "-2.5", "1e3", "inf", "true", "false", "not", ";c\n", "declare-const", "Real", "\n",
           "()", "(<= X_0 1)", "(>= X_0 0)", "(<= X_1 1)", "(>= X_1 -1)", "(<= Y_0 Y_1)", "(assert (or"]


@settings(max_examples=200, deadline=None)
@given(st.lists(st.sampled_from(_PIECES), max_size=30), st.booleans())
def test_garbage_gives_vnnlib_errors_never_crashes(pieces, with_head):
    text = (HEAD if with_head else "") + " ".join(pieces)
    try:
        inst = read_vnnlib(text)
    except VnnlibError as e:
        assert str(e)
    else:
        assert inst.disjuncts and all(np.all(np.isfinite(b.lo)) for b, _ in inst.disjuncts)


def test_reads_back_what_the_fearl_exporter_writes():
    """Integration with fearl.spec.export: same boxes, same unsafe outputs on random points."""
    from pathlib import Path

    from fearl.spec import load_spec
    from fearl.spec.export import property_to_vnnlib

    spec = load_spec(Path(__file__).resolve().parents[1] / "data" / "tiny.spec")
    rng = np.random.default_rng(0)
    n = 0
    for prop in spec.properties:
        for k, box in enumerate(prop.sensor_boxes):
            inst = read_vnnlib(property_to_vnnlib(spec, prop, k), n_outputs=spec.n_outputs)
            (b, ps), = inst.disjuncts
            assert b == box.concat(prop.z_box)
            Y = rng.normal(scale=2.0, size=(500, spec.n_outputs))
            ours = np.zeros(500, bool)
            for p in ps:
                ours |= p.contains(Y)
            np.testing.assert_array_equal(ours, prop.unsafe.contains(Y))
            n += 1
    assert n >= 1
