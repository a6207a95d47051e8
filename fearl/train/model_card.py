"""Model cards of trained decomposed policies (JSON + Markdown), the training curve, config as TOML.

A card says what was trained on what, with which backbone weights, for how
long, and (after ``fearl eval`` / ``fearl verify``) what it measured: those
sections are filled by :func:`update` from the evaluation JSON and the
certificates so that the card only shows numbers that were measured.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any


def to_toml(cfg: Any) -> str:
    """A (nested) config dataclass as TOML text that :func:`fearl.train.common.load_config` reads back."""
    from fearl.config import to_dict

    d = to_dict(cfg)
    top, tables = [], []

    def val(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(val(x) for x in v) + "]"
        raise TypeError(f"cannot write {v!r} as TOML")

    def table(prefix: str, m: dict):
        rows, subs = [], []
        for k, v in m.items():
            if v is None:
                continue
            if isinstance(v, dict):
                subs.append((f"{prefix}.{k}" if prefix else k, v))
            else:
                rows.append(f"{k} = {val(v)}")
        return rows, subs

    rows, subs = table("", d)
    top.extend(rows)
    while subs:
        name, m = subs.pop(0)
        r, s = table(name, m)
        tables.append(f"\n[{name}]\n" + "\n".join(r))
        subs = s + subs
    return "\n".join(top) + "\n" + "\n".join(tables) + "\n"


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def memory_note(meta: dict) -> str:
    """What the card says about a Module C with memory (``ModuleCConfig.memory < 1``), else ``""``."""
    m = float((meta.get("config") or {}).get("memory", 1.0))
    if m >= 1.0:
        return ""
    if m == 0.0:
        return ("; memory 0: when acting, the whole-image view's features are the episode's first frame's "
                "(the agent-centred view reads every frame)")
    return f"; memory {m:g}: when acting, the whole-image view's features are a running average over the episode"


def build(*, env_id: str, spec_path: str, module_c, onnx_path: Path, cfg: dict, training: dict) -> dict:
    """The card dictionary of a freshly trained policy."""
    from fearl.nn.onnx_io import load_onnx

    net = load_onnx(onnx_path)
    meta = json.loads((onnx_path.parent / "module_c" / "module_c.json").read_text())
    return {
        "env_id": env_id,
        "spec": spec_path,
        "module_s": {"file": onnx_path.name, "architecture": f"MLP {net.input_dim}-"
                     f"{'-'.join(map(str, net.hidden_sizes))}-{net.output_dim}, ReLU", "digest": net.digest,
                     "sha256": _sha256(onnx_path)},
        "module_c": {"folder": "module_c", "text_backbone": meta["text_source"],
                     "vision_backbone": meta["vision_source"], "lora": meta["lora"], "d_c": module_c.d_c,
                     "z": meta.get("z_layout", "adapter z = tanh(W h + b)") + memory_note(meta),
                     "parameters": meta["parameters"], "weights_sha256": meta["weights_sha256"]},
        "config": cfg,
        "training": training,
        "evaluation": None,
        "certificates": None,
    }


def write(card: dict, folder: Path) -> None:
    """``model_card.json`` + ``model_card.md``.

    Both texts are made first (rendering can fail on a card it does not know), then each file is
    replaced whole, so a failed update leaves the old pair, never a new .json beside an old .md.
    """
    folder = Path(folder)
    md = render(card)
    js = json.dumps(card, indent=2, default=str) + "\n"
    folder.mkdir(parents=True, exist_ok=True)
    _replace(folder / "model_card.json", js)
    _replace(folder / "model_card.md", md)


def _replace(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file in the same folder (no half-written file)."""
    import os
    import tempfile

    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def is_bc_card(card: dict) -> bool:
    """A card written by :func:`fearl.train.bc.train_bc` (Module S alone: no ``module_c`` entry)."""
    return "module_c" not in card


def _is_bc_evaluation(ev) -> bool:
    """``train_bc``'s own validation run (``student`` / ``expert``), not a ``fearl eval`` summary."""
    return isinstance(ev, dict) and "student" in ev and "expert" in ev


