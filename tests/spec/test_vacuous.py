"""Vacuous specs (issue 8, class 7) and overflowing bounds (class 4, spec side).

A precondition that is empty or has measure zero, a property whose forbidden
set is empty, and a spec without properties are located errors unless the spec
says ``(option allow-vacuous)``; bounds whose width overflows float64 are
always errors.
"""

from pathlib import Path

import numpy as np
import pytest

from fearl.errors import FearlError
from fearl.spec import check_text, format_spec, load_spec, lower, parse_spec

ROOT = Path(__file__).resolve().parents[2]
LIDAR = "(sensors lidar 3 0 3)\n(context z 2)\n(actions (Left 0) (Forward 1) (Right 2))\n"
ALLOW = "(option allow-vacuous)\n"


def errors(text):
    _, ds = check_text(text, "t.spec")
    return [str(d) for d in ds if d.severity == "error"]


def warnings(text):
    _, ds = check_text(text, "t.spec")
    return [str(d) for d in ds if d.severity == "warning"]


def test_empty_precondition_from_a_one_sided_bound_is_an_error():
    # the reproducer: lidar in [0, 3], (<= lidar_1 -7.5) is empty
    text = LIDAR + "(property p (when (<= lidar_1 -7.5)) (forbid Forward))"
    assert errors(text) == [
        "t.spec:4:19: empty precondition of p: lidar_1 <= -7.5 leaves nothing of its declared domain [0, 3]; "
        "the property would hold vacuously (add (option allow-vacuous) to accept this)"]
    with pytest.raises(FearlError, match="empty precondition"):
        lower(parse_spec(text, "t.spec"))


def test_empty_one_sided_bound_above_the_domain():
    text = LIDAR + "(property p (when (>= lidar_2 4)) (forbid Forward))"
    assert [e.split(": ", 1)[1] for e in errors(text)] == [
        "empty precondition of p: lidar_2 >= 4 leaves nothing of its declared domain [0, 3]; "
        "the property would hold vacuously (add (option allow-vacuous) to accept this)"]


def test_measure_zero_precondition_is_an_error():
    text = LIDAR + "(property p (when (in lidar_1 0.5 0.5)) (forbid Forward))"
    assert errors(text) == [
        "t.spec:4:19: precondition of p has measure zero (lidar_1 = 0.5): a verifier checks only a "
        "lower-dimensional set; add (option allow-vacuous) to accept this"]


def test_measure_zero_from_touching_one_sided_bounds():
    text = LIDAR + "(property p (when (and (<= lidar_1 0) (<= lidar_3 2))) (forbid Forward))"
    assert len(errors(text)) == 1 and "measure zero (lidar_1 = 0)" in errors(text)[0]


def test_empty_disjunct_is_an_error_even_when_others_are_not():
    text = LIDAR + "(property p (when (or (<= lidar_1 0.2) (<= lidar_2 -1))) (forbid Forward))"
    (e,) = errors(text)
    assert e.startswith("t.spec:4:40: empty disjunct of the precondition of p: lidar_2 <= -1")


def test_measure_zero_disjunct_next_to_a_full_box_is_a_warning():
    text = LIDAR + "(property p (when (or (<= lidar_1 0.2) (in lidar_2 1 1))) (forbid Forward))"
    assert errors(text) == []
    (w,) = warnings(text)
    assert "disjunct of the precondition of p has measure zero (lidar_2 = 1)" in w


def test_degenerate_declared_domain_is_not_measure_zero_by_itself():
    # a sensor fixed by its domain (VNN-LIB style): measure is taken in the other coordinates
    text = "(sensor a 0 1)\n(sensor b 2 2)\n(actions (A 0) (B 1))\n(property p (when (<= a 0.5)) (forbid A))"
    assert errors(text) == [] and warnings(text) == []


def test_empty_forbidden_set_of_a_require_property_is_an_error():
    head = "(sensor s 0 1)\n(outputs (v 0) (w 1))\n"
    assert errors(head + "(property p (require (and)))") == [
        "t.spec:3:1: property p forbids nothing: its unsafe set is empty, so it holds vacuously "
        "(add (option allow-vacuous) to accept this)"]
    # (v <= 1) or (v >= 2) is violated where v >= 1 and v <= 2: not empty
    assert errors(head + "(property p (require (or (<= v 1) (>= v 2))))") == []
    # (v <= 2) or (v >= 1) is violated where v >= 2 and v <= 1: empty (needs an LP over the outputs)
    (e,) = errors(head + "(property p (require (or (<= v 2) (>= v 1))))")
    assert "property p forbids nothing" in e
    # 0*v >= -1 always holds: its violation 0 <= -1 is empty
    (e,) = errors(head + "(property p (require (>= (* 0 v) -1)))")
    assert "property p forbids nothing" in e
    # an empty disjunct next to a non-empty one is harmless: the property still forbids something
    assert errors(head + "(property p (require (>= (* 0 v) -1) (<= w 3)))") == []


