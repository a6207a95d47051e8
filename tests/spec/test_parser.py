"""Reader + parser: shapes of forms, numbers, locations, comments, syntax errors."""

import pytest

from fearl.errors import ErrorList, FearlError, SourceLocation, SpecError
from fearl.spec import ast as A
from fearl.spec import parse_spec
from fearl.spec.parser import parse_partial
from fearl.spec.sexpr import SAtom, SList, read

HEAD = "(sensor s_x 0 1)\n(sensor s_y 0 1)\n(context z 4)\n(actions (Right 0) (Left 1) (Up 2) (Down 3))\n"


def messages(text):
    _, errs = parse_partial(text, "t.spec")
    return [str(e) for e in errs]


def test_reader_keeps_line_and_col_on_every_node():
    rr = read("; c\n(a (b  1.5)\n   c)", "f.spec")
    assert rr.errors == ()
    (lst,) = rr.forms
    assert isinstance(lst, SList) and lst.loc == SourceLocation("f.spec", 2, 1)
    a, inner, c = lst.items
    assert a.loc == SourceLocation("f.spec", 2, 2)
    assert inner.loc == SourceLocation("f.spec", 2, 4)
    assert inner.items[1].loc == SourceLocation("f.spec", 2, 8)
    assert c.loc == SourceLocation("f.spec", 3, 4)
    assert rr.comments[0].text == "c"


@pytest.mark.parametrize("text,value", [("1e-1", 0.1), (".5", 0.5), ("-2.5E+3", -2500.0), ("+3", 3.0),
                                        ("7.", 7.0), ("0", 0.0)])
def test_numbers_including_scientific(text, value):
    ast = parse_spec(f"(sensor s 0 {text})")
    assert ast.items[0].decl.hi == value


def test_declarations_are_parsed():
    ast = parse_spec(HEAD + "(sensors lidar 11 0 3)\n(option conflicts warn)\n"
                     "(property p (when (in s_x 0.9 1)) (forbid Right))")
    kinds = [type(d).__name__ for d in ast.decls()]
    assert kinds == ["SensorDecl", "SensorDecl", "ContextDecl", "OutputsDecl", "SensorVecDecl", "OptionDecl",
                     "PropertyDecl"]
    vec = ast.decls(A.SensorVecDecl)[0]
    assert vec.names[0] == "lidar_1" and vec.names[-1] == "lidar_11" and len(vec.names) == 11
    out = ast.decls(A.OutputsDecl)[0]
    assert out.discrete and [(i.name, i.index) for i in out.items] == [("Right", 0), ("Left", 1), ("Up", 2),
                                                                         ("Down", 3)]
    prop = ast.decls(A.PropertyDecl)[0]
    assert prop.pre == A.Bound("in", "s_x", 0.9, 1.0)
    assert prop.posts == (A.Forbid((A.Var("Right"),)),)
    assert prop.loc == SourceLocation("<string>", 7, 1)


def test_context_forms():
    d = lambda t: parse_spec(t).items[0].decl  # noqa: E731
    assert d("(context z 64)").coord_bounds() == [(-1.0, 1.0)] * 64
    assert d("(context z 3 0 1)").coord_bounds() == [(0.0, 1.0)] * 3
    assert d("(context z 2 (0 1) (-2 2))").coord_bounds() == [(0.0, 1.0), (-2.0, 2.0)]
    assert d("(context z 0)").dim == 0


def test_outputs_are_continuous():
    out = parse_spec("(outputs (v 0) (omega 1))").items[0].decl
    assert not out.discrete and [i.name for i in out.items] == ["v", "omega"]


def test_reversed_bound_is_normalised():
    p = parse_spec(HEAD + "(property p (when (<= 0.2 s_x)) (forbid Up))").decls(A.PropertyDecl)[0]
    assert p.pre == A.Bound(">=", "s_x", 0.2, None)


def test_require_expressions():
    p = parse_spec("(outputs (v 0) (omega 1))\n(property p (require (<= (+ (* 2 v) omega) 1)))").decls(
        A.PropertyDecl)[0]
    (req,) = p.posts
    assert req.formula == A.Atom("<=", A.Add((A.Mul((A.Num(2.0), A.Var("v"))), A.Var("omega"))), A.Num(1.0))