def update(folder: Path, *, evaluation: dict | None = None, certificates: dict | None = None) -> dict:
    """Add measured evaluation / certificate summaries to an existing card and re-render it.

    On a BC card (:func:`is_bc_card`) a new ``fearl eval`` evaluation does not drop
    ``train_bc``'s own validation figures: they move to ``bc_evaluation``.
    """
    folder = Path(folder)
    card = json.loads((folder / "model_card.json").read_text())
    if evaluation is not None:
        old = card.get("evaluation")
        if is_bc_card(card) and _is_bc_evaluation(old) and not _is_bc_evaluation(evaluation):
            card.setdefault("bc_evaluation", old)
        card["evaluation"] = evaluation
    if certificates is not None:
        card["certificates"] = {**(card.get("certificates") or {}), **certificates}
    write(card, folder)
    return card


def _pct(x) -> str:
    return "-" if x is None else f"{100 * float(x):.1f} %"


def render(card: dict) -> str:
    """Markdown of a card (a BC card's too, :func:`is_bc_card`)."""
    if is_bc_card(card):
        return _render_bc(card)
    t = card["training"]
    mc, ms = card["module_c"], card["module_s"]
    sec = t.get("seconds", {})
    lines = [
        f"# Decomposed policy: {card['env_id']}",
        "",
        "| field | value |",
        "|---|---|",
        f"| Module C | text: {mc['text_backbone']}; vision: ViT, {mc['vision_backbone']}; "
        f"{mc.get('z', 'adapter z = tanh(W h + b)')}, d_c = {mc['d_c']}; {mc['parameters']} parameters |",
        f"| LoRA | {mc['lora']} |",
        f"| Module S | {ms['architecture']} (`{ms['file']}`, digest `{ms['digest'][:16]}...`) |",
        f"| spec | `{card['spec']}` |",
        f"| procedure | {t['procedure']}"
        + (" after a warm start (BC + DAgger of the whole policy from the privileged expert)" if t.get("warm_start")
           else "") + " |",
    ]
    if t.get("ppo_timesteps"):
        lines += [f"| PPO timesteps | {t.get('ppo_timesteps')} (best validation checkpoint at "
                  f"{t.get('best_checkpoint_step')}) |",
                  f"| throughput | {t.get('env_steps_per_s')} env-steps/s with Module C in the loop, "
                  f"{t.get('threads')} torch thread(s) |"]
    lines += [f"| wall time | {', '.join(f'{k} {v} s' for k, v in sec.items())} ({t.get('threads')} torch "
              f"thread(s)) |",
              f"| validation (seeds 900000+) | success {_pct(t.get('final_validation', {}).get('val_success'))} |"]
    if (t.get("sft_vision") or {}).get("from"):
        lines.append(f"| Module C | reused from `{t['sft_vision']['from']}` (its SFT figures below) |")
    if t.get("module_s_from"):
        hf = t["module_s_from"]
        lines.append(f"| Module S start | the head of `{hf['folder']}/module_s.onnx` (its network digest is in "
                     f"`model_card.json`), fine-tuned by PPO |")
    w = t.get("warm_start")
    if w:
        lines += ["", "## Warm start", "",
                  f"{w['expert_episodes']} expert episodes ({w['expert_steps']} steps, expert success "
                  f"{_pct(w['expert_success'])}) + {w.get('random_states', 0)} single labelled states from fresh "
                  f"layouts, then {len(w['rounds'])} DAgger rounds; {w['samples']} labelled states in all. "
                  "Text backbone frozen during the warm start; ViT, projections and Module S trained; "
                  "a certified head stage (Module C frozen, CROWN-IBP curriculum on Module S) after BC and "
                  "after each round.", "", "| round | mixed-policy success | samples | validation success |",
                  "|---|---|---|---|"]
        lines += [f"| {r['round']} | {_pct(r['mixed_policy_success'])} | {r['samples']} | {_pct(r['val_success'])} |"
                  for r in w["rounds"]]
    ws = t.get("module_s_warm_start")
    if ws:
        lab = ws.get("labeller") or {"kind": "scripted expert"}
        certified = ((card.get("config") or {}).get("certified") or {}).get("weight", 1.0) > 0
        fit = "the certified head stage" if certified else "a head fit WITHOUT the certified term"
        lines += ["", "## Module S on the frozen Module C", "",
                  f"Labeller: {lab['kind']}; {ws['expert_episodes']} of its episodes (success "
                  f"{_pct(ws['expert_success'])})"
                  + (f" + {ws['region_states']['states']} labelled states drawn from the spec's preconditions"
                     if ws.get("region_states") else "")
                  + (", then DAgger rounds of Module S alone, each followed by " if len(ws.get("rounds", [])) > 1
                     else ", fitted by ")
                  + f"{fit}; {ws['samples']} labelled states in all; round "
                  f"{ws.get('kept_round', '-')} kept (best validation).", "",
                  "| round | mixed-policy success | samples | validation success |", "|---|---|---|---|"]
        lines += [f"| {r['round']} | {_pct(r['mixed_policy_success'])} | {r['samples']} | {_pct(r['val_success'])} |"
                  for r in ws.get("rounds", [])]
    fc = t.get("final_certified_repair")
    if fc:
        how = ""
        if fc.get("finished") is False:
            how = (f" It did not finish (validation success {_pct(fc['val_success_before'])} before, "
                   f"{_pct(fc['val_success_after'])} after): the "
                   f"{'repaired' if fc['kept'] else 'pre-repair'} head was kept.")
        loss = "-" if fc["loss"] is None else f"{fc['loss']:.4g}"
        lines += ["", f"Final certified repair: {fc['steps']} CROWN-IBP steps, loss {loss}, sampled certified "
                      f"share {_pct(fc['certified_share_sampled'])} of the exported head (a training signal, "
                      f"not a proof).{how}"]
    if card.get("notes"):  # procedure-specific sections (DAgger rounds, SFT accuracies, ...)
        lines += ["", *card["notes"]]
    lines += _measured(card)
    lines += ["", "Formal guarantees are in the certificates (`fearl certificate check`), not in this card.", ""]
    return "\n".join(lines)


