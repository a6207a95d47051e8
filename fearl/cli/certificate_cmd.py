"""``fearl certificate check CERT --model M --spec S``: re-check a certificate independently.

Exit codes: 0 accepted, 1 rejected (reasons printed), 2 bad input -- malformed
certificate, unreadable model/spec, or a model/spec that is not the one the
certificate was made for (digest mismatch).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from fearl.cli.common import check_usage, console, handle_errors

app = typer.Typer(help="Work with safe-region certificates.", no_args_is_help=True, add_completion=False)


@app.callback()
def _group() -> None:
    """Work with safe-region certificates (``fearl certificate check ...``)."""


@app.command("check")
@handle_errors
def check(
    cert: Path = typer.Argument(..., help="certificate JSON written by `fearl verify --backend eprove|enumerate --out`"),
    model: Path = typer.Option(..., "--model", help="the ONNX model (Module S) the certificate claims to be about"),
    spec: Path = typer.Option(..., "--spec", help="the property file (.spec / .vnnlib)"),
    json_out: bool = typer.Option(False, "--json", help="print the re-check report as JSON on stdout"),
    timeout: float = typer.Option(60.0, "--timeout", help="seconds for the whole re-check"),
    seed: Optional[int] = typer.Option(None, "--seed", help="fresh seed for re-sampling (default: certificate seed + 1)"),
    samples: Optional[int] = typer.Option(None, "--samples", help="points per probabilistic box (default: as certified)"),
    engine: Optional[str] = typer.Option(None, "--engine", help="exact engine for proved boxes: milp or z3 (default: z3 if tiny)"),
) -> None:
    """Re-check CERT against MODEL and SPEC: digests, partition, witnesses, proofs, samples."""
    check_usage(timeout=timeout, seed=seed)
    from fearl.certify.api import load_net, load_spec_arg
    from fearl.certify.certificate import Certificate
    from fearl.certify.recheck import recheck

    c = Certificate.load(cert)
    net, _ = load_net(model, None)
    sp = load_spec_arg(spec)
    rep = recheck(c, net, sp, seed=seed, timeout=timeout, samples=samples, engine=engine)
    if json_out:
        typer.echo(json.dumps(rep.to_json(), indent=1))
    else:
        out = console()
        cnt = rep.counts
        out.print(
            f"re-checked {cert}: proved boxes {cnt['proved_rechecked']}/{cnt['proved_boxes']} re-decided with "
            f"{rep.engine} ({cnt['proved_not_reached']} not reached in time); probabilistic boxes "
            f"{cnt['probabilistic_resampled']}/{cnt['probabilistic_boxes']} re-sampled ({cnt['points_resampled']} "
            f"points, seed {rep.seed}); witnesses {cnt['witnesses_replayed']}/{cnt['refuted_boxes']} replayed; "
            f"{rep.seconds:.2f} s"
        )
        if rep.accepted:
            out.print("ACCEPTED")
        else:
            out.print(f"REJECTED ({len(rep.reasons)} problem(s)):")
            for r in rep.reasons:
                out.print(f"  - {r}", markup=False)
    raise typer.Exit(0 if rep.accepted else 1)
