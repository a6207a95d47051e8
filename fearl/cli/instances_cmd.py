"""``fearl run-instance`` and ``fearl run-instances``: the VNN-COMP interface (docs/cli.md).

``fearl run-instance ONNX VNNLIB RESULT`` decides one instance and writes the
VNN-COMP result file; it is what ``vnncomp_scripts/run_instance.sh`` calls.
Exit code 0 whenever a result file was written for a readable instance
(whatever the answer), 2 for bad input or usage (an ``error`` result file is
still written when the inputs, not the output path, are at fault).  A result
file from an earlier run is removed before any work, so a run that dies
leaves no stale answer behind.

``fearl run-instances instances.csv --out results.csv`` runs a whole
benchmark folder's ``instances.csv`` (``onnx,vnnlib,timeout`` per line,
relative to the CSV) and prints a summary table.  Exit code 0 when every
instance ran (whatever the answers), 2 for a bad CSV or usage.  ``--workers N``
decides N instances at once (one process each; default one per core), ``--ray
ADDRESS`` on a Ray cluster (:mod:`fearl.parallel`); the answers are the same.
With several workers the instances are handed out biggest first (``--order
estimate``: by timeout, then by how far root bounds are from a proof), so a
long instance does not start last; ``--order file`` keeps the CSV's order.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from fearl.cli.common import check_usage, console, handle_errors, ray_option, workers_option
from fearl.solvers.registry import help_text

__all__ = ["run_instance", "run_instances", "summary_rows"]


def _check_backend(backend: str, command: str) -> None:
    from fearl.solvers import registry

    registry.check_backend(backend, "query", what=f"backend for {command}")


@handle_errors
def run_instance(
    onnx: Path = typer.Argument(..., help="network (.onnx or .onnx.gz)"),
    vnnlib: Path = typer.Argument(..., help="property (.vnnlib or .vnnlib.gz)"),
    result_file: Path = typer.Argument(..., help="where to write unsat / sat + witness / timeout / unknown / error"),
    timeout: Optional[float] = typer.Option(None, "--timeout", help="wall-clock seconds (loading included)"),
    backend: str = typer.Option("exact", "--backend", "-b", help=help_text("query")),
    seed: int = typer.Option(0, "--seed", help="seed of every randomised part (>= 0)"),
    json_out: Optional[Path] = typer.Option(None, "--json", help="also write per-disjunct details as JSON"),
) -> None:
    """VNN-COMP style: decide ONNX x VNNLIB and write RESULT_FILE (VNN-COMP 2022+ format).

    Exit code 0 when a result was written (whatever it says); 2 for bad input.
    """
    from fearl.result import Status
    from fearl.vnncomp import InstanceResult, solve_instance, write_result

    # never leave an earlier run's answer behind, not even when this run stops at a usage error
    if result_file.is_file() or result_file.is_symlink():
        try:
            result_file.unlink()
        except OSError:
            pass  # check_usage says why the path is unusable
    check_usage(outputs=[("RESULT_FILE", result_file), ("--json", json_out)], timeout=timeout, seed=seed)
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


def summary_rows(rows) -> list[tuple[str, int, float]]:
    """``(result word, count, total seconds)`` per result word that occurs, in :data:`RESULT_WORDS` order."""
    from fearl.vnncomp import RESULT_WORDS

    out = []
    for word in RESULT_WORDS:
        secs = [res.seconds for _, res in rows if res.word == word]
        if secs:
            out.append((word, len(secs), sum(secs)))
    return out


@handle_errors
def run_instances(
    instances: Path = typer.Argument(..., help="VNN-COMP instances.csv (onnx,vnnlib,timeout; paths relative to it)"),
    out: Path = typer.Option(..., "--out", "-o", help="results CSV to write (onnx,vnnlib,timeout,result,seconds,reason)"),
    timeout_scale: float = typer.Option(1.0, "--timeout-scale", help="multiply every instance's timeout by this"),
    backend: str = typer.Option("exact", "--backend", "-b", help=help_text("query")),
    seed: int = typer.Option(0, "--seed", help="seed of every randomised part (>= 0)"),
    results_dir: Optional[Path] = typer.Option(
        None, "--results-dir", help="also write one VNN-COMP result file (with the witness) per instance here"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="no per-instance lines"),
    workers: Optional[int] = workers_option("instances"),
    ray: Optional[str] = ray_option("send the instances to"),
    order: str = typer.Option("estimate", "--order",
                              help="with several workers, hand out the instances 'estimate' (biggest first: timeout, "
                                   "then how far root bounds are from a proof) or in 'file' order"),
) -> None:
    """Run every instance of INSTANCES (a VNN-COMP benchmark's instances.csv) and summarise.

    Exit code 0 when every instance ran (whatever the answers); 2 for a bad CSV or usage.
    """
    from rich.markup import escape
    from rich.table import Table

    from fearl.vnncomp import read_instances_csv, solve_instances, write_results_csv

    check_usage(outputs=[("--out", out)], dirs=[("--results-dir", results_dir)], seed=seed,
                timeout=timeout_scale, timeout_option="--timeout-scale", workers=workers)
    _check_backend(backend, "run-instances")
    if order not in ("estimate", "file"):
        from fearl.errors import UsageError

        raise UsageError(f"--order must be 'estimate' or 'file', got {order!r}")
    todo = read_instances_csv(instances)
    con = console()
    n = len(todo)

    def progress(inst, res) -> None:
        if not quiet:
            con.print(f"[{inst.line:3d}] {inst.onnx_text} {inst.vnnlib_text}: {res.word} ({res.seconds:.2f} s)"
                      + (f" {res.reason}" if res.reason and res.word != "unsat" else ""),
                      markup=False, highlight=False)

    rows = solve_instances(todo, backend=backend, timeout_scale=timeout_scale, seed=seed,
                           results_dir=results_dir, on_result=progress, workers=workers, ray=ray,
                           order=order)
    write_results_csv(out, rows)
    table = Table(title=f"{n} instances of {escape(instances.name)}, backend {backend}")
    table.add_column("result")
    table.add_column("instances", justify="right")
    table.add_column("share", justify="right")
    table.add_column("total s", justify="right")
    for word, count, secs in summary_rows(rows):
        table.add_row(word, str(count), f"{100 * count / n:.0f}%", f"{secs:.2f}")
    table.add_row("all", str(n), "100%", f"{sum(r.seconds for _, r in rows):.2f}", style="bold")
    con.print(table)
    con.print(f"wrote {out}", markup=False, highlight=False)
    raise typer.Exit(0)
