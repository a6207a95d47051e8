"""Stage 2: S-expressions -> :class:`~fearl.spec.ast.SpecAST`.

Checks the *shape* of every form (keywords, arity, numbers, identifiers) and
collects every problem; name resolution and value checks are
:mod:`fearl.spec.resolve`'s job, whole-spec checks :mod:`fearl.spec.validate`'s.
:func:`parse_partial` returns the tree it could build plus the errors, so a
caller can still validate the rest.
"""

from __future__ import annotations

import math
import re

from fearl.errors import ErrorList, SourceLocation, SpecError
from fearl.spec import ast as A
from fearl.spec.sexpr import SAtom, SExpr, SList, read, to_text

IDENT_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
OPTION_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_-]*\Z")  # option names may contain '-' (allow-vacuous)
DECL_KEYWORDS = ("sensor", "sensors", "context", "actions", "outputs", "option", "property")
PROPERTY_KEYWORDS = ("when", "for-context", "forbid", "require")
_NAN = float("nan")
MAX_DIM = 100_000  # sizes and indices: keeps a typo like (sensors v 1000000000 0 1) from exhausting memory


class _Parser:
    def __init__(self, filename: str):
        self.filename = filename
        self.errors: list[SpecError] = []

    # --- helpers -------------------------------------------------------------
    def err(self, msg: str, node: SExpr | SourceLocation | None) -> None:
        loc = node if isinstance(node, SourceLocation) or node is None else node.loc
        self.errors.append(SpecError(msg, loc))

    def ident(self, node: SExpr, what: str) -> str | None:
        if isinstance(node, SAtom) and IDENT_RE.match(node.text):
            return node.text
        self.err(f"expected {what} (a name like s_x), got '{to_text(node)}'", node)
        return None

    def number(self, node: SExpr, what: str) -> float:
        if isinstance(node, SAtom):
            if node.is_number:
                v = float(node.text)
                if math.isfinite(v):
                    return v
                self.err(f"{what}: number out of range '{node.text}'", node)
                return _NAN
            if node.looks_numeric:  # "bad number" already reported by the reader
                return _NAN
        self.err(f"expected a number for {what}, got '{to_text(node)}'", node)
        return _NAN

    def integer(self, node: SExpr, what: str, minimum: int = 0, maximum: int = MAX_DIM) -> int | None:
        if isinstance(node, SAtom) and re.fullmatch(r"[+-]?\d+", node.text):
            v = int(node.text)
            if v < minimum:
                self.err(f"{what} must be >= {minimum}, got {v}", node)
                return None
            if v > maximum:
                self.err(f"{what} must be <= {maximum}, got {v}", node)
                return None
            return v
        if isinstance(node, SAtom) and node.looks_numeric and not node.is_number:
            return None  # reported by the reader
        self.err(f"expected a whole number for {what}, got '{to_text(node)}'", node)
        return None

    def arity(self, form: SList, allowed: tuple[int, ...], usage: str) -> bool:
        n = len(form.items) - 1
        if n in allowed:
            return True
        self.err(f"'{form.head}' takes {usage}; got {n} argument{'s' if n != 1 else ''}: {to_text(form)}", form)
        return False

    # --- top level ------------------------------------------------------------
    def decl(self, node: SExpr) -> A.Decl | None:
        if not isinstance(node, SList) or node.head not in DECL_KEYWORDS:
            what = to_text(node)
            if len(what) > 40:
                what = what[:37] + "..."
            self.err(f"expected a declaration ({', '.join(DECL_KEYWORDS)}), got '{what}'", node)
            return None
        return getattr(self, "_" + node.head)(node)

    def _sensor(self, f: SList):
        if not self.arity(f, (3,), "NAME LO HI"):
            return None
        name = self.ident(f.items[1], "a sensor name")
        lo, hi = self.number(f.items[2], "sensor lower bound"), self.number(f.items[3], "sensor upper bound")
        return None if name is None else A.SensorDecl(name, lo, hi, f.loc)

    def _sensors(self, f: SList):
        if not self.arity(f, (4,), "BASE COUNT LO HI"):
            return None
        base = self.ident(f.items[1], "a sensor vector name")
        count = self.integer(f.items[2], "sensor count", minimum=1)
        lo, hi = self.number(f.items[3], "sensor lower bound"), self.number(f.items[4], "sensor upper bound")
        if base is None or count is None:
            return None
        return A.SensorVecDecl(base, count, lo, hi, f.loc)

    def _context(self, f: SList):
        if len(f.items) < 3:
            self.err(f"'context' takes NAME DIM [LO HI | (LO HI)...]; got {to_text(f)}", f)
            return None
        name = self.ident(f.items[1], "a context name")
        dim = self.integer(f.items[2], "context dimension", minimum=0)
        rest = f.items[3:]
        bounds: list[tuple[float, float]] = []
        if not rest:
            pass
        elif all(isinstance(x, SAtom) for x in rest):
            if len(rest) != 2:
                self.err(f"'context' bounds are LO HI (one pair for every coordinate); got {to_text(f)}", f)
            else:
                bounds.append((self.number(rest[0], "context lower bound"), self.number(rest[1], "context upper bound")))
        else:
            for x in rest:
                if isinstance(x, SList) and len(x.items) == 2:
                    bounds.append((self.number(x.items[0], "context lower bound"),
                                   self.number(x.items[1], "context upper bound")))
                else:
                    self.err(f"expected a (LO HI) pair, got '{to_text(x)}'", x)
            if dim is not None and len(bounds) != dim and len(bounds) == len(rest):
                self.err(f"context {name} has dimension {dim} but {len(bounds)} (LO HI) pairs", f)
        if name is None or dim is None:
            return None
        return A.ContextDecl(name, dim, tuple(bounds), f.loc)

    def _outputs_like(self, f: SList, discrete: bool):
        items = []
        if len(f.items) < 2:
            self.err(f"'{f.head}' needs at least one (NAME INDEX) item", f)
        for x in f.items[1:]:
            if isinstance(x, SList) and len(x.items) == 2:
                name = self.ident(x.items[0], "an action name" if discrete else "an output name")
                idx = self.integer(x.items[1], "an index", minimum=0)
                if name is not None and idx is not None:
                    items.append(A.OutputItem(name, idx, x.loc))
            else:
                self.err(f"expected (NAME INDEX), got '{to_text(x)}'", x)
        return A.OutputsDecl(discrete, tuple(items), f.loc)

    def _actions(self, f: SList):
        return self._outputs_like(f, True)

    def _outputs(self, f: SList):
        return self._outputs_like(f, False)

    def _option(self, f: SList):
        if not self.arity(f, (1, 2), "NAME [VALUE]"):
            return None
        node = f.items[1]
        if isinstance(node, SAtom) and OPTION_RE.match(node.text):
            name = node.text
        else:
            self.err(f"expected an option name (like conflicts or allow-vacuous), got '{to_text(node)}'", node)
            name = None
        value = self.ident(f.items[2], "an option value") if len(f.items) == 3 else None
        if name is None or (len(f.items) == 3 and value is None):
            return None
        return A.OptionDecl(name, value, f.loc)

    def _property(self, f: SList):
        if len(f.items) < 2:
            self.err("'property' needs a NAME", f)
            return None
        name = self.ident(f.items[1], "a property name")
        pre: A.Pre | None = None
        context: list[A.Bound] = []
        posts: list[A.Post] = []
        seen_when = seen_ctx = had_post = False
        for sub in f.items[2:]:
            head = sub.head if isinstance(sub, SList) else None
            had_post = had_post or head in ("forbid", "require")
            if head == "when":
                if seen_when:
                    self.err("duplicate (when ...) in property; combine them with (and ...)", sub)
                seen_when = True
                if self.arity(sub, (1,), "one precondition (use (and ...) / (or ...))"):
                    p = self.pre(sub.items[1])
                    if p is not None and pre is None:
                        pre = p
            elif head == "for-context":
                if seen_ctx:
                    self.err("duplicate (for-context ...) in property", sub)
                seen_ctx = True
                for b in sub.items[1:]:
                    bb = self.pre(b)
                    if isinstance(bb, A.Bound):
                        context.append(bb)
                    elif bb is not None:
                        self.err("(for-context ...) takes bounds (in/<=/>=) on context variables only", b)
            elif head == "forbid":
                acts = []
                if len(sub.items) < 2:
                    self.err("(forbid ...) needs at least one action", sub)
                for a in sub.items[1:]:
                    n = self.ident(a, "an action name")
                    if n is not None:
                        acts.append(A.Var(n, a.loc))
                posts.append(A.Forbid(tuple(acts), sub.loc))
            elif head == "require":
                if len(sub.items) < 2:
                    self.err("(require ...) needs at least one constraint", sub)
                elif len(sub.items) == 2:
                    fm = self.formula(sub.items[1])
                    if fm is not None:
                        posts.append(A.Require(fm, sub.loc))
                else:  # (require F1 F2 ...) is (require (and F1 F2 ...))
                    fms = [self.formula(x) for x in sub.items[1:]]
                    if all(fm is not None for fm in fms):
                        posts.append(A.Require(A.FAnd(tuple(fms), sub.loc), sub.loc))
            else:
                self.err(f"expected one of ({' | '.join(PROPERTY_KEYWORDS)} ...) in property, got '{to_text(sub)}'", sub)
        if not had_post and name is not None:
            self.err(f"property {name} has no postcondition: add (forbid ...) or (require ...)", f)
        if name is None:
            return None
        return A.PropertyDecl(name, pre, tuple(context), tuple(posts), f.loc)

    # --- preconditions -------------------------------------------------------------
    def pre(self, node: SExpr) -> A.Pre | None:
        if not isinstance(node, SList) or node.head is None:
            self.err(f"expected a precondition ((in v lo hi), (<= v c), (>= v c), (and ...), (or ...)), "
                     f"got '{to_text(node)}'", node)
            return None
        h = node.head
        if h in ("and", "or"):
            items = [self.pre(x) for x in node.items[1:]]
            items = tuple(x for x in items if x is not None)
            if h == "or" and len(node.items) == 1:
                self.err("(or) with no disjunct is an empty precondition", node)
            return (A.PreAnd if h == "and" else A.PreOr)(items, node.loc)
        if h == "in":
            if not self.arity(node, (3,), "VAR LO HI"):
                return None
            v = self.ident(node.items[1], "a variable name")
            lo, hi = self.number(node.items[2], "lower bound"), self.number(node.items[3], "upper bound")
            return None if v is None else A.Bound("in", v, lo, hi, node.loc)
        if h in ("<=", ">="):
            if not self.arity(node, (2,), "VAR NUMBER (or NUMBER VAR)"):
                return None
            a, b = node.items[1], node.items[2]
            if isinstance(a, SAtom) and a.looks_numeric and isinstance(b, SAtom) and not b.looks_numeric:
                a, b, h = b, a, ("<=" if h == ">=" else ">=")  # (<= 0.2 x) is (>= x 0.2)
            v = self.ident(a, "a variable name")
            c = self.number(b, "bound")
            if v is None:
                return None
            return A.Bound("<=", v, None, c, node.loc) if h == "<=" else A.Bound(">=", v, c, None, node.loc)
        self.err(f"unknown precondition '{h}' (expected in, <=, >=, and, or)", node)
        return None

    # --- postconditions -------------------------------------------------------------
    def formula(self, node: SExpr) -> A.Formula | None:
        if not isinstance(node, SList) or node.head is None:
            self.err(f"expected a constraint ((<= e e), (>= e e), (and ...), (or ...)), got '{to_text(node)}'", node)
            return None
        h = node.head
        if h in ("and", "or"):
            items = tuple(x for x in (self.formula(y) for y in node.items[1:]) if x is not None)
            return (A.FAnd if h == "and" else A.FOr)(items, node.loc)
        if h in ("<=", ">="):
            if not self.arity(node, (2,), "two linear expressions"):
                return None
            lhs, rhs = self.expr(node.items[1]), self.expr(node.items[2])
            if lhs is None or rhs is None:
                return None
            return A.Atom(h, lhs, rhs, node.loc)
        if h in ("<", ">", "="):
            self.err(f"'{h}' is not supported: use <= or >= (constraints are closed; see docs/spec-language.md)", node)
            return None
        self.err(f"unknown constraint '{h}' (expected <=, >=, and, or)", node)
        return None

    def expr(self, node: SExpr) -> A.Expr | None:
        if isinstance(node, SAtom):
            if node.looks_numeric:
                v = self.number(node, "constant")
                return A.Num(v, node.loc)
            n = self.ident(node, "an output name or number")
            return None if n is None else A.Var(n, node.loc)
        h = node.head
        cls = {"+": A.Add, "-": A.Sub, "*": A.Mul}.get(h or "")
        if cls is None:
            self.err(f"unknown expression '{to_text(node)}' (expected +, -, *, a number or an output name)", node)
            return None
        if len(node.items) < 2:
            self.err(f"'{h}' needs at least one argument", node)
            return None
        args = [self.expr(x) for x in node.items[1:]]
        if any(a is None for a in args):
            return None
        return cls(tuple(args), node.loc)


