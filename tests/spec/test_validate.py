"""Every validation check: exact message and location; conflicts."""

import itertools
from pathlib import Path

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from fearl.spec import check_text, parse_spec, validate
from fearl.spec.validate import find_conflicts, resolve

ROOT = Path(__file__).resolve().parents[2]
DATA = Path(__file__).resolve().parent / "data"
HEAD = "(sensor s_x 0 1)\n(sensor s_y 0 1)\n(context z 4)\n(actions (Right 0) (Left 1) (Up 2) (Down 3))\n"


def diags(text):
    return [str(d) for d in validate(parse_spec(text, "t.spec"))]


def test_shipped_specs_have_no_errors():
    for name in ("playground", "indoor_nav", "outdoor_nav"):
        path = ROOT / "specs" / f"{name}.spec"
        _, ds = check_text(path.read_text(), str(path))
        assert [d for d in ds if d.severity == "error"] == [], name
        if name != "indoor_nav":
            assert ds == [], name


def test_empty_interval_in_precondition():
    assert diags(HEAD + "(property p (when (in s_x 0.5 0.2)) (forbid Up))") == [
        "t.spec:5:19: empty interval for s_x: 0.5 > 0.2"]


def test_empty_conjunction():
    assert diags(HEAD + "(property p (when (and (>= s_x 0.5) (<= s_x 0.2))) (forbid Up))") == [
        "t.spec:5:37: empty interval for s_x: 0.5 > 0.2 (conjunction of bounds in p)"]


def test_empty_declared_domains():
    assert diags("(sensor a 1 0)\n(sensors v 2 3 -3)\n(context z 2 (0 1) (1 0))\n(actions (A 0) (B 1))\n"
                 "(property p (forbid A))") == [
        "t.spec:1:1: empty interval for a: 1 > 0",
        "t.spec:2:1: empty interval for v_1..v_2: 3 > -3",
        "t.spec:3:1: empty interval for z_2: 1 > 0",
    ]


def test_precondition_outside_domain():
    assert diags(HEAD + "(property p (when (and (<= s_x 1.5) (in s_y -0.1 0.5))) (forbid Up))") == [
        "t.spec:5:24: precondition s_x in [0, 1.5] is outside its declared domain [0, 1]",
        "t.spec:5:37: precondition s_y in [-0.1, 0.5] is outside its declared domain [0, 1]",
    ]


def test_undeclared_names():
    assert diags(HEAD + "(property p (when (<= s_w 0.1)) (for-context (<= q_1 0)) (forbid Jump))") == [
        "t.spec:5:19: undeclared sensor s_w",
        "t.spec:5:46: undeclared context variable q_1",
        "t.spec:5:66: undeclared action Jump",
    ]


def test_wrong_kind_of_name():
    assert diags(HEAD + "(property p (when (<= z_1 0.1)) (for-context (<= s_x 0)) (forbid s_y)"
                        " (require (<= s_x 1)))") == [
        "t.spec:5:19: z_1 is a context variable: restrict it with (for-context ...), not in (when ...)",
        "t.spec:5:46: s_x is a sensor: bound it in (when ...), not in (for-context ...)",
        "t.spec:5:66: s_y is a sensor, not an action",
        "t.spec:5:84: s_x is a sensor, not an action or output: (require ...) constrains the network outputs",
    ]


def test_duplicate_names():
    assert diags("(sensor a 0 1)\n(sensors a 1 0 1)\n(sensor a_1 0 1)\n(actions (a 0) (B 1))\n"
                 "(property p (forbid B))\n(property p (forbid B))") == [
        "t.spec:3:1: duplicate name a_1: already declared as a sensor at t.spec:2:1",
        "t.spec:4:10: duplicate name a: already declared as a sensor at t.spec:1:1",
        "t.spec:6:1: duplicate property name p (first at t.spec:5:1)",
    ]


def test_bad_action_indices():
    assert diags("(sensor s 0 1)\n(actions (A 0) (B 3) (C 0))\n(property p (forbid A))") == [
        "t.spec:2:16: action index 3 of B out of range: 3 declared, indices must be 0..2",
        "t.spec:2:22: duplicate index 0: A and C",
    ]