def test_comments_attach_to_forms():
    text = "; lead\n(sensor a 0 1) ; trail\n(property p\n  ; inner\n  (forbid X))\n; end\n"
    ast, errs = parse_partial(text)
    assert errs == []
    assert ast.items[0].comments == ("lead",) and ast.items[0].trailing == "trail"
    assert ast.items[1].comments == ("inner",)
    assert ast.final_comments == ("end",)


def test_syntax_errors_all_reported_with_locations():
    msgs = messages("(sensor s_x 0 1.2.3)\n(sensor s_y 0 1))\n(bogus 1)\n(property p (when (in s_x 0 1))")
    assert msgs == [
        "t.spec:1:15: bad number '1.2.3'",
        "t.spec:2:17: unbalanced ')': no matching '('",
        "t.spec:3:1: expected a declaration (sensor, sensors, context, actions, outputs, option, property), "
        "got '(bogus 1)'",
        "t.spec:4:1: unbalanced '(': not closed before end of file",
        "t.spec:4:1: property p has no postcondition: add (forbid ...) or (require ...)",
    ]


def test_parse_spec_raises_error_list():
    with pytest.raises(ErrorList) as ei:
        parse_spec("(sensor a 0 x)\n(sensor 1b 0 1)", "t.spec")
    assert [str(e) for e in ei.value.errors] == [
        "t.spec:1:13: expected a number for sensor upper bound, got 'x'",
        "t.spec:2:9: bad number '1b'",
        "t.spec:2:9: expected a sensor name (a name like s_x), got '1b'",
    ]
    assert all(isinstance(e, SpecError) for e in ei.value.errors)


@pytest.mark.parametrize("text,expected", [
    ("(sensor a 0)", "t.spec:1:1: 'sensor' takes NAME LO HI; got 2 arguments: (sensor a 0)"),
    ("(sensor a 0 inf)", "t.spec:1:13: expected a number for sensor upper bound, got 'inf'"),
    ("(sensors v 0 0 1)", "t.spec:1:12: sensor count must be >= 1, got 0"),
    ("(actions Right)", "t.spec:1:10: expected (NAME INDEX), got 'Right'"),
    ("(outputs (v 0)) (property p (require (< v 1)))",
     "t.spec:1:38: '<' is not supported: use <= or >= (constraints are closed; see docs/spec-language.md)"),
    ("(property p (when (near s 1)) (forbid A))",
     "t.spec:1:19: unknown precondition 'near' (expected in, <=, >=, and, or)"),
    ("(property p (when (in a 0 1)) (when (in a 0 1)) (forbid A))",
     "t.spec:1:31: duplicate (when ...) in property; combine them with (and ...)"),
    ("(property p (forbid A) (bogus))",
     "t.spec:1:24: expected one of (when | for-context | forbid | require ...) in property, got '(bogus)'"),
    ("(option conflicts 3)", "t.spec:1:19: expected an option value (a name like s_x), got '3'"),
    ("(context z 3 (0 1))", "t.spec:1:1: context z has dimension 3 but 1 (LO HI) pairs"),
    ("(sensor a 0 1e999)", "t.spec:1:13: sensor upper bound: number out of range '1e999'"),
    ("(sensors v 1000000000 0 1)", "t.spec:1:12: sensor count must be <= 100000, got 1000000000"),
    ("(context z 100001)", "t.spec:1:12: context dimension must be <= 100000, got 100001"),
])
def test_form_errors(text, expected):
    assert expected in messages(text)


def test_errors_are_fearl_errors_not_tracebacks():
    with pytest.raises(FearlError):
        parse_spec(")(")


def test_atom_number_helper():
    assert SAtom("2e3", SourceLocation("f", 1, 1)).number() == 2000.0
    with pytest.raises(SpecError, match="bad number 'x'"):
        SAtom("x", SourceLocation("f", 1, 1)).number()
