"""Shared CLI plumbing: error handling and exit codes.

Exit codes (documented in docs/cli.md):
    0  every property holds
    1  a violation was found (replayed counterexample)
    2  bad input or usage (a FearlError: spec/model/config problem)
    3  unknown (undecided)
    4  timeout
    5  backend error
"""

from __future__ import annotations

import functools
import sys
from typing import Callable, TypeVar

import typer

from fearl.errors import FearlError
from fearl.result import EXIT_BAD_INPUT

F = TypeVar("F", bound=Callable)


def fail(message: str, code: int = EXIT_BAD_INPUT) -> "typer.Exit":
    """Print ``message`` on stderr and return the Exit to raise."""
    typer.echo(message, err=True)
    return typer.Exit(code)


def handle_errors(fn: F) -> F:
    """Turn FearlError into ``error: ...`` on stderr and exit code 2 (no traceback)."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except FearlError as err:
            text = str(err)
            lines = text.splitlines() or [text]
            for line in lines:
                typer.echo(f"error: {line}" if not _located(line) else line, err=True)
            if len(lines) > 1:
                typer.echo(f"{len(lines)} problems found", err=True)
            raise typer.Exit(EXIT_BAD_INPUT) from None
        except KeyboardInterrupt:
            typer.echo("interrupted", err=True)
            raise typer.Exit(130) from None

    return wrapper  # type: ignore[return-value]


def _located(line: str) -> bool:
    # "file:12:7: message"
    parts = line.split(":", 3)
    return len(parts) == 4 and parts[1].strip().isdigit() and parts[2].strip().isdigit()


def console(stderr: bool = False):
    from rich.console import Console

    return Console(stderr=stderr, highlight=False, soft_wrap=False, width=None if sys.stdout.isatty() else 160)
