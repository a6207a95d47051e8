"""Stage 3: semantic checks of a parsed spec; every problem at once.

:func:`resolve` turns names into indices and preconditions into boxes,
recording a :class:`Diagnostic` for each problem (undeclared/duplicate names,
empty intervals, bounds outside the declared domain, bad action indices...).
:func:`validate` adds the whole-spec checks: a property forbidding every
action, and **conflicts**: overlapping properties whose forbidden sets
together leave no allowed action (no policy can satisfy the spec there).
Conflicts are errors unless the spec says ``(option conflicts warn)``.

**Vacuity** (a property that would hold without checking anything) is an
error unless the spec says ``(option allow-vacuous)``: an empty or
measure-zero precondition, an empty unsafe set, a spec with no properties.
Bounds whose width overflows float64 are always errors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from fearl.box import Box
from fearl.errors import SourceLocation, SpecError
from fearl.spec import ast as A
from fearl.spec.lower import DnfTooLarge, MAX_DISJUNCTS, Nonlinear, atom_violation, linearize, negate_dnf, pre_dnf

#: known options: name -> allowed values (``None``: a flag without a value)
OPTIONS: dict[str, tuple[str, ...] | None] = {"conflicts": ("error", "warn"), "allow-vacuous": None}
VACUOUS_HINT = "add (option allow-vacuous) to accept this"
MAX_CONFLICT_NODES = 20000  # cap on the overlap enumeration (reported when hit)
MAX_CONFLICTS_REPORTED = 50


@dataclass(frozen=True)
class Diagnostic:
    """One finding of validation.

    Attributes:
        severity: ``"error"`` (the spec is rejected) or ``"warning"``.
        location: where (``None`` for whole-file problems without a place).
        message: text without the location prefix, with the offending values.
    """

    severity: str
    location: SourceLocation | None
    message: str
    kind: str = field(default="", compare=False)  # "vacuous" for the checks (option allow-vacuous) downgrades

    def __str__(self) -> str:
        prefix = f"{self.location}: " if self.location else ""
        return f"{prefix}{'warning: ' if self.severity == 'warning' else ''}{self.message}"

    def to_error(self) -> SpecError:
        return SpecError(self.message, self.location)


def fmt_num(x: float) -> str:
    """Shortest text that reads back as ``x`` (``1`` for ``1.0``)."""
    if x != x:
        return "nan"
    r = repr(float(x))
    if r.endswith(".0"):
        r = r[:-2]
    if r == "-0":
        r = "0"
    return r


def interval_text(lo: float, hi: float) -> str:
    return f"[{fmt_num(lo)}, {fmt_num(hi)}]"


@dataclass
class ResolvedProperty:
    name: str
    loc: SourceLocation | None
    boxes: list[tuple[np.ndarray, np.ndarray, SourceLocation | None]]
    z_lo: np.ndarray
    z_hi: np.ndarray
    forbidden: set[int] | None  # only-forbid properties on discrete actions
    polytopes: list[tuple[np.ndarray, np.ndarray]]  # unsafe {A y <= b} (forbid ones excluded)
    has_require: bool = False


@dataclass
class Resolved:
    """Names -> indices, preconditions -> boxes (internal to validate/lower)."""

    filename: str
    sensor_names: list[str] = field(default_factory=list)
    sensor_lo: list[float] = field(default_factory=list)
    sensor_hi: list[float] = field(default_factory=list)
    context_name: str = "z"
    z_lo: np.ndarray = field(default_factory=lambda: np.zeros(0))
    z_hi: np.ndarray = field(default_factory=lambda: np.zeros(0))
    output_names: list[str] = field(default_factory=list)
    discrete: bool = True
    has_outputs: bool = False
    bad_outputs: set[str] = field(default_factory=set)  # declared with an invalid index (already reported)
    options: dict[str, str] = field(default_factory=dict)
    properties: list[ResolvedProperty] = field(default_factory=list)
    diagnostics: list[Diagnostic] = field(default_factory=list)

    @property
    def errors(self) -> list[Diagnostic]:
        return [d for d in self.diagnostics if d.severity == "error"]

    def error(self, loc, msg) -> None:
        d = Diagnostic("error", loc, msg)
        if d not in self.diagnostics:
            self.diagnostics.append(d)

    def warn(self, loc, msg) -> None:
        d = Diagnostic("warning", loc, msg)
        if d not in self.diagnostics:
            self.diagnostics.append(d)

    def vacuous(self, loc, msg: str, hint: str = "; " + VACUOUS_HINT) -> None:
        """A vacuity finding: an error, or a warning under ``(option allow-vacuous)``.

        ``msg`` is the text without the hint; ``hint`` is appended to errors only.
        """
        allowed = "allow-vacuous" in self.options
        d = Diagnostic("warning" if allowed else "error", loc, msg if allowed else msg + hint, "vacuous")
        if d not in self.diagnostics:
            self.diagnostics.append(d)

    def prop(self, name: str) -> ResolvedProperty:
        for p in self.properties:
            if p.name == name:
                return p
        raise KeyError(name)

    @property
    def domain(self) -> Box:
        return Box(self.sensor_lo, self.sensor_hi)

    def to_spec(self, source: str | None):
        from fearl.spec.property import Polytope, Property, Spec, UnsafeSet

        n = len(self.output_names)
        props = []
        for p in self.properties:
            if p.forbidden is not None and not p.polytopes:
                unsafe = UnsafeSet.from_forbidden_actions(sorted(p.forbidden), n)
            else:
                polys = []
                if p.forbidden:
                    polys.extend(UnsafeSet.from_forbidden_actions(sorted(p.forbidden), n).polytopes)
                polys.extend(Polytope(Am, b) for Am, b in p.polytopes)
                unsafe = UnsafeSet(tuple(polys), n, None)
            boxes = tuple(Box(lo, hi) for lo, hi, _ in p.boxes)
            props.append(Property(p.name, boxes, Box(p.z_lo, p.z_hi), unsafe, p.loc))
        return Spec(
            sensor_names=tuple(self.sensor_names),
            sensor_domain=Box(self.sensor_lo, self.sensor_hi),
            z_box=Box(self.z_lo, self.z_hi),
            output_names=tuple(self.output_names),
            discrete_actions=self.discrete,
            properties=tuple(props),
            source=source,
        )


def _file_loc(ast: A.SpecAST) -> SourceLocation:
    return SourceLocation(ast.filename, 1, 1)


def resolve(ast: A.SpecAST) -> Resolved:
    """Resolve names and build boxes / unsafe sets, recording every problem."""
    r = Resolved(ast.filename)
    kinds: dict[str, tuple[str, SourceLocation | None]] = {}  # name -> (kind, where declared)

    def declare(name: str, kind: str, loc) -> bool:
        if name in kinds:
            k, where = kinds[name]
            r.error(loc, f"duplicate name {name}: already declared as {k}" + (f" at {where}" if where else ""))
            return False
        kinds[name] = (kind, loc)
        return True

    def check_interval(name, lo, hi, loc) -> bool:
        """Empty, non-finite and overflowing declared bounds; True when ``[lo, hi]`` is usable."""
        if lo != lo or hi != hi:  # a number that did not parse (already reported)
            return False
        if not (math.isfinite(lo) and math.isfinite(hi)):
            r.error(loc, f"bounds of {name} {interval_text(lo, hi)} are not finite")
            return False
        if lo > hi:
            r.error(loc, f"empty interval for {name}: {fmt_num(lo)} > {fmt_num(hi)}")
            return False
        if not math.isfinite(hi - lo):
            r.error(loc, f"bounds of {name} {interval_text(lo, hi)} are too large: their width overflows float64")
            return False
        if not math.isfinite(lo + hi):
            r.error(loc, f"bounds of {name} {interval_text(lo, hi)} are too large: their midpoint "
                         "(lo + hi) / 2 overflows float64")
            return False
        return True

    # --- declarations ------------------------------------------------------------
    contexts = ast.decls(A.ContextDecl)
    outputs = ast.decls(A.OutputsDecl)
    for d in ast.decls():
        if isinstance(d, A.SensorDecl):
            check_interval(d.name, d.lo, d.hi, d.loc)
            if declare(d.name, "a sensor", d.loc):
                r.sensor_names.append(d.name)
                r.sensor_lo.append(d.lo)
                r.sensor_hi.append(d.hi)
        elif isinstance(d, A.SensorVecDecl):
            check_interval(f"{d.base}_1..{d.base}_{d.count}", d.lo, d.hi, d.loc)
            for nm in d.names:
                if declare(nm, "a sensor", d.loc):
                    r.sensor_names.append(nm)
                    r.sensor_lo.append(d.lo)
                    r.sensor_hi.append(d.hi)
        elif isinstance(d, A.OptionDecl):
            allowed = OPTIONS.get(d.name, ())
            if d.name not in OPTIONS:
                r.error(d.loc, f"unknown option {d.name} (known: {', '.join(sorted(OPTIONS))})")
            elif allowed is None and d.value is not None:
                r.error(d.loc, f"option {d.name} is a flag and takes no value: write (option {d.name}), "
                               f"got {d.value}")
            elif allowed is not None and d.value not in allowed:
                r.error(d.loc, f"option {d.name} must be one of {', '.join(allowed)}, got {d.value or 'no value'}")
            elif d.name in r.options:
                r.error(d.loc, f"option {d.name} given twice")
            else:
                r.options[d.name] = d.value or ""
    if len(contexts) > 1:
        for d in contexts[1:]:
            r.error(d.loc, f"only one (context ...) is allowed; first one at {contexts[0].loc}")
    if contexts:
        c = contexts[0]
        r.context_name = c.name
        cb = c.coord_bounds()
        if c.bounds and len(c.bounds) not in (1, c.dim):
            r.error(c.loc, f"context {c.name} has dimension {c.dim} but {len(c.bounds)} (LO HI) pairs")
            cb = [(-1.0, 1.0)] * c.dim
        if len(c.bounds) == 1 and c.dim > 1:  # uniform bounds: one finding for every coordinate
            check_interval(f"{c.name}_1..{c.name}_{c.dim}", *c.bounds[0], c.loc)
        elif c.bounds:
            for i, (lo, hi) in enumerate(cb):
                if not check_interval(f"{c.name}_{i + 1}", lo, hi, c.loc) and lo == lo and hi == hi and lo > hi:
                    break  # one empty coordinate is enough
        r.z_lo = np.array([b[0] for b in cb], dtype=np.float64)
        r.z_hi = np.array([b[1] for b in cb], dtype=np.float64)
        for nm in c.names:
            declare(nm, "a context variable", c.loc)
    if not outputs:
        r.error(_file_loc(ast), "no (actions ...) or (outputs ...) declaration")
    else:
        for d in outputs[1:]:
            r.error(d.loc, f"only one (actions ...) or (outputs ...) is allowed; first one at {outputs[0].loc}")
        od = outputs[0]
        r.has_outputs = True
        r.discrete = od.discrete
        kind = "an action" if od.discrete else "an output"
        n = len(od.items)
        names: list[str | None] = [None] * n
        for it in od.items:
            declare(it.name, kind, it.loc)
            if it.index >= n:
                r.error(it.loc, f"{kind[3:] if kind.startswith('an ') else kind} index {it.index} of {it.name} "
                                f"out of range: {n} declared, indices must be 0..{n - 1}")
            elif names[it.index] is not None:
                r.error(it.loc, f"duplicate index {it.index}: {names[it.index]} and {it.name}")
            else:
                names[it.index] = it.name
        r.output_names = [nm if nm is not None else f"_unused_{i}" for i, nm in enumerate(names)]
        r.bad_outputs = {it.name for it in od.items if it.name not in names}
    sensor_index = {nm: i for i, nm in enumerate(r.sensor_names)}
    z_names = contexts[0].names if contexts else ()
    z_index = {nm: i for i, nm in enumerate(z_names)}
    out_index = {nm: i for i, nm in enumerate(r.output_names) if nm in kinds}
    dom_lo, dom_hi = np.array(r.sensor_lo, dtype=np.float64), np.array(r.sensor_hi, dtype=np.float64)

    def bound_interval(b: A.Bound, lo0: float, hi0: float) -> tuple[float, float]:
        return (b.lo if b.lo is not None else lo0), (b.hi if b.hi is not None else hi0)

    reported: set[int] = set()  # id() of bounds that already have an error

    def check_bound(b: A.Bound, table: dict[str, int], los, his, what: str, other: dict[str, int], other_msg: str):
        reported.add(id(b))
        if b.var not in table:
            if b.var in other:
                r.error(b.loc, f"{b.var} is {other_msg}")
            elif b.var in kinds:
                r.error(b.loc, f"{b.var} is {kinds[b.var][0]}, not {what}")
            else:
                r.error(b.loc, f"undeclared {what} {b.var}")
            return
        i = table[b.var]
        lo, hi = bound_interval(b, los[i], his[i])
        if lo != lo or hi != hi:
            return
        if b.op == "in" and lo > hi:
            r.error(b.loc, f"empty interval for {b.var}: {fmt_num(lo)} > {fmt_num(hi)}")
        elif lo < los[i] or hi > his[i]:
            r.error(b.loc, f"precondition {b.var} in {interval_text(lo, hi)} is outside its declared domain "
                           f"{interval_text(los[i], his[i])}")
        else:
            reported.discard(id(b))

    def walk_bounds(p):
        if isinstance(p, A.Bound):
            yield p
        elif p is not None:
            for it in p.items:
                yield from walk_bounds(it)

    # --- properties ------------------------------------------------------------------
    seen_props: dict[str, SourceLocation | None] = {}
    for d in ast.decls(A.PropertyDecl):
        if d.name in seen_props:
            where = seen_props[d.name]
            r.error(d.loc, f"duplicate property name {d.name}" + (f" (first at {where})" if where else ""))
        seen_props.setdefault(d.name, d.loc)
        ok = True
        n_errors = len(r.errors)
        for b in walk_bounds(d.pre):
            check_bound(b, sensor_index, r.sensor_lo, r.sensor_hi, "sensor", z_index,
                        f"a context variable: restrict it with (for-context ...), not in (when ...)")
        for b in d.context:
            check_bound(b, z_index, list(r.z_lo), list(r.z_hi), "context variable", sensor_index,
                        "a sensor: bound it in (when ...), not in (for-context ...)")
        # boxes
        boxes = []
        try:
            dnf = pre_dnf(d.pre)
        except DnfTooLarge:
            r.error(d.pre.loc if d.pre is not None else d.loc,
                    f"precondition of {d.name} has more than {MAX_DISJUNCTS} boxes after DNF normalisation")
            dnf, ok = [], False
        if isinstance(d.pre, A.PreOr) and not d.pre.items:
            ok = False
        emptied: list[A.Bound | None] = []  # per box: the unreported bound that made it empty
        for conj in dnf:
            lo, hi = dom_lo.copy(), dom_hi.copy()
            where = conj[0].loc if conj else (d.pre.loc if d.pre is not None else d.loc)
            culprit: A.Bound | None = None
            for b in conj:
                if b.var not in sensor_index:
                    ok = False
                    continue
                i = sensor_index[b.var]
                blo, bhi = bound_interval(b, lo[i], hi[i])
                if blo != blo or bhi != bhi:
                    ok = False
                    continue
                box_was_empty = bool(np.any(lo > hi))
                was_empty = lo[i] > hi[i]
                lo[i], hi[i] = max(lo[i], blo), min(hi[i], bhi)
                if lo[i] > hi[i] and not was_empty:
                    if not box_was_empty:
                        culprit = None if id(b) in reported else b
                    if not (b.op == "in" and b.lo > b.hi):
                        within = bound_interval(b, dom_lo[i], dom_hi[i])
                        if within[0] <= within[1]:
                            r.error(b.loc, f"empty interval for {b.var}: {fmt_num(lo[i])} > {fmt_num(hi[i])} "
                                           f"(conjunction of bounds in {d.name})")
                            culprit = None
            boxes.append((lo, hi, where))
            emptied.append(culprit)
        if ok:
            _precondition_vacuity(r, d.name, boxes, emptied, dom_lo, dom_hi, sensor_index)
        z_lo, z_hi = r.z_lo.copy(), r.z_hi.copy()
        for b in d.context:
            if b.var in z_index:
                i = z_index[b.var]
                blo, bhi = bound_interval(b, z_lo[i], z_hi[i])
                if blo == blo and bhi == bhi:
                    z_lo[i], z_hi[i] = max(z_lo[i], blo), min(z_hi[i], bhi)
                    if z_lo[i] > z_hi[i] and not (b.op == "in" and b.lo > b.hi):
                        r.error(b.loc, f"empty interval for {b.var}: {fmt_num(z_lo[i])} > {fmt_num(z_hi[i])}")
        # postconditions
        forbidden: set[int] | None = None
        polys: list[tuple[np.ndarray, np.ndarray]] = []
        has_require = False
        n_out = len(r.output_names)
        for post in d.posts:
            if isinstance(post, A.Forbid):
                if r.has_outputs and not r.discrete:
                    r.error(post.loc, "(forbid ...) needs discrete (actions ...); this spec declares continuous "
                                      "(outputs ...): use (require ...)")
                    continue
                forbidden = set() if forbidden is None else forbidden
                for v in post.actions:
                    if v.name not in out_index:
                        if v.name in r.bad_outputs:
                            pass
                        elif v.name in kinds:
                            r.error(v.loc, f"{v.name} is {kinds[v.name][0]}, not an action")
                        else:
                            r.error(v.loc, f"undeclared action {v.name}")
                        ok = False
                    elif out_index[v.name] in forbidden:
                        r.warn(v.loc, f"action {v.name} is forbidden twice in {d.name}")
                    else:
                        forbidden.add(out_index[v.name])
            else:
                has_require = True
                atoms_ok = True
                for atom in _atoms(post.formula):
                    try:
                        cl, _ = linearize(atom.lhs)
                        cr, _ = linearize(atom.rhs)
                    except Nonlinear as nl:
                        r.error(nl.node.loc, "nonlinear term: a product may contain at most one output variable")
                        atoms_ok = False
                        continue
                    used = set(cl) | set(cr)
                    for v in _vars(atom):
                        if v.name not in out_index:
                            what = "action or output" if r.discrete else "output"
                            if v.name in r.bad_outputs:
                                pass
                            elif v.name in kinds:
                                r.error(v.loc, f"{v.name} is {kinds[v.name][0]}, not an {what}: (require ...) "
                                               f"constrains the network outputs")
                            else:
                                r.error(v.loc, f"undeclared {what} {v.name}")
                            atoms_ok = False
                    if not used and atoms_ok:
                        r.error(atom.loc, "constraint mentions no output variable")
                        atoms_ok = False
                    if atoms_ok:
                        a_row, b_row = atom_violation(atom, out_index, n_out)
                        if not (np.all(np.isfinite(a_row)) and math.isfinite(b_row)):
                            r.error(atom.loc, "constraint coefficients or constant overflow float64")
                            atoms_ok = False
                if not atoms_ok:
                    ok = False
                    continue
                try:
                    neg = negate_dnf(post.formula)
                except DnfTooLarge:
                    r.error(post.loc, f"negation of this requirement has more than {MAX_DISJUNCTS} polytopes")
                    ok = False
                    continue
                for conj in neg:
                    rows = [atom_violation(a, out_index, n_out) for a in conj]
                    Am = np.array([a for a, _ in rows], dtype=np.float64).reshape(len(rows), n_out)
                    polys.append((Am, np.array([b for _, b in rows], dtype=np.float64)))
        if ok and len(r.errors) == n_errors and not forbidden and not any(_polytope_nonempty(Am, b) for Am, b in polys):
            r.vacuous(d.loc, f"property {d.name} forbids nothing: its unsafe set is empty, so it holds vacuously",
                      f" ({VACUOUS_HINT})")
        if ok:
            r.properties.append(ResolvedProperty(d.name, d.loc, boxes, z_lo, z_hi, forbidden, polys, has_require))
    if not ast.decls(A.PropertyDecl):
        r.vacuous(_file_loc(ast), "spec declares no properties: nothing would be verified", f" ({VACUOUS_HINT})")
    return r


def _bound_text(b: A.Bound) -> str:
    if b.op == "<=":
        return f"{b.var} <= {fmt_num(b.hi)}"
    if b.op == ">=":
        return f"{b.var} >= {fmt_num(b.lo)}"
    return f"{b.var} in {interval_text(b.lo, b.hi)}"


def _flat_coords(lo, hi, dom_lo, dom_hi, names) -> list[str]:
    """``name = v`` for coordinates where the box is a single value but the domain is not."""
    return [f"{names[i]} = {fmt_num(lo[i])}" for i in range(lo.size) if lo[i] == hi[i] and dom_lo[i] < dom_hi[i]]


def _precondition_vacuity(r: Resolved, name: str, boxes, emptied, dom_lo, dom_hi, sensor_index) -> None:
    """Empty and measure-zero preconditions (measure taken in the domain's own non-flat coordinates).

    An empty box whose emptiness is not already an error is a vacuity finding
    (``(<= v c)`` below the domain); a precondition whose every box is empty or
    flat has measure zero, also a finding; a flat box next to a full-dimensional
    one is only a warning (it adds nothing to the share of the sensor space).
    """
    if np.any(dom_lo > dom_hi):
        return  # an empty declared domain is reported already
    names = list(sensor_index)
    several = len(boxes) > 1
    full, flat = False, []
    for (lo, hi, where), culprit in zip(boxes, emptied):
        if np.any(lo > hi):
            if culprit is not None:
                i = sensor_index[culprit.var]
                what = (f"empty disjunct of the precondition of {name}" if several
                        else f"empty precondition of {name}")
                r.vacuous(culprit.loc, f"{what}: {_bound_text(culprit)} leaves nothing of its declared domain "
                                       f"{interval_text(dom_lo[i], dom_hi[i])}"
                                       + ("" if several else "; the property would hold vacuously"),
                          f" ({VACUOUS_HINT})")
            continue
        fc = _flat_coords(lo, hi, dom_lo, dom_hi, names)
        if fc:
            flat.append((where, fc))
        else:
            full = True
    if not flat:
        return
    if full:
        for where, fc in flat:
            r.warn(where, f"disjunct of the precondition of {name} has measure zero ({', '.join(fc[:3])}): "
                          "it adds nothing to the share of the sensor space")
        return
    where, fc = flat[0]
    r.vacuous(where, f"precondition of {name} has measure zero ({', '.join(fc[:3])}): a verifier checks only a "
                     "lower-dimensional set")


def spec_vacuity(spec) -> list[Diagnostic]:
    """Vacuity errors of an already lowered :class:`~fearl.spec.property.Spec` (e.g. read from
    VNN-LIB, which has no options): a property whose unsafe set is empty, or whose precondition
    has measure zero in the domain's non-flat coordinates.  ``.spec`` files get the same checks,
    with better messages, from :func:`resolve`."""
    out = []
    dom = spec.sensor_domain
    for p in spec.properties:
        if not any(_polytope_nonempty(q.A, q.b) for q in p.unsafe.polytopes):
            out.append(Diagnostic("error", p.location, f"property {p.name} forbids nothing: its unsafe set is "
                                                       "empty, so it holds vacuously", "vacuous"))
        boxes = [b for b in p.sensor_boxes if not b.is_empty]
        flats = [_flat_coords(b.lo, b.hi, dom.lo, dom.hi, spec.sensor_names) for b in boxes]
        if not boxes or all(flats):
            what = f"measure zero ({', '.join(flats[0][:3])})" if boxes else "no point"
            out.append(Diagnostic("error", p.location, f"precondition of {p.name} has {what}: a verifier "
                                                       "checks only a lower-dimensional set", "vacuous"))
    return out


def _polytope_nonempty(A_: np.ndarray, b: np.ndarray) -> bool:
    """Whether ``{y : A y <= b}`` has a point (up to a small relative tolerance).

    Rows are scaled by their largest coefficient; a zero row is decided exactly (``0 <= b``);
    ``y = 0`` is tried first; otherwise the LP ``min t s.t. A y - t <= b``
    (HiGHS) gives the least uniform slack, and the set counts as empty only
    when that slack is clearly positive.  Deciding "non-empty" in doubt keeps a
    nearly empty set checked rather than calling it vacuous.
    """
    if A_.shape[0] == 0:
        return True
    norms = np.max(np.abs(A_), axis=1) if A_.shape[1] else np.zeros(A_.shape[0])  # no overflow, unlike a 2-norm
    zero = norms == 0
    if np.any(zero & (b < 0)):
        return False
    A_, b = A_[~zero] / norms[~zero, None], b[~zero] / norms[~zero]
    if A_.shape[0] == 0 or np.all(b >= 0):
        return True
    from scipy.optimize import linprog

    m, n = A_.shape
    c = np.zeros(n + 1)
    c[-1] = 1.0
    res = linprog(c, A_ub=np.hstack([A_, -np.ones((m, 1))]), b_ub=b,
                  bounds=[(None, None)] * n + [(-1.0, None)], method="highs")
    if res.status != 0:
        return True  # in doubt: not vacuous
    return bool(res.fun <= 1e-9 * (1.0 + float(np.max(np.abs(b)))))


def _atoms(f: A.Formula):
    if isinstance(f, A.Atom):
        yield f
    else:
        for it in f.items:
            yield from _atoms(it)


def _vars(e):
    if isinstance(e, A.Var):
        yield e
    elif isinstance(e, A.Num):
        return
    elif isinstance(e, A.Atom):
        yield from _vars(e.lhs)
        yield from _vars(e.rhs)
    else:
        for t in getattr(e, "terms", None) or getattr(e, "factors", ()):
            yield from _vars(t)


# --- whole-spec checks ----------------------------------------------------------------
def _forbid_all(r: Resolved) -> None:
    n = len(r.output_names)
    for p in r.properties:
        if p.forbidden is not None and n and len(p.forbidden) == n:
            r.error(p.loc, f"property {p.name} forbids every action "
                           f"({', '.join(r.output_names)}): no policy can satisfy it")


@dataclass(frozen=True)
class Conflict:
    """Properties whose preconditions overlap on ``box`` (sensor part; their z boxes
    overlap too) and whose forbidden sets together cover every action."""

    properties: tuple[str, ...]
    box: Box
    location: SourceLocation | None


def find_conflicts(r: Resolved, max_nodes: int = MAX_CONFLICT_NODES,
                   max_found: int = 1000) -> tuple[list[Conflict], bool]:
    """Minimal sets of overlapping forbid-properties that leave no allowed action.

    Items are (property, precondition box) pairs, boxes taken in ``(s, z)``.
    Axis-aligned boxes that pairwise intersect have a common point (Helly
    number 2), so a depth-first search over a pairwise-intersection matrix
    enumerates every overlapping set; it takes at most one box per property,
    skips items that add no new forbidden action, and prunes a branch when the
    remaining candidates cannot complete the action set.  Closed boxes:
    touching on a face counts as overlapping.

    Returns:
        ``(conflicts, complete)``; ``complete`` is False when ``max_nodes``
        search steps or ``max_found`` conflicts were reached first.
    """
    n = len(r.output_names)
    if not r.discrete or n == 0:
        return [], True
    pid, los, his, masks = [], [], [], []
    for pi, p in enumerate(r.properties):
        if not p.forbidden or p.polytopes or len(p.forbidden) >= n:
            continue
        m = sum(1 << a for a in p.forbidden)
        for lo, hi, _ in p.boxes:
            if np.all(lo <= hi) and np.all(p.z_lo <= p.z_hi):
                pid.append(pi)
                los.append(np.concatenate([lo, p.z_lo]))
                his.append(np.concatenate([hi, p.z_hi]))
                masks.append(m)
    k_items = len(pid)
    if k_items < 2:
        return [], True
    L, H = np.stack(los), np.stack(his)
    inter = np.zeros((k_items, k_items), dtype=bool)
    for a in range(0, k_items, 256):  # row blocks keep memory at 256 x k x d
        blk = slice(a, min(a + 256, k_items))
        inter[blk] = np.all(np.maximum(L[blk, None], L[None]) <= np.minimum(H[blk, None], H[None]), axis=2)
    P = np.array(pid)
    inter &= P[:, None] != P[None, :]
    full = (1 << n) - 1
    found: list[Conflict] = []
    nodes = 0
    complete = True
    ds = len(r.sensor_names)

    def report(sel: list[int]) -> None:
        for x in sel:  # minimal: dropping any member leaves an allowed action
            rest = 0
            for c in sel:
                if c != x:
                    rest |= masks[c]
            if rest == full:
                return
        lo, hi = L[sel].max(axis=0), H[sel].min(axis=0)
        props = sorted(pid[c] for c in sel)
        found.append(Conflict(tuple(r.properties[i].name for i in props), Box(lo[:ds], hi[:ds]),
                              r.properties[props[-1]].loc))

    def dfs(cands: np.ndarray, chosen: list[int], union: int) -> None:
        nonlocal nodes, complete
        reach = union
        for c in cands:
            reach |= masks[c]
        if reach != full:
            return
        for idx, k in enumerate(cands):
            nodes += 1
            if nodes > max_nodes or len(found) >= max_found:
                complete = False
                return
            new = union | masks[k]
            if new == union:
                continue  # adds nothing: not part of a minimal conflict
            if new == full:
                report(chosen + [int(k)])
                continue
            rest = cands[idx + 1:]
            dfs(rest[inter[k, rest]], chosen + [int(k)], new)
            if not complete:
                return

    dfs(np.arange(k_items), [], 0)
    # same properties, box inside another reported box: nothing new to say
    kept = [c for i, c in enumerate(found)
            if not any(j != i and o.properties == c.properties and np.all(o.box.lo <= c.box.lo)
                       and np.all(o.box.hi >= c.box.hi) and (j < i or o.box != c.box)
                       for j, o in enumerate(found))]
    return kept, complete


def box_text(names, lo, hi, dom_lo=None, dom_hi=None) -> str:
    """Compact text of a box: only coordinates narrower than the domain; runs of
    a vector (``lidar_1..lidar_3``) with equal bounds are merged."""
    parts: list[tuple[str, str, float, float]] = []  # (first name, last name, lo, hi)
    for i, nm in enumerate(names):
        if dom_lo is not None and lo[i] == dom_lo[i] and hi[i] == dom_hi[i]:
            continue
        if parts:
            first, last, plo, phi = parts[-1]
            base, _, idx = last.rpartition("_")
            if (plo, phi) == (lo[i], hi[i]) and idx.isdigit() and nm == f"{base}_{int(idx) + 1}" \
                    and i > 0 and names[i - 1] == last:
                parts[-1] = (first, nm, plo, phi)
                continue
        parts.append((nm, nm, lo[i], hi[i]))
    if not parts:
        return "whole domain"
    return ", ".join((f if f == l else f"{f}..{l}") + f" in {interval_text(a, b)}" for f, l, a, b in parts)


def validate(spec_ast: A.SpecAST) -> list[Diagnostic]:
    """Every semantic problem of a parsed spec.

    Args:
        spec_ast: from :func:`fearl.spec.parser.parse_spec` (or a partial tree).

    Returns:
        Diagnostics sorted by location; severity ``"error"`` ones make
        :func:`fearl.spec.lower.lower` raise.
    """
    return analyze(spec_ast).diagnostics


def analyze(spec_ast: A.SpecAST) -> Resolved:
    """:func:`resolve` plus the whole-spec checks; ``diagnostics`` sorted by location."""
    r = resolve(spec_ast)
    _forbid_all(r)
    conflicts, complete = find_conflicts(r)
    sev = "warning" if r.options.get("conflicts") == "warn" else "error"
    for c in conflicts[:MAX_CONFLICTS_REPORTED]:
        forb = sorted(set().union(*(r.prop(n).forbidden for n in c.properties)))
        text = (f"conflict: properties {', '.join(c.properties)} overlap on "
                f"{box_text(r.sensor_names, c.box.lo, c.box.hi, r.sensor_lo, r.sensor_hi)} and together forbid "
                f"every action ({', '.join(r.output_names[a] for a in forb)}): no policy can satisfy them there")
        if sev == "error":
            text += "; add (option conflicts warn) to accept this"
        (r.error if sev == "error" else r.warn)(c.location, text)
    if len(conflicts) > MAX_CONFLICTS_REPORTED:
        (r.error if sev == "error" else r.warn)(
            _file_loc(spec_ast), f"{len(conflicts) - MAX_CONFLICTS_REPORTED} more conflicts not shown")
    if not complete:
        r.warn(_file_loc(spec_ast), f"conflict search stopped early (limits: {MAX_CONFLICT_NODES} steps, "
                                    "1000 conflicts); some conflicts may be unreported")
    r.diagnostics.sort(key=_sort_key)
    return r


def _sort_key(d: Diagnostic):
    loc = d.location
    return (loc.line, loc.col) if loc is not None else (0, 0)

