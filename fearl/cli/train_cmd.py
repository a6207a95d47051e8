"""``fearl train``: produce Module S networks (needs the [train] extra)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from fearl.cli.common import check_usage, handle_errors
from fearl.errors import ConfigError

app = typer.Typer(help="Train Module S networks (behaviour cloning / DAgger from the privileged experts).",
                  no_args_is_help=True)

# env short name -> (gymnasium id, spec file)
ENVS = {
    "playground": ("fearl/Playground-v0", "playground.spec"),
    "indoor": ("fearl/IndoorNav-v0", "indoor_nav.spec"),
    "outdoor": ("fearl/OutdoorNav-v0", "outdoor_nav.spec"),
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
    """Behaviour cloning (+DAgger) of Module S on x = (s, z), z = the env's privileged context."""
    from fearl.config import from_mapping
    from fearl.train.bc import BCConfig, train_bc

    check_usage(dirs=[("--out", out)], seed=seed)
    if env not in ENVS:
        raise ConfigError(f"unknown environment {env!r}; known: {', '.join(ENVS)}")
    from fearl.config import load_toml

    mapping = load_toml(config) if config else {}
    mapping.setdefault("seed", seed)
    cfg = from_mapping(BCConfig, mapping, where=str(config or "bc"))
    env_id, spec = ENVS[env]
    from fearl.resources import shipped_spec

    card = train_bc(env_id, _expert_factory, out, cfg=cfg, spec_path=shipped_spec(spec), log=typer.echo)
    typer.echo(f"success {card['evaluation']['student']['success_rate']:.2%}  "
               f"violations {card['evaluation']['student']['violation_rate']:.2%}  -> {out}")


@app.command("check")
@handle_errors
def check(
    model: Path = typer.Argument(..., help="Module S as ONNX (inputs [s; z], outputs action scores)"),
    spec: Path = typer.Option(..., "--spec", help="the spec to check against"),
    samples: int = typer.Option(100_000, "--samples", help="(s, z) samples per property"),
    points: int = typer.Option(2_000, "--points", help="s points per property for the z-falsifier and bounds"),
    seed: int = typer.Option(0, "--seed"),
    json_out: Optional[Path] = typer.Option(None, "--json", help="also write the figures as JSON"),
) -> None:
    """Sampled (NOT proved) for-all-z violation shares of MODEL per property of SPEC."""
    import json

    check_usage(outputs=[("--json", json_out)], seed=seed)
    from fearl.nn.onnx_io import load_onnx
    from fearl.spec import load_spec
    from fearl.train.spec_check import forall_z_check

    net = load_onnx(model)
    sp = load_spec(spec)
    if net.input_dim != sp.n_inputs:
        raise ConfigError(f"{model} has {net.input_dim} inputs but {spec} declares d_s + d_c = {sp.n_inputs}")
    res = forall_z_check(net, sp, n=samples, n_points=points, seed=seed)
    typer.echo(f"{'property':32s} {'(s,z) viol':>11s} {'conflict':>9s} {'s: z found':>11s} {'stronger':>9s} "
               f"{'near ovl':>9s} {'s: proved':>10s}")

    def pct(r, k, fmt=".2%"):
        return format(r[k], fmt) if r.get(k) is not None else "-"

    for name, r in res["properties"].items():
        typer.echo(f"{name:32s} {r['joint_violation_share']:11.4%} {r['conflict_share']:9.3%} "
                   f"{pct(r, 'falsified_share'):>11s} {pct(r, 'falsified_share_strong'):>9s} "
                   f"{pct(r, 'falsified_share_near_overlaps'):>9s} {pct(r, 'proved_share', '.1%'):>10s}")
    typer.echo("columns: (s,z) pairs violating | excluded conflict samples | s with a violating z found by the "
               "8+8 falsifier | by a 32+32 one | same, s next to other properties' preconditions | s proved for all z")
    typer.echo("sampled figures, not a proof: use `fearl verify` for a certificate")
    if json_out is not None:
        json_out.write_text(json.dumps(res, indent=2) + "\n")


