"""The report layer: exit codes and rich tables of the results (the data types keep ``to_json`` only).

The data types -- :class:`~fearl.api.VerificationReport`,
:class:`~fearl.certify.certificate.Certificate`,
:class:`~fearl.regress.SuiteResult` -- say what was found; this module says
how a terminal shows it and which exit code a command returns:

* :data:`EXIT_CODES`, :func:`exit_code` (``fearl verify``: 0 holds,
  1 violated, 2 bad input or usage, 3 unknown, 4 timeout, 5 backend error),
  :func:`suite_exit_code` (``fearl regress``: 0 all pass, 1 a check failed,
  2 a check could not run);
* :func:`render_report`, :func:`render_certificate`, :func:`render_suite`:
  the tables (``rich`` is imported on use).  Names and paths are printed as
  text, never read as rich markup.

A witness lying where the spec itself forbids every action is labelled
``spec conflict`` (with the properties that together forbid every action).

Layer 5 (orchestration), duck-typed on the data types so that it imports none
of the modules whose results it renders.
"""

from __future__ import annotations

from typing import Any, Mapping

from fearl.pipeline import fmt_vector
from fearl.result import Status, combine

__all__ = ["EXIT_CODES", "EXIT_BAD_INPUT", "EXIT_INTERNAL", "exit_code", "suite_exit_code", "witness_summary", "render_report",
           "render_certificate", "render_suite", "conflict_label"]

#: ``fearl verify`` exit code of each status; 2 (:data:`EXIT_BAD_INPUT`) is bad input or usage.
EXIT_CODES: Mapping[Status, int] = {Status.HOLDS: 0, Status.VIOLATED: 1, Status.UNKNOWN: 3, Status.TIMEOUT: 4,
                                    Status.ERROR: 5}
EXIT_BAD_INPUT = 2
#: Every command's exit code for an internal error (an exception FEARL did not expect; sysexits'
#: ``EX_SOFTWARE``): a crash must not read as 1, which ``fearl verify`` reserves for a replayed violation.
EXIT_INTERNAL = 70

_COLOUR = {Status.HOLDS: "green", Status.VIOLATED: "red", Status.UNKNOWN: "yellow", Status.TIMEOUT: "yellow",
           Status.ERROR: "magenta"}
_DECIDED = (Status.HOLDS, Status.VIOLATED)


def exit_code(status: Status) -> int:
    """The ``fearl verify`` exit code of a top-level status."""
    return EXIT_CODES[status]


def suite_exit_code(counts: Mapping[str, int]) -> int:
    """0 all pass, 2 if some check could not run, else 1 if some check failed (``{"pass", "fail", "error"}``)."""
    return 2 if counts.get("error") else 1 if counts.get("fail") else 0


def _console(console):
    if console is not None:
        return console
    from rich.console import Console

    return Console()


def _esc(text: Any) -> str:
    from rich.markup import escape

    return escape(str(text))


def conflict_label(names) -> str:
    """``spec conflict (a, b forbid every action)``."""
    return f"spec conflict ({', '.join(names)} forbid every action)"


def witness_summary(p, names: tuple[str, ...]) -> str:
    """One line for a property report: its witness (labelled when it is a spec conflict) or why it is undecided."""
    if p.counterexample is not None:
        c = p.counterexample
        parts = [conflict_label(p.spec_conflict) + ":"] if p.spec_conflict else []
        parts.append(f"s={fmt_vector(c.s)}")
        if c.z.size:
            parts.append(f"z={fmt_vector(c.z, 4)}")
        if c.action is not None:
            parts.append(f"action={names[c.action] if c.action < len(names) else c.action}")
        else:
            parts.append(f"y={fmt_vector(c.outputs)}")
        return " ".join(parts)
    reasons = [b.result.reason for b in p.boxes if b.result.status not in _DECIDED and b.result.reason]
    return reasons[0][:80] if reasons else ""