def test_subnormal_coefficient_does_not_crash_the_vacuity_lp():
    """Scaling a row by a subnormal coefficient overflowed ``b`` to -inf and linprog raised
    ValueError (found by hypothesis in test_lowered_print_is_exact_for_arbitrary_rows)."""
    head = "(sensor s 0 1)\n(outputs (v 0) (w 1))\n"
    # violated where 5e-324 v <= -1 (v <= -2e323): a non-empty set, so the property is not vacuous
    assert errors(head + "(property p (require (>= (* 5e-324 v) -1)))") == []
    # ... and together with v >= 0 it is empty; the overflowed row is decided "non-empty" in doubt
    assert errors(head + "(property p (require (or (>= (* 5e-324 v) -1) (<= v 0))))") == []
    # a subnormal row whose scaled bound overflows to +inf always holds: the others decide
    (e,) = errors(head + "(property p (require (or (>= (* -5e-324 v) 1) (<= w 3) (>= w 2))))")
    assert "property p forbids nothing" in e


def test_spec_without_properties_is_an_error():
    assert errors("(sensor s 0 1)\n(actions (A 0) (B 1))\n") == [
        "t.spec:1:1: spec declares no properties: nothing would be verified "
        "(add (option allow-vacuous) to accept this)"]


def test_file_truncated_inside_a_comment_is_an_error(tmp_path):
    text = (ROOT / "specs" / "playground.spec").read_text()
    cut = text[: text.index("(property")] + "; s_x in [0.9, 1] => not Ri"
    f = tmp_path / "cut.spec"
    f.write_text(cut)
    with pytest.raises(FearlError, match="no properties"):
        load_spec(f)
    import fearl

    with pytest.raises(FearlError, match="no properties"):
        fearl.load_spec(f)


def test_allow_vacuous_downgrades_to_warnings_and_lowers():
    text = ALLOW + LIDAR + (
        "(property p (when (<= lidar_1 -7.5)) (forbid Forward))\n"
        "(property q (when (in lidar_1 0.5 0.5)) (forbid Left))\n")
    assert errors(text) == []
    ws = warnings(text)
    assert any("empty precondition of p" in w for w in ws) and any("measure zero" in w for w in ws)
    assert not any("allow-vacuous) to accept" in w for w in ws)
    spec = lower(parse_spec(text, "t.spec"))
    again = lower(parse_spec(format_spec(spec)))  # the lowered text round-trips (keeps the option)
    assert again.digest == spec.digest
    assert [b.lo.tolist() + b.hi.tolist() for p in again.properties for b in p.sensor_boxes] == \
           [b.lo.tolist() + b.hi.tolist() for p in spec.properties for b in p.sensor_boxes]
    assert errors(ALLOW + "(sensor s 0 1)\n(actions (A 0) (B 1))\n") == []


def test_allow_vacuous_is_a_flag_without_a_value_and_known():
    assert errors(ALLOW + ALLOW + LIDAR + "(property p (forbid Left))") == [
        "t.spec:2:1: option allow-vacuous given twice"]
    (e,) = errors("(option allow-vacuous yes)\n" + LIDAR + "(property p (forbid Left))")
    assert "allow-vacuous" in e


def test_explicit_empty_in_interval_stays_an_error_with_allow_vacuous():
    text = ALLOW + LIDAR + "(property p (when (in lidar_1 2 1)) (forbid Forward))"
    assert errors(text) == ["t.spec:5:19: empty interval for lidar_1: 2 > 1"]


@pytest.mark.parametrize("path", sorted((ROOT / "specs").glob("*.spec")), ids=lambda p: p.name)
def test_shipped_specs_are_not_vacuous(path):
    _, ds = check_text(path.read_text(), str(path))
    assert not [d for d in ds if d.severity == "error"]
    assert not [d for d in ds if "vacuous" in d.message or "measure zero" in d.message]


# --- class 4, spec side: bounds whose width overflows -------------------------------------
def test_context_box_of_1e308_is_a_located_error():
    text = "(sensor s 0 1)\n(context z 2 -1e308 1e308)\n(actions (A 0) (B 1))\n(property p (forbid A))"
    assert errors(text) == [
        "t.spec:2:1: bounds of z_1..z_2 [-1e+308, 1e+308] are too large: their width overflows float64"]
    with pytest.raises(FearlError, match="overflows float64"):
        lower(parse_spec(text, "t.spec"))