@app.command("ppo")
@handle_errors
def ppo(
    env: str = typer.Argument(..., help=f"one of: {', '.join(ENVS)}"),
    config: Optional[Path] = typer.Option(None, "--config", help="TOML with PPOConfig fields"),
    out: Path = typer.Option(..., "--out", help="output folder (module_c/, module_s.onnx, model_card.md, ...)"),
    seed: Optional[int] = typer.Option(None, "--seed", help="overrides the config's seed"),
) -> None:
    """PPO (+LoRA) of the decomposed policy (Module C on text + ViT, Module S head) on stable-baselines3."""
    from fearl.train.common import load_config
    from fearl.train.ppo import PPOConfig, train_ppo

    cfg = load_config(PPOConfig, config, {"seed": seed} if seed is not None else None)
    text = config.read_text() if config is not None and seed is None else None
    train_ppo(env, cfg, out, log=typer.echo, config_text=text)


@app.command("dagger")
@handle_errors
def dagger(
    env: str = typer.Argument(..., help="outdoor"),
    config: Optional[Path] = typer.Option(None, "--config", help="TOML with DAggerConfig fields"),
    out: Path = typer.Option(..., "--out", help="output folder (module_c/, module_s.onnx, teacher/, model_card.md)"),
    seed: Optional[int] = typer.Option(None, "--seed", help="overrides the config's seed"),
) -> None:
    """PPO teacher on low-dim state, then DAgger into the ViT student (Module C + Module S)."""
    from fearl.train.common import load_config
    from fearl.train.dagger import DAggerConfig, train_dagger

    cfg = load_config(DAggerConfig, config, {"seed": seed} if seed is not None else None)
    text = config.read_text() if config is not None and seed is None else None
    train_dagger(env, cfg, out, log=typer.echo, config_text=text)


@app.command("head")
@handle_errors
def head(
    env: str = typer.Argument(..., help="playground (any env whose expert labels states)"),
    config: Path = typer.Option(..., "--config", help="TOML with HeadConfig fields (policy = the folder to refine)"),
    out: Path = typer.Option(..., "--out", help="output policy folder (module_c/, module_s.onnx, model_card.md)"),
    seed: Optional[int] = typer.Option(None, "--seed", help="overrides the config's seed"),
) -> None:
    """DAgger of Module S alone on a trained policy's frozen Module C, on the z it computes when deployed
    (memory included); certify the new Module S again."""
    from fearl.train.common import load_config
    from fearl.train.head import HeadConfig, train_head

    cfg = load_config(HeadConfig, config, {"seed": seed} if seed is not None else None)
    text = config.read_text() if seed is None else None
    train_head(env, cfg, out, log=typer.echo, config_text=text)


@app.command("sft")
@handle_errors
def sft(
    env: str = typer.Argument(..., help="indoor, outdoor or playground"),
    config: Optional[Path] = typer.Option(None, "--config", help="TOML with SFTConfig fields"),
    out: Path = typer.Option(..., "--out", help="output folder (module_c/, module_s.onnx, model_card.md, ...)"),
    seed: Optional[int] = typer.Option(None, "--seed", help="overrides the config's seed"),
) -> None:
    """SFT of the structured Module C (LM + LoRA -> goal, ViT -> labels), then Module S on it frozen
    (imitation / DAgger rounds, PPO)."""
    from fearl.train.common import load_config
    from fearl.train.sft import SFTConfig, train_sft

    cfg = load_config(SFTConfig, config, {"seed": seed} if seed is not None else None)
    text = config.read_text() if config is not None and seed is None else None
    train_sft(env, cfg, out, log=typer.echo, config_text=text)


@app.command("vla")
@handle_errors
def vla(
    env: str = typer.Argument(..., help="indoor"),
    config: Optional[Path] = typer.Option(None, "--config", help="TOML with VLATrainConfig fields"),
    out: Path = typer.Option(..., "--out", help="output folder (module_c/, module_s.onnx, model_card.md)"),
    backbone: Optional[str] = typer.Option(None, "--backbone",
                                           help="local SmolVLM folder (e.g. SmolVLM2-256M-Video-Instruct); "
                                                "default: the config's (a tiny random-init SmolVLM)"),
    device: Optional[str] = typer.Option(None, "--device", help="auto | cuda | cpu (default: the config's)"),
    seed: Optional[int] = typer.Option(None, "--seed", help="overrides the config's seed"),
) -> None:
    """PPO end to end through the VLA Module C (SmolVLM + LoRA on the LM attention + 2-layer MLP adapter)."""
    from fearl.train.common import load_config
    from fearl.train.vla import VLATrainConfig, train_vla

    if device is not None and device not in ("auto", "cuda", "cpu"):
        raise ConfigError(f"--device must be auto, cuda or cpu, got {device!r}")
    cfg = load_config(VLATrainConfig, config, {"seed": seed} if seed is not None else None)
    text = config.read_text() if config is not None and seed is None else None
    train_vla(env, cfg, out, backbone=backbone, device=device, log=typer.echo, config_text=text)