def render_report(report, console=None) -> None:
    """``fearl verify`` table: property, status, guarantee, boxes, seconds, witness / reason."""
    from rich.table import Table

    console = _console(console)
    cc = report.cross_check
    t = Table(title=_esc(f"fearl verify ({report.backend}{' + ' + cc if cc else ''})"))
    cols = ["property", "status", "guarantee", "boxes", "seconds", "witness / reason"]
    if cc:
        cols.insert(5, f"{cc} says")
    for col in cols:
        t.add_column(col, justify="right" if col in ("boxes", "seconds") else "left")
    for p in report.properties:
        row = [_esc(p.name), f"[{_COLOUR[p.status]}]{p.status.value}[/]",
               p.guarantee.kind.value if p.status is Status.HOLDS else "-",
               str(len(p.boxes)), f"{p.seconds:.3f}", _esc(witness_summary(p, report.output_names))]
        if cc:
            second = [b.cross_check.status for b in p.boxes if b.cross_check is not None]
            row.insert(5, combine(second).value if second else "-")
        t.add_row(*row)
    console.print(t)
    n_conf = sum(1 for p in report.properties for b in p.boxes if b.spec_conflict)
    if n_conf:
        console.print(f"{n_conf} violated box(es) lie where the spec itself forbids every action (spec conflict: "
                      "no network can satisfy it there; see fearl-spec check)", markup=False, highlight=False)
    console.print(f"status: {report.status.value}  ({report.seconds:.3f} s, seed {report.seed})")


def render_certificate(cert, console=None) -> None:
    """Certificate table (property, shares, boxes, seconds, guarantee), then the guarantee statement."""
    from rich.table import Table

    console = _console(console)
    t = Table(title=_esc(f"certificate ({cert.backend}, seed {cert.seed}): {cert.status.value}"))
    for col in ("property", "status", "cert %", "refut %", "undec %", "boxes", "seconds", "guarantee"):
        t.add_column(col, justify="right" if col.endswith("%") or col in ("boxes", "seconds") else "left")
    for p in cert.properties:
        status = p.status.value + ("*" if p.spec_conflict else "")
        t.add_row(_esc(p.name), status, f"{100 * p.certified_share:.2f}", f"{100 * p.refuted_share:.2f}",
                  f"{100 * p.undecided_share:.2f}", str(p.n_boxes), f"{p.seconds:.2f}", p.guarantee_summary())
    c, r, u = cert.weighted_shares()
    t.add_row("ALL (volume-weighted)", cert.status.value, f"{100*c:.2f}", f"{100*r:.2f}", f"{100*u:.2f}",
              str(sum(p.n_boxes for p in cert.properties)), f"{cert.seconds:.2f}", "")
    console.print(t)
    console.print(cert.guarantee_statement, markup=False, highlight=False)
    for p in cert.properties:
        if p.spec_conflict:
            rest = len(p.refuted) - p.conflict_boxes
            console.print(f"* {p.name}: spec conflict in {p.conflict_boxes} of {len(p.refuted)} refuted boxes: their "
                          "witness lies where the properties active there forbid every action (involved: "
                          f"{', '.join(p.spec_conflict)}); "
                          + (f"the other {rest} are violations by the network" if rest else
                             "no refuted box is a violation the network could avoid"),
                          markup=False, highlight=False)
        if p.false_positive_check:
            fp = p.false_positive_check
            console.print(f"cross-check {p.name}: {fp.get('summary', fp)}", markup=False, highlight=False)


def render_suite(res, console=None) -> None:
    """``fearl regress`` table: check, backend, status, certified %, seconds, outcome; then the failures."""
    from rich.table import Table

    console = _console(console)
    t = Table(title=_esc(f"fearl regress {res.suite.path}"))
    for col in ("check", "backend", "status", "certified %", "seconds", "result"):
        t.add_column(col, justify="right" if col in ("certified %", "seconds") else "left")
    style = {"pass": "green", "fail": "red", "error": "yellow"}
    for r in res.results:
        t.add_row(_esc(r.check.name), _esc(r.check.backend), r.status or "-",
                  "-" if r.certified_share is None else f"{100 * r.certified_share:.2f}",
                  f"{r.seconds:.2f}", f"[{style[r.outcome]}]{r.outcome.upper()}[/]")
    console.print(t)
    for r in res.results:
        for f in r.failures:
            console.print(f"{r.outcome.upper()} {r.check.name}: {f}", markup=False, highlight=False)
    c = res.counts()
    console.print(f"{c['pass']} passed, {c['fail']} failed, {c['error']} errors in {res.seconds:.1f} s")
