"""Syntax tree of a FEARL ``.spec`` file (what was written, before lowering).

Every node carries ``loc`` (a :class:`~fearl.errors.SourceLocation`) that is
excluded from ``==`` so that ``parse(print(ast)) == ast`` holds although the
printer lays the text out differently.  Numbers are kept as floats (``nan``
marks a number that failed to parse; that error is already reported).

Grammar: see ``docs/spec-language.md``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from fearl.errors import SourceLocation

Loc = SourceLocation | None


def _loc() -> Loc:
    return field(default=None, compare=False, repr=False)


# --- declarations -------------------------------------------------------------
@dataclass(frozen=True)
class SensorDecl:
    """``(sensor NAME LO HI)``: one safety-sensor input with domain ``[LO, HI]``."""

    name: str
    lo: float
    hi: float
    loc: Loc = _loc()


@dataclass(frozen=True)
class SensorVecDecl:
    """``(sensors BASE N LO HI)``: inputs ``BASE_1 .. BASE_N`` (1-based), each in ``[LO, HI]``."""

    base: str
    count: int
    lo: float
    hi: float
    loc: Loc = _loc()

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(f"{self.base}_{i}" for i in range(1, self.count + 1))


@dataclass(frozen=True)
class ContextDecl:
    """``(context NAME DIM [LO HI | (LO HI)...])``: the universally quantified box ``Z``.

    ``bounds`` has one ``(lo, hi)`` per coordinate when written per coordinate,
    one pair when uniform, and is empty for the default ``[-1, 1]^DIM``.
    Coordinates are named ``NAME_1 .. NAME_DIM``.
    """

    name: str
    dim: int
    bounds: tuple[tuple[float, float], ...] = ()
    loc: Loc = _loc()

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(f"{self.name}_{i}" for i in range(1, self.dim + 1))

    def coord_bounds(self) -> list[tuple[float, float]]:
        if not self.bounds:
            return [(-1.0, 1.0)] * self.dim
        if len(self.bounds) == 1 and self.dim != 1:
            return [self.bounds[0]] * self.dim
        return list(self.bounds)


@dataclass(frozen=True)
class OutputItem:
    """``(NAME INDEX)`` inside ``(actions ...)`` / ``(outputs ...)``."""

    name: str
    index: int
    loc: Loc = _loc()


@dataclass(frozen=True)
class OutputsDecl:
    """``(actions ...)`` (discrete: argmax picks the action) or ``(outputs ...)`` (continuous)."""

    discrete: bool
    items: tuple[OutputItem, ...]
    loc: Loc = _loc()


@dataclass(frozen=True)
class OptionDecl:
    """``(option NAME VALUE)``, e.g. ``(option conflicts warn)``, or a flag ``(option NAME)``
    (``value is None``), e.g. ``(option allow-vacuous)``."""

    name: str
    value: str | None
    loc: Loc = _loc()


# --- preconditions (boxes and unions of boxes) -------------------------------
@dataclass(frozen=True)
class Bound:
    """A bound on one variable.

    ``op`` is ``"in"`` (both ``lo`` and ``hi``), ``"<="`` (only ``hi``) or
    ``">="`` (only ``lo``); the missing side is ``None``.
    """

    op: str
    var: str
    lo: float | None
    hi: float | None
    loc: Loc = _loc()


@dataclass(frozen=True)
class PreAnd:
    """``(and P...)``; ``(and)`` is *true* (the whole domain)."""

    items: tuple["Pre", ...]
    loc: Loc = _loc()


@dataclass(frozen=True)
class PreOr:
    """``(or P...)``: a union of boxes after DNF normalisation."""

    items: tuple["Pre", ...]
    loc: Loc = _loc()


Pre = Bound | PreAnd | PreOr


# --- linear expressions over outputs -----------------------------------------
@dataclass(frozen=True)
class Num:
    value: float
    loc: Loc = _loc()


@dataclass(frozen=True)
class Var:
    name: str
    loc: Loc = _loc()


@dataclass(frozen=True)
class Add:
    """``(+ e...)``."""

    terms: tuple["Expr", ...]
    loc: Loc = _loc()


@dataclass(frozen=True)
class Sub:
    """``(- e)`` (negation) or ``(- e1 e2 ...)`` (``e1 - e2 - ...``)."""

    terms: tuple["Expr", ...]
    loc: Loc = _loc()


@dataclass(frozen=True)
class Mul:
    """``(* e...)``: at most one factor may contain a variable (linear)."""

    factors: tuple["Expr", ...]
    loc: Loc = _loc()


Expr = Num | Var | Add | Sub | Mul


# --- postconditions ------------------------------------------------------------
@dataclass(frozen=True)
class Atom:
    """``(<= lhs rhs)`` or ``(>= lhs rhs)``: a linear constraint that must HOLD."""

    op: str
    lhs: Expr
    rhs: Expr
    loc: Loc = _loc()


@dataclass(frozen=True)
class FAnd:
    items: tuple["Formula", ...]
    loc: Loc = _loc()


@dataclass(frozen=True)
class FOr:
    """``(or F...)``; ``(or)`` is *false* (every output violates)."""

    items: tuple["Formula", ...]
    loc: Loc = _loc()


Formula = Atom | FAnd | FOr


@dataclass(frozen=True)
class Forbid:
    """``(forbid A...)``: ``argmax f`` must not be any of these actions (ties count as unsafe)."""

    actions: tuple[Var, ...]
    loc: Loc = _loc()


@dataclass(frozen=True)
class Require:
    """``(require F)``: ``F`` must hold; its (non-strict) negation is the unsafe set."""

    formula: Formula
    loc: Loc = _loc()


Post = Forbid | Require


@dataclass(frozen=True)
class PropertyDecl:
    """``(property NAME [(when PRE)] [(for-context BOUND...)] POST...)``.

    ``pre`` is ``None`` when no ``when`` was written (the whole sensor domain).
    ``context`` restricts the context box for this property only.
    """

    name: str
    pre: Pre | None
    context: tuple[Bound, ...]
    posts: tuple[Post, ...]
    loc: Loc = _loc()


Decl = SensorDecl | SensorVecDecl | ContextDecl | OutputsDecl | OptionDecl | PropertyDecl


@dataclass(frozen=True)
class Item:
    """A top-level form with the comments that belong to it.

    Attributes:
        decl: the declaration.
        comments: comment lines written before it (and any inside it, which
            the canonical printer moves up here).
        trailing: a comment on the line where the form ends, if any.
    """

    decl: Decl
    comments: tuple[str, ...] = ()
    trailing: str | None = None


@dataclass(frozen=True)
class SpecAST:
    """A whole ``.spec`` file.

    Attributes:
        items: top-level forms in file order.
        final_comments: comments after the last form.
        filename: where it came from (not compared).
    """

    items: tuple[Item, ...]
    final_comments: tuple[str, ...] = ()
    filename: str = field(default="<string>", compare=False)

    def decls(self, kind=None) -> list:
        return [it.decl for it in self.items if kind is None or isinstance(it.decl, kind)]