@app.command("card")
@handle_errors
def card(
    folder: Path = typer.Argument(..., help="a trained policy folder (model_card.json)"),
    eval_json: Optional[Path] = typer.Option(None, "--eval", help="`fearl eval --json` output (training prompts)"),
    heldout_json: Optional[Path] = typer.Option(None, "--eval-heldout",
                                                help="`fearl eval --json` output on held-out instructions"),
    cert: list[str] = typer.Option([], "--cert", help="NAME=certificate.json (repeatable)"),
) -> None:
    """Record measured evaluation and certificate summaries in FOLDER's model card (re-renders the .md)."""
    import functools
    import json
    from collections.abc import Mapping

    from fearl.certify.certificate import Certificate
    from fearl.train.model_card import update

    # the folder's Module S digest, computed once when first needed: every recorded figure and certificate
    # must be about it
    digest = functools.cache(lambda: _module_s_digest(Path(folder)))
    ev = None
    if eval_json is not None:
        ev = _eval_summary(json.loads(eval_json.read_text()), eval_json, folder, digest)
    if heldout_json is not None:
        if ev is None:  # keep the recorded training-prompt evaluation (this flag alone was once ignored)
            ev = json.loads((Path(folder) / "model_card.json").read_text()).get("evaluation")
            if not ev or "student" in ev:  # none, or train_bc's own validation run (not a `fearl eval` summary)
                raise ConfigError("--eval-heldout needs --eval (the card has no `fearl eval` evaluation to add it to)")
        ev["held_out"] = _eval_summary(json.loads(heldout_json.read_text()), heldout_json, folder, digest)
    certs = {}
    want = digest() if cert else None
    spec_file, want_spec = _card_spec_digest(Path(folder)) if cert else (None, None)
    for item in cert:
        if "=" not in item:
            raise ConfigError(f"--cert expects NAME=FILE, got {item!r}")
        name, path = item.split("=", 1)
        c = Certificate.load(path)
        # the card states this certificate's status and share as THIS Module S's: it must be about it (another
        # network's "holds, 100 %" was once recorded in any card)
        got = dict(c.model).get("digest") if isinstance(c.model, Mapping) else None
        if not isinstance(got, str) or got != want:
            raise ConfigError(f"--cert {name}={path}: the certificate is for model digest {str(got)[:16]}..., "
                              f"{folder}'s Module S has {want[:16]}... (certify this policy's module_s.onnx)")
        # ... and about the card's spec: a certificate of the same network against another (e.g. weaker, fewer
        # properties) spec was recorded as this policy's "holds, 100 %"
        got_spec = dict(c.spec).get("digest") if isinstance(c.spec, Mapping) else None
        if not isinstance(got_spec, str) or got_spec != want_spec:
            where = dict(c.spec).get("path") if isinstance(c.spec, Mapping) else None
            raise ConfigError(f"--cert {name}={path}: the certificate is for spec digest {str(got_spec)[:16]}... "
                              f"({where}), {folder}'s card names the spec {spec_file} with digest {want_spec[:16]}... "
                              "(certify this policy against its card's spec)")
        share, _, _ = c.weighted_shares()
        p = Path(path)
        file = p.name if p.resolve().parent == Path(folder).resolve() else (
            f"not shipped ({p.stat().st_size / 1e6:.0f} MB; fearl verify --backend {c.backend} re-makes it)")
        certs[name] = {"file": file, "backend": c.backend, "status": str(c.status.value
                       if hasattr(c.status, "value") else c.status), "certified_share": share,
                       "seconds": round(c.seconds, 1), "spec_digest": got_spec,
                       "per_property": {p.name: p.certified_share for p in c.properties}}
    update(folder, evaluation=ev, certificates=certs or None)
    typer.echo(f"updated {folder / 'model_card.md'}")


