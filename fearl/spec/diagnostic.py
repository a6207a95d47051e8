"""One finding of the spec stages (:mod:`~fearl.spec.resolve`, :mod:`~fearl.spec.validate`)."""

from __future__ import annotations

from dataclasses import dataclass, field

from fearl.errors import SourceLocation, SpecError

__all__ = ["Diagnostic", "add_diagnostic", "sort_key"]


@dataclass(frozen=True)
class Diagnostic:
    """One finding of validation.

    Attributes:
        severity: ``"error"`` (the spec is rejected) or ``"warning"``.
        location: where (``None`` for whole-file problems without a place).
        message: text without the location prefix, with the offending values.
        kind: ``"vacuous"`` for the checks ``(option allow-vacuous)`` downgrades, else ``""``
            (not compared: two findings with the same text are one).
    """

    severity: str
    location: SourceLocation | None
    message: str
    kind: str = field(default="", compare=False)

    def __str__(self) -> str:
        prefix = f"{self.location}: " if self.location else ""
        return f"{prefix}{'warning: ' if self.severity == 'warning' else ''}{self.message}"

    def to_error(self) -> SpecError:
        return SpecError(self.message, self.location)


def add_diagnostic(diagnostics: list[Diagnostic], d: Diagnostic) -> None:
    """Append ``d`` unless an equal finding is there already."""
    if d not in diagnostics:
        diagnostics.append(d)


def sort_key(d: Diagnostic) -> tuple[int, int]:
    """Order of findings in a report: by line and column, whole-file ones first."""
    loc = d.location
    return (loc.line, loc.col) if loc is not None else (0, 0)