def _attach_comments(forms, decls, comments) -> tuple[tuple[A.Item, ...], tuple[str, ...]]:
    """Give each top-level form its leading / inner / trailing comments."""
    spans = []
    for f in forms:
        start = (f.loc.line, f.loc.col)
        end = (f.end.line, f.end.col) if isinstance(f, SList) and f.end is not None else (
            (f.loc.line, f.loc.col + len(f.text)) if isinstance(f, SAtom) else (10**9, 0))
        spans.append((start, end))
    lead: list[list[str]] = [[] for _ in forms]
    inner: list[list[str]] = [[] for _ in forms]
    trail: list[str | None] = [None for _ in forms]
    final: list[str] = []
    k = 0
    for c in comments:
        pos = (c.loc.line, c.loc.col)
        while k < len(forms) and spans[k][1] < pos:
            k += 1
        # forms[:k] ended before the comment
        if (k > 0 and spans[k - 1][1][0] == pos[0] and trail[k - 1] is None
                and (k == len(forms) or pos < spans[k][0])):
            trail[k - 1] = c.text
        elif k == len(forms):
            final.append(c.text)
        elif pos < spans[k][0]:
            lead[k].append(c.text)
        else:
            inner[k].append(c.text)
    # comments of a form that could not be parsed are dropped with it (an error is reported)
    items = [A.Item(d, tuple(lead[i] + inner[i]), trail[i]) for i, d in enumerate(decls) if d is not None]
    return tuple(items), tuple(final)


def parse_partial(text: str, filename: str = "<string>") -> tuple[A.SpecAST, list[SpecError]]:
    """Read and parse ``text``; return the AST built so far and every syntax error.

    Forms that cannot be understood are dropped from the AST (their error is in
    the list), so the result can still be validated.
    """
    rr = read(text, filename)
    p = _Parser(filename)
    decls = [p.decl(f) for f in rr.forms]
    items, final = _attach_comments(rr.forms, decls, rr.comments)
    errors = list(rr.errors) + p.errors
    errors.sort(key=lambda e: (e.location.line, e.location.col) if e.location else (0, 0))
    return A.SpecAST(items, final, filename), errors


def parse_spec(text: str, filename: str = "<string>") -> A.SpecAST:
    """Parse the text of a ``.spec`` file.

    Args:
        text: file contents.
        filename: name used in error locations.

    Returns:
        The syntax tree (not yet validated: see :func:`fearl.spec.validate.validate`).

    Raises:
        SpecError / ErrorList: every syntax problem, located ``file:line:col``.
    """
    ast, errors = parse_partial(text, filename)
    ErrorList.raise_if_any(errors)
    return ast
