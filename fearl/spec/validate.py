"""Stage 4: whole-spec checks of a resolved spec; diagnostics only, every problem at once.

:func:`analyze` runs :func:`~fearl.spec.resolve.resolve` once and adds the
checks that look at the resolved spec as a whole:

* **vacuity** (a property that would hold without checking anything) is an
  error unless the spec says ``(option allow-vacuous)``: an empty or
  measure-zero precondition, an empty unsafe set, a spec with no properties;
* a property forbidding every action;
* **conflicts**: overlapping properties whose forbidden sets together leave no
  allowed action (no policy can satisfy the spec there); errors unless the
  spec says ``(option conflicts warn)``.

Findings that stop a value from being built (names, intervals, domains,
indices, float64 overflow) are :mod:`fearl.spec.resolve`'s.  :func:`validate`
returns the diagnostics; :mod:`fearl.spec.lower` builds the Spec from the
same :class:`Analysis`, so nothing is checked twice.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fearl.box import Box
from fearl.errors import SourceLocation
from fearl.spec import ast as A
from fearl.spec.diagnostic import Diagnostic, add_diagnostic, sort_key
from fearl.spec.resolve import Resolved, resolve
from fearl.spec.text import box_text, fmt_num, interval_text

# Diagnostic, resolve, fmt_num and box_text stay importable from here (their homes are
# fearl.spec.diagnostic, .resolve and .text; fearl.spec.export and older callers import them here).
__all__ = [
    "Analysis", "Conflict", "MAX_CONFLICT_NODES", "MAX_CONFLICTS_REPORTED", "VACUOUS_HINT",
    "analyze", "find_conflicts", "spec_vacuity", "vacuity", "validate",
]

VACUOUS_HINT = "add (option allow-vacuous) to accept this"
MAX_CONFLICT_NODES = 20000  # cap on the overlap enumeration (reported when hit)
MAX_CONFLICTS_REPORTED = 50


@dataclass(frozen=True)
class Analysis:
    """A resolved spec and every finding about it, sorted by location.

    Attributes:
        resolved: the output of :func:`~fearl.spec.resolve.resolve`.
        diagnostics: resolution findings plus the whole-spec checks.
    """

    resolved: Resolved
    diagnostics: list[Diagnostic] = field(default_factory=list)

    @property
    def errors(self) -> list[Diagnostic]:
        return [d for d in self.diagnostics if d.severity == "error"]


class _Findings:
    """Collects whole-spec findings after the resolution ones (an equal finding is kept once)."""

    def __init__(self, r: Resolved):
        self.items = list(r.diagnostics)
        self.allow_vacuous = "allow-vacuous" in r.options

    def n_errors(self) -> int:
        return sum(d.severity == "error" for d in self.items)

    def error(self, loc, msg) -> None:
        add_diagnostic(self.items, Diagnostic("error", loc, msg))

    def warn(self, loc, msg) -> None:
        add_diagnostic(self.items, Diagnostic("warning", loc, msg))

    def vacuous(self, loc, msg: str, hint: str = "; " + VACUOUS_HINT) -> None:
        """A vacuity finding: an error, or a warning under ``(option allow-vacuous)``.

        ``msg`` is the text without the hint; ``hint`` is appended to errors only.
        """
        allowed = self.allow_vacuous
        add_diagnostic(self.items, Diagnostic("warning" if allowed else "error", loc,
                                              msg if allowed else msg + hint, "vacuous"))


def _file_loc(r: Resolved) -> SourceLocation:
    return SourceLocation(r.filename, 1, 1)


# --- vacuity ----------------------------------------------------------------------------
def vacuity(r: Resolved) -> list[Diagnostic]:
    """The vacuity findings of a resolved spec alone (errors, or warnings under
    ``(option allow-vacuous)``), in file order."""
    f = _Findings(r)
    f.items = []
    _check_vacuity(r, f)
    return f.items


def _check_vacuity(r: Resolved, f: _Findings) -> None:
    dom_lo, dom_hi = np.array(r.sensor_lo, dtype=np.float64), np.array(r.sensor_hi, dtype=np.float64)
    sensor_index = {nm: i for i, nm in enumerate(r.sensor_names)}
    for p in r.declared:
        n_errors = f.n_errors()
        if p.boxes_ok:
            _precondition_vacuity(f, p.name, p.boxes, p.emptied, dom_lo, dom_hi, sensor_index)
        # an error about the precondition already says the property is not checked as written
        if p.ok and p.clean and f.n_errors() == n_errors and not p.forbidden \
                and not any(_polytope_nonempty(Am, b) for Am, b in p.polytopes):
            f.vacuous(p.loc, f"property {p.name} forbids nothing: its unsafe set is empty, so it holds vacuously",
                      f" ({VACUOUS_HINT})")
    if not r.declared:
        f.vacuous(_file_loc(r), "spec declares no properties: nothing would be verified", f" ({VACUOUS_HINT})")


def _bound_text(b: A.Bound) -> str:
    if b.op == "<=":
        return f"{b.var} <= {fmt_num(b.hi)}"
    if b.op == ">=":
        return f"{b.var} >= {fmt_num(b.lo)}"
    return f"{b.var} in {interval_text(b.lo, b.hi)}"


def _flat_coords(lo, hi, dom_lo, dom_hi, names) -> list[str]:
    """``name = v`` for coordinates where the box is a single value but the domain is not."""
    return [f"{names[i]} = {fmt_num(lo[i])}" for i in range(lo.size) if lo[i] == hi[i] and dom_lo[i] < dom_hi[i]]


def _precondition_vacuity(f: _Findings, name: str, boxes, emptied, dom_lo, dom_hi, sensor_index) -> None:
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
                f.vacuous(culprit.loc, f"{what}: {_bound_text(culprit)} leaves nothing of its declared domain "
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
            f.warn(where, f"disjunct of the precondition of {name} has measure zero ({', '.join(fc[:3])}): "
                          "it adds nothing to the share of the sensor space")
        return
    where, fc = flat[0]
    f.vacuous(where, f"precondition of {name} has measure zero ({', '.join(fc[:3])}): a verifier checks only a "
                     "lower-dimensional set")


def spec_vacuity(spec) -> list[Diagnostic]:
    """Vacuity errors of an already lowered :class:`~fearl.spec.property.Spec` (e.g. read from
    VNN-LIB, which has no options): a property whose unsafe set is empty, or whose precondition
    has measure zero in the domain's non-flat coordinates.  ``.spec`` files get the same checks,
    with better messages, from :func:`analyze`."""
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

    Rows are scaled by their largest coefficient; a zero row is decided exactly (``0 <= b``),
    a row whose scaled bound overflows is dropped (``+inf``) or decides "non-empty"
    (``-inf``): both can only call a set non-empty, never vacuous;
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
    with np.errstate(over="ignore"):  # a subnormal coefficient: b / norm overflows
        A_, b = A_[~zero] / norms[~zero, None], b[~zero] / norms[~zero]
    if np.any(b == -np.inf):
        return True  # in doubt: not vacuous (a float64 LP cannot decide such a row)
    keep = b < np.inf  # dropping a row only enlarges the set
    A_, b = A_[keep], b[keep]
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


# --- whole-spec checks ----------------------------------------------------------------
def _forbid_all(r: Resolved, f: _Findings) -> None:
    n = len(r.output_names)
    for p in r.properties:
        if p.forbidden is not None and n and len(p.forbidden) == n:
            f.error(p.loc, f"property {p.name} forbids every action "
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


def validate(spec_ast: A.SpecAST) -> list[Diagnostic]:
    """Every semantic problem of a parsed spec.

    Args:
        spec_ast: from :func:`fearl.spec.parser.parse_spec` (or a partial tree).

    Returns:
        Diagnostics sorted by location; severity ``"error"`` ones make
        :func:`fearl.spec.lower.lower` raise.
    """
    return analyze(spec_ast).diagnostics


def analyze(spec_ast: A.SpecAST) -> Analysis:
    """:func:`~fearl.spec.resolve.resolve` plus the whole-spec checks, each run once;
    ``diagnostics`` sorted by location."""
    r = resolve(spec_ast)
    f = _Findings(r)
    _check_vacuity(r, f)
    _forbid_all(r, f)
    conflicts, complete = find_conflicts(r)
    sev = "warning" if r.options.get("conflicts") == "warn" else "error"
    for c in conflicts[:MAX_CONFLICTS_REPORTED]:
        forb = sorted(set().union(*(r.prop(n).forbidden for n in c.properties)))
        text = (f"conflict: properties {', '.join(c.properties)} overlap on "
                f"{box_text(r.sensor_names, c.box.lo, c.box.hi, r.sensor_lo, r.sensor_hi)} and together forbid "
                f"every action ({', '.join(r.output_names[a] for a in forb)}): no policy can satisfy them there")
        if sev == "error":
            text += "; add (option conflicts warn) to accept this"
        (f.error if sev == "error" else f.warn)(c.location, text)
    if len(conflicts) > MAX_CONFLICTS_REPORTED:
        (f.error if sev == "error" else f.warn)(
            _file_loc(r), f"{len(conflicts) - MAX_CONFLICTS_REPORTED} more conflicts not shown")
    if not complete:
        f.warn(_file_loc(r), f"conflict search stopped early (limits: {MAX_CONFLICT_NODES} steps, "
                             "1000 conflicts); some conflicts may be unreported")
    f.items.sort(key=sort_key)
    return Analysis(r, f.items)