def _measured(card: dict) -> list[str]:
    """The sections filled by ``fearl train card``: ``fearl eval`` figures and certificate summaries."""
    lines: list[str] = []
    ev = card.get("evaluation")
    if ev and not _is_bc_evaluation(ev):
        lines += ["", "## Evaluation (`fearl eval`)", "",
                  "| instructions | policy | success | spec violations | collisions | override rate |",
                  "|---|---|---|---|---|---|"]
        for label, e in (("training prompts", ev), ("held-out paraphrases", ev.get("held_out"))):
            if not e:
                continue
            for k in ("unshielded", "shielded"):
                r = e.get(k)
                if r:
                    lines.append(f"| {label} | {k} | {_pct(r['success_rate'])} ± {_pct(r.get('success_se'))} | "
                                 f"{_pct(r['violation_rate'])} ± {_pct(r.get('violation_se'))} | "
                                 f"{_pct(r.get('collision_rate'))} | "
                                 f"{_pct(r.get('override_rate')) if k == 'shielded' else '-'} |")
        ho = ev.get("held_out") or {}
        ho_size = ""
        if ho and (ho.get("episodes"), ho.get("seeds")) != (ev.get("episodes"), ev.get("seeds")):
            n_s = ho.get("seeds")
            ho_size = (f", held-out paraphrases {ho.get('episodes')} episodes x {n_s} seed{'' if n_s == 1 else 's'} "
                       f"(k < {n_s})")
        lines.append(f"\n{ev.get('episodes')} episodes x {ev.get('seeds')} seeds (seeds {ev.get('seed_range')}){ho_size}; "
                     "± = binomial standard error; violations = an executed action the spec forbids.")
        p2 = ev.get("proposition_2")
        if p2:
            mu = p2["mu_uncertified"]
            lines.append(f"\nProposition 2 (shield activation <= sup d x mu(X_uncertified)): mu = "
                         f"{mu['of_domain']:.4%} of S ({mu['backend']} certificate); occupancy sup estimated "
                         f"{p2['occupancy_sup_estimate']:.1f} -> bound ~ {p2['bound_estimate']:.4%}; measured "
                         f"activation {p2['measured_activation_rate']:.4%}, "
                         f"override {p2['measured_override_rate']:.4%}.")
    cs = card.get("certificates")
    if cs:
        lines += ["", "## Certificates (`fearl verify`)", "",
                  "| name | backend | status | file | certified share | seconds |",
                  "|---|---|---|---|---|---|"]
        for name, c in cs.items():
            lines.append(f"| {name} | {c.get('backend')} | {c.get('status')} | `{c.get('file')}` | "
                         f"{100 * float(c.get('certified_share', 0)):.4f} % | {c.get('seconds')} |")
        bound = {n: c["spec_digest"] for n, c in cs.items() if isinstance(c.get("spec_digest"), str)}
        if bound and len(set(bound.values())) == 1:  # `fearl train card` checked these against the card's spec
            who = "Every certificate above is" if len(bound) == len(cs) else (
                ", ".join(f"`{n}`" for n in bound) + (" is" if len(bound) == 1 else " are"))
            lines.append(f"\n{who} of this Module S and of the spec `{card.get('spec')}` "
                         f"(spec digest `{next(iter(bound.values()))[:16]}...`).")
    return lines


