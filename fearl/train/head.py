"""``fearl train head``: DAgger of Module S on a trained policy's frozen Module C, with z as deployed.

The losses of PPO and of the whole-policy imitation see single frames, but a
Module C with memory (``ModuleCConfig.memory < 1``, :mod:`fearl.policy.memory`)
gives Module S, when acting, the whole-image features of the episode's first
frame.  This procedure closes that gap.  It reads a policy folder
(``module_c/`` + ``module_s.onnx``) and keeps Module C frozen.  Every visited
state is recorded with the ``z`` that the deployed Module C computes there
(memory included) and with the expert's action set.  Module S is then trained
on the cached ``[s; z]``, with cross-entropy plus the CROWN-IBP term:

1. expert demonstrations (seeds ``10_000 + i``);
2. ``rounds`` DAgger rounds (seeds ``50_000 + 1000 r + i``): the mixed policy
   executes the expert's action with probability ``beta_r = beta * beta_decay^(r-1)``
   and otherwise Module S's greedy action.  The expert labels every state, and
   the certified head stage (:func:`fearl.train.imitation.fit_head_cached`)
   fits Module S on everything collected so far;
3. greedy validation after every stage (seeds ``900_000 + i``, never the
   evaluation seeds).  The best head is kept, the starting one included
   (``init = "policy"``);
4. the final certified repair (:func:`fearl.train.ppo.certified_repair`), then
   export.

With ``adapter = true`` Module C's adapter ``z = tanh(W h + b)`` trains too, on the
cached backbone features ``h`` (the backbones stay frozen).

The output folder is a policy folder: ``module_s.onnx`` is the new head and
``module_c/`` the same Module C (with the new adapter, if it trained).  Certify
it again: a new Module S needs a new certificate.  Measured on Playground: no
significant gain (docs/reproduction.md).
"""

from __future__ import annotations

import copy
import json
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np

from fearl.errors import ConfigError
from fearl.train.common import DAGGER_SEED0, EXPERT_SEED0, setup_torch, start_run
from fearl.train.imitation import ImitationConfig
from fearl.train.ppo import CertifiedSettings, certified_repair, certified_term


