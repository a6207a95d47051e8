"""FEARL property files: parse, resolve, validate, lower, print, export.

Pipeline of pure stages, each run once per load, each raising or reporting
:class:`fearl.errors.SpecError` (located ``file:line:col: message``; several
at once as :class:`fearl.errors.ErrorList`)::

    text --sexpr/parser--> SpecAST --resolve--> Resolved --validate--> Analysis --lower--> Spec
                                     (dnf: normal forms)   (diagnostics only)

Modules, one stage each: ``sexpr`` (reader), ``parser`` (forms -> AST),
``dnf`` (normal forms of preconditions and requirements), ``resolve`` (names
-> indices, boxes, unsafe polytopes; located errors, float64 overflow),
``validate`` (whole-spec checks: vacuity, forbid-all, conflicts), ``lower``
(the immutable :class:`~fearl.spec.property.Spec` and its digest).

Public API::

    load_spec(path) -> Spec                 # .spec, .vnnlib, .vnnlib.gz
    parse_spec(text, filename) -> SpecAST
    validate(spec_ast) -> list[Diagnostic]
    lower(spec_ast) -> Spec
    format_spec(ast_or_spec) -> str         # canonical text
    check_text(text, filename) -> (SpecAST, list[Diagnostic])   # all problems, never raises
    check_and_lower(text, filename) -> (Spec | None, list[Diagnostic])  # one analysis, never raises
                                                                        # on spec errors

The language is documented in ``docs/spec-language.md``.  Nothing here imports
torch or gymnasium.
"""

from __future__ import annotations

from pathlib import Path

from fearl.errors import ErrorList, SpecError
from fearl.spec.ast import SpecAST
from fearl.spec.diagnostic import Diagnostic
from fearl.spec.lower import lower, lower_analysis
from fearl.spec.parser import parse_partial, parse_spec
from fearl.spec.printer import format_spec
from fearl.spec.validate import Analysis, analyze, spec_vacuity, validate

__all__ = [
    "Diagnostic", "SpecAST", "check_and_lower", "check_text", "format_spec", "is_vnnlib", "load_spec", "lower",
    "parse_spec", "read_text", "validate",
]


def is_vnnlib(path) -> bool:
    """Whether ``path`` names a VNN-LIB file (``.vnnlib`` or ``.vnnlib.gz``)."""
    name = str(path).lower()
    return name.endswith(".vnnlib") or name.endswith(".vnnlib.gz")


def read_text(path) -> str:
    """Read a spec file as UTF-8; unreadable files are a :class:`SpecError`."""
    p = Path(path)
    try:
        return p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SpecError(f"{p}: no such file") from None
    except IsADirectoryError:
        raise SpecError(f"{p}: is a directory, not a spec file") from None
    except UnicodeDecodeError as exc:
        raise SpecError(f"{p}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except OSError as exc:
        raise SpecError(f"{p}: cannot read ({exc.strerror})") from None


def check_text(text: str, filename: str = "<string>") -> tuple[SpecAST, list[Diagnostic]]:
    """Parse and validate, collecting *every* problem (syntax and semantic) without raising.

    When the text is not even well-bracketed only the syntax errors are returned
    (a partial tree would give misleading follow-up errors).
    """
    ast, diags, _ = _check(text, filename)
    return ast, diags


def check_and_lower(text: str, filename: str = "<string>",
                    source: str | None = None):
    """:func:`check_text`, then the Spec from the same analysis when there is no error.

    Args:
        text: ``.spec`` source.
        filename: used in locations.
        source: path recorded in :attr:`Spec.source` (default: ``filename``
            unless it is ``"<string>"``).

    Returns:
        ``(spec, diagnostics)``: ``spec`` is ``None`` when a diagnostic is an error.
    """
    _, diags, analysis = _check(text, filename)
    if analysis is None or any(d.severity == "error" for d in diags):
        return None, diags
    if source is None and filename != "<string>":
        source = filename
    return lower_analysis(analysis, source), diags


def _pos(loc) -> tuple[int, int]:
    return (loc.line, loc.col)


def _explained_by_syntax(d: Diagnostic, ast: SpecAST, syntax) -> bool:
    """``property p forbids nothing`` where the form of ``p`` holds a syntax error: the parser
    dropped the postcondition it could not read (``(require (< a 1))``, ``(forbid)``), so the
    empty unsafe set is that error's, not a second problem."""
    if d.location is None or " forbids nothing: " not in d.message:
        return False
    start = _pos(d.location)
    later = [_pos(x.loc) for x in ast.decls() if x.loc is not None and _pos(x.loc) > start]
    end = min(later) if later else (float("inf"), 0)
    return any(e.location is not None and start <= _pos(e.location) < end for e in syntax)


def _check(text: str, filename: str) -> tuple[SpecAST, list[Diagnostic], Analysis | None]:
    """Syntax and semantic diagnostics, and the analysis (``None`` for unbalanced text)."""
    ast, syntax = parse_partial(text, filename)
    diags = [Diagnostic("error", e.location, e.message) for e in syntax]
    unbalanced = any(e.message.startswith("unbalanced") for e in syntax)
    analysis = None
    if not unbalanced:
        # semantic problems of the forms that did parse; skip those a dropped form explains
        analysis = analyze(ast)
        sem = analysis.diagnostics
        if syntax:
            sem = [d for d in sem if not d.message.startswith(("undeclared", "no (actions", "spec declares no"))]
            sem = [d for d in sem if not _explained_by_syntax(d, ast, syntax)]
        diags += sem
    diags.sort(key=lambda d: (d.location.line, d.location.col) if d.location else (0, 0))
    return ast, diags, analysis


def load_spec(path):
    """Load a property file.

    Args:
        path: a ``.spec`` file, or ``.vnnlib`` / ``.vnnlib.gz`` (read by
            :mod:`fearl.spec.vnnlib`).

    Returns:
        The lowered :class:`~fearl.spec.property.Spec`.

    Raises:
        SpecError / ErrorList: every error in the file (warnings do not raise),
            vacuous properties included (see :mod:`fearl.spec.validate`).
    """
    if is_vnnlib(path):
        from fearl.spec.vnnlib import read_vnnlib, vnnlib_to_spec

        spec = vnnlib_to_spec(read_vnnlib(path), source=str(path))
        ErrorList.raise_if_any([d.to_error() for d in spec_vacuity(spec)])
        return spec
    spec, diags = check_and_lower(read_text(path), str(path), source=str(path))
    ErrorList.raise_if_any([d.to_error() for d in diags if d.severity == "error"])
    return spec
