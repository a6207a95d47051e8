"""``fearl run-instance``: the VNN-COMP interface (docs/cli.md).

``fearl run-instance ONNX VNNLIB RESULT`` decides one instance and writes the
VNN-COMP result file; it is what ``vnncomp_scripts/run_instance.sh`` calls.
Exit code 0 whenever a result file was written for a readable instance
(whatever the answer), 2 for bad input or usage (an ``error`` result file is
still written when the inputs, not the output path, are at fault).  A result
file from an earlier run is removed before any work, so a run that dies
leaves no stale answer behind.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from fearl.cli.common import check_usage, console, handle_errors
from fearl.errors import ConfigError

QUERY_BACKENDS = ("exact", "milp", "z3", "bounds")

__all__ = ["run_instance"]


def _check_backend(backend: str, command: str) -> None:
    if backend not in QUERY_BACKENDS:
        import difflib

        close = difflib.get_close_matches(backend, QUERY_BACKENDS, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ConfigError(f"unknown backend {backend!r} for {command}{hint}; known: {', '.join(QUERY_BACKENDS)}")


@handle_errors
def run_instance(
    onnx: Path = typer.Argument(..., help="network (.onnx or .onnx.gz)"),
    vnnlib: Path = typer.Argument(..., help="property (.vnnlib or .vnnlib.gz)"),
    result_file: Path = typer.Argument(..., help="where to write unsat / sat + witness / timeout / unknown / error"),
    timeout: Optional[float] = typer.Option(None, "--timeout", help="wall-clock seconds (loading included)"),
    backend: str = typer.Option("exact", "--backend", "-b", help="exact | milp | z3 | bounds"),
    seed: int = typer.Option(0, "--seed", help="seed of every randomised part (>= 0)"),
    json_out: Optional[Path] = typer.Option(None, "--json", help="also write per-disjunct details as JSON"),
) -> None:
    """VNN-COMP style: decide ONNX x VNNLIB and write RESULT_FILE (VNN-COMP 2022+ format).

    Exit code 0 when a result was written (whatever it says); 2 for bad input.
    """
    from fearl.result import Status
    from fearl.vnncomp import InstanceResult, solve_instance, write_result

    check_usage(outputs=[("RESULT_FILE", result_file), ("--json", json_out)], timeout=timeout, seed=seed)
    result_file.unlink(missing_ok=True)  # never leave an earlier run's answer behind
    _check_backend(backend, "run-instance")
    try:
        res = solve_instance(onnx, vnnlib, backend=backend, timeout=timeout, seed=seed)
    except Exception:  # FearlError (bad input: exit 2) or a bug: the file says "error" either way
        write_result(result_file, InstanceResult(Status.ERROR))
        raise
    write_result(result_file, res)
    if json_out is not None:
        import json

        json_out.parent.mkdir(parents=True, exist_ok=True)
        json_out.write_text(json.dumps(res.to_json(), indent=2) + "\n")
    typer.echo(f"{res.word} ({res.seconds:.3f} s){': ' + res.reason if res.reason else ''}")
    raise typer.Exit(0)