@dataclass(frozen=True)
class HeadConfig:
    """``fearl train head`` (one TOML file; unknown keys are errors).

    Attributes:
        seed, threads: reproducibility, torch threads.
        spec: spec file of the certified term (default: the env's shipped one).
        policy: the policy folder whose Module C is kept (``module_c/``, ``module_s.onnx``).
        init: ``"policy"`` starts from the folder's Module S (it is also the first candidate
            kept), ``"fresh"`` from a new one of widths ``pi``.
        pi: hidden widths of a fresh Module S.
        episodes: expert demonstrations; ``rounds`` DAgger rounds of ``round_episodes``.
        beta, beta_decay: the expert's share in round ``r``: ``beta * beta_decay^(r-1)``.
        max_steps: episode cap while collecting; ``val_max_steps`` while validating (the
            env's horizon).
        val_episodes: greedy validation episodes after every stage.
        labels: ``"set"`` (every action the expert rates equally best) or ``"action"``.
        expert_clearance: the Playground expert's margin to obstacles, px.
        head_epochs, head_batch, head_lr: the certified head stage (Adam on cached ``[s; z]``).
        head_spec_weight, head_spec_warmup, head_spec_ramp: the CROWN-IBP term's weight and ramp
            (epochs) in that stage; ``certified`` its sub-box settings and the final repair.
        adapter: also train Module C's adapter ``z = tanh(W h + b)`` (with ``adapter_lr``) on the
            cached backbone features ``h``; the backbones stay frozen.  Module C then changes
            (its adapter only) and is saved with the new weights.
        last_proposal: Module C also reads Module S's previous greedy proposal
            (``ModuleCConfig.last_proposal``): the adapter gains one zero-initialised input column per
            action and trains (needs ``adapter = true``).  While collecting, the remembered action
            is the executed one: Module S's proposal where it acted (as deployed), the expert's
            where the expert acted (the head's unexecuted proposal was measured too: no difference).
        feature_shuffle: with ``adapter = true``, the probability that a sample's backbone features are
            another sample's in a head-stage batch (its ``s`` and remembered action kept), so the head
            also learns what ``s`` and the previous action say without them (0 = off).
        shuffle_labels: the label set of such a shuffled sample: ``"own"`` (its expert's set: the
            head learns to repeat the previous action, the copycat trap) or ``"not_reverse"`` (every
            action but the one that undoes the remembered one; needs ``last_proposal`` and an env
            with ``reverse_actions``).
        time_budget_s: no new round starts once the run's wall time passes this (0 = none).
    """

    seed: int = 0
    threads: int = 1
    spec: str | None = None
    policy: str = ""
    init: str = "policy"
    pi: tuple[int, ...] = (32, 32)
    episodes: int = 100
    rounds: int = 6
    round_episodes: int = 60
    beta: float = 0.5
    beta_decay: float = 0.5
    max_steps: int = 150
    val_max_steps: int = 500
    val_episodes: int = 60
    labels: str = "set"
    expert_clearance: int = 20
    head_epochs: int = 30
    head_batch: int = 512
    head_lr: float = 1e-3
    head_spec_weight: float = 1.0
    head_spec_warmup: int = 0
    head_spec_ramp: int = 1
    certified: CertifiedSettings = field(default_factory=CertifiedSettings)
    adapter: bool = False
    adapter_lr: float = 1e-4
    last_proposal: bool = False
    feature_shuffle: float = 0.0
    shuffle_labels: str = "own"
    time_budget_s: float = 0.0

    def __post_init__(self) -> None:
        problems = []
        if not self.policy:
            problems.append("policy (the folder whose Module C is kept) is required")
        if self.init not in ("policy", "fresh"):
            problems.append(f"init must be 'policy' or 'fresh', got {self.init!r}")
        if not 0.0 <= self.beta <= 1.0 or not 0.0 <= self.beta_decay <= 1.0:
            problems.append("beta and beta_decay must lie in [0, 1]")
        if self.labels not in ("action", "set"):
            problems.append(f"labels must be 'action' or 'set', got {self.labels!r}")
        if min(self.episodes, self.rounds, self.round_episodes, self.val_episodes, self.head_epochs) < 0 \
                or self.max_steps < 1 or self.val_max_steps < 1:
            problems.append("episode counts, rounds and epochs must be >= 0, max_steps >= 1")
        if not 0.0 <= self.feature_shuffle < 1.0 or (self.feature_shuffle and not self.adapter):
            problems.append("feature_shuffle must lie in [0, 1) and needs adapter = true")
        if self.shuffle_labels not in ("own", "not_reverse"):
            problems.append(f"shuffle_labels must be 'own' or 'not_reverse', got {self.shuffle_labels!r}")
        elif self.shuffle_labels == "not_reverse" and not (self.feature_shuffle and self.last_proposal
                                                           and self.labels == "set"):
            problems.append("shuffle_labels = 'not_reverse' needs feature_shuffle > 0, last_proposal = true "
                            "and labels = 'set'")
        if self.last_proposal and not self.adapter:
            problems.append("last_proposal = true needs adapter = true (the adapter reads the proposal)")
        if problems:
            raise ConfigError("HeadConfig: " + "; ".join(problems))

    def imitation(self) -> ImitationConfig:
        """The head-stage settings as :func:`~fearl.train.imitation.fit_head_cached` reads them."""
        return ImitationConfig(labels=self.labels, head_epochs=self.head_epochs, head_batch=self.head_batch,
                               head_lr=self.head_lr, head_spec_weight=self.head_spec_weight,
                               head_spec_warmup=self.head_spec_warmup, head_spec_ramp=self.head_spec_ramp)


