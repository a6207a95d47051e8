"""Canonical printer for ``.spec`` text.

* ``format_spec(ast)`` prints a syntax tree: ``parse(format_spec(ast)) == ast``
  and formatting is idempotent.  Comments are kept; comments written *inside*
  a top-level form are moved to just above it.
* ``format_spec(spec)`` prints a lowered :class:`~fearl.spec.property.Spec`
  (e.g. one read from VNN-LIB) as ``.spec`` text whose lowering gives back the
  same boxes and polytopes.  :attr:`Spec.digest` is the sha256 of this text,
  so it does not depend on comments, layout or sugar such as ``(sensors ...)``.
"""

from __future__ import annotations

import re

import numpy as np

from fearl.spec import ast as A
from fearl.spec.parser import parse_partial
from fearl.spec.resolve import resolve
from fearl.spec.text import fmt_num
from fearl.spec.validate import find_conflicts, vacuity

WIDTH = 100


def _n(x) -> str:
    return fmt_num(float(x))


# --- expressions -------------------------------------------------------------------
def _expr(e: A.Expr) -> str:
    if isinstance(e, A.Num):
        return _n(e.value)
    if isinstance(e, A.Var):
        return e.name
    op = {A.Add: "+", A.Sub: "-", A.Mul: "*"}[type(e)]
    parts = e.terms if not isinstance(e, A.Mul) else e.factors
    return "(" + op + " " + " ".join(_expr(t) for t in parts) + ")"


def _bound(b: A.Bound) -> str:
    if b.op == "in":
        return f"(in {b.var} {_n(b.lo)} {_n(b.hi)})"
    if b.op == "<=":
        return f"(<= {b.var} {_n(b.hi)})"
    return f"(>= {b.var} {_n(b.lo)})"


def _tree(node) -> tuple[str, list]:
    """(head text, children) for and/or nodes, or (text, None) for leaves."""
    if isinstance(node, A.Bound):
        return _bound(node), None
    if isinstance(node, A.Atom):
        return f"({node.op} {_expr(node.lhs)} {_expr(node.rhs)})", None
    head = "and" if isinstance(node, (A.PreAnd, A.FAnd)) else "or"
    return head, list(node.items)


def _flat(node) -> str:
    head, kids = _tree(node)
    if kids is None:
        return head
    return "(" + " ".join([head] + [_flat(k) for k in kids]) + ")"


def _pretty(node, indent: int) -> str:
    """One line if it fits in WIDTH, else one child per line."""
    flat = _flat(node)
    head, kids = _tree(node)
    if kids is None or indent + len(flat) <= WIDTH or not kids:
        return flat
    pad = " " * (indent + 2)
    return "(" + head + "\n" + "\n".join(pad + _pretty(k, indent + 2) for k in kids) + ")"


def _wrap(prefix: str, node, indent: int) -> str:
    """``(prefix NODE)`` with NODE pretty-printed after the prefix."""
    return f"({prefix} " + _pretty(node, indent + len(prefix) + 2) + ")"


# --- declarations ---------------------------------------------------------------------
def _decl(d: A.Decl) -> str:
    if isinstance(d, A.SensorDecl):
        return f"(sensor {d.name} {_n(d.lo)} {_n(d.hi)})"
    if isinstance(d, A.SensorVecDecl):
        return f"(sensors {d.base} {d.count} {_n(d.lo)} {_n(d.hi)})"
    if isinstance(d, A.ContextDecl):
        if not d.bounds:
            return f"(context {d.name} {d.dim})"
        if len(d.bounds) == 1 and d.dim != 1:
            return f"(context {d.name} {d.dim} {_n(d.bounds[0][0])} {_n(d.bounds[0][1])})"
        return f"(context {d.name} {d.dim} " + " ".join(f"({_n(a)} {_n(b)})" for a, b in d.bounds) + ")"
    if isinstance(d, A.OutputsDecl):
        kw = "actions" if d.discrete else "outputs"
        return f"({kw} " + " ".join(f"({it.name} {it.index})" for it in d.items) + ")"
    if isinstance(d, A.OptionDecl):
        return f"(option {d.name})" if d.value is None else f"(option {d.name} {d.value})"
    # property
    lines = [f"(property {d.name}"]
    if d.pre is not None:
        lines.append("  " + _wrap("when", d.pre, 2))
    if d.context:
        lines.append("  (for-context " + " ".join(_bound(b) for b in d.context) + ")")
    for p in d.posts:
        if isinstance(p, A.Forbid):
            lines.append("  (forbid " + " ".join(v.name for v in p.actions) + ")")
        else:
            lines.append("  " + _wrap("require", p.formula, 2))
    return "\n".join(lines) + ")"