def test_per_coordinate_context_and_sensor_overflow():
    text = ("(sensor s -1.5e308 1e308)\n(sensors v 2 0 1)\n(context z 2 (0 1) (-9e307 9e307))\n"
            "(actions (A 0) (B 1))\n(property p (forbid A))")
    assert errors(text) == [
        "t.spec:1:1: bounds of s [-1.5e+308, 1e+308] are too large: their width overflows float64",
        "t.spec:3:1: bounds of z_2 [-9e+307, 9e+307] are too large: their width overflows float64"]


def test_large_but_finite_widths_are_accepted():
    text = "(sensor s -1e300 1e300)\n(context z 1 (-1e300 1e300))\n(actions (A 0) (B 1))\n(property p (forbid A))"
    assert errors(text) == []


def test_non_finite_bounds_in_a_programmatic_ast_are_errors():
    from fearl.spec import ast as A

    ast = A.SpecAST((A.Item(A.SensorDecl("s", 0.0, float("inf"))),
                     A.Item(A.ContextDecl("z", 1, ((float("-inf"), 0.0),))),
                     A.Item(A.OutputsDecl(True, (A.OutputItem("A", 0), A.OutputItem("B", 1)))),
                     A.Item(A.PropertyDecl("p", None, (), (A.Forbid((A.Var("A"),)),)))))
    from fearl.spec import validate

    msgs = [d.message for d in validate(ast) if d.severity == "error"]
    assert "bounds of s [0, inf] are not finite" in msgs
    assert "bounds of z_1 [-inf, 0] are not finite" in msgs


def test_overflowing_require_coefficient_is_an_error():
    head = "(sensor s 0 1)\n(outputs (v 0) (w 1))\n"
    (e,) = errors(head + "(property p (require (<= (* 1e200 1e200 v) 1)))")
    assert e == "t.spec:3:22: constraint coefficients or constant overflow float64"
    (e,) = errors(head + "(property p (require (<= v (+ 1e308 1e308))))")
    assert "overflow float64" in e


def test_vnnlib_with_overflowing_input_box_is_rejected(tmp_path):
    f = tmp_path / "big.vnnlib"
    f.write_text("(declare-const X_0 Real)\n(declare-const Y_0 Real)\n(declare-const Y_1 Real)\n"
                 "(assert (>= X_0 -1e308))\n(assert (<= X_0 1e308))\n(assert (<= Y_0 Y_1))\n")
    with pytest.raises(FearlError, match="overflows float64"):
        load_spec(f)


def test_vnnlib_with_an_empty_unsafe_set_is_rejected(tmp_path):
    head = "(declare-const X_0 Real)\n(declare-const Y_0 Real)\n(assert (>= X_0 0))\n(assert (<= X_0 1))\n"
    f = tmp_path / "empty.vnnlib"
    f.write_text(head + "(assert (>= Y_0 1))\n(assert (<= Y_0 0))\n")
    with pytest.raises(FearlError, match="forbids nothing"):
        load_spec(f)
    f.write_text(head + "(assert (>= Y_0 1))\n")
    assert len(load_spec(f).properties) == 1


def test_vnnlib_whose_input_region_is_a_point_inside_a_wider_domain_is_rejected(tmp_path):
    f = tmp_path / "pt.vnnlib"
    f.write_text("(declare-const X_0 Real)\n(declare-const X_1 Real)\n(declare-const Y_0 Real)\n"
                 "(assert (or (and (>= X_0 0) (<= X_0 0) (>= X_1 0) (<= X_1 1) (>= Y_0 1))\n"
                 "            (and (>= X_0 1) (<= X_0 1) (>= X_1 0) (<= X_1 1) (>= Y_0 1))))\n")
    with pytest.raises(FearlError, match="measure zero"):
        load_spec(f)
    # a coordinate fixed in every disjunct (so in the domain too) is fine
    f.write_text("(declare-const X_0 Real)\n(declare-const X_1 Real)\n(declare-const Y_0 Real)\n"
                 "(assert (>= X_0 0))\n(assert (<= X_0 0))\n(assert (>= X_1 0))\n(assert (<= X_1 1))\n"
                 "(assert (>= Y_0 1))\n")
    assert len(load_spec(f).properties) == 1


# --- property-based: an accepted spec is never vacuous, a rejected one really is -------------
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

lattice = st.sampled_from([-1.0, -0.5, 0.0, 0.25, 0.5, 0.75, 1.0, 1.5, 2.0])
one_sided = st.tuples(st.sampled_from(["s", "t"]), st.sampled_from(["<=", ">="]), lattice)