class DeployedBuffer:
    """Visited states as the deployed Module C reads them: ``s``, the backbone features ``h`` (memory
    included; ``z = tanh(adapter(h))``), the expert action and its action set."""

    def __init__(self) -> None:
        self.s: list[np.ndarray] = []
        self.h: list[np.ndarray] = []
        self.a: list[int] = []
        self.sets: list[np.ndarray] = []

    def add(self, s: np.ndarray, h: np.ndarray, action: int, action_set: np.ndarray) -> None:
        self.s.append(np.asarray(s, dtype=np.float32))
        self.h.append(np.asarray(h, dtype=np.float32))
        self.a.append(int(action))
        self.sets.append(np.asarray(action_set, dtype=bool))

    def __len__(self) -> int:
        return len(self.a)

    def tensors(self):
        """``(s, h, actions, sets)`` as tensors."""
        import torch

        return (torch.from_numpy(np.stack(self.s)), torch.from_numpy(np.stack(self.h)),
                torch.from_numpy(np.array(self.a, dtype=np.int64)), torch.from_numpy(np.stack(self.sets)))

    def x(self, adapter):
        """``[s; z]`` ``(N, d_s + d_c)`` with ``z = tanh(adapter(h))``."""
        s, h, _, _ = self.tensors()
        return deployed_x(s, h, adapter)


def deployed_x(s, h, adapter):
    """``[s; tanh(adapter(h))]``: Module S's input from ``s`` and the backbone features ``h``."""
    import torch

    with torch.no_grad():
        return torch.cat([s.to(h.dtype), torch.tanh(adapter(h))], 1)


def rollout(env, *, seed: int, module_c, head, expert: Callable, expert_set: Callable, beta: float,
            rng: np.random.Generator, max_steps: int, buffer: DeployedBuffer | None = None) -> dict:
    """One episode of the mixed policy (the expert's action with probability ``beta``, else Module S's
    greedy one on the deployed ``z``); with ``buffer``, every state is labelled by the expert."""
    import torch

    from fearl.policy.acting import batch_obs
    from fearl.policy.memory import EpisodeMemory

    memory = EpisodeMemory(module_c)  # memory = 1: the plain module_c(...)
    obs, _ = env.reset(seed=seed)
    steps, success, violated = 0, False, False
    for _ in range(max_steps):
        img, texts, s = batch_obs([obs])
        h = memory.features(img, texts, s, [0])
        x = deployed_x(s, h, module_c.adapter)
        with torch.no_grad():
            sc = head(x)
        if buffer is not None:
            buffer.add(s[0].numpy(), h[0].numpy(), expert(env), expert_set(env))
        if beta > 0 and rng.random() < beta:
            a = int(expert(env))
        else:
            a = int(torch.argmax(sc[0]))
        # the next step's Module C remembers the executed action (``last_proposal``): where Module S acted it
        # is its proposal, as when deployed; where the expert acted, the move that led to the next state
        memory.propose([0], np.eye(sc.shape[1])[[a]])
        obs, _, term, trunc, info = env.step(a)
        steps += 1
        success |= bool(info.get("success"))
        violated |= bool(info.get("cost", 0.0) > 0)
        if term or trunc:
            break
    return {"seed": seed, "steps": steps, "success": success, "violation": violated}


