"""``fearl plot CERT.json --out regions.png``: pictures of a certificate's regions.

Exit codes: 0 written, 2 bad input (unreadable/malformed certificate or spec,
bad ``--dims``/``--slice-at``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from fearl.cli.common import check_usage, handle_errors
from fearl.errors import CertificateError


@handle_errors
def plot(
    cert: Path = typer.Argument(..., help="certificate JSON (`fearl verify --backend eprove|enumerate --out`)"),
    out: Path = typer.Option(..., "--out", "-o", help="PNG to write (more files <stem>_2.png... beyond 12 properties)"),
    dims: Optional[str] = typer.Option(None, "--dims", help="two sensor dims to draw: 'i,j' (indices, or names with --spec)"),
    spec: Optional[Path] = typer.Option(None, "--spec", help="the spec: sensor names, precondition outlines"),
    slice_at: Optional[str] = typer.Option(
        None, "--slice-at", help="d_s comma-separated values: draw the exact 2-D slice through them instead of a projection"
    ),
) -> None:
    """Draw certified / refuted / undecided sensor boxes, one panel per property.

    For d_s > 2 the default picture is a PROJECTION onto two dims (colour =
    share of the hidden dims' volume per verdict); --slice-at draws a slice.
    """
    from fearl.certify.certificate import Certificate
    from fearl.certify.plot import plot_certificate

    check_usage(outputs=[("--out", out)])
    c = Certificate.load(cert)
    sp = None
    if spec is not None:
        from fearl.spec import load_spec

        sp = load_spec(spec)
    cut = None
    if slice_at is not None:
        try:
            cut = [float(v) for v in slice_at.split(",")]
        except ValueError:
            raise CertificateError(f"--slice-at: expected comma-separated numbers, got {slice_at!r}") from None
    for p in plot_certificate(c, out, spec=sp, dims=dims, slice_at=cut):
        typer.echo(f"wrote {p}")  # plain echo: no markup in file names
