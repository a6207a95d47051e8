"""``fearl eval``: success / violation rates of a shipped policy, unshielded and shielded (needs [train])."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from fearl.cli.common import handle_errors


@handle_errors
def eval(  # noqa: A001 - the command's name
    env: str = typer.Argument(..., help="environment short name (playground)"),
    policy: Path = typer.Option(..., "--policy", help="policy folder: module_c/ + module_s.onnx"),
    shield: Optional[Path] = typer.Option(None, "--shield", help="certificate JSON: also run shielded"),
    spec: Optional[Path] = typer.Option(None, "--spec", help="spec (default: the env's)"),
    episodes: int = typer.Option(100, "--episodes"),
    seeds: int = typer.Option(3, "--seeds"),
    instructions: Optional[Path] = typer.Option(None, "--instructions",
                                                help="TSV goal<TAB>instruction (e.g. held-out paraphrases)"),
    json_out: Optional[Path] = typer.Option(None, "--json", help="write the summary + per-episode records"),
    threads: int = typer.Option(1, "--threads", help="torch threads"),
) -> None:
    """The paper's Table 2 row: SR/VR unshielded and shielded, override rate, Proposition 2 bound."""
    from fearl.cli.common import check_usage
    from fearl.evaluation.episodes import EvalConfig, read_instructions, run_episodes
    from fearl.evaluation.report import summarise, table_row
    from fearl.policy.deployed import DeployedPolicy
    from fearl.spec import load_spec
    from fearl.train.common import env_entry, make_env, setup_torch

    check_usage(outputs=[("--json", json_out)])
    setup_torch(0, threads)
    env_id, default_spec = env_entry(env)
    sp = load_spec(spec or default_spec)
    pol = DeployedPolicy(policy)
    cfg = EvalConfig(episodes=episodes, seeds=seeds)
    instr = read_instructions(instructions) if instructions else None

    def factory():
        # the env monitors (counts violations of) the same spec the shield enforces: with --spec it once
        # kept its default one, so violations of the given spec went uncounted
        return make_env(env_id, max_steps=cfg.max_steps, spec=sp)

    guard = cert = None
    if shield is not None:  # bound before any episode runs: a mismatch is refused, never trusted
        from fearl.certify.certificate import Certificate
        from fearl.policy.deployed import check_deployment
        from fearl.shield.shield import Shield

        cert = Certificate.load(shield)
        check_deployment(pol, sp)
        # the certificate must be about this spec AND this Module S (its ONNX digest): a certificate of
        # another network would report its certified share / Proposition 2 bound as this policy's
        guard = Shield(cert, sp, model=pol.module_s)
    unsh = run_episodes(factory, pol.scores, cfg, instructions=instr)
    sh = None
    if guard is not None:
        sh = run_episodes(factory, pol.scores, cfg, shield=guard, instructions=instr)
    summary = summarise(unsh, sh, cfg=cfg, policy=str(policy), env_id=env_id, certificate=cert, spec=sp,
                        instructions=str(instructions) if instructions else None,
                        module_s_digest=getattr(getattr(pol, "module_s", None), "digest", None))
    typer.echo(table_row(summary))
    if json_out is not None:
        json_out.parent.mkdir(parents=True, exist_ok=True)
        json_out.write_text(json.dumps(summary, indent=1, default=_jsonable) + "\n")


def _jsonable(o):
    import numpy as np

    if isinstance(o, (np.integer, np.floating, np.bool_)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o).__name__)