def test_missing_or_repeated_declarations():
    assert diags("(sensor s 0 1)\n(property p (forbid A))") == [
        "t.spec:1:1: no (actions ...) or (outputs ...) declaration",
        "t.spec:2:21: undeclared action A",
    ]
    assert diags("(actions (A 0) (B 1))\n(outputs (v 0))\n(context z 2)\n(context y 1)\n(property p (forbid A))") \
        == ["t.spec:2:1: only one (actions ...) or (outputs ...) is allowed; first one at t.spec:1:1",
            "t.spec:4:1: only one (context ...) is allowed; first one at t.spec:3:1"]
    assert diags("(actions (A 0))") == ["t.spec:1:1: spec declares no properties: nothing would be verified "
                                        "(add (option allow-vacuous) to accept this)"]


def test_options():
    assert diags("(option colour red)\n(option conflicts maybe)\n(option conflicts warn)\n(option conflicts warn)\n"
                 "(actions (A 0) (B 1))\n(property p (forbid A))") == [
        "t.spec:1:1: unknown option colour (known: allow-vacuous, conflicts)",
        "t.spec:2:1: option conflicts must be one of error, warn, got maybe",
        "t.spec:4:1: option conflicts given twice",
    ]


def test_forbid_every_action():
    assert diags(HEAD + "(property p (when (<= s_x 0.1)) (forbid Right Left Up Down))") == [
        "t.spec:5:1: property p forbids every action (Right, Left, Up, Down): no policy can satisfy it"]


def test_forbid_twice_is_a_warning():
    assert diags(HEAD + "(property p (forbid Up Up))") == ["t.spec:5:24: warning: action Up is forbidden twice in p"]


def test_outputs_checks():
    assert diags("(outputs (v 0) (w 1))\n(property p (forbid v))\n(property q (require (<= (* v w) 1)))\n"
                 "(property r (require (<= 1 2)))") == [
        "t.spec:2:13: (forbid ...) needs discrete (actions ...); this spec declares continuous (outputs ...): "
        "use (require ...)",
        "t.spec:3:26: nonlinear term: a product may contain at most one output variable",
        "t.spec:4:22: constraint mentions no output variable",
    ]


def test_conflict_is_error_by_default_and_warning_when_acknowledged():
    text = (DATA / "conflict.spec").read_text()
    msg = ("conflict: properties left_wall, right_wall overlap on s_x in [0.2, 0.3] and together forbid every "
           "action (Left, Right): no policy can satisfy them there")
    assert [str(d) for d in validate(parse_spec(text, "c.spec"))] == [
        f"c.spec:10:1: {msg}; add (option conflicts warn) to accept this"]
    warned = validate(parse_spec("(option conflicts warn)\n" + text, "c.spec"))
    assert [str(d) for d in warned] == [f"c.spec:11:1: warning: {msg}"]


def test_touching_boxes_conflict_and_disjoint_ones_do_not():
    base = "(sensor s 0 1)\n(actions (A 0) (B 1))\n"
    assert len(diags(base + "(property a (when (<= s 0.5)) (forbid A))\n(property b (when (>= s 0.5)) (forbid B))")) == 1
    assert diags(base + "(property a (when (<= s 0.4)) (forbid A))\n(property b (when (>= s 0.5)) (forbid B))") == []


def test_context_restrictions_can_separate_properties():
    base = "(sensor s 0 1)\n(context z 1)\n(actions (A 0) (B 1))\n"
    assert diags(base + "(property a (for-context (<= z_1 -0.5)) (forbid A))\n"
                        "(property b (for-context (>= z_1 0)) (forbid B))") == []


def test_three_way_conflict_is_reported_once_and_minimal():
    text = ("(sensor s 0 1)\n(sensor t 0 1)\n(actions (A 0) (B 1) (C 2))\n"
            "(property a (when (<= s 0.5)) (forbid A))\n(property b (when (<= t 0.5)) (forbid B))\n"
            "(property c (when (>= s 0.4)) (forbid C))\n(property d (when (>= s 0.4)) (forbid A B))")
    assert diags(text) == [
        "t.spec:6:1: conflict: properties a, b, c overlap on s in [0.4, 0.5], t in [0, 0.5] and together forbid "
        "every action (A, B, C): no policy can satisfy them there; add (option conflicts warn) to accept this",
        "t.spec:7:1: conflict: properties c, d overlap on s in [0.4, 1] and together forbid every action "
        "(A, B, C): no policy can satisfy them there; add (option conflicts warn) to accept this",
    ]


