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
import math
import os
import sys
from pathlib import Path
from typing import Callable, Iterable, TypeVar

import typer

from fearl.errors import ErrorList, FearlError, UsageError
from fearl.report import EXIT_BAD_INPUT

__all__ = ["fail", "handle_errors", "console", "check_output_path", "check_output_dir", "check_usage",
           "escape_help", "standard_app", "HELP_OPTIONS"]

#: ``-h`` as well as ``--help`` on every command.
HELP_OPTIONS = {"help_option_names": ["-h", "--help"]}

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


# --- usage checks, before any work ------------------------------------------------------
def _writable_parent(path: Path, option: str) -> None:
    """The nearest existing ancestor of ``path`` must be a writable folder (we create the rest)."""
    anc = path.parent if str(path.parent) else Path(".")
    while not anc.exists():
        if anc.is_symlink():  # a dangling link: the write would fail AFTER the work (exit 1 read as "violated")
            raise UsageError(f"{option} {path}: {anc} is a symbolic link to nothing")
        if anc == anc.parent:
            break
        anc = anc.parent
    if anc.exists() and not anc.is_dir():
        raise UsageError(f"{option} {path}: {anc} is a file, not a folder")
    if anc.is_dir() and not os.access(anc, os.W_OK | os.X_OK):
        raise UsageError(f"{option} {path}: folder {anc} is not writable")
    if anc.is_dir():
        # os.access says yes to root everywhere (/proc too): create and remove a file there to be sure
        import tempfile

        try:
            with tempfile.TemporaryFile(dir=anc):
                pass
        except OSError as exc:
            raise UsageError(f"{option} {path}: cannot write in folder {anc}: {exc.strerror or exc}") from None


def check_output_path(path, option: str, *, allow_stdout: bool = False) -> Path | None:
    """Check that ``path`` can be written as a **file**, before any work is done.

    Args:
        path: the output path (``None``: option not given, nothing to check).
        option: the option or argument name, for the message (``"--json"``, ``"RESULT"``).
        allow_stdout: accept ``-`` (standard output).

    Returns:
        ``path`` as a :class:`Path` (or ``None``).

    Raises:
        UsageError: ``path`` is a directory, lies under a file, or its folder is not writable.
    """
    if path is None:
        return None
    path = Path(path)
    if str(path) == "-":
        if allow_stdout:
            return path
        raise UsageError(f"{option}: '-' (standard output) is not supported here; for a file named '-' write ./-")
    if str(path) in ("", "."):
        raise UsageError(f"{option}: empty output path")
    if path.is_dir():
        raise UsageError(f"{option} {path}: is a directory; give a file name")
    if path.exists() and not os.access(path, os.W_OK):
        raise UsageError(f"{option} {path}: file is not writable")
    _writable_parent(path, option)
    return path


def check_output_dir(path, option: str) -> Path | None:
    """Check that ``path`` can be used as an output **folder** (existing or to be created)."""
    if path is None:
        return None
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise UsageError(f"{option} {path}: is a file; give a folder")
    if path.is_dir():
        if not os.access(path, os.W_OK | os.X_OK):
            raise UsageError(f"{option} {path}: folder is not writable")
        return path
    _writable_parent(path, option)
    return path


def check_usage(*, outputs: Iterable = (), dirs: Iterable = (), timeout=None, timeout_option: str = "--timeout",
                seed=None, seed_option: str = "--seed", stdout_ok: Iterable[str] = (), workers=None,
                workers_option: str = "--workers") -> None:
    """Every usage problem of a command at once, before it starts work (exit code 2).

    Args:
        outputs: ``(option, path)`` pairs of output files (``None`` paths are skipped).
        dirs: ``(option, path)`` pairs of output folders.
        timeout: must be a finite number of seconds > 0 when given.
        seed: must be an integer in ``[0, 2**63)`` when given.
        stdout_ok: options whose path may be ``-``.
        workers: must be an integer >= 1 when given (``--workers``).

    Raises:
        UsageError / ErrorList: all problems found.
    """
    errors: list[FearlError] = []
    stdout_ok = set(stdout_ok)
    seen: dict[Path, str] = {}
    for option, path in outputs:
        try:
            p = check_output_path(path, option, allow_stdout=option in stdout_ok)
        except UsageError as err:
            errors.append(err)
            continue
        if p is not None and str(p) != "-":
            key = Path(os.path.abspath(p))
            if key in seen:
                errors.append(UsageError(f"{option} {path}: the same file as {seen[key]}"))
            seen[key] = option
    for option, path in dirs:
        try:
            d = check_output_dir(path, option)
        except UsageError as err:
            errors.append(err)
            continue
        # a folder that does not exist yet and an output file of the same name: the file is
        # written first and the folder's files then fail after the work (was: exit 2 too late)
        if d is not None and Path(os.path.abspath(d)) in seen:
            errors.append(UsageError(f"{option} {path}: the same path as {seen[Path(os.path.abspath(d))]}"))
    if timeout is not None and (isinstance(timeout, bool) or not isinstance(timeout, (int, float))
                                or not math.isfinite(timeout) or timeout <= 0):
        errors.append(UsageError(f"{timeout_option} must be > 0 and finite (seconds), got {timeout!r}"))
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63):
        errors.append(UsageError(f"{seed_option} must be an integer in [0, 2**63), got {seed!r}"))
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        errors.append(UsageError(f"{workers_option} must be an integer >= 1 (processes), got {workers!r}"))
    ErrorList.raise_if_any(errors)


