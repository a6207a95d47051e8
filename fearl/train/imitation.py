"""Imitation of a privileged expert by the WHOLE policy (Module C + Module S): BC + DAgger.

Used as the warm start of PPO (``[warm]`` in the PPO config) and as the
building block of the ``dagger`` procedure: expert demonstrations, then rounds
in which the mixed policy (expert action with probability ``beta``, else the
student's) visits states that the expert labels.  The loss is

    cross-entropy(expert action) + aux_weight * MSE(aux head, simulator labels)
        [+ spec_weight * ramp * CROWN-IBP term on Module S],

or, with ``labels = "set"``, ``-log P(action in the expert's set of equally
good actions)`` in place of the cross-entropy (the lattice shortest path has
ties; a learner should not be penalised for the expert's tie-break), the
auxiliary labels being the instructed goal's offset from the agent and the
env's privileged context (supervised pre-training of the ViT on simulator
labels; the aux head is not part of ``z``).  After BC and after every DAgger
round comes the *certified head stage* (:func:`fit_head`): Module C frozen,
Module S trained on the cached ``[s; z]`` with cross-entropy + the CROWN-IBP
term over a long radius curriculum.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch
from torch import nn

from fearl.policy.acting import scores
from fearl.policy.memory import episode_memory
from fearl.policy.module_c import ModuleC
from fearl.policy.module_s import linears_of
from fearl.train.common import DAGGER_SEED0, EXPERT_SEED0, STATE_SEED0, VAL_SEED0
from fearl.errors import ConfigError
from fearl.train.losses import CertifiedTerm, aux_loss, imitation_loss, set_imitation_loss


@dataclass(frozen=True)
class ImitationConfig:
    """BC + DAgger of the whole policy.

    Attributes:
        episodes: expert demonstrations (seeds ``10_000 + i``).
        random_states: extra labelled states, one per fresh layout (``reset(seed=300_000 + i)``:
            random layout, goal, instruction and start), each labelled with the expert's action
            and the simulator labels: many more layouts than demonstrations give, for the
            ViT to learn to localise the instructed goal.
        rounds: DAgger rounds after BC.
        round_episodes: episodes per DAgger round (seeds ``50_000 + 1000 r + i``).
        beta: probability of executing the expert's action in DAgger rounds.
        max_steps: episode cap while collecting.
        epochs: epochs of BC; ``round_epochs`` after each DAgger round.
        batch_size, lr: Adam minibatches.
        aux_weight: weight of the simulator-label regression.
        aux_from: first column of :func:`aux_labels` that the aux head regresses (it regresses
            ``aux_dim`` columns from there; Playground: 0 = goal offset + context, 25 = the
            instructed goal's centre, 27 = the free distances along the four moves, 31 = the near
            goal offset).
        aux_groups: split points of the aux labels into groups whose MSEs are summed (each group
            weighs the same however many labels it has; default: goal offset | context).
        spec_weight: weight of the certified term in the whole-policy epochs (default 0: see
            the head stage); off for the first ``spec_warmup`` epochs (counted over BC and the
            DAgger rounds), then weight and context radius ramp up over ``spec_ramp`` epochs.
        head_epochs, head_batch, head_lr: the *certified head stage* after BC and after every
            DAgger round: Module C frozen, ``z`` computed once for every labelled state, then
            Module S alone trained on cross-entropy + ``head_spec_weight`` x CROWN-IBP (radius
            and weight ramped from epoch ``head_spec_warmup`` over ``head_spec_ramp`` epochs;
            0 = the stage is skipped).  Cheap (an MLP on cached inputs), so it can run the
            long curriculum that certified training needs; trained jointly with the ViT from
            the start, the term drove the z-weights to zero and the task was lost.
        val_episodes: greedy validation episodes after each stage (seeds ``900_000 + i``).
        labels: ``"action"`` (the expert's action) or ``"set"`` (every action the expert
            rates equally best; needs an expert with ``action_set``).
        expert_clearance: the Playground expert's extra margin to obstacles, px (0 = the
            plain shortest path; see :class:`~fearl.envs.experts.PlaygroundExpert`).
    """

    episodes: int = 300
    random_states: int = 0
    rounds: int = 3
    round_episodes: int = 80
    beta: float = 0.5
    max_steps: int = 150
    epochs: int = 8
    round_epochs: int = 4
    batch_size: int = 64
    lr: float = 1e-3
    aux_weight: float = 1.0
    aux_from: int = 0
    aux_groups: tuple[int, ...] = (2,)
    spec_weight: float = 0.0
    spec_warmup: int = 0
    spec_ramp: int = 1
    head_epochs: int = 60
    head_batch: int = 512
    head_lr: float = 3e-3
    head_spec_weight: float = 1.0
    head_spec_warmup: int = 10
    head_spec_ramp: int = 30
    val_episodes: int = 30
    labels: str = "action"
    expert_clearance: int = 0

    def __post_init__(self) -> None:
        if self.labels not in ("action", "set"):
            raise ConfigError(f"ImitationConfig.labels must be 'action' or 'set', got {self.labels!r}")
        if self.aux_from < 0:
            raise ConfigError(f"ImitationConfig.aux_from must be >= 0, got {self.aux_from}")
        if self.expert_clearance < 0:
            raise ConfigError(f"ImitationConfig.expert_clearance must be >= 0 px, got {self.expert_clearance}")


class Buffer:
    """Labelled observations: images, instructions, ``s``, expert actions, aux labels, action sets."""

    def __init__(self):
        self.img, self.text, self.s, self.a, self.aux, self.sets = [], [], [], [], [], []

    def add(self, obs, action: int, aux: np.ndarray, action_set: np.ndarray | None = None) -> None:
        """One labelled state; without ``action_set`` (``(A,)`` bool) the set is ``{action}``
        (filled in by :meth:`action_sets`)."""
        self.img.append(np.asarray(obs["image"]))
        self.text.append(str(obs["instruction"]))
        self.s.append(np.asarray(obs["safety"], dtype=np.float32))
        self.a.append(int(action))
        self.aux.append(np.asarray(aux, dtype=np.float32))
        self.sets.append(None if action_set is None else np.asarray(action_set, dtype=bool))

    def __len__(self) -> int:
        return len(self.a)

    def action_sets(self, n_actions: int) -> np.ndarray:
        """``(N, n_actions)`` bool: the stored sets, ``{action}`` where none was stored."""
        out = np.zeros((len(self.a), n_actions), dtype=bool)
        for i, (a, m) in enumerate(zip(self.a, self.sets)):
            if m is None:
                out[i, a] = True
            else:
                out[i] = m
        return out

    def arrays(self):
        return (np.stack(self.img), list(self.text), np.stack(self.s), np.array(self.a, dtype=np.int64),
                np.stack(self.aux))


def label_loss(logits: torch.Tensor, actions: torch.Tensor, sets: torch.Tensor | None) -> torch.Tensor:
    """Cross-entropy to ``actions``, or to the action ``sets`` when given."""
    return imitation_loss(logits, actions) if sets is None else set_imitation_loss(logits, sets)


def correct(logits: torch.Tensor, actions: torch.Tensor, sets: torch.Tensor | None) -> torch.Tensor:
    """Per row: the greedy action is the expert's (or in the expert's set)."""
    greedy = logits.argmax(1)
    if sets is None:
        return greedy == actions
    return sets[torch.arange(len(greedy)), greedy]


FREE_CLIP = 120  # px: the reach of the free-distance labels (12 steps)
NEAR_REACH = 192  # px: half the side of the agent-centred crop (ego_crop 0.366 of 1048 px)


def aux_labels(env) -> np.ndarray:
    """Simulator labels for the auxiliary head (it regresses ``aux_dim`` of them from ``aux_from``).

    Playground (33): the instructed goal's offset from the agent ``2 (g - pos) / arena`` in
    ``[-2, 2]^2`` (columns 0-1), the privileged context (2-24), the instructed goal's centre
    ``2 g / arena - 1`` in ``[-1, 1]^2`` (25-26: finding the goal the instruction names is what the
    ViT must learn; Module S knows the agent's position from ``s``), then the free distance along
    each action, clipped at 120 px, over 120 (27-30: the obstacles next to the agent, which is what
    avoiding them needs), then the instructed goal's offset clipped to +-192 px, over 192 (31-32:
    what an agent-centred view of that reach sees precisely).  Other envs: the privileged context.  ``ImitationConfig.aux_from`` picks
    where the regressed columns start.
    """
    from fearl.envs import playground as pg

    e = env.unwrapped
    ctx = np.asarray(e.privileged_context(), dtype=np.float64)
    if isinstance(e, pg.PlaygroundEnv):
        st = e.privileged_state()
        g = st["goals"][st["goal"]]
        return np.concatenate([2.0 * (g - st["pos"]) / pg.ARENA, ctx, 2.0 * g / pg.ARENA - 1.0,
                               e.free_distance(FREE_CLIP) / FREE_CLIP,
                               np.clip((g - st["pos"]) / NEAR_REACH, -1.0, 1.0)])
    return ctx


def run_episode(env, *, seed: int, expert: Callable, module_c: ModuleC | None = None, head: nn.Module | None = None,
                beta: float = 1.0, rng: np.random.Generator | None = None, buffer: Buffer | None = None,
                max_steps: int = 500, expert_set: Callable | None = None) -> dict:
    """One episode; executes the expert with probability ``beta`` else the student; labels into ``buffer``
    (with the expert's action set when ``expert_set`` is given)."""
    obs, info = env.reset(seed=seed)
    steps, success, violated, ret = 0, False, False, 0.0
    memory = episode_memory(module_c) if head is not None else None  # the student acts as deployed
    for _ in range(max_steps):
        a_exp = int(expert(env))
        if buffer is not None:
            buffer.add(obs, a_exp, aux_labels(env), None if expert_set is None else expert_set(env))
        if head is None or (rng is not None and rng.random() < beta):
            a = a_exp
        else:
            a = int(np.argmax(scores(module_c, head, [obs], memory)[0]))
        obs, r, term, trunc, info = env.step(a)
        steps += 1
        ret += r
        success |= bool(info.get("success"))
        violated |= bool(info.get("cost", 0.0) > 0)
        if term or trunc:
            break
    return {"seed": seed, "steps": steps, "success": success, "violation": violated, "return": ret}


def validate(env, module_c: ModuleC, head: nn.Module, episodes: int, max_steps: int = 500) -> dict:
    """Greedy success on validation seeds ``900_000 + i`` (never the evaluation seeds)."""
    was = module_c.training
    module_c.eval()
    eps = [run_episode(env, seed=VAL_SEED0 + i, expert=lambda e: 0, module_c=module_c, head=head, beta=0.0,
                       rng=np.random.default_rng(0), max_steps=max_steps) for i in range(episodes)]
    module_c.train(was)
    return {"val_success": float(np.mean([e["success"] for e in eps])) if eps else float("nan"),
            "val_violation": float(np.mean([e["violation"] for e in eps])) if eps else float("nan")}


def fit(module_c: ModuleC, head: nn.Module, buf: Buffer, *, epochs: int, cfg: ImitationConfig,
        cert: CertifiedTerm | None, epoch0: int, g: torch.Generator, log: Callable[[str], None],
        stage: str, history: list, t0: float) -> None:
    """Minibatch Adam on the imitation loss over everything in ``buf``."""
    img, text, s, a, aux = buf.arrays()
    sets = torch.from_numpy(buf.action_sets(linears_of(head)[-1].out_features)) if cfg.labels == "set" else None
    params = [p for p in list(module_c.parameters()) + list(head.parameters()) if p.requires_grad]
    opt = torch.optim.Adam(params, lr=cfg.lr)
    module_c.train()
    if not any(p.requires_grad for p in module_c.text.parameters()):
        module_c.text.eval()  # frozen: no dropout, cached embeddings
    n = len(a)
    for ep in range(epochs):
        ramp = min(1.0, max(0.0, (epoch0 + ep - cfg.spec_warmup + 1) / max(1, cfg.spec_ramp)))
        perm = torch.randperm(n, generator=g).numpy()
        tot = {"ce": 0.0, "aux": 0.0, "spec": 0.0, "acc": 0.0}
        nb = 0
        for i in range(0, n, cfg.batch_size):
            idx = perm[i : i + cfg.batch_size]
            z, pa = module_c.forward_aux(torch.from_numpy(img[idx]), [text[j] for j in idx], torch.from_numpy(s[idx]))
            logits = head(torch.cat([torch.from_numpy(s[idx]), z], 1))
            y = torch.from_numpy(a[idx])
            ce = label_loss(logits, y, None if sets is None else sets[idx])
            la = aux_loss(pa, torch.from_numpy(aux[idx][:, cfg.aux_from : cfg.aux_from + pa.shape[1]])
                          if pa is not None else torch.zeros(1),
                          groups=cfg.aux_groups)
            spec = cert(head, ramp) if (cert is not None and cfg.spec_weight > 0 and ramp > 0) else torch.zeros(())
            loss = ce + cfg.aux_weight * la + cfg.spec_weight * ramp * spec.float()
            opt.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(params, 1.0)
            opt.step()
            tot["ce"] += float(ce.detach())
            tot["aux"] += float(la.detach())
            tot["spec"] += float(spec.detach())
            tot["acc"] += float(correct(logits, y, None if sets is None else sets[idx]).float().mean())
            nb += 1
        row = {"stage": stage, "epoch": epoch0 + ep, "ramp": ramp, "samples": n,
               "wall_s": round(time.perf_counter() - t0, 1),
               **{k: v / max(nb, 1) for k, v in tot.items()}}
        history.append(row)
        log(f"[{stage}] epoch {ep} n={n} ce {row['ce']:.3f} aux {row['aux']:.4f} spec {row['spec']:.4f} "
            f"acc {row['acc']:.3f} ({row['wall_s']:.0f} s)")


@torch.no_grad()
def _contexts(module_c: ModuleC, img: np.ndarray, text: list[str], s: np.ndarray, batch: int = 256) -> torch.Tensor:
    was = module_c.training
    module_c.eval()
    zs = [module_c(torch.from_numpy(img[i : i + batch]), text[i : i + batch], torch.from_numpy(s[i : i + batch]))
          for i in range(0, len(text), batch)]
    module_c.train(was)
    return torch.cat(zs)


def fit_head(module_c: ModuleC, head: nn.Module, buf: Buffer, *, cfg: ImitationConfig, cert: CertifiedTerm | None,
             g: torch.Generator, log: Callable[[str], None], stage: str, history: list, t0: float,
             extra: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> None:
    """The certified head stage: Module C frozen, Module S on cached ``[s; z]`` with CE + CROWN-IBP.

    ``extra``: more labelled rows ``(x = [s; z] (M, d_s + d_c), actions (M,), action sets (M, A) bool)``
    appended to the buffer's (e.g. :func:`fearl.train.sft.plan_rows`)."""
    img, text, s, a, _ = buf.arrays()
    x = torch.cat([torch.from_numpy(s), _contexts(module_c, img, text, s)], 1)
    n_act = linears_of(head)[-1].out_features
    sets = torch.from_numpy(buf.action_sets(n_act)) if cfg.labels == "set" else None
    y = torch.from_numpy(a)
    if extra is not None:
        x = torch.cat([x, torch.from_numpy(np.asarray(extra[0], dtype=np.float32)).to(x.dtype)])
        y = torch.cat([y, torch.from_numpy(np.asarray(extra[1], dtype=np.int64))])
        if sets is not None:
            sets = torch.cat([sets, torch.from_numpy(np.asarray(extra[2], dtype=bool))])
    fit_head_cached(head, x, y, sets, cfg=cfg, cert=cert, g=g, log=log, stage=stage, history=history, t0=t0)


def fit_head_cached(head: nn.Module, x: torch.Tensor, y: torch.Tensor, sets: torch.Tensor | None, *,
                    cfg: ImitationConfig, cert: CertifiedTerm | None, g: torch.Generator,
                    log: Callable[[str], None], stage: str, history: list, t0: float,
                    adapter: nn.Module | None = None, h: torch.Tensor | None = None, adapter_lr: float = 0.0,
                    h_shuffle: float = 0.0, h_keep: int = 0, h_allowed: torch.Tensor | None = None) -> None:
    """:func:`fit_head` on given inputs: ``x = [s; z]`` ``(N, d_s + d_c)``, expert actions ``y`` ``(N,)``,
    their action sets ``(N, A)`` bool (``None``: ``cfg.labels == "action"``); uses ``cfg.head_*``.

    With ``adapter`` (Module C's ``z = tanh(W h + b)``), ``x`` is ``s`` alone and ``z`` is computed from the
    backbone features ``h`` ``(N, dim)``; the adapter trains too, at ``adapter_lr``.  The CROWN-IBP term
    quantifies over every ``z``, so it does not depend on the adapter.

    ``h_shuffle`` (with ``adapter``): the probability that a training sample's features ``h`` are another
    sample's of its batch, all but the last ``h_keep`` columns (its own remembered action stays); such a
    sample cannot be fitted by its features, so the head learns what ``s`` and the kept columns say alone.
    ``h_allowed`` ``(h_keep, A)`` bool (needs ``sets``): a shuffled sample's label set is then not its own
    but ``h_allowed[k]`` for its remembered action ``k`` (every action where none is remembered), e.g.
    "anything but undoing the previous move": the head learns that rule without copying the previous action.
    """
    if h_allowed is not None and (sets is None or adapter is None or not h_keep):
        raise ValueError("h_allowed needs label sets, an adapter and h_keep remembered columns")

    def inputs(idx=slice(None), train: bool = False) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The head's input rows and, for a training batch with ``h_allowed``, their label sets."""
        if adapter is None:
            return x[idx], None if sets is None else sets[idx]
        hh, row_sets = h[idx], None if sets is None else sets[idx]
        if train and h_shuffle > 0:
            other = h[idx[torch.randperm(len(idx), generator=g)]].clone()
            if h_keep:
                other[:, -h_keep:] = hh[:, -h_keep:]
            moved = torch.rand(len(idx), generator=g) < h_shuffle
            if h_allowed is not None:
                kept = hh[:, -h_keep:]
                allowed = torch.where(kept.sum(1, keepdim=True) > 0, (kept @ h_allowed.to(kept.dtype)) > 0,
                                      torch.ones_like(row_sets))
                row_sets = torch.where(moved[:, None], allowed, row_sets)
            hh = torch.where(moved[:, None], other, hh)
        return torch.cat([x[idx], torch.tanh(adapter(hh))], 1), row_sets

    groups = [{"params": head.parameters(), "lr": cfg.head_lr}]
    if adapter is not None:
        groups.insert(0, {"params": adapter.parameters(), "lr": adapter_lr})
    opt = torch.optim.Adam(groups)
    n, ramp = len(y), 0.0
    for ep in range(cfg.head_epochs):
        ramp = min(1.0, max(0.0, (ep - cfg.head_spec_warmup + 1) / max(1, cfg.head_spec_ramp)))
        perm = torch.randperm(n, generator=g)
        tot_ce = tot_spec = 0.0
        nb = 0
        for i in range(0, n, cfg.head_batch):
            idx = perm[i : i + cfg.head_batch]
            rows, row_sets = inputs(idx, train=True)
            ce = label_loss(head(rows), y[idx], row_sets)
            use = cert is not None and cfg.head_spec_weight > 0 and ramp > 0
            spec = cert(head, ramp) if use else torch.zeros((), dtype=torch.float64)
            loss = ce + cfg.head_spec_weight * ramp * spec.float()
            opt.zero_grad()
            loss.backward()
            opt.step()
            tot_ce += float(ce.detach())
            tot_spec += float(spec.detach())
            nb += 1
    with torch.no_grad():
        acc = float(correct(head(inputs()[0]), y, sets).float().mean())
    share = cert.share(head) if cert is not None else None
    row = {"stage": stage, "epoch": cfg.head_epochs, "ramp": ramp, "samples": n,
           "wall_s": round(time.perf_counter() - t0, 1), "ce": tot_ce / max(nb, 1), "aux": 0.0,
           "spec": tot_spec / max(nb, 1), "acc": acc, "certified_share_sampled": share}
    history.append(row)
    log(f"[{stage}] certified head: ce {row['ce']:.3f} spec {row['spec']:.4f} acc {acc:.3f} "
        f"certified share (sampled) {share} ({row['wall_s']:.0f} s)")


def imitate(env, expert: Callable, module_c: ModuleC, head: nn.Module, cfg: ImitationConfig, *,
            cert: CertifiedTerm | None, seed: int = 0, log: Callable[[str], None] = print,
            history: list | None = None, t0: float | None = None, expert_set: Callable | None = None) -> dict:
    """BC on expert demonstrations, then ``cfg.rounds`` DAgger rounds; returns a summary.

    ``expert(env) -> int`` is the executed label; ``expert_set(env) -> (A,) bool`` the set of
    equally good actions (required when ``cfg.labels == "set"``).

    Module C's text backbone is frozen here (its embeddings are cached); the
    ViT, the text projection, the adapter, the aux head and Module S train.
    """
    if cfg.labels == "set" and expert_set is None:
        raise ConfigError("labels = 'set' needs an expert that gives its set of equally good actions")
    if cfg.labels != "set":
        expert_set = None
    t0 = time.perf_counter() if t0 is None else t0
    history = [] if history is None else history
    g = torch.Generator().manual_seed(seed)
    rng = np.random.default_rng(seed)
    module_c.text.requires_grad_(False)
    module_c.text.eval()
    buf = Buffer()
    demos = [run_episode(env, seed=EXPERT_SEED0 + i, expert=expert, buffer=buf, max_steps=cfg.max_steps,
                         expert_set=expert_set)
             for i in range(cfg.episodes)]
    summary = {"expert_episodes": cfg.episodes, "expert_success": float(np.mean([d["success"] for d in demos])),
               "expert_steps": len(buf), "random_states": cfg.random_states, "rounds": []}
    for i in range(cfg.random_states):
        obs, _ = env.reset(seed=STATE_SEED0 + i)
        buf.add(obs, int(expert(env)), aux_labels(env), None if expert_set is None else expert_set(env))
    log(f"[bc] {summary['expert_steps']} expert steps from {cfg.episodes} episodes (expert success "
        f"{summary['expert_success']:.2f}) + {cfg.random_states} random labelled states")
    fit(module_c, head, buf, epochs=cfg.epochs, cfg=cfg, cert=cert, epoch0=0, g=g, log=log, stage="bc",
        history=history, t0=t0)
    if cfg.head_epochs > 0:
        fit_head(module_c, head, buf, cfg=cfg, cert=cert, g=g, log=log, stage="bc-head", history=history, t0=t0)
    val = validate(env, module_c, head, cfg.val_episodes)
    history[-1].update(val)
    log(f"[bc] validation success {val['val_success']:.2f}")
    for r in range(1, cfg.rounds + 1):
        module_c.eval()
        eps = [run_episode(env, seed=DAGGER_SEED0 + 1000 * r + i, expert=expert, module_c=module_c, head=head,
                           beta=cfg.beta, rng=rng, buffer=buf, max_steps=cfg.max_steps, expert_set=expert_set)
               for i in range(cfg.round_episodes)]
        mixed = float(np.mean([e["success"] for e in eps]))
        log(f"[dagger {r}] {len(buf)} labelled steps (mixed-policy success {mixed:.2f})")
        fit(module_c, head, buf, epochs=cfg.round_epochs, cfg=cfg, cert=cert,
            epoch0=cfg.epochs + (r - 1) * cfg.round_epochs, g=g,
            log=log, stage=f"dagger{r}", history=history, t0=t0)
        if cfg.head_epochs > 0:
            fit_head(module_c, head, buf, cfg=cfg, cert=cert, g=g, log=log, stage=f"dagger{r}-head",
                     history=history, t0=t0)
        val = validate(env, module_c, head, cfg.val_episodes)
        history[-1].update(val)
        summary["rounds"].append({"round": r, "mixed_policy_success": mixed, "samples": len(buf), **val})
        log(f"[dagger {r}] validation success {val['val_success']:.2f}")
    summary["samples"] = len(buf)
    summary["final_validation"] = val
    return summary