def _module_s_digest(folder: Path) -> str:
    """:attr:`~fearl.nn.network.Network.digest` of the policy folder's Module S (its ONNX file; the card's
    record of it only when the file is not there)."""
    import json

    from fearl.nn.onnx_io import load_onnx

    card = json.loads((folder / "model_card.json").read_text())
    ms = card.get("module_s") if isinstance(card.get("module_s"), dict) else {}
    onnx = folder / str(ms.get("file") or card.get("onnx") or "module_s.onnx")
    if onnx.is_file():
        return load_onnx(onnx).digest
    d = ms.get("digest") or card.get("digest")
    if not isinstance(d, str) or not d:
        raise ConfigError(f"{folder}: no Module S file ({onnx.name}) and no recorded digest to bind the certificate or evaluation to")
    return d


def _card_spec_digest(folder: Path) -> tuple[Path, str]:
    """The spec file FOLDER's card names (``"spec"``) and its :attr:`~fearl.spec.property.Spec.digest`.

    The path is read as written when absolute, else relative to the policy folder, the working directory
    or the checkout (the shipped cards write ``specs/NAME.spec``, relative to the repository root), else as
    a shipped spec of that name.  Two different files found for one path are refused, as is a card that names
    no spec or one that cannot be found or read: a certificate cannot be bound to it.
    """
    import json

    from fearl.resources import SPECS_DIR
    from fearl.spec import load_spec

    name = json.loads((folder / "model_card.json").read_text()).get("spec")
    if not isinstance(name, str) or not name:
        raise ConfigError(f"{folder}: the card names no spec, so no certificate can be bound to it")
    p = Path(name)
    if p.is_absolute():
        found = [p] if p.is_file() else []
    else:
        here = [folder / p, Path.cwd() / p, Path(__file__).resolve().parents[2] / p]
        shipped = SPECS_DIR / p.name if p.parts in ((p.name,), ("specs", p.name)) else None  # an installed fearl
        found = [q for q in here if q.is_file()] or ([shipped] if shipped is not None and shipped.is_file() else [])
    if not found:
        raise ConfigError(f"{folder}: the card's spec {name} is not found (relative to the folder, the working "
                          "directory or the checkout), so no certificate can be bound to it")
    digests = {}
    for q in found:
        try:
            digests.setdefault(load_spec(q).digest, q.resolve())
        except Exception as e:  # noqa: BLE001  (a spec that does not load binds nothing)
            raise ConfigError(f"{folder}: the card's spec {q} does not load: {e}") from e
    if len(digests) > 1:
        raise ConfigError(f"{folder}: the card's spec {name} names different files: "
                          + ", ".join(str(q) for q in digests.values()))
    digest, file = next(iter(digests.items()))
    return file, digest


def _eval_summary(d: dict, path: Path, folder: Path | None = None, digest=None) -> dict:
    """The card's record of a ``fearl eval --json`` file; ``digest()`` gives FOLDER's Module S digest."""
    got = d.get("module_s_digest")
    pol = Path(str(d.get("policy", "")))
    if got is None and str(d.get("policy", "")) and (pol / "module_s.onnx").is_file():
        from fearl.nn.onnx_io import load_onnx  # a file from before the digest: the policy folder it names

        got = load_onnx(pol / "module_s.onnx").digest
    if got is not None and digest is not None:  # the figures are this Module S's, or refused
        want = digest()
        if got != want:
            raise ConfigError(f"{path}: these figures are of Module S digest {str(got)[:16]}... ({d.get('policy')}), "
                              f"{folder}'s Module S has {want[:16]}... (evaluate this policy)")
    keep = ("success_rate", "success_se", "violation_rate", "violation_se", "collision_rate", "out_of_bounds_rate",
            "override_rate", "activation_rate", "per_seed", "mean_steps", "episodes")
    out = {"file": path.name, "episodes": d["episodes"], "seeds": d["seeds"], "seed_range": d["seed_range"],
           "instructions": d.get("instructions")}
    for k in ("unshielded", "shielded"):
        if k in d:
            out[k] = {kk: d[k][kk] for kk in keep if kk in d[k]}
    if "proposition_2" in d:
        out["proposition_2"] = d["proposition_2"]
    return out