# --- help text ---------------------------------------------------------------------------
def escape_help(app: "typer.Typer") -> "typer.Typer":
    """Escape rich markup in every help text of ``app`` (and its sub-apps), so that ``[exact]``
    or a file name in brackets is shown as written.  Idempotent."""
    import inspect

    from rich.markup import escape
    from typer.models import ArgumentInfo, OptionInfo

    if getattr(app, "_fearl_help_escaped", False):
        return app
    app._fearl_help_escaped = True  # type: ignore[attr-defined]
    if app.info.help and isinstance(app.info.help, str):
        app.info.help = escape(app.info.help)
    for cmd in app.registered_commands:
        cb = cmd.callback
        doc = cmd.help if isinstance(cmd.help, str) else (inspect.getdoc(cb) if cb else None)
        if doc:
            cmd.help = escape(doc)
        if cb is None:
            continue
        for param in inspect.signature(cb).parameters.values():
            info = param.default
            if isinstance(info, (OptionInfo, ArgumentInfo)) and isinstance(info.help, str) \
                    and not getattr(info, "_fearl_escaped", False):
                info.help = escape(info.help)
                info._fearl_escaped = True  # type: ignore[attr-defined]
    if app.registered_callback is not None and app.registered_callback.callback is not None:
        rc = app.registered_callback
        doc = rc.help if isinstance(rc.help, str) else inspect.getdoc(rc.callback)
        if doc:
            rc.help = escape(doc)
    for grp in app.registered_groups:
        if grp.typer_instance is not None:
            escape_help(grp.typer_instance)
    return app


def run_app(app: "typer.Typer") -> None:
    """Run a command line; an unexpected exception exits :data:`fearl.report.EXIT_INTERNAL` (70), not 1.

    Python's default for an uncaught exception is exit 1, which ``fearl verify`` documents as "a
    violation was found" (and ``fearl regress`` as "a check failed"): a crash must say it is one.
    """
    import sys
    import traceback

    from fearl.report import EXIT_INTERNAL

    try:
        app()
    except Exception:  # noqa: BLE001 -- SystemExit / KeyboardInterrupt are BaseException and pass through
        traceback.print_exc()
        print(f"internal error (exit {EXIT_INTERNAL}): this is a bug in FEARL, not a verdict", file=sys.stderr)
        sys.exit(EXIT_INTERNAL)


def standard_app(app: "typer.Typer", prog: str) -> "typer.Typer":
    """What every FEARL command line has: ``-h``, ``--version`` and help shown as written.

    Call once, after the commands are registered (the end of the module).
    """
    app.info.context_settings = {**(app.info.context_settings or {}), **HELP_OPTIONS}
    if app.registered_callback is None:
        def _version(value: bool) -> None:
            if value:
                from fearl import __version__

                typer.echo(f"{prog} {__version__}")
                raise typer.Exit(0)

        def _root(version: bool = typer.Option(False, "--version", "-V", callback=_version, is_eager=True,
                                               help="print the FEARL version and exit")) -> None:
            pass

        _root.__doc__ = app.info.help if isinstance(app.info.help, str) else None
        app.callback()(_root)
    return escape_help(app)


def workers_option(what: str, note: str = ""):
    """The ``--workers/-j`` option: ``what`` are decided at once, one process each."""
    return typer.Option(None, "--workers", "-j", help=f"{what} decided at once, one process each (default: one per "
                                                      f"core; 1: one after the other in this process{note})")


def ray_option(action: str):
    """The ``--ray ADDRESS`` option; ``action`` says what is sent to the cluster."""
    return typer.Option(None, "--ray", help=f"{action} the Ray cluster at this address (auto: the one this machine "
                                            "joined; local: a private one); needs fearl[distributed]")
