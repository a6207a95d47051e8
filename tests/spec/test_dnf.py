"""Normal forms (fearl.spec.dnf): precondition DNF, negated-requirement DNF, linear atoms."""

import numpy as np
import pytest

from fearl.spec import ast as A
from fearl.spec import parse_spec
from fearl.spec.dnf import MAX_DISJUNCTS, DnfTooLarge, Nonlinear, atom_violation, linearize, negate_dnf, pre_dnf

HEAD = "(sensor a 0 1)\n(sensor b 0 1)\n(outputs (y 0) (u 1))\n"


def prop(body):
    (p,) = parse_spec(HEAD + f"(property p {body})", "t.spec").decls(A.PropertyDecl)
    return p


def names(dnf):
    return [[(b.var, b.op) for b in conj] for conj in dnf]


def test_pre_dnf_distributes_and_over_or():
    p = prop("(when (and (or (<= a 0.2) (>= a 0.8)) (or (<= b 0.1) (in b 0.5 0.6)))) (require (<= y 1))")
    assert names(pre_dnf(p.pre)) == [[("a", "<="), ("b", "<=")], [("a", "<="), ("b", "in")],
                                     [("a", ">="), ("b", "<=")], [("a", ">="), ("b", "in")]]
    assert pre_dnf(None) == [[]]


def test_pre_dnf_and_negation_refuse_blow_up():
    ors = " ".join(f"(or (<= a {i / 100}) (>= b {i / 100}))" for i in range(13))  # 2^13 > MAX_DISJUNCTS
    assert 2 ** 13 > MAX_DISJUNCTS
    with pytest.raises(DnfTooLarge):
        pre_dnf(prop(f"(when (and {ors})) (require (<= y 1))").pre)
    reqs = " ".join(f"(and (<= y {i}) (>= u {i}))" for i in range(13))  # not (or (and ..)..) = and of ors
    with pytest.raises(DnfTooLarge):
        negate_dnf(prop(f"(require (or {reqs}))").posts[0].formula)


def test_negate_dnf_swaps_and_and_or():
    f = prop("(require (and (<= y 1) (or (>= u 2) (<= u -2))))").posts[0].formula
    got = [[(at.op, at.rhs.value) for at in conj] for conj in negate_dnf(f)]
    assert got == [[("<=", 1)], [(">=", 2), ("<=", -2)]]


def test_linearize_and_atom_violation():
    (atom,) = [prop("(require (<= (+ (* 2 y) (- u) 3) (* 0.5 u)))").posts[0].formula]
    assert linearize(atom.lhs) == ({"y": 2.0, "u": -1.0}, 3.0)
    a, b = atom_violation(atom, {"y": 0, "u": 1}, 2)  # violated where 2y - u + 3 >= 0.5u
    assert np.array_equal(a, [-2.0, 1.5]) and b == 3.0
    with pytest.raises(Nonlinear):
        linearize(prop("(require (<= (* y u) 1))").posts[0].formula.lhs)
