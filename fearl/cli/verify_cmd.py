"""``fearl verify`` (documented in docs/cli.md; ``run-instance`` is in :mod:`fearl.cli.instances_cmd`).

Exit codes of ``fearl verify`` (the contract CI relies on; fearl.report.EXIT_CODES):
    0 every property holds, 1 a violation was found (replayed counterexample),
    2 bad input or usage, 3 unknown, 4 timeout, 5 backend error.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any, Optional

import typer

from fearl.cli.common import check_usage, console, handle_errors, ray_option, workers_option
from fearl.errors import ConfigError
from fearl.report import EXIT_BAD_INPUT, exit_code, render_certificate, render_report
from fearl.solvers import registry
from fearl.solvers.registry import ALL_BACKENDS, CERTIFY_BACKENDS, EXACT_BACKENDS, QUERY_BACKENDS, help_text


def read_config_file(path: Path) -> dict[str, dict[str, Any]]:
    """Read a TOML config: one table per backend, e.g. ``[exact]``, ``[z3]``, ``[eprove]``.

    Raises:
        ConfigError: unreadable file, TOML syntax error (located), a top-level
            key that is not a backend name, or a backend entry that is not a table.
    """
    from fearl.config import load_toml

    data = load_toml(path, what="config file")
    known = ALL_BACKENDS
    problems = []
    for k, v in data.items():
        if k not in known:
            problems.append(f"{path}: unknown table [{k}]; expected one table per backend: {', '.join(known)}")
        elif not isinstance(v, dict):
            problems.append(f"{path}: {k!r} must be a table ([{k}]), got {type(v).__name__}")
    if problems:
        raise ConfigError("\n".join(problems))
    return data


def _safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name) or "property"


def _write_json(path: Path, data: Any) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(data, indent=2, sort_keys=False) + "\n")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot write: {exc.strerror or exc}") from None


def _write_cex_files(cex_dir: Path, doc: dict, props: list[dict]) -> list[Path]:
    written = []
    for p in props:
        if p.get("status") != "violated" or not p.get("counterexample"):
            continue
        f = cex_dir / f"{_safe_name(p['name'])}.json"
        _write_json(f, {
            "property": p["name"],
            "backend": doc.get("backend"),
            "model": doc["model"],
            "spec": doc["spec"],
            "seed": doc.get("seed"),
            "counterexample": p["counterexample"],
        })
        written.append(f)
    return written


@handle_errors
def verify(
    model: Path = typer.Argument(..., help="Module S network (.onnx, .onnx.gz or .npz)"),
    spec: Path = typer.Argument(..., help="property file (.spec, or a standard .vnnlib)"),
    backend: str = typer.Option("exact", "--backend", "-b",
                                help=help_text()),
    timeout: Optional[float] = typer.Option(None, "--timeout", help="wall-clock seconds for the whole run"),
    json_out: Optional[Path] = typer.Option(None, "--json", help="write the result JSON here, - for standard output (docs/result-schema.md)"),
    cex_dir: Optional[Path] = typer.Option(
        None, "--cex-dir", help="write one JSON per violated property into this folder (none unless given)"),
    cross_check: Optional[str] = typer.Option(None, "--cross-check", help="re-decide every box with an exact backend (" + " | ".join(EXACT_BACKENDS) + ")"),
    seed: int = typer.Option(0, "--seed", help="seed of every randomised part"),
    config: Optional[Path] = typer.Option(None, "--config", help="TOML file with one table per backend ([exact], [z3]...)"),
    out: Optional[Path] = typer.Option(None, "--out", help="certificate JSON (eprove/enumerate only)"),
    plot: Optional[Path] = typer.Option(None, "--plot", help="PNG of the certified regions (eprove/enumerate only)"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="no table, no progress bar"),
    semantics: str = typer.Option(
        "real", "--semantics",
        help="real (network in real arithmetic over the file's weights) | float32 | float64: a holds that also "
             "survives evaluation in that format (docs/soundness.md)"),
    workers: Optional[int] = workers_option("properties (with --shards: shards of them)", "; same answers"),
    shards: Optional[int] = typer.Option(
        None, "--shards",
        help="eprove/enumerate: cut each property's precondition into N pieces certified independently, so that "
             "--workers can share one property (the certificate depends on N, not on --workers; "
             "docs/performance.md, Scale-out)"),
    ray: Optional[str] = ray_option("decide the properties on"),
) -> None:
    """Verify every property of SPEC on MODEL for every context z.

    Exit code: 0 all hold, 1 violated, 2 bad input, 3 unknown, 4 timeout, 5 backend error.
    """
    check_usage(outputs=[("--json", json_out), ("--out", out), ("--plot", plot)], dirs=[("--cex-dir", cex_dir)],
                timeout=timeout, seed=seed, stdout_ok=("--json",), workers=workers)
    from fearl.nn.onnx_io import load_network
    from fearl.spec import load_spec

    mode = registry.check_backend(backend).mode
    if cross_check is not None and cross_check not in EXACT_BACKENDS:
        raise ConfigError(f"--cross-check must be one of {', '.join(EXACT_BACKENDS)}, got {cross_check!r}")
    if mode == "query" and (out is not None or plot is not None):
        raise ConfigError(f"--out and --plot need a certification backend ({', '.join(CERTIFY_BACKENDS)})")
    if mode == "query" and shards is not None:
        raise ConfigError(f"--shards needs a certification backend ({', '.join(CERTIFY_BACKENDS)})")
    if shards is not None and (isinstance(shards, bool) or shards < 1):
        raise ConfigError(f"--shards must be an integer >= 1, got {shards!r}")
    if timeout is not None and not timeout > 0:
        raise ConfigError(f"--timeout must be > 0 seconds, got {timeout:g}")
    if semantics not in ("real", "float32", "float64"):
        raise ConfigError(f"--semantics must be real, float32 or float64, got {semantics!r}")
    if semantics != "real" and mode == "certify":
        raise ConfigError(f"--semantics {semantics} needs a query backend ({', '.join(QUERY_BACKENDS)})")
    tables = read_config_file(config) if config is not None else {}
    net = load_network(model)
    sp = load_spec(spec)
    show = not quiet
    json_stdout = json_out is not None and str(json_out) == "-"
    con = console(stderr=json_stdout)  # with --json - the document alone goes to stdout

    bar = show and con.is_terminal
    if mode == "certify":
        from fearl.certify.api import certify

        table = tables.get(backend)
        if shards is not None:
            table = {**(table or {}), "shards": shards}
        cert = certify(net, sp, backend, config=table, seed=seed, timeout=timeout,
                       cross_check=cross_check, progress=bar, model_path=str(model), workers=workers, ray=ray)
        result = cert
        doc = cert.to_result_json()
        if out is not None:
            cert.save(out)
        if plot is not None:
            from fearl.certify.plot import plot_certificate

            plot_certificate(cert, plot, spec=sp)
        if show:
            render_certificate(cert, con)
    else:
        from fearl.api import verify as api_verify

        kw: dict[str, Any] = {}
        if semantics != "real":
            kw["semantics"] = semantics
        if cross_check:
            kw["cross_check_config"] = tables.get(cross_check)
        result = api_verify(net, sp, backend=backend, timeout=timeout, config=tables.get(backend), seed=seed,
                            cross_check=cross_check, progress=bar, model_path=str(model), spec_path=str(spec),
                            workers=workers, ray=ray, **kw)
        doc = result.to_json()
        if show:
            render_report(result, con)
    status = result.status

    if json_stdout:
        typer.echo(json.dumps(doc, indent=2))
    elif json_out is not None:
        _write_json(json_out, doc)
    written = _write_cex_files(cex_dir, doc, doc.get("properties", [])) if cex_dir is not None else []
    if show:
        for f in written:
            con.print(f"counterexample: {f}")
        if json_out is not None and not json_stdout:
            con.print(f"result: {json_out}")
        if out is not None:
            con.print(f"certificate: {out}")
        if plot is not None:
            con.print(f"plot: {plot}")
    raise typer.Exit(exit_code(status))


__all__ = ["verify", "read_config_file", "EXIT_BAD_INPUT"]
