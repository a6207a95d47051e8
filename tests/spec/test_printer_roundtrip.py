"""Canonical printer: parse(print(ast)) == ast (hypothesis), idempotence, lowered round trip."""

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fearl.spec import ast as A
from fearl.spec import format_spec, load_spec, lower, parse_spec

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = sorted((ROOT / "specs").glob("*.spec"))

# --- random syntax trees ------------------------------------------------------------
names = st.from_regex(r"[A-Za-z_][A-Za-z0-9_]{0,6}", fullmatch=True)
nums = st.floats(allow_nan=False, allow_infinity=False, width=64)
small_int = st.integers(0, 40)
comment = st.text(st.characters(min_codepoint=32, max_codepoint=126), max_size=20).map(str.rstrip).filter(
    lambda s: not s.startswith(";"))

bounds = st.one_of(
    st.builds(lambda v, a, b: A.Bound("in", v, a, b), names, nums, nums),
    st.builds(lambda v, b: A.Bound("<=", v, None, b), names, nums),
    st.builds(lambda v, a: A.Bound(">=", v, a, None), names, nums),
)
pre = st.recursive(bounds, lambda kids: st.one_of(
    st.builds(lambda xs: A.PreAnd(tuple(xs)), st.lists(kids, max_size=3)),
    st.builds(lambda xs: A.PreOr(tuple(xs)), st.lists(kids, min_size=1, max_size=3))), max_leaves=6)
expr = st.recursive(st.one_of(st.builds(A.Num, nums), st.builds(A.Var, names)), lambda kids: st.one_of(
    st.builds(lambda xs: A.Add(tuple(xs)), st.lists(kids, min_size=1, max_size=3)),
    st.builds(lambda xs: A.Sub(tuple(xs)), st.lists(kids, min_size=1, max_size=3)),
    st.builds(lambda xs: A.Mul(tuple(xs)), st.lists(kids, min_size=1, max_size=3))), max_leaves=5)
atom = st.builds(A.Atom, st.sampled_from(["<=", ">="]), expr, expr)
formula = st.recursive(atom, lambda kids: st.one_of(
    st.builds(lambda xs: A.FAnd(tuple(xs)), st.lists(kids, max_size=3)),
    st.builds(lambda xs: A.FOr(tuple(xs)), st.lists(kids, max_size=3))), max_leaves=5)
post = st.one_of(
    st.builds(lambda xs: A.Forbid(tuple(A.Var(x) for x in xs)), st.lists(names, min_size=1, max_size=4)),
    st.builds(A.Require, formula))


@st.composite
def contexts(draw):
    dim = draw(small_int)
    kind = draw(st.sampled_from(["default", "uniform", "per"]))
    if kind == "default":
        return A.ContextDecl(draw(names), dim)
    if kind == "uniform" and dim != 1:
        return A.ContextDecl(draw(names), dim, ((draw(nums), draw(nums)),))
    return A.ContextDecl(draw(names), dim, tuple((draw(nums), draw(nums)) for _ in range(dim)))


decl = st.one_of(
    st.builds(A.SensorDecl, names, nums, nums),
    st.builds(A.SensorVecDecl, names, st.integers(1, 40), nums, nums),
    contexts(),
    st.builds(lambda d, xs: A.OutputsDecl(d, tuple(A.OutputItem(n, i) for n, i in xs)), st.booleans(),
              st.lists(st.tuples(names, small_int), min_size=1, max_size=4)),
    st.builds(A.OptionDecl, names, names),
    st.builds(A.OptionDecl, st.from_regex(r"[A-Za-z_][A-Za-z0-9_-]{0,8}", fullmatch=True), st.none()),
    st.builds(lambda n, p, c, ps: A.PropertyDecl(n, p, tuple(c), tuple(ps)), names, st.none() | pre,
              st.lists(bounds, max_size=2), st.lists(post, min_size=1, max_size=3)),
)
item = st.builds(A.Item, decl, st.lists(comment, max_size=2).map(tuple), st.none() | comment)
spec_asts = st.builds(lambda xs, fc: A.SpecAST(tuple(xs), tuple(fc)), st.lists(item, max_size=6),
                      st.lists(comment, max_size=2))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(spec_asts)