def train_head(env: str, cfg: HeadConfig, out: str | Path, *, log: Callable[[str], None] = print,
               config_text: str | None = None) -> dict:
    """Run the procedure (module docstring); returns the model card dict.

    Args:
        env: short env name (``"playground"``).
        cfg: the config.
        out: output folder (a policy folder: ``module_c/``, ``module_s.onnx``, card, curve, config).
        config_text: the TOML text stored as ``train_config.toml`` (default: rendered from ``cfg``).
    """
    torch = setup_torch(cfg.seed, cfg.threads)
    from fearl.config import to_dict
    from fearl.envs.experts import expert_for
    from fearl.nn.onnx_io import load_onnx
    from fearl.policy.module_s import ModuleS, export_onnx, from_network
    from fearl.policy.registry import load_module_c
    from fearl.train import model_card
    from fearl.train.imitation import fit_head_cached, validate

    src = Path(cfg.policy)
    if not (src / "module_c").is_dir() or not (src / "module_s.onnx").is_file():
        raise ConfigError(f"policy {src}: a policy folder needs module_c/ and module_s.onnx")
    module_c = load_module_c(src / "module_c")
    net0 = load_onnx(src / "module_s.onnx")
    if cfg.last_proposal:
        if not hasattr(module_c, "with_last_proposal"):
            raise ConfigError(f"{src}/module_c: last_proposal needs a learned Module C (ModuleC), "
                              f"not {type(module_c).__name__}")
        if not module_c.cfg.last_proposal:
            module_c.with_last_proposal(net0.output_dim)
    module_c.eval()
    module_c.requires_grad_(False)
    module_c.adapter.requires_grad_(cfg.adapter)
    run = start_run(env, cfg.spec, out, d_c=module_c.d_c, d_c_source=f"{src}/module_c has d_c =")
    t0, out, spec = run.t0, run.out, run.spec
    if Path(out).resolve() == src.resolve():
        raise ConfigError(f"--out {out} is the policy folder being refined: write elsewhere")
    head = from_network(net0) if cfg.init == "policy" else ModuleS(net0.input_dim, cfg.pi, net0.output_dim)
    if net0.input_dim != spec.d_s + module_c.d_c:
        raise ConfigError(f"{src}/module_s.onnx has {net0.input_dim} inputs, the spec d_s + d_c = "
                          f"{spec.d_s + module_c.d_c}")
    env_ = run.make_env(max_steps=cfg.val_max_steps)
    allowed = None
    if cfg.shuffle_labels == "not_reverse":
        reverse = getattr(env_.unwrapped, "reverse_actions", None)
        if reverse is None or len(reverse) != module_c.cfg.last_proposal:
            raise ConfigError(f"shuffle_labels = 'not_reverse': {env} defines no reverse_actions for its "
                              f"{module_c.cfg.last_proposal} actions")
        allowed = ~torch.eye(len(reverse), dtype=torch.bool)[list(reverse)]
    expert = expert_for(env_, clearance=cfg.expert_clearance)
    act = lambda e: int(expert.act(e.unwrapped))  # noqa: E731
    if cfg.labels == "set":
        if not hasattr(expert, "action_set"):
            raise ConfigError(f"labels = 'set' needs an expert with action sets; {type(expert).__name__} has none")
        act_set = lambda e: expert.action_set(e.unwrapped)  # noqa: E731
    else:
        n_act = net0.output_dim
        act_set = lambda e: np.eye(n_act, dtype=bool)[act(e)]  # noqa: E731
    cert = certified_term(cfg.certified, spec, module_c.d_c, seed=cfg.seed)
    icfg = cfg.imitation() if cert is not None else replace(cfg.imitation(), head_spec_weight=0.0)
    g = torch.Generator().manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    history: list[dict] = []
    buf = DeployedBuffer()

    def stage(name: str, extra: dict) -> dict:
        val = validate(env_, module_c, head, cfg.val_episodes, max_steps=cfg.val_max_steps)
        row = {"stage": name, "wall_s": round(time.perf_counter() - t0, 1), "samples": len(buf), **extra, **val}
        history.append(row)
        log(f"[{name}] {len(buf)} labelled steps, validation success {val['val_success']:.2f} "
            f"violations {val['val_violation']:.2f} ({row['wall_s']:.0f} s)")
        return val

    best = {"stage": "none", "val_success": -1.0, "state": None}

    def keep_if_best(name: str, val: dict) -> None:
        if val["val_success"] > best["val_success"]:
            best.update(stage=name, val_success=val["val_success"],
                        state=(copy.deepcopy(head.state_dict()), copy.deepcopy(module_c.adapter.state_dict())))

    if cfg.init == "policy":
        keep_if_best("start", stage("start", {}))
    demos = [rollout(env_, seed=EXPERT_SEED0 + i, module_c=module_c, head=head, expert=act, expert_set=act_set,
                     beta=1.0, rng=rng, max_steps=cfg.max_steps, buffer=buf) for i in range(cfg.episodes)]
    summary = {"expert_episodes": cfg.episodes,
               "expert_success": float(np.mean([d["success"] for d in demos])) if demos else None, "rounds": []}
    rounds_run = 0
    for r in range(0, cfg.rounds + 1):
        if r > 0:
            if cfg.time_budget_s and time.perf_counter() - t0 > cfg.time_budget_s:
                log(f"[dagger] time budget {cfg.time_budget_s:.0f} s reached before round {r}")
                break
            beta = cfg.beta * cfg.beta_decay ** (r - 1)
            eps = [rollout(env_, seed=DAGGER_SEED0 + 1000 * r + i, module_c=module_c, head=head, expert=act,
                           expert_set=act_set, beta=beta, rng=rng, max_steps=cfg.max_steps, buffer=buf)
                   for i in range(cfg.round_episodes)]
            mixed = float(np.mean([e["success"] for e in eps])) if eps else float("nan")
            rounds_run = r
        if len(buf) and cfg.head_epochs:
            s_, h_, y, sets = buf.tensors()
            sets = sets if cfg.labels == "set" else None
            if cfg.adapter:
                fit_head_cached(head, s_, y, sets, cfg=icfg, cert=cert, g=g, log=log, stage=f"round{r}-adapter+head",
                                history=history, t0=t0, adapter=module_c.adapter, h=h_, adapter_lr=cfg.adapter_lr,
                                h_shuffle=cfg.feature_shuffle, h_keep=module_c.cfg.last_proposal,
                                h_allowed=allowed)
            else:
                fit_head_cached(head, deployed_x(s_, h_, module_c.adapter), y, sets, cfg=icfg, cert=cert, g=g,
                                log=log, stage=f"round{r}-head", history=history, t0=t0)
        name = "bc" if r == 0 else f"dagger{r}"
        val = stage(name, {} if r == 0 else {"beta": beta, "mixed_policy_success": mixed})
        if r > 0:
            summary["rounds"].append({"round": r, "beta": beta, "mixed_policy_success": mixed, "samples": len(buf),
                                      **val})
        keep_if_best(name, val)
    if best["state"] is not None:
        head.load_state_dict(best["state"][0])
        module_c.adapter.load_state_dict(best["state"][1])
    log(f"[dagger] keeping {best['stage']} (validation success {best['val_success']:.2f})")
    final_cert = None
    if cert is not None:
        final_cert = certified_repair(
            head, cert, steps=cfg.certified.final_steps, lr=cfg.certified.lr,
            success=lambda: validate(env_, module_c, head, cfg.val_episodes, max_steps=cfg.val_max_steps)["val_success"])
        log(f"[repair] {final_cert}")
    final_val = stage("final", {**({"certified_share_sampled": final_cert["certified_share_sampled"]}
                                   if final_cert else {})})
    module_c.save(out / "module_c")
    export_onnx(copy.deepcopy(head), out / "module_s.onnx")
    (out / "train_config.toml").write_text(config_text if config_text is not None else model_card.to_toml(cfg))
    wall = time.perf_counter() - t0
    summary.update(samples=len(buf), rounds_run=rounds_run, kept=best["stage"])
    card = model_card.build(
        env_id=run.env_id, spec_path=run.spec_path, module_c=module_c, onnx_path=out / "module_s.onnx",
        cfg=to_dict(cfg),
        training={"procedure": "head", "source_policy": str(src), "dagger": summary,
                  "module_c_changed": ("adapter retrained (backbones frozen)" if cfg.adapter else "no (same weights)")
                  + ("; reads Module S's previous proposal (last_proposal)" if cfg.last_proposal else ""),
                  "final_certified_repair": final_cert, "final_validation": final_val,
                  "seconds": {"total": round(wall, 1)}, "threads": cfg.threads},
    )
    (out / "training_history.json").write_text(json.dumps(history, indent=1) + "\n")
    model_card.plot_history(history, out / "training_curve.png")
    model_card.write(card, out)
    log(f"done in {wall:.0f} s -> {out}")
    return card
