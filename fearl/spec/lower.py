"""Stage 4: validated AST -> immutable :class:`~fearl.spec.property.Spec`.

Lowering rules (documented in docs/spec-language.md):

* Preconditions are normalised to DNF; every disjunct is one box over **all**
  ``d_s`` sensors (a sensor a disjunct does not mention takes its declared
  domain).
* ``(forbid A...)`` -> :meth:`UnsafeSet.from_forbidden_actions` (ties unsafe).
* ``(require F)`` -> the unsafe set is the DNF of ``not F`` where each negated
  atom is **non-strict**: ``not (e <= c)`` is lowered to ``e >= c``.  The
  boundary therefore counts as unsafe, which is conservative (a verifier may
  report a violation exactly on the boundary; it never misses one).
* Several postconditions in one property must all hold: the unsafe sets are
  united.
"""

from __future__ import annotations

import hashlib
import itertools

import numpy as np

from fearl.errors import ErrorList
from fearl.spec import ast as A

MAX_DISJUNCTS = 4096  # DNF blow-up guard (precondition boxes or unsafe polytopes)


class DnfTooLarge(Exception):
    """Internal: a DNF would exceed :data:`MAX_DISJUNCTS` (turned into a SpecError)."""


# --- preconditions -------------------------------------------------------------------
def pre_dnf(pre: A.Pre | None) -> list[list[A.Bound]]:
    """Disjunctive normal form of a precondition: a list of conjunctions of bounds.

    ``None`` / ``(and)`` give ``[[]]`` (one box: the whole domain).

    Raises:
        DnfTooLarge: more than :data:`MAX_DISJUNCTS` disjuncts.
    """
    if pre is None:
        return [[]]
    if isinstance(pre, A.Bound):
        return [[pre]]
    if isinstance(pre, A.PreOr):
        out: list[list[A.Bound]] = []
        for it in pre.items:
            out.extend(pre_dnf(it))
            if len(out) > MAX_DISJUNCTS:
                raise DnfTooLarge()
        return out
    acc: list[list[A.Bound]] = [[]]
    for it in pre.items:
        sub = pre_dnf(it)
        if len(acc) * len(sub) > MAX_DISJUNCTS:
            raise DnfTooLarge()
        acc = [a + b for a, b in itertools.product(acc, sub)]
    return acc


# --- linear expressions --------------------------------------------------------------
class Nonlinear(Exception):
    """Internal: a product of two variable terms (``node`` is the offending Mul)."""

    def __init__(self, node):
        self.node = node


def linearize(e: A.Expr) -> tuple[dict[str, float], float]:
    """``e`` as ``(coefficients by variable name, constant)``.

    Raises:
        Nonlinear: ``e`` multiplies two non-constant factors.
    """
    if isinstance(e, A.Num):
        return {}, float(e.value)
    if isinstance(e, A.Var):
        return {e.name: 1.0}, 0.0
    if isinstance(e, A.Add) or isinstance(e, A.Sub):
        parts = [linearize(t) for t in e.terms]
        if isinstance(e, A.Sub):
            if len(parts) == 1:
                parts = [({k: -v for k, v in parts[0][0].items()}, -parts[0][1])]
            else:
                parts = [parts[0]] + [({k: -v for k, v in c.items()}, -k0) for c, k0 in parts[1:]]
        coef: dict[str, float] = {}
        const = 0.0
        for c, k0 in parts:
            for k, v in c.items():
                coef[k] = coef.get(k, 0.0) + v
            const += k0
        return coef, const
    # Mul
    coef, const = {}, 1.0
    var_seen = False
    for f in e.factors:
        c, k0 = linearize(f)
        if c:
            if var_seen:
                raise Nonlinear(e)
            var_seen = True
            coef = {k: v * const for k, v in c.items()}
            const = k0 * const
        else:
            coef = {k: v * k0 for k, v in coef.items()}
            const *= k0
    return coef, const


def atom_violation(atom: A.Atom, index: dict[str, int], n: int) -> tuple[np.ndarray, float]:
    """The closed violation half-space ``{y : a y <= b}`` of a constraint that must hold.

    ``(<= l r)`` is violated (non-strictly) where ``l >= r``, i.e.
    ``(r - l)`` coefficients ``<= const(l) - const(r)``; ``(>= l r)`` where
    ``l <= r``.
    """
    cl, kl = linearize(atom.lhs)
    cr, kr = linearize(atom.rhs)
    a = np.zeros(n)
    if atom.op == "<=":
        pos, neg, b = cr, cl, kl - kr
    else:
        pos, neg, b = cl, cr, kr - kl
    for k, v in pos.items():
        a[index[k]] += v
    for k, v in neg.items():
        a[index[k]] -= v
    return a, float(b)


def negate_dnf(f: A.Formula) -> list[list[A.Atom]]:
    """DNF of ``not f`` as lists of atoms whose (closed) violations are intersected.

    Raises:
        DnfTooLarge: more than :data:`MAX_DISJUNCTS` disjuncts.
    """
    if isinstance(f, A.Atom):
        return [[f]]
    if isinstance(f, A.FAnd):  # not (a and b) = not a or not b
        out: list[list[A.Atom]] = []
        for it in f.items:
            out.extend(negate_dnf(it))
            if len(out) > MAX_DISJUNCTS:
                raise DnfTooLarge()
        return out
    acc: list[list[A.Atom]] = [[]]  # not (a or b) = not a and not b
    for it in f.items:
        sub = negate_dnf(it)
        if len(acc) * len(sub) > MAX_DISJUNCTS:
            raise DnfTooLarge()
        acc = [x + y for x, y in itertools.product(acc, sub)]
    return acc


# --- the Spec ----------------------------------------------------------------------
def spec_digest(spec) -> str:
    """sha256 of the canonical printed text of the lowered spec (comments and sugar do not matter)."""
    from fearl.spec.printer import format_spec

    return hashlib.sha256(format_spec(spec).encode("utf-8")).hexdigest()


def lower(ast: A.SpecAST, source: str | None = None):
    """Validate and lower a syntax tree.

    Args:
        ast: from :func:`fearl.spec.parser.parse_spec`.
        source: path recorded in :attr:`Spec.source` (default: ``ast.filename``
            unless it is ``"<string>"``).

    Returns:
        The immutable :class:`~fearl.spec.property.Spec` (``digest`` set).

    Raises:
        SpecError / ErrorList: every error diagnostic of
        :func:`fearl.spec.validate.validate` (warnings do not raise).
    """
    from dataclasses import replace

    from fearl.spec.validate import analyze

    r = analyze(ast)
    ErrorList.raise_if_any([d.to_error() for d in r.errors])
    if source is None and ast.filename != "<string>":
        source = ast.filename
    spec = r.to_spec(source)
    return replace(spec, digest=spec_digest(spec))