def test_parse_of_print_is_identity(ast):
    text = format_spec(ast)
    assert parse_spec(text) == ast
    assert format_spec(parse_spec(text)) == text  # idempotent


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_specs_are_canonical(path):
    text = path.read_text()
    assert format_spec(parse_spec(text)) == text


def test_fmt_is_idempotent_on_messy_text():
    messy = ";  head\n( sensor   s 0   1.0)(actions (A 0)(B 1)) ; t\n(property p\n ; in\n(when (and (<= s .5)))" \
            "(forbid A))"
    once = format_spec(parse_spec(messy))
    assert format_spec(parse_spec(once)) == once
    assert once == (";  head\n(sensor s 0 1)\n\n(actions (A 0) (B 1)) ; t\n\n; in\n(property p\n"
                    "  (when (and (<= s 0.5)))\n  (forbid A))\n")


def test_long_preconditions_are_wrapped():
    pre = " ".join(f"(<= lidar_{i} 0.2)" for i in range(1, 12))
    text = format_spec(parse_spec(f"(sensors lidar 11 0 3)\n(actions (A 0) (B 1))\n"
                                  f"(property p (when (and {pre})) (forbid A))"))
    assert max(len(line) for line in text.splitlines()) <= 100
    assert "\n          (<= lidar_2 0.2)\n" in text


# --- lowered specs ------------------------------------------------------------------------
def same_spec(a, b):
    assert a.sensor_names == b.sensor_names and a.sensor_domain == b.sensor_domain and a.z_box == b.z_box
    assert a.output_names == b.output_names and a.discrete_actions == b.discrete_actions
    assert len(a.properties) == len(b.properties)
    for p, q in zip(a.properties, b.properties):
        assert p.sensor_boxes == q.sensor_boxes and p.z_box == q.z_box
        assert p.unsafe.forbidden_actions == q.unsafe.forbidden_actions
        assert len(p.unsafe.polytopes) == len(q.unsafe.polytopes)
        for x, y in zip(p.unsafe.polytopes, q.unsafe.polytopes):
            assert np.array_equal(x.A, y.A) and np.array_equal(x.b, y.b)


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_lowered_print_round_trips(path):
    spec = load_spec(path)
    again = lower(parse_spec(format_spec(spec)))
    same_spec(spec, again)
    assert again.digest == spec.digest


def test_lowered_print_of_require_and_context_round_trips():
    text = ("(sensor s 0 1)\n(sensor t -1 1)\n(context c 2 (0 1) (-3 3))\n(outputs (v 0) (w 1) (u 2))\n"
            "(property p (when (or (<= s 0.25) (and (>= t 0.5) (<= s 0.75)))) (for-context (<= c_2 0))\n"
            "  (require (and (<= (+ (* 2.5 v) (- w) 0.1) 1e-3) (or (>= u w) (<= v -7)))))\n"
            "(property q (require (or)))\n(property r (require (and)))\n(option allow-vacuous)")
    spec = lower(parse_spec(text))
    again = lower(parse_spec(format_spec(spec)))
    same_spec(spec, again)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.lists(st.floats(-5, 5, allow_nan=False), min_size=3, max_size=3),
                          st.floats(-5, 5, allow_nan=False)), min_size=1, max_size=3))
def test_lowered_print_is_exact_for_arbitrary_rows(rows):
    from fearl.box import Box
    from fearl.spec.property import Polytope, Property, Spec, UnsafeSet

    poly = Polytope(np.array([r for r, _ in rows]), np.array([b for _, b in rows]))
    z = Box(np.zeros(0), np.zeros(0))
    spec = Spec(("x",), Box([0], [1]), z, ("a", "b", "c"), False,
                (Property("p", (Box([0.5], [1]),), z, UnsafeSet((poly,), 3)),))
    again = lower(parse_spec(format_spec(spec)))
    (q,) = again.properties[0].unsafe.polytopes
    # the canonical text drops zero coefficients; everything else is bit-exact
    assert np.array_equal(q.A, poly.A) and np.array_equal(q.b, poly.b)
