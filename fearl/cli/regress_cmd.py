"""``fearl regress FILE.toml [--junit OUT.xml] [--json OUT]``: CI regression runs.

Exit codes: 0 every check passed, 1 some check regressed (an expectation was
not met), 2 bad suite file (unknown keys, bad values, missing files) or a
check that could not run.  The JUnit XML and JSON are written in every case
where the suite file itself parsed.  See docs/ci.md.
"""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from fearl.cli.common import check_usage, console, handle_errors
from fearl.report import render_suite, suite_exit_code


@handle_errors
def regress(
    file: Path = typer.Argument(..., help="suite TOML file listing the checks (see docs/ci.md)"),
    junit: Optional[Path] = typer.Option(None, "--junit", help="write a JUnit XML report here"),
    json_out: Optional[Path] = typer.Option(None, "--json", help="write the results as JSON here"),
    only: Optional[List[str]] = typer.Option(None, "--only", help="run only this check (repeatable)"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="no per-check progress lines"),
) -> None:
    """Run every check of FILE; exit 1 on a regression, 2 on a bad suite."""
    from fearl.regress import load_suite, run_suite

    check_usage(outputs=[("--junit", junit), ("--json", json_out)])
    suite = load_suite(file)
    out = console()

    def progress(r) -> None:
        if not quiet:
            out.print(f"{r.outcome.upper():5s} {r.check.name} ({r.check.backend}, {r.seconds:.1f} s)",
                      markup=False, highlight=False)

    res = run_suite(suite, only=tuple(only or ()), on_result=progress)
    render_suite(res, out)
    if junit is not None:
        res.write_junit(junit)
        out.print(f"wrote {junit}", markup=False)
    if json_out is not None:
        res.write_json(json_out)
        out.print(f"wrote {json_out}", markup=False)
    raise typer.Exit(suite_exit_code(res.counts()))