def _comment(text: str) -> str:
    return ";" + (" " + text if text else "")


def format_ast(ast: A.SpecAST) -> str:
    """Canonical text of a syntax tree (ends with a newline)."""
    out: list[str] = []
    prev_group = None
    for k, it in enumerate(ast.items):
        # blank line between groups of declarations, before commented items and properties
        group = "sensor" if isinstance(it.decl, (A.SensorDecl, A.SensorVecDecl)) else type(it.decl).__name__
        if k > 0 and (group != prev_group or it.comments or group == "PropertyDecl"):
            out.append("")
        prev_group = group
        out.extend(_comment(c) for c in it.comments)
        text = _decl(it.decl)
        if it.trailing is not None:
            text += " " + _comment(it.trailing)
        out.append(text)
    if ast.final_comments:
        if out:
            out.append("")
        out.extend(_comment(c) for c in ast.final_comments)
    return "\n".join(out) + "\n" if out else ""


# --- lowered specs --------------------------------------------------------------------
_VEC_RE = re.compile(r"(.+)_(\d+)\Z")


def _sensor_decls(spec) -> list[str]:
    """(sensors base n lo hi) for runs base_1..base_n with equal domains, else (sensor ...)."""
    names, lo, hi = spec.sensor_names, spec.sensor_domain.lo, spec.sensor_domain.hi
    out, i = [], 0
    while i < len(names):
        m = _VEC_RE.match(names[i])
        j = i
        if m and m.group(2) == "1" and f"{m.group(1)}_0" not in names:  # X_0, X_1...: no sugar
            base = m.group(1)
            while (j + 1 < len(names) and names[j + 1] == f"{base}_{j + 2 - i}"
                   and lo[j + 1] == lo[i] and hi[j + 1] == hi[i]):
                j += 1
        if j > i:
            out.append(f"(sensors {m.group(1)} {j - i + 1} {_n(lo[i])} {_n(hi[i])})")
        else:
            out.append(f"(sensor {names[i]} {_n(lo[i])} {_n(hi[i])})")
        i = j + 1
    return out


def _context_decl(z) -> str | None:
    if z.dim == 0:
        return None
    if np.all(z.lo == -1.0) and np.all(z.hi == 1.0):
        return f"(context z {z.dim})"
    if np.all(z.lo == z.lo[0]) and np.all(z.hi == z.hi[0]) and z.dim != 1:
        return f"(context z {z.dim} {_n(z.lo[0])} {_n(z.hi[0])})"
    return f"(context z {z.dim} " + " ".join(f"({_n(a)} {_n(b)})" for a, b in zip(z.lo, z.hi)) + ")"


def _row_expr(a: np.ndarray, names) -> str:
    terms = []
    for j, c in enumerate(a):
        if c == 0:
            continue
        terms.append(names[j] if c == 1 else f"(* {_n(c)} {names[j]})")
    if not terms:  # keep an output name so the atom stays a constraint on the outputs
        return f"(* 0 {names[0]})" if len(names) else "0"
    return terms[0] if len(terms) == 1 else "(+ " + " ".join(terms) + ")"


def _ident(name: str) -> str:
    """A spec identifier for ``name`` (VNN-LIB-derived names may contain ``[0]``, ``-``...)."""
    out = re.sub(r"[^A-Za-z0-9_]", "_", name).rstrip("_") or "_"
    return "_" + out if out[0].isdigit() else out


def _row_atom(a: np.ndarray, b: float, names) -> str:
    """A constraint that must hold whose non-strict negation is exactly ``a . y <= b``.

    ``(>= e b)`` with ``e = a . y`` in general; simpler exact forms for
    ``-y_j <= b`` (``(<= y_j -b)``) and ``y_i - y_j <= 0`` (``(>= y_i y_j)``).
    """
    nz = [j for j in range(a.shape[0]) if a[j] != 0]
    if len(nz) == 1 and a[nz[0]] == -1:
        return f"(<= {names[nz[0]]} {_n(-b)})"
    if len(nz) == 2 and b == 0 and sorted(a[nz].tolist()) == [-1.0, 1.0]:
        i, j = (nz[0], nz[1]) if a[nz[0]] == 1 else (nz[1], nz[0])
        return f"(>= {names[i]} {names[j]})"
    return f"(>= {_row_expr(a, names)} {_n(b)})"