def test_indoor_spec_conflicts_match_the_paper_table():
    path = ROOT / "specs" / "indoor_nav.spec"
    r = resolve(parse_spec(path.read_text(), str(path)))
    conflicts, complete = find_conflicts(r)
    assert complete
    assert sorted(c.properties for c in conflicts) == [
        ("p1_left_rays_close", "p4_front_right_rays_close"), ("p1_left_rays_close", "p5_right_rays_close"),
        ("p2_front_left_rays_close", "p4_front_right_rays_close"),
        ("p2_front_left_rays_close", "p5_right_rays_close")]
    c15 = next(c for c in conflicts if c.properties == ("p1_left_rays_close", "p5_right_rays_close"))
    assert c15.box.hi.tolist() == [0.2] * 3 + [3] * 5 + [0.2] * 3
    _, ds = check_text(path.read_text(), str(path))
    assert len(ds) == 4 and all(d.severity == "warning" for d in ds)


def test_broken_file_gets_every_error():
    path = DATA / "broken_semantics.spec"
    _, ds = check_text(path.read_text(), "b.spec")
    assert [str(d) for d in ds] == [
        "b.spec:4:1: empty interval for s_y: 0.5 > 0.2",
        "b.spec:5:1: duplicate name s_x: already declared as a sensor at b.spec:3:1",
        "b.spec:10:9: empty interval for s_x: 0.9 > 0.2",
        "b.spec:14:14: precondition s_x in [0, 1.5] is outside its declared domain [0, 1]",
        "b.spec:14:27: undeclared sensor s_w",
        "b.spec:15:11: undeclared action Jump",
        "b.spec:17:1: duplicate property name p1 (first at b.spec:9:1)",
        "b.spec:17:1: property p1 forbids every action (Right, Left, Up, Down): no policy can satisfy it",
    ]


def test_syntax_and_semantic_errors_together():
    _, ds = check_text("(sensor a 0 1.2.3)\n(actions (A 0) (B 1))\n(property p (when (in a 0.5 0.1)) (forbid A))",
                       "t.spec")
    assert [str(d) for d in ds] == ["t.spec:1:13: bad number '1.2.3'",
                                    "t.spec:3:19: empty interval for a: 0.5 > 0.1"]


# --- conflict search vs brute force -------------------------------------------------------
@st.composite
def small_specs(draw):
    n_act = draw(st.integers(2, 3))
    n_prop = draw(st.integers(1, 5))
    lines = ["(sensor a 0 1)", "(sensor b 0 1)",
             "(actions " + " ".join(f"(A{i} {i})" for i in range(n_act)) + ")", "(option conflicts warn)"]
    grid = st.sampled_from([0.0, 0.25, 0.5, 0.75, 1.0])
    props = []
    for k in range(n_prop):
        boxes = []
        for _ in range(draw(st.integers(1, 2))):
            lo_a, hi_a = sorted([draw(grid), draw(grid)])
            lo_b, hi_b = sorted([draw(grid), draw(grid)])
            boxes.append((lo_a, hi_a, lo_b, hi_b))
        forb = draw(st.sets(st.integers(0, n_act - 1), min_size=1, max_size=n_act - 1))
        props.append((boxes, forb))
        pre = " ".join(f"(and (in a {b[0]} {b[1]}) (in b {b[2]} {b[3]}))" for b in boxes)
        lines.append(f"(property p{k} (when (or {pre})) (forbid {' '.join(f'A{i}' for i in sorted(forb))}))")
    return "\n".join(lines), props, n_act


@settings(max_examples=60, deadline=None)
@given(small_specs())
def test_conflicts_match_brute_force(case):
    text, props, n_act = case
    r = resolve(parse_spec(text))
    got, complete = find_conflicts(r)
    assert complete
    # brute force: every choice of one box per property in a subset
    expected = set()
    full = set(range(n_act))
    for size in range(2, len(props) + 1):
        for subset in itertools.combinations(range(len(props)), size):
            union = set().union(*(props[i][1] for i in subset))
            if union != full or any(set().union(*(props[j][1] for j in subset if j != i)) == full
                                    for i in subset):
                continue
            for choice in itertools.product(*(props[i][0] for i in subset)):
                lo = np.max([[c[0], c[2]] for c in choice], axis=0)
                hi = np.min([[c[1], c[3]] for c in choice], axis=0)
                if np.all(lo <= hi):
                    expected.add((tuple(f"p{i}" for i in subset), tuple(lo), tuple(hi)))
    got_set = {(c.properties, tuple(c.box.lo), tuple(c.box.hi)) for c in got}
    # reported boxes are the expected ones minus those inside another box of the same properties
    assert got_set <= expected
    for props_, lo, hi in expected:
        assert any(p == props_ and np.all(np.array(glo) <= lo) and np.all(np.array(ghi) >= hi)
                   for p, glo, ghi in got_set)