def _box_of(conj):
    lo, hi = {"s": 0.0, "t": 0.0}, {"s": 1.0, "t": 1.0}
    for v, op, c in conj:
        if op == "<=":
            hi[v] = min(hi[v], c)
        else:
            lo[v] = max(lo[v], c)
    return lo, hi


@settings(max_examples=200, deadline=None)
@given(st.lists(st.lists(one_sided, min_size=1, max_size=3), min_size=1, max_size=3))
def test_precondition_accepted_iff_it_has_positive_measure(disjuncts):
    pre = "(or " + " ".join("(and " + " ".join(f"({op} {v} {c})" for v, op, c in conj) + ")"
                            for conj in disjuncts) + ")"
    text = "(sensor s 0 1)\n(sensor t 0 1)\n(actions (A 0) (B 1))\n" + f"(property p (when {pre}) (forbid A))\n"
    errs = errors(text)
    boxes = [_box_of(conj) for conj in disjuncts]
    empty = [any(lo[v] > hi[v] for v in "st") for lo, hi in boxes]
    full = [all(lo[v] < hi[v] for v in "st") for lo, hi in boxes]
    in_domain_conflict = False  # two in-domain bounds contradicting each other: the old "conjunction" error
    for conj in disjuncts:
        for v in "st":
            his = [c for w, op, c in conj if w == v and op == "<=" and 0 <= c]
            los = [c for w, op, c in conj if w == v and op == ">=" and c <= 1]
            in_domain_conflict |= bool(his and los and max(los) > min(his))
    # a bound beyond the domain on its loose side, (>= s -1), is the old "outside its declared domain" error
    loose_outside = any((op == ">=" and c < 0) or (op == "<=" and c > 1) for conj in disjuncts for _, op, c in conj)
    if not errs:  # accepted: nothing empty, and a full-dimensional box exists
        assert not any(empty) and any(full)
    if not any(empty) and any(full) and not loose_outside:
        assert errs == []
    if any(empty) and not in_domain_conflict:
        assert any("empty" in e and "allow-vacuous" in e for e in errs)


atom_1d = st.tuples(st.sampled_from(["<=", ">="]), lattice).map(lambda a: f"({a[0]} v {a[1]})")
formula_1d = st.recursive(atom_1d, lambda kids: st.one_of(
    st.lists(kids, min_size=1, max_size=3).map(lambda xs: "(and " + " ".join(xs) + ")"),
    st.lists(kids, min_size=1, max_size=3).map(lambda xs: "(or " + " ".join(xs) + ")")), max_leaves=5)


def _unsafe_intervals(f):
    """Exact violation set of a 1-D formula as a list of closed intervals (non-strict negation)."""
    from fearl.spec.parser import parse_spec as ps

    ast = ps(f"(sensor s 0 1)\n(outputs (v 0))\n(property p (require {f}))")
    from fearl.spec.dnf import negate_dnf

    (prop,) = [d for d in ast.decls() if hasattr(d, "posts")]
    out = []
    for conj in negate_dnf(prop.posts[0].formula):
        lo, hi = -np.inf, np.inf
        for a in conj:  # violation of (<= v c) is v >= c; of (>= v c) is v <= c
            c = a.rhs.value
            if a.op == "<=":
                lo = max(lo, c)
            else:
                hi = min(hi, c)
        out.append((lo, hi))
    return out


@settings(max_examples=200, deadline=None)
@given(formula_1d)
def test_require_accepted_iff_its_unsafe_set_is_non_empty(f):
    errs = errors(f"(sensor s 0 1)\n(outputs (v 0))\n(property p (require {f}))")
    nonempty = any(lo <= hi for lo, hi in _unsafe_intervals(f))
    assert (errs == []) == nonempty, (f, errs)
    if not nonempty:
        assert len(errs) == 1 and "forbids nothing" in errs[0]


def test_option_flag_parses_and_prints():
    from fearl.errors import SpecError
    from fearl.spec import ast as A

    ast = parse_spec("(option allow-vacuous)\n(option conflicts warn)\n")
    assert ast.decls() == [A.OptionDecl("allow-vacuous", None), A.OptionDecl("conflicts", "warn")]
    assert format_spec(ast) == "(option allow-vacuous)\n(option conflicts warn)\n"
    for bad, frag in (("(option)", r"'option' takes NAME \[VALUE\]"), ("(option a b c)", r"'option' takes NAME \[VALUE\]"),
                      ("(option (x))", "expected an option name"), ("(option a-b c-d)", "expected an option value")):
        with pytest.raises(SpecError, match=frag):
            parse_spec(bad)
    assert errors("(option conflicts)\n" + LIDAR + "(property p (forbid Left))") == [
        "t.spec:1:1: option conflicts must be one of error, warn, got no value"]