def _render_bc(card: dict) -> str:
    """Markdown of a BC card (:func:`is_bc_card`): ``train_bc``'s own card, then the measured sections."""
    from fearl.train.bc import render_card

    own = card.get("bc_evaluation") or card.get("evaluation")
    if _is_bc_evaluation(own):
        text = render_card({**card, "evaluation": own}).rstrip("\n")
    else:  # no train_bc validation run recorded: the fields every BC card has
        text = "\n".join([f"# Module S model card: {card.get('env_id')}", "", "| field | value |", "|---|---|",
                          f"| architecture | {card.get('architecture')} |",
                          f"| file | `{card.get('onnx')}` (digest `{str(card.get('digest'))[:16]}...`) |",
                          f"| spec | `{card.get('spec')}` |",
                          f"| training | {(card.get('training') or {}).get('method')} |"])
    more = _measured(card)
    if not more:
        return text + "\n"
    return "\n".join([text, *more, "", "Formal guarantees are in the certificates (`fearl certificate check`), "
                      "not in this card.", ""])


def plot_history(history: list[dict], path: Path) -> None:
    """Training curve: validation success, training success/return and sampled certified share."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.5))
    imit = [h for h in history if "ce" in h]  # imitation / certified-head epochs
    ppo = [h for h in history if h.get("stage") == "ppo"]
    ax = axes[0]
    xs = [h["wall_s"] / 60 for h in history if "val_success" in h]
    ax.plot(xs, [h["val_success"] for h in history if "val_success" in h], "o-", label="validation success")
    if ppo:
        ax.plot([h["wall_s"] / 60 for h in ppo if h.get("train_success") is not None],
                [h["train_success"] for h in ppo if h.get("train_success") is not None], ".-",
                label="PPO rollout success")
    cs = [h for h in history if "certified_share_sampled" in h]
    if cs:
        ax.plot([h["wall_s"] / 60 for h in cs], [h["certified_share_sampled"] for h in cs], "s--",
                label="certified share (sampled sub-boxes)")
    ax.set_xlabel("wall time (min)")
    ax.set_ylim(-0.02, 1.02)
    ax.legend(fontsize=7)
    ax = axes[1]
    if imit:
        ax.plot([h["wall_s"] / 60 for h in imit], [h["ce"] for h in imit], ".-", label="imitation CE")
        ax.plot([h["wall_s"] / 60 for h in imit], [h.get("aux", 0.0) for h in imit], ".-", label="aux MSE")
        ax.plot([h["wall_s"] / 60 for h in imit], [h["spec"] for h in imit], ".-", label="certified term")
    if ppo and any(h.get("train_return") is not None for h in ppo):
        ax.plot([h["wall_s"] / 60 for h in ppo if h.get("train_return") is not None],
                [h["train_return"] for h in ppo if h.get("train_return") is not None], ".-", label="PPO return")
    ax.set_xlabel("wall time (min)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