def format_lowered(spec) -> str:
    """Canonical ``.spec`` text of a lowered :class:`Spec` (no comments).

    Property names that are not identifiers are made so (``p[0]`` -> ``p_0``).
    """
    lines = _sensor_decls(spec)
    ctx = _context_decl(spec.z_box)
    if ctx:
        lines.append(ctx)
    kw = "actions" if spec.discrete_actions else "outputs"
    lines.append(f"({kw} " + " ".join(f"({nm} {i})" for i, nm in enumerate(spec.output_names)) + ")")
    dom = spec.sensor_domain
    zdim = spec.z_box.dim
    for p in spec.properties:
        lines.append("")
        lines.append(f"(property {_ident(p.name)}")
        conj = []
        for b in p.sensor_boxes:
            bounds = []
            for i in range(b.dim):
                nm, lo, hi = spec.sensor_names[i], float(b.lo[i]), float(b.hi[i])
                if lo > hi:  # an empty side (only under allow-vacuous): one-sided bounds re-lower to it
                    if lo != dom.lo[i]:
                        bounds.append(A.Bound(">=", nm, lo, None))
                    if hi != dom.hi[i]:
                        bounds.append(A.Bound("<=", nm, None, hi))
                elif lo != dom.lo[i] or hi != dom.hi[i]:
                    bounds.append(A.Bound("in", nm, lo, hi))
            conj.append(A.PreAnd(tuple(bounds)) if len(bounds) != 1 else bounds[0])
        pre = conj[0] if len(conj) == 1 else A.PreOr(tuple(conj))
        if not (isinstance(pre, A.PreAnd) and not pre.items):
            lines.append("  " + _wrap("when", pre, 2))
        zb = [A.Bound("in", f"z_{i + 1}", float(p.z_box.lo[i]), float(p.z_box.hi[i]))
              for i in range(zdim) if p.z_box.lo[i] != spec.z_box.lo[i] or p.z_box.hi[i] != spec.z_box.hi[i]]
        if zb:
            lines.append("  (for-context " + " ".join(_bound(b) for b in zb) + ")")
        u = p.unsafe
        if u.forbidden_actions and spec.discrete_actions:
            lines.append("  (forbid " + " ".join(spec.output_names[a] for a in u.forbidden_actions) + ")")
        elif not u.polytopes:
            lines.append("  (require (and))")  # nothing is unsafe
        else:
            # unsafe {A y <= b}  ==  violation of (require (or (>= A_i y b_i) ...)) (non-strict negation)
            for poly in u.polytopes:
                atoms = [_row_atom(poly.A[i], float(poly.b[i]), spec.output_names) for i in range(poly.A.shape[0])]
                body = atoms[0] if len(atoms) == 1 else "(or " + " ".join(atoms) + ")"
                lines.append("  (require " + body + ")")
        lines[-1] += ")"
    text = "\n".join(lines) + "\n"
    options = _needed_options(text)
    if options:
        # a lowered Spec was accepted already (or came from VNN-LIB, which has no
        # such checks): keep its text loadable
        k = lines.index("") if "" in lines else len(lines)
        lines[k:k] = options
        text = "\n".join(lines) + "\n"
    return text


def _needed_options(text: str) -> list[str]:
    """The options the text needs to lower: conflicts warn, allow-vacuous."""
    ast, errors = parse_partial(text)
    if errors:
        return []
    r = resolve(ast)
    out = []
    if find_conflicts(r)[0]:
        out.append("(option conflicts warn)")
    if any(d.severity == "error" for d in vacuity(r)):
        out.append("(option allow-vacuous)")
    return out


def format_spec(ast_or_spec) -> str:
    """Canonical ``.spec`` text of a :class:`SpecAST` or a lowered :class:`Spec`."""
    if isinstance(ast_or_spec, A.SpecAST):
        return format_ast(ast_or_spec)
    return format_lowered(ast_or_spec)
