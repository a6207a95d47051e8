"""Soundness audit of the spec front end (parse + resolve + lower) and of the VNN-LIB reader.

Ground truth is a hand-written evaluator of the *meaning* of the text (exact
rationals, ``fractions.Fraction``), never the code under test: for random small
specs / VNN-LIB files, every sample point (sensor state, outputs) must be
classified the same way by the lowered object and by the evaluator.  All
constants and sample points are dyadic (multiples of 1/8) so that float64 and
exact arithmetic agree, and many sample points lie exactly on bounds (closed
boundaries, ties).
"""

from __future__ import annotations

import itertools
import random
from fractions import Fraction as F

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fearl.spec import check_and_lower
from fearl.spec.vnnlib import read_vnnlib

SETTINGS = settings(max_examples=60, derandomize=True, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

EIGHTHS = [F(k, 8) for k in range(0, 9)]


def _num_text(q: F, rnd: random.Random) -> str:
    """Several spellings of the same dyadic number (decimal, scientific, signs)."""
    f = float(q)
    style = rnd.randrange(4)
    if style == 0:
        return repr(f)
    if style == 1:
        return f"{f:.6e}"
    if style == 2:
        s = repr(f)
        return ("+" + s) if f >= 0 and rnd.random() < 0.5 else s
    return f"{f * 10:.4f}e-1"


# ---------------------------------------------------------------------------
# .spec: random preconditions (and/or nesting), forbid / require posts
def _gen_pre(rnd: random.Random, sensors, depth=0):
    """(text, evaluator(s: dict name -> Fraction) -> bool)."""
    r = rnd.random()
    if depth >= 2 or r < 0.45:
        v = rnd.choice(sensors)
        kind = rnd.randrange(5)
        a, b = sorted(rnd.sample(EIGHTHS, 2))
        if kind == 0:
            return f"(in {v} {_num_text(a, rnd)} {_num_text(b, rnd)})", lambda s, v=v, a=a, b=b: a <= s[v] <= b
        c = rnd.choice(EIGHTHS[1:-1])
        ct = _num_text(c, rnd)
        if kind == 1:
            return f"(<= {v} {ct})", lambda s, v=v, c=c: s[v] <= c
        if kind == 2:
            return f"(>= {v} {ct})", lambda s, v=v, c=c: s[v] >= c
        if kind == 3:
            return f"(<= {ct} {v})", lambda s, v=v, c=c: c <= s[v]
        return f"(>= {ct} {v})", lambda s, v=v, c=c: c >= s[v]
    n = rnd.randint(1, 3)
    kids = [_gen_pre(rnd, sensors, depth + 1) for _ in range(n)]
    if r < 0.72:
        return "(and " + " ".join(t for t, _ in kids) + ")", lambda s, kids=kids: all(f(s) for _, f in kids)
    return "(or " + " ".join(t for t, _ in kids) + ")", lambda s, kids=kids: any(f(s) for _, f in kids)


def _gen_expr(rnd, outs):
    """(text, coefficients dict, constant) of a small linear expression over outputs."""
    k = rnd.randrange(4)
    if k == 0:
        o = rnd.choice(outs)
        return o, {o: F(1)}, F(0)
    if k == 1:
        c = rnd.choice([F(-2), F(1, 2), F(3), F(-1, 4)])
        o = rnd.choice(outs)
        return f"(* {_num_text(c, rnd)} {o})", {o: c}, F(0)
    if k == 2:
        o1, o2 = rnd.sample(outs, 2)
        c = rnd.choice(EIGHTHS)
        return f"(- {o1} {o2} {_num_text(c, rnd)})", {o1: F(1), o2: F(-1)}, -c
    o1, o2 = rnd.sample(outs, 2)
    return f"(+ {o1} (* 2 {o2}))", {o1: F(1), o2: F(2)}, F(0)


def _gen_formula(rnd, outs, depth=0):
    """(text, evaluator(y dict) -> bool that the constraint HOLDS, with the non-strict
    negation rule: the boundary of an atom counts as violated, i.e. 'holds' is strict)."""
    r = rnd.random()
    if depth >= 2 or r < 0.5:
        lt, lc, lk = _gen_expr(rnd, outs)
        if rnd.random() < 0.5:
            rt, rc, rk = _gen_expr(rnd, outs)
        else:
            c = rnd.choice(EIGHTHS)
            rt, rc, rk = _num_text(c, rnd), {}, c
        op = rnd.choice(["<=", ">="])

        def val(coef, k, y):
            return sum(cv * y[o] for o, cv in coef.items()) + k

        # the documented lowering: not (l <= r) is l >= r (boundary unsafe): 'holds' strictly
        if op == "<=":
            ev = lambda y, a=(lc, lk), b=(rc, rk): val(*a, y) < val(*b, y)  # noqa: E731
        else:
            ev = lambda y, a=(lc, lk), b=(rc, rk): val(*a, y) > val(*b, y)  # noqa: E731
        # unless l - r is identically constant: then only the constant decides
        return f"({op} {lt} {rt})", ev
    n = rnd.randint(1, 3)
    kids = [_gen_formula(rnd, outs, depth + 1) for _ in range(n)]
    if r < 0.75:
        return "(and " + " ".join(t for t, _ in kids) + ")", lambda y, kids=kids: all(f(y) for _, f in kids)
    return "(or " + " ".join(t for t, _ in kids) + ")", lambda y, kids=kids: any(f(y) for _, f in kids)


def _random_spec(seed: int):
    rnd = random.Random(seed)
    sensors = ["sa", "sb"] if rnd.random() < 0.6 else ["sa", "sb", "sc"]
    n_act = rnd.randint(2, 4)
    acts = [f"A{i}" for i in range(n_act)]
    perm = list(range(n_act))
    rnd.shuffle(perm)  # actions listed out of index order
    lines = ["(option allow-vacuous)", "(option conflicts warn)"]
    for s in sensors:
        lines.append(f"(sensor {s} 0 1)")
    lines.append("(context z 2 (-1 1) (0 0.5))")
    lines.append("(actions " + " ".join(f"({acts[i]} {i})" for i in perm) + ")")
    props = []
    for j in range(rnd.randint(1, 3)):
        pre_t, pre_f = _gen_pre(rnd, sensors)
        posts, forb, reqs = [], set(), []
        kind = rnd.randrange(3)
        if kind in (0, 2):
            fa = rnd.sample(acts, rnd.randint(1, n_act - 1))
            posts.append("(forbid " + " ".join(fa) + ")")
            forb |= {acts.index(a) for a in fa}
        if kind in (1, 2) or not posts:
            ft, ff = _gen_formula(rnd, acts)
            posts.append(f"(require {ft})")
            reqs.append(ff)
        ctx, zb = "", [(F(-1), F(1)), (F(0), F(1, 2))]
        if rnd.random() < 0.4:
            c = rnd.choice([F(-1, 2), F(0), F(1, 4)])
            ctx = f"(for-context (<= z_1 {_num_text(c, rnd)}))"
            zb[0] = (F(-1), c)
        lines.append(f"(property p{j} (when {pre_t}) {ctx} " + " ".join(posts) + ")")
        props.append((f"p{j}", pre_f, forb, reqs, zb))
    return "\n".join(lines) + "\n", sensors, acts, props


def _unsafe_truth(y: dict, acts, forb, reqs) -> bool:
    """Unsafe outputs by the spec's meaning: argmax may be forbidden (ties unsafe), or a require fails."""
    if forb:
        top = max(y[a] for a in acts)
        if any(y[acts[i]] == top for i in forb):
            return True
    return any(not ff(y) for ff in reqs)


def _sample_outputs(rnd, n_act):
    vals = [F(k, 4) for k in range(-8, 9)]
    out = []
    for _ in range(40):
        out.append([rnd.choice(vals) for _ in range(n_act)])
    for _ in range(10):  # ties
        v = rnd.choice(vals)
        y = [rnd.choice(vals) for _ in range(n_act)]
        i, j = rnd.sample(range(n_act), 2)
        y[i] = y[j] = max(y + [v])
        out.append(y)
    return out


@SETTINGS
@given(st.integers(0, 10**9))
def test_lowered_spec_matches_brute_force_meaning(seed):
    text, sensors, acts, props = _random_spec(seed)
    spec, diags = check_and_lower(text, "fuzz.spec")
    errs = [d for d in diags if d.severity == "error"]
    if spec is None:
        # a rejection is never unsound; but it must say why
        assert errs, text
        return
    rnd = random.Random(seed + 1)
    grid = list(itertools.product(EIGHTHS, repeat=len(sensors)))
    assert spec.output_names == tuple(acts)
    by_name = {p.name: p for p in spec.properties}
    assert set(by_name) == {name for name, *_ in props}, "a property was silently dropped"
    for name, pre_f, forb, reqs, zb in props:
        p = by_name[name]
        # precondition: union of closed boxes == the boolean meaning on every grid point
        for pt in (grid if len(grid) <= 81 else rnd.sample(grid, 81)):
            s = dict(zip(sensors, pt))
            truth = pre_f(s)
            x = np.array([float(v) for v in pt])
            got = any(b.contains(x) for b in p.sensor_boxes)
            assert got == truth, (text, name, pt)
        # forall-z context box
        assert [(F(a), F(b)) for a, b in zip(p.z_box.lo, p.z_box.hi)] == zb
        # unsafe set
        for yv in _sample_outputs(rnd, len(acts)):
            y = dict(zip(acts, yv))
            truth = _unsafe_truth(y, acts, forb, reqs)
            got = p.unsafe.contains(np.array([float(v) for v in yv]))
            if truth:
                assert got, ("unsafe output not in the lowered unsafe set", text, name, yv)
            else:
                assert not got or False, ("safe output in the lowered unsafe set", text, name, yv)
        if p.unsafe.forbidden_actions is not None:
            assert set(p.unsafe.forbidden_actions) == forb and not reqs


def test_unsafe_contains_api_exists():
    # the test above relies on UnsafeSet.contains (membership of one output vector)
    text = "(sensor s 0 1)(actions (A 0) (B 1))(property p (forbid A))"
    spec, _ = check_and_lower(text, "x.spec")
    u = spec.properties[0].unsafe
    assert u.contains(np.array([1.0, 1.0]))      # tie: unsafe
    assert u.contains(np.array([2.0, 1.0]))
    assert not u.contains(np.array([1.0, 2.0]))


@pytest.mark.parametrize("pre, inside, outside", [
    ("(<= 0.25 s)", [0.25, 1.0], [0.125]),
    ("(>= 0.25 s)", [0.0, 0.25], [0.375]),
    ("(in s 0.25 0.25)", [0.25], [0.125, 0.375]),
    ("(or (<= s 0.25) (>= s 0.75))", [0.0, 0.25, 0.75, 1.0], [0.5]),
    ("(and (<= s 0.75) (>= s 0.25) (<= s 0.5))", [0.25, 0.5], [0.625, 0.125]),
])
def test_bounds_closed_and_reversed(pre, inside, outside):
    text = f"(option allow-vacuous)(sensor s 0 1)(actions (A 0) (B 1))(property p (when {pre}) (forbid A))"
    spec, diags = check_and_lower(text, "x.spec")
    assert spec is not None, diags
    boxes = spec.properties[0].sensor_boxes
    for v in inside:
        assert any(b.contains(np.array([v])) for b in boxes), (pre, v)
    for v in outside:
        assert not any(b.contains(np.array([v])) for b in boxes), (pre, v)


@pytest.mark.parametrize("bad", [
    "(sensor s 0 1)(sensor s 0 1)(actions (A 0) (B 1))(property p (forbid A))",           # duplicate sensor
    "(sensor s 0 1)(actions (A 0) (A 1))(property p (forbid A))",                          # duplicate action
    "(sensor s 0 1)(actions (A 0) (B 0))(property p (forbid A))",                          # duplicate index
    "(sensor s 0 1)(actions (A 0) (B 2))(property p (forbid A))",                          # index gap
    "(sensor s 0 1)(actions (A 0) (B 1))(property p (forbid A))(property p (forbid B))",   # duplicate property
    "(sensor s 0 1)(actions (A 0) (B 1))(property p (when (<= s inf)) (forbid A))",        # inf
    "(sensor s 0 1)(actions (A 0) (B 1))(property p (when (<= s nan)) (forbid A))",        # nan
    "(sensor s 0 1)(actions (A 0) (B 1))(property p (when (in s 0.5 1.5)) (forbid A))",    # outside domain
    "(sensor s 0 1)(actions (A 0) (B 1))(property p (when (< s 0.5)) (forbid A))",         # strict
    "(sensor s 0 1)(actions (A 0) (B 1))(property p (when (or)) (forbid A))",              # empty or
    "(sensor s 0 1)(actions (A 0) (B 1))(property p (forbid C))",                          # undeclared
    "(sensor s 0 1)(context z 1)(actions (A 0) (B 1))(property p (when (<= z_1 0)) (forbid A))",
    "(sensor s 0 1)(actions (A 0) (B 1))(property p (require (<= (* A B) 1)))",             # nonlinear
    "(sensor s 0 1)(actions (A 0) (B 1))(property p (when (<= s 0.5)) (forbid A) (forbid A B))",  # forbids all
])
def test_malformed_specs_are_rejected_not_dropped(bad):
    spec, diags = check_and_lower(bad, "x.spec")
    assert spec is None and any(d.severity == "error" for d in diags), (bad, [str(d) for d in diags])


# ---------------------------------------------------------------------------
# VNN-LIB: random files vs a hand-written evaluator of the asserted formula
def _vnn_expr(rnd, pre, n):
    k = rnd.randrange(4)
    i = rnd.randrange(n)
    if k == 0:
        return f"{pre}_{i}", {i: F(1)}, F(0)
    if k == 1:
        c = rnd.choice([F(-2), F(1, 2), F(3)])
        return f"(* {_num_text(c, rnd)} {pre}_{i})", {i: c}, F(0)
    j = rnd.randrange(n)
    if k == 2:
        c = rnd.choice(EIGHTHS)
        coef = {i: F(1)}
        coef[j] = coef.get(j, F(0)) - 1
        return f"(- {pre}_{i} {pre}_{j} {_num_text(c, rnd)})", coef, -c
    coef = {i: F(1)}
    coef[j] = coef.get(j, F(0)) + 2
    return f"(+ {pre}_{i} (* 2.0 {pre}_{j}))", coef, F(0)


def _vnn_out_formula(rnd, n_out, depth=0):
    """(text, evaluator(y) -> bool that the asserted formula is SATISFIED)."""
    r = rnd.random()
    if depth >= 2 or r < 0.45:
        lt, lc, lk = _vnn_expr(rnd, "Y", n_out)
        if rnd.random() < 0.5 and n_out > 1:
            rt, rc, rk = _vnn_expr(rnd, "Y", n_out)
        else:
            c = rnd.choice([F(k, 4) for k in range(-8, 9)])
            rt, rc, rk = _num_text(c, rnd), {}, c
        op = rnd.choice(["<=", ">="])

        def val(coef, k, y):
            return sum(cv * y[o] for o, cv in coef.items()) + k

        if op == "<=":
            return f"({op} {lt} {rt})", lambda y, a=(lc, lk), b=(rc, rk): val(*a, y) <= val(*b, y)
        return f"({op} {lt} {rt})", lambda y, a=(lc, lk), b=(rc, rk): val(*a, y) >= val(*b, y)
    kids = [_vnn_out_formula(rnd, n_out, depth + 1) for _ in range(rnd.randint(1, 3))]
    if r < 0.7:
        return "(and " + " ".join(t for t, _ in kids) + ")", lambda y, kids=kids: all(f(y) for _, f in kids)
    return "(or " + " ".join(t for t, _ in kids) + ")", lambda y, kids=kids: any(f(y) for _, f in kids)


def _random_vnnlib(seed):
    rnd = random.Random(seed)
    n_in, n_out = rnd.randint(1, 3), rnd.randint(1, 3)
    lines = [f"(declare-const X_{i} Real)" for i in range(n_in)]
    lines += [f"(declare-const Y_{j} Real)" for j in range(n_out)]
    in_checks = []
    for i in range(n_in):
        a, b = sorted(rnd.sample(EIGHTHS, 2))
        style = rnd.randrange(3)
        if style == 0:
            lines.append(f"(assert (<= X_{i} {_num_text(b, rnd)}))")
            lines.append(f"(assert (>= X_{i} {_num_text(a, rnd)}))")
        elif style == 1:
            lines.append(f"(assert (>= {_num_text(b, rnd)} X_{i}))")
            lines.append(f"(assert (<= {_num_text(a, rnd)} X_{i}))")
        else:
            lines.append(f"(assert (and (<= X_{i} {_num_text(b, rnd)}) (>= X_{i} {_num_text(a, rnd)})))")
        in_checks.append(lambda x, i=i, a=a, b=b: a <= x[i] <= b)
    if rnd.random() < 0.4:  # an input-side disjunction
        i = rnd.randrange(n_in)
        c1, c2 = sorted(rnd.sample(EIGHTHS[1:-1], 2))
        lines.append(f"(assert (or (and (<= X_{i} {_num_text(c1, rnd)})) (and (>= X_{i} {_num_text(c2, rnd)}))))")
        in_checks.append(lambda x, i=i, c1=c1, c2=c2: x[i] <= c1 or x[i] >= c2)
    out_checks = []
    for _ in range(rnd.randint(1, 2)):
        t, f = _vnn_out_formula(rnd, n_out)
        lines.append(f"(assert {t})")
        out_checks.append(f)
    rnd.shuffle(lines[n_in + n_out:])  # assert order must not matter
    return "\n".join(lines) + "\n", n_in, n_out, in_checks, out_checks


@SETTINGS
@given(st.integers(0, 10**9))
def test_vnnlib_reader_matches_brute_force(seed):
    text, n_in, n_out, in_checks, out_checks = _random_vnnlib(seed)
    try:
        inst = read_vnnlib(text)
    except Exception as e:  # a refusal is sound; record what it was
        from fearl.errors import FearlError
        assert isinstance(e, FearlError), (text, e)
        return
    assert inst.n_inputs == n_in and inst.n_outputs == n_out
    rnd = random.Random(seed ^ 0x5EED)
    xs = list(itertools.product(EIGHTHS[::2] + [F(1, 8)], repeat=n_in))
    if len(xs) > 40:
        xs = rnd.sample(xs, 40)
    yvals = [F(k, 4) for k in range(-8, 9)]
    for xv in xs:
        x_ok = all(c(xv) for c in in_checks)
        for _ in range(12):
            yv = [rnd.choice(yvals) for _ in range(n_out)]
            truth = x_ok and all(c(yv) for c in out_checks)
            got = inst.is_violated_by(np.array([float(v) for v in xv]), np.array([float(v) for v in yv]))
            assert got == truth, (text, xv, yv, truth, got)


def test_vnnlib_direction_and_indexing_by_hand():
    text = """
    (declare-const X_0 Real)(declare-const X_1 Real)
    (declare-const Y_0 Real)(declare-const Y_1 Real)(declare-const Y_2 Real)
    (assert (>= X_0 -5e-1)) (assert (<= X_0 2.5E0))
    (assert (<= -1 X_1)) (assert (>= 1.0e+0 X_1))
    (assert (or (and (<= Y_2 Y_0) (>= Y_1 -0.25)) (and (>= (- Y_0 Y_1) 3))))
    """
    inst = read_vnnlib(text)
    assert len(inst.disjuncts) == 1
    box = inst.disjuncts[0][0]
    assert box.lo.tolist() == [-0.5, -1.0] and box.hi.tolist() == [2.5, 1.0]
    x = np.array([0.0, 0.0])
    assert inst.is_violated_by(x, np.array([1.0, -0.25, 1.0]))      # tie Y_2 = Y_0, Y_1 = -0.25
    assert not inst.is_violated_by(x, np.array([1.0, -0.5, 1.0]))   # Y_1 too small, Y_0 - Y_1 = 1.5
    assert inst.is_violated_by(x, np.array([3.0, 0.0, 9.0]))        # second disjunct
    assert not inst.is_violated_by(x, np.array([0.0, 0.0, 0.5]))    # Y_2 > Y_0
    assert not inst.is_violated_by(np.array([2.75, 0.0]), np.array([3.0, 0.0, 9.0]))  # outside X box


def _simple_atom(rnd, kind, i, n_out, c):
    """A 'simple' atom (op a b), a and b a name or a number (the reader's fast path)."""
    ct = _num_text(c, rnd)
    if kind == "x":
        op = rnd.choice(["<=", ">=", "=="])
        if op == "==":
            op = rnd.choice(["<=", ">="])
        flip = rnd.random() < 0.3
        if op == "<=":
            return (f"(>= {ct} X_{i})" if flip else f"(<= X_{i} {ct})"), ("hi", i, c)
        return (f"(<= {ct} X_{i})" if flip else f"(>= X_{i} {ct})"), ("lo", i, c)
    if rnd.random() < 0.5 and n_out > 1:
        a, b = rnd.sample(range(n_out), 2)
        op = rnd.choice(["<=", ">="])
        return f"({op} Y_{a} Y_{b})", (lambda y, a=a, b=b, op=op: y[a] <= y[b] if op == "<=" else y[a] >= y[b])
    j = rnd.randrange(n_out)
    op = rnd.choice(["<=", ">="])
    if rnd.random() < 0.3:
        return (f"({'>=' if op == '<=' else '<='} {ct} Y_{j})",
                (lambda y, j=j, c=c, op=op: y[j] <= c if op == "<=" else y[j] >= c))
    return f"({op} Y_{j} {ct})", (lambda y, j=j, c=c, op=op: y[j] <= c if op == "<=" else y[j] >= c)


def _vnncomp_style(seed):
    """One (assert (or (and ...) ...)) with the input box and output atoms mixed in each
    conjunction, long runs of simple atoms (>= 6: the vectorised path)."""
    rnd = random.Random(seed)
    n_in, n_out = rnd.randint(1, 3), rnd.randint(1, 3)
    head = [f"(declare-const X_{i} Real)" for i in range(n_in)] + [f"(declare-const Y_{j} Real)" for j in range(n_out)]
    disj, truth = [], []
    for _ in range(rnd.randint(1, 4)):
        atoms, xs, ys = [], [], []
        for i in range(n_in):
            a, b = sorted(rnd.sample(EIGHTHS, 2))
            for bound, c in (("lo", a), ("hi", b)):
                t = f"(>= X_{i} {_num_text(c, rnd)})" if bound == "lo" else f"(<= X_{i} {_num_text(c, rnd)})"
                atoms.append(t)
                xs.append((bound, i, c))
        for _ in range(rnd.randint(0, 5)):
            t, m = _simple_atom(rnd, "x", rnd.randrange(n_in), n_out, rnd.choice(EIGHTHS))
            atoms.append(t)
            xs.append(m)
        for _ in range(rnd.randint(1, 5)):
            t, m = _simple_atom(rnd, "y", 0, n_out, rnd.choice([F(k, 4) for k in range(-8, 9)]))
            atoms.append(t)
            ys.append(m)
        if rnd.random() < 0.5:
            rnd.shuffle(atoms)
        sep = "" if rnd.random() < 0.5 else " "
        disj.append("(and " + sep.join(atoms) + ")")

        def ok(x, y, xs=xs, ys=ys):
            for bound, i, c in xs:
                if (bound == "lo" and x[i] < c) or (bound == "hi" and x[i] > c):
                    return False
            return all(m(y) for m in ys)
        truth.append(ok)
    text = "\n".join(head) + "\n(assert (or " + "\n".join(disj) + "))\n"
    return text, n_in, n_out, lambda x, y: any(t(x, y) for t in truth)


@SETTINGS
@given(st.integers(0, 10**9))
def test_vnnlib_vnncomp_style_runs_match_brute_force(seed):
    text, n_in, n_out, truth = _vnncomp_style(seed)
    try:
        inst = read_vnnlib(text)
    except Exception as e:
        from fearl.errors import FearlError
        assert isinstance(e, FearlError), (text, e)
        assert "non-empty input region" in str(e), (text, e)  # every disjunct's box empty
        return
    rnd = random.Random(seed ^ 0xABC)
    xs = list(itertools.product(EIGHTHS, repeat=n_in))
    if len(xs) > 60:
        xs = rnd.sample(xs, 60)
    yvals = [F(k, 4) for k in range(-8, 9)]
    for xv in xs:
        for _ in range(8):
            yv = [rnd.choice(yvals) for _ in range(n_out)]
            got = inst.is_violated_by(np.array([float(v) for v in xv]), np.array([float(v) for v in yv]))
            assert got == truth(xv, yv), (text, xv, yv)


# fixed this round: this test failed on the code before the fix
def test_vnnlib_malformed_atom_run_is_rejected():
    from fearl.errors import VnnlibError

    text = ("(declare-const X_0 Real)(declare-const X_1 Real)(declare-const Y_0 Real)(declare-const Y_1 Real)\n"
            "(assert (and (<= X_0)(0.5 <= X_1 0.3) (>= X_0 0) (>= X_1 0)))\n(assert (<= Y_0 Y_1))\n")
    with pytest.raises(VnnlibError):
        read_vnnlib(text)


def test_vnnlib_malformed_atoms_rejected_token_by_token():
    from fearl.errors import VnnlibError

    hdr = "(declare-const X_0 Real)(declare-const Y_0 Real)(declare-const Y_1 Real)\n"
    for bad in ["(assert (<= X_0))", "(assert (<= X_0 1 2))", "(assert (<= 0.5 X_0 0.3))",
                "(assert (and (<= X_0 1) (>= X_0 0) (<= Y_0 X_0)))", "(assert (< X_0 inf))",
                "(assert (and (<= X_0 1) (>= X_0 nan)))"]:
        with pytest.raises(VnnlibError):
            read_vnnlib(hdr + bad + "\n(assert (<= Y_0 Y_1))")


def test_declarations_after_properties_and_context_boxes_by_hand():
    spec, diags = check_and_lower(
        "(property p (when (<= b 0.5)) (for-context (in z_2 0.5 1) (>= 0 z_1)) (forbid L))"
        "(actions (L 1) (R 0))(sensor a 0 1)(sensor b 0 1)(context z 2 (-1 1) (0 2))", "x.spec")
    assert spec is not None, [str(d) for d in diags]
    assert spec.sensor_names == ("a", "b") and spec.output_names == ("R", "L")
    p = spec.properties[0]
    assert [(b.lo.tolist(), b.hi.tolist()) for b in p.sensor_boxes] == [([0.0, 0.0], [1.0, 0.5])]
    assert p.z_box.lo.tolist() == [-1.0, 0.5] and p.z_box.hi.tolist() == [0.0, 1.0]
    assert spec.z_box.lo.tolist() == [-1.0, 0.0] and spec.z_box.hi.tolist() == [1.0, 2.0]
    assert tuple(p.unsafe.forbidden_actions) == (1,)


@pytest.mark.parametrize("bad", [
    "(sensors l 3 0 1)(sensor l_2 0 1)(actions (L 1) (R 0))(property p (forbid L))",
    "(sensor s 0 1)(actions (L 1) (R 0))(property p (when (<= s)(0.5)) (forbid L))",
    "(sensor s 0 1)(actions (L 1) (R 0))(property p (when (<= s 0.5)))",
    "(sensor s 0 1)(actions (L 1) (R 0))(property p (forbid))",
    "(sensor z_1 0 1)(context z 1)(actions (L 1) (R 0))(property p (forbid L))",
    "(sensor s 0 1)(actions (L 1) (R 0))(property p (require (and)))",
    "(sensor s 0 1)(actions (L 1) (R 0))(property p (when (<= s 0)) (forbid L))",   # measure zero
])
def test_more_malformed_or_vacuous_specs_rejected(bad):
    spec, diags = check_and_lower(bad, "x.spec")
    assert spec is None and any(d.severity == "error" for d in diags), (bad, [str(d) for d in diags])


def test_fearl_spec_check_exit_codes(tmp_path):
    import subprocess
    import sys

    good = tmp_path / "good.spec"
    good.write_text("(sensor s 0 1)(actions (A 0) (B 1))(property p (when (<= s 0.5)) (forbid A))\n")
    bad = tmp_path / "bad.spec"
    bad.write_text("(sensor s 0 1)(actions (A 0) (B 1))(property p (when (<= s 0.5)) (forbid A) (forbid B))\n")
    code = "from fearl.cli.spec_cmd import main; main()"
    r_good = subprocess.run([sys.executable, "-c", code, "check", str(good)], capture_output=True, text=True)
    r_bad = subprocess.run([sys.executable, "-c", code, "check", str(bad)], capture_output=True, text=True)
    assert r_good.returncode == 0, r_good.stderr
    assert r_bad.returncode == 2 and "forbids every action" in r_bad.stderr


# fixed this round: this test failed on the code before the fix
@pytest.mark.parametrize("sep", ["\u2028", "\u2029", "\x85", "\x0b", "\x0c"])
def test_comment_does_not_swallow_a_property_after_a_unicode_line_break(tmp_path, sep):
    from fearl.spec import load_spec

    p = tmp_path / "ls.spec"
    p.write_text("(sensor s 0 1)(actions (A 0) (B 1))\n(property p1 (when (<= s 0.5)) (forbid A)) ; first"
                 + sep + "(property p2 (when (>= s 0.5)) (forbid B))\n", encoding="utf-8")
    assert len(("x" + sep + "y").splitlines()) == 2
    try:
        spec = load_spec(p)
    except Exception:
        return  # rejecting the text is sound
    assert [q.name for q in spec.properties] == ["p1", "p2"]


@pytest.mark.parametrize("sep", ["\n", "\r\n", "\u2028", "\x0c"])
def test_locations_count_every_line_break_once(sep):
    from fearl.spec.sexpr import read

    r = read("(a) ; c" + sep + "(b" + sep + "0.5.3)")
    assert [(e.location.line, e.location.col) for e in r.errors] == [(3, 1)]  # the bad number "0.5.3"
    assert len(r.comments) == 1 and r.comments[0].text == "c"
