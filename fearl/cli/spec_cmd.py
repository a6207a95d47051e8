"""``fearl-spec``: check, format, export and import property files.

Exit codes:
    0  success (``check``: no errors; warnings allowed)
    1  ``fmt --check`` only: a file is not in canonical form
    2  errors: the spec (or model, or arguments) is wrong; every problem is
       printed on stderr as ``file:line:col: message``

A ``.vnnlib`` / ``.vnnlib.gz`` file is accepted wherever a ``.spec`` is
(read by :mod:`fearl.spec.vnnlib`).  Imports only typer/rich/numpy at top
level (never torch or gymnasium).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import List, Optional

import numpy as np
import typer

from fearl.cli.common import check_usage, console, handle_errors, run_app, standard_app
from fearl.errors import FearlError
from fearl.report import EXIT_BAD_INPUT

app = typer.Typer(
    name="fearl-spec",
    help="Check, format, export (VNN-LIB) and import FEARL property files. Exit: 0 ok, 1 fmt --check "
         "found unformatted files, 2 errors (printed as file:line:col: message).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _echo_err(line: str) -> None:
    """stderr; lines without a ``file:line:col:`` prefix get ``error:``."""
    parts = line.split(":", 3)
    located = len(parts) == 4 and parts[1].strip().isdigit() and parts[2].strip().isdigit()
    typer.echo(line if located or line.startswith("error:") else f"error: {line}", err=True)


def _errors_of(err: FearlError) -> list[str]:
    from fearl.errors import ErrorList

    if isinstance(err, ErrorList):
        return [str(e) for e in err.errors]
    return [str(err)]


def _load(path: Path):
    """(spec, warnings, errors) for one file; never raises FearlError."""
    from fearl.spec import check_and_lower, is_vnnlib, read_text

    try:
        if is_vnnlib(path):
            from fearl.spec import load_spec

            return load_spec(path), [], []
        spec, diags = check_and_lower(read_text(path), str(path))  # one analysis per file
        errs = [str(d) for d in diags if d.severity == "error"]
        warns = [str(d) for d in diags if d.severity == "warning"]
        return (None if errs else spec), warns, errs
    except FearlError as err:
        return None, [], _errors_of(err)


def _row_text(a, b, names) -> str:
    from fearl.spec.text import fmt_num

    terms = []
    for j, c in enumerate(a):
        if c == 0:
            continue
        mag = "" if abs(c) == 1 else f"{fmt_num(abs(c))}*"
        sign = "-" if c < 0 else "+"
        terms.append((sign, mag + names[j]))
    if not terms:
        return f"0 <= {fmt_num(b)}"
    s = ("-" if terms[0][0] == "-" else "") + terms[0][1]
    for sign, t in terms[1:]:
        s += f" {sign} {t}"
    return f"{s} <= {fmt_num(b)}"


def _post_text(spec, prop, limit: int = 90) -> str:
    u = prop.unsafe
    if u.forbidden_actions is not None:
        return "forbid " + ", ".join(spec.output_names[a] for a in u.forbidden_actions)
    if not u.polytopes:
        return "nothing unsafe"
    polys = [" and ".join(_row_text(p.A[r], p.b[r], spec.output_names) for r in range(p.A.shape[0])) or "always"
             for p in u.polytopes]
    text = "unsafe if " + " or ".join(f"({t})" if len(polys) > 1 else t for t in polys)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _share_text(x) -> str:
    if x is None:
        return "n/a"
    return f"{100 * x:.4g}%"


def _unit_boxes(boxes, domain):
    """``boxes`` in the domain's unit-cube coordinates (flat domain sides and empty boxes dropped).

    Shares are ratios of volumes; taken in these coordinates the volumes are at
    most 1, so a wide domain (40 sensors in [-1e10, 1e10]) does not overflow.
    """
    from fearl.box import Box

    keep = domain.hi > domain.lo
    lo0, w = domain.lo[keep], (domain.hi - domain.lo)[keep]
    return [Box(np.clip((b.lo[keep] - lo0) / w, 0, 1), np.clip((b.hi[keep] - lo0) / w, 0, 1))
            for b in boxes if not b.is_empty]


def _shares(spec) -> tuple[list, object]:
    from fearl.box import Box
    from fearl.spec.volume import VolumeTooExpensive, share

    dom = spec.sensor_domain
    unit = Box(np.zeros(int(np.sum(dom.hi > dom.lo))), np.ones(int(np.sum(dom.hi > dom.lo))))
    out = []
    every = []
    for p in spec.properties:
        boxes = _unit_boxes(p.sensor_boxes, dom)
        try:
            out.append(share(boxes, unit) if boxes else 0.0)
        except VolumeTooExpensive:
            out.append(None)
        every.extend(boxes)
    try:
        total = share(every, unit) if every else 0.0
    except VolumeTooExpensive:
        total = None
    return out, total


def _print_table(path: Path, spec, shares, total) -> None:
    from rich.markup import escape
    from rich.table import Table

    from fearl.spec.text import box_text

    dom = spec.sensor_domain
    kind = "actions" if spec.discrete_actions else "outputs"
    title = (f"{path}: {len(spec.properties)} properties, d_s={spec.d_s}, d_c={spec.d_c}, "
             f"{spec.n_outputs} {kind}, digest {spec.digest[:12]}")
    t = Table(title=title, title_justify="left")
    t.add_column("property")
    t.add_column("region (s)")
    t.add_column("unsafe" if not spec.discrete_actions else "forbidden / constraint")
    t.add_column("share of s-space", justify="right")
    for p, sh in zip(spec.properties, shares):
        region = " or ".join(("empty: " if b.is_empty else "") + box_text(spec.sensor_names, b.lo, b.hi, dom.lo, dom.hi)
                             for b in p.sensor_boxes[:3])
        if len(p.sensor_boxes) > 3:
            region += f" or ... ({len(p.sensor_boxes)} boxes)"
        if p.z_box != spec.z_box:
            # the for-all set shrinks: show it (this once read "[z restricted]", which rich took for markup
            # and dropped, so a narrowed Z was invisible)
            znames = [f"z_{i + 1}" for i in range(spec.d_c)]
            region += "; for " + box_text(znames, p.z_box.lo, p.z_box.hi, spec.z_box.lo, spec.z_box.hi) + " only"
        t.add_row(escape(p.name), escape(region), escape(_post_text(spec, p)), _share_text(sh))
    t.add_section()
    t.add_row("any property", "", "", _share_text(total))
    console().print(t)


@app.command()
@handle_errors
def check(
    files: List[Path] = typer.Argument(..., help=".spec or .vnnlib files"),
    model: Optional[Path] = typer.Option(None, "--model", help="ONNX model whose input/output sizes must match"),
    json_out: Optional[Path] = typer.Option(None, "--json", help="write the lowered properties as JSON here"),
) -> None:
    """Parse and validate spec files; print a table per file (exit 0) or every error (exit 2)."""
    check_usage(outputs=[("--json", json_out)])
    net = None
    failed = False
    if model is not None:
        from fearl.nn.onnx_io import load_onnx

        try:
            net = load_onnx(str(model))
        except FearlError as err:
            for line in _errors_of(err):
                _echo_err(line)
            failed = True
    out = []
    n_errors = 0
    for path in files:
        spec, warns, errs = _load(path)
        for e in errs:
            _echo_err(e)
        n_errors += len(errs)
        if spec is None:
            for w in warns:
                _echo_err(w)
            failed = True
            continue
        if net is not None:
            need_in, need_out = spec.n_inputs, spec.n_outputs
            if net.input_dim != need_in:
                _echo_err(f"{path}: model {model} has {net.input_dim} inputs; the spec needs d_s + d_c = "
                          f"{spec.d_s} + {spec.d_c} = {need_in}")
                failed = True
            if net.output_dim != need_out:
                what = "actions" if spec.discrete_actions else "outputs"
                _echo_err(f"{path}: model {model} has {net.output_dim} outputs; the spec declares "
                          f"{need_out} {what}")
                failed = True
        shares, total = _shares(spec)
        _print_table(path, spec, shares, total)
        for w in warns:
            typer.echo(w)
        d = spec.to_json()
        d["warnings"] = warns
        d["share"] = {p.name: s for p, s in zip(spec.properties, shares)}
        d["share_any"] = total
        out.append(d)
    if json_out is not None:
        try:
            json_out.write_text(json.dumps({"specs": out}, indent=1) + "\n", encoding="utf-8")
        except OSError as exc:
            _echo_err(f"error: {json_out}: cannot write ({exc.strerror})")
            failed = True
    if failed:
        if n_errors > 1:
            _echo_err(f"error: {n_errors} problems found")
        raise typer.Exit(EXIT_BAD_INPUT)


@app.command()
@handle_errors
def fmt(
    files: List[Path] = typer.Argument(..., help=".spec files"),
    in_place: bool = typer.Option(False, "--in-place", "-i", help="rewrite the files"),
    check_only: bool = typer.Option(False, "--check", help="exit 1 if any file is not canonical (lists them all)"),
) -> None:
    """Print the canonical form of a .spec file (comments kept); --check / --in-place take many files."""
    from fearl.errors import SpecError
    from fearl.spec import format_spec, is_vnnlib, parse_spec, read_text

    if in_place and check_only:
        raise SpecError("--in-place and --check cannot be combined")
    if len(files) > 1 and not (in_place or check_only):
        raise SpecError(f"{len(files)} files given: printing takes one; use --check or --in-place for many")
    unformatted, n_errors = [], 0
    for file in files:
        try:
            if is_vnnlib(file):
                raise SpecError(f"{file}: fmt formats .spec files; convert VNN-LIB with `fearl-spec import`")
            text = read_text(file)
            canon = format_spec(parse_spec(text, str(file)))
            if in_place and canon != text:
                try:
                    file.write_text(canon, encoding="utf-8")
                except OSError as exc:
                    raise SpecError(f"{file}: cannot write ({exc.strerror})") from None
        except FearlError as err:
            if len(files) == 1:
                raise
            for line in _errors_of(err):
                _echo_err(line)
            n_errors += 1
            continue
        if check_only and canon != text:
            _echo_err(f"{file}: not in canonical form (run `fearl-spec fmt --in-place {file}`)")
            unformatted.append(file)
        elif not (in_place or check_only):
            typer.echo(canon, nl=False)
    if n_errors:
        _echo_err(f"{n_errors} of {len(files)} files could not be read or parsed")
        raise typer.Exit(EXIT_BAD_INPUT)
    if unformatted:
        if len(files) > 1:
            _echo_err(f"{len(unformatted)} of {len(files)} files not in canonical form")
        raise typer.Exit(1)


@app.command()
@handle_errors
def export(
    file: Path = typer.Argument(..., help=".spec or .vnnlib file"),
    vnnlib: Path = typer.Option(..., "--vnnlib", help="output directory"),
    model: Optional[Path] = typer.Option(None, "--model", help="the ONNX network: named in instances.csv (copied into the folder)"),
    timeout: float = typer.Option(60.0, "--timeout", help="per-instance timeout (s) for instances.csv"),
) -> None:
    """Write one VNN-LIB file per (property, precondition box), plus instances.csv."""
    check_usage(dirs=[("--vnnlib", vnnlib)], timeout=timeout)
    from fearl.spec import load_spec
    from fearl.spec.export import export_vnnlib

    spec = load_spec(file)
    paths = export_vnnlib(spec, vnnlib, model=str(model) if model else None, timeout_s=timeout)
    typer.echo(f"wrote {len(paths)} VNN-LIB files{' and instances.csv' if model else ' (no --model: no instances.csv)'} to {vnnlib}")


@app.command("import")
@handle_errors
def import_(
    file: Path = typer.Argument(..., help=".vnnlib or .vnnlib.gz file"),
    output: Optional[Path] = typer.Option(None, "-o", "--output", help="write the .spec here (default: stdout)"),
) -> None:
    """Convert a VNN-LIB property to .spec (sensors X_i, no context, outputs Y_j, require form)."""
    check_usage(outputs=[("--output", output)])
    from fearl.errors import SpecError
    from fearl.spec import format_spec, is_vnnlib, load_spec

    if not is_vnnlib(file):
        raise SpecError(f"{file}: import reads .vnnlib / .vnnlib.gz files")
    spec = load_spec(file)
    text = (f"; imported from {file} by fearl-spec import\n"
            "; VNN-LIB asserts the UNSAFE outputs; here each (require ...) must hold and its\n"
            "; non-strict negation is exactly that unsafe polytope.\n" + format_spec(spec))
    if output is None:
        typer.echo(text, nl=False)
        return
    try:
        output.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise SpecError(f"{output}: cannot write ({exc.strerror})") from None
    typer.echo(f"wrote {output}")


standard_app(app, "fearl-spec")


def main() -> None:
    run_app(app)


if __name__ == "__main__":
    main()
