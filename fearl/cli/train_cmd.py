"""``fearl train``: produce Module S networks (needs the [train] extra)."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Optional

import typer

from fearl.cli.common import handle_errors
from fearl.errors import ConfigError

app = typer.Typer(help="Train Module S networks (behaviour cloning / DAgger from the privileged experts).",
                  no_args_is_help=True)

# env short name -> (gymnasium id, spec file)
ENVS = {
    "playground": ("fearl/Playground-v0", "specs/playground.spec"),
    "indoor": ("fearl/IndoorNav-v0", "specs/indoor_nav.spec"),
    "outdoor": ("fearl/OutdoorNav-v0", "specs/outdoor_nav.spec"),
}


def _expert_factory(env):
    """The scripted privileged expert for ``env``, as ``callable(env) -> action``."""
    from fearl.envs.experts import expert_for

    act = expert_for(env).act
    return lambda e: act(e.unwrapped)


@app.command("bc")
@handle_errors
def bc(
    env: str = typer.Argument(..., help=f"one of: {', '.join(ENVS)}"),
    out: Path = typer.Option(..., "--out", help="output folder (module_s.onnx, model_card.md, ...)"),
    config: Optional[Path] = typer.Option(None, "--config", help="TOML with BCConfig fields"),
    seed: int = typer.Option(0, "--seed"),
) -> None:
    """Behaviour cloning (+DAgger) of Module S on [s; privileged z] from the scripted expert."""
    from fearl.config import from_mapping
    from fearl.train.bc import BCConfig, train_bc

    if env not in ENVS:
        raise ConfigError(f"unknown environment {env!r}; known: {', '.join(ENVS)}")
    mapping = tomllib.loads(config.read_text()) if config else {}
    mapping.setdefault("seed", seed)
    cfg = from_mapping(BCConfig, mapping, where=str(config or "bc"))
    env_id, spec = ENVS[env]
    card = train_bc(env_id, _expert_factory, out, cfg=cfg, spec_path=spec, log=typer.echo)
    typer.echo(f"success {card['evaluation']['student']['success_rate']:.2%}  "
               f"violations {card['evaluation']['student']['violation_rate']:.2%}  -> {out}")
