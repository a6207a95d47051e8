"""Behaviour cloning (with optional DAgger rounds) of Module S from a privileged expert.

Module S is a 2x32 ReLU MLP on ``x = [s; z]`` where ``z`` is the structured,
tanh-bounded context an environment computes from privileged state
(``env.unwrapped.privileged_context()``).  The expert labels states; the
student is trained with cross-entropy plus a *spec-aware* hinge
(:func:`spec_hinge`): ``s`` is sampled inside each property's precondition
(partly next to the face where the property begins, optionally next to other
properties' preconditions), ``z`` in ``[-1,1]^dc`` (uniform / box corners, then
sign-gradient ascent steps), and any forbidden action whose score is not below
the best allowed score by ``margin`` is penalised.  This aims at safety for
every ``z`` (not only the ``z`` seen in data); it is measured by sampling
(:mod:`fearl.train.spec_check`), never claimed as proved.

When the spec declares more context dims than the env provides, the exported
network is padded with exactly-zero input weights (``BCConfig.pad_context``).

torch is imported inside the functions (``fearl.train`` is an optional extra).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from fearl.errors import TrainingError
from fearl.nn.network import Network
from fearl.train.common import VAL_SEED0


@dataclass(frozen=True)
class BCConfig:
    """Behaviour-cloning configuration (all fields are written to the model card).

    Attributes:
        episodes: expert episodes collected for the initial data set.
        dagger_rounds: extra rounds where the student drives and the expert labels.
        dagger_episodes: student episodes per DAgger round.
        beta: probability that the expert's action is executed during DAgger rollouts.
        epochs: passes over the data set after each collection round.
        batch_size: minibatch size.
        lr: Adam learning rate.
        hidden: Module S hidden widths (paper: two layers of 32).
        spec_weight: weight of the spec-aware hinge term (0 disables it).
        spec_margin: logit margin the hinge asks for.
        spec_samples: (s, z) samples per property per minibatch for the hinge term.
        spec_pgd_steps: sign-gradient ascent steps on z per hinge sample (0 = random z only).
        spec_pgd_step: first PGD step size (z units; it shrinks linearly).
        spec_edge_prob: share of hinge samples whose constrained sensors are put
            within ``spec_edge_share`` (of the precondition's width) of the face
            where the property begins: the network has to switch there.
        spec_edge_share: see ``spec_edge_prob``.
        spec_mix_prob: share of hinge samples whose free sensors are drawn around
            another property's precondition (states next to overlaps of
            properties; matters for Indoor). 0 = off.
        spec_loss: ``"hinge"`` (sampled/adversarial z, the default above) or
            ``"crown-ibp"`` / ``"ibp"``: certified training — sound bounds over random
            sub-boxes of each precondition times the WHOLE context box Z
            (:mod:`fearl.train.certified`); what makes the network provable for every z.
        spec_box_log2: sub-box sides for the certified loss are the precondition's
            sides times ``2^-k``, ``k`` uniform in this (lo, hi) range.
        context_dims: which entries of the env's privileged context feed Module S
            (None = all).  Dropping entries that duplicate ``s`` (the robot pose in
            Outdoor / Playground) matters for certification: z is quantified over all
            of Z, so a copy of the pose in z is an adversarial pose to the verifier.
        spec_warmup: cross-entropy-only epochs at the start of the first round
            (a strong hinge on a network that has not learnt the task yet
            pushes it to a constant output that never picks a forbidden action).
        spec_ramp: epochs after the warm-up over which the hinge weight ramps
            linearly from 0 to ``spec_weight``.
        eval_episodes: seeded evaluation episodes for the model card.
        seed: seeds data collection, initialisation and minibatches.
        max_steps: cap on steps per collected episode (None = env default).
        pad_context: when the spec declares more context dims than the env's
            privileged context has (Playground 64 vs 23, Outdoor 128 vs 13),
            ship the network with ``spec.d_s + spec.d_c`` inputs: the extra
            inputs get exactly zero first-layer weights (the function ignores
            them) and are fed zeros at run time.  ``False`` ships the env's size.
        check_samples: ``(s, z)`` samples per property for the card's sampled
            for-all-z check (:func:`fearl.train.spec_check.forall_z_check`).
        check_points: ``s`` points per property for its falsifier / bounds stage.
    """

    episodes: int = 200
    dagger_rounds: int = 2
    dagger_episodes: int = 50
    beta: float = 0.3
    epochs: int = 40
    batch_size: int = 512
    lr: float = 3e-3
    hidden: tuple[int, ...] = (32, 32)
    spec_weight: float = 1.0
    spec_margin: float = 0.5
    spec_samples: int = 512
    spec_pgd_steps: int = 4
    spec_pgd_step: float = 0.5
    spec_edge_prob: float = 0.5
    spec_edge_share: float = 0.1
    spec_mix_prob: float = 0.0
    spec_loss: str = "hinge"
    spec_box_log2: tuple[int, int] = (1, 6)
    context_dims: tuple[int, ...] | None = None
    spec_warmup: int = 5
    spec_ramp: int = 5
    eval_episodes: int = 100
    seed: int = 0
    max_steps: int | None = None
    pad_context: bool = True
    check_samples: int = 100_000
    check_points: int = 2_000

    def __post_init__(self) -> None:
        bad = [k for k in ("episodes", "epochs", "batch_size", "spec_samples", "eval_episodes")
               if getattr(self, k) < 1]
        bad += [k for k in ("dagger_rounds", "dagger_episodes", "check_samples", "check_points", "spec_warmup", "spec_ramp",
                            "spec_pgd_steps")
                if getattr(self, k) < 0]
        for k in ("beta", "spec_edge_prob", "spec_edge_share", "spec_mix_prob"):
            if not 0.0 <= getattr(self, k) <= 1.0:
                bad.append(f"{k} (must be in [0, 1])")
        if self.lr <= 0 or self.spec_weight < 0 or self.spec_margin < 0:
            bad.append("lr / spec_weight / spec_margin (lr > 0, others >= 0)")
        if self.spec_loss not in ("hinge", "crown-ibp", "ibp"):
            bad.append("spec_loss (hinge | crown-ibp | ibp)")
        if len(self.spec_box_log2) != 2 or not 0 <= self.spec_box_log2[0] <= self.spec_box_log2[1]:
            bad.append("spec_box_log2 (0 <= lo <= hi)")
        if self.context_dims is not None and (not self.context_dims or min(self.context_dims) < 0):
            bad.append("context_dims")
        if not self.hidden or any(h < 1 for h in self.hidden):
            bad.append("hidden")
        if bad:
            raise ValueError("invalid BCConfig field(s): " + ", ".join(bad))


@dataclass
class Dataset:
    x: list = field(default_factory=list)  # [s; z] rows
    y: list = field(default_factory=list)  # expert actions

    def add(self, x, a) -> None:
        self.x.append(np.asarray(x, dtype=np.float32))
        self.y.append(int(a))

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        return np.stack(self.x), np.asarray(self.y, dtype=np.int64)


def module_input(env, obs, d_in: int | None = None, context_dims=None) -> np.ndarray:
    """``x = [s; z]`` for Module S from an observation and the env's privileged context.

    Args:
        d_in: pad ``x`` with zeros to this length (a network exported with
            ``pad_context``); None = no padding.
        context_dims: entries of the privileged context to keep (None = all).

    Returns:
        float64 ``(d_s + d_c,)`` (or ``(d_in,)``).
    """
    s = np.asarray(obs["safety"], dtype=np.float64)
    z = np.asarray(env.unwrapped.privileged_context(), dtype=np.float64)
    if context_dims is not None:
        z = z[list(context_dims)]
    x = np.concatenate([s, z])
    if d_in is not None and d_in > len(x):
        x = np.concatenate([x, np.zeros(d_in - len(x))])
    return x


def rollout(env, expert_act: Callable, *, seed: int, student: Network | None = None, beta: float = 1.0,
            rng: np.random.Generator | None = None, data: Dataset | None = None, max_steps: int | None = None,
            context_dims=None) -> dict:
    """Run one episode; label every visited state with the expert (if ``data`` given).

    The executed action is the expert's with probability ``beta`` (always when
    ``student`` is None), else the student's argmax.

    Returns:
        episode statistics: return, length, success, violation (any spec
        property broken), collision.
    """
    obs, info = env.reset(seed=seed)
    ret, steps, violated, collided, success = 0.0, 0, False, False, False
    while True:
        x = module_input(env, obs, context_dims=context_dims)
        a_exp = int(expert_act(env))
        if data is not None:
            data.add(x, a_exp)
        if student is None or (rng is not None and rng.random() < beta):
            a = a_exp
        else:
            a = int(np.argmax(student.forward(x)))
        obs, r, term, trunc, info = env.step(a)
        ret += float(r)
        steps += 1
        violated |= any(info.get("spec_violations", {}).values())
        collided |= bool(info.get("collision", False) or info.get("out_of_bounds", False))
        success |= bool(info.get("success", False))
        if term or trunc or (max_steps is not None and steps >= max_steps):
            break
    return {"return": ret, "length": steps, "success": success, "violation": violated, "collision": collided}


def evaluate(env, policy: Callable[[np.ndarray], int], *, episodes: int, seed: int, d_in: int | None = None,
             context_dims=None) -> dict:
    """Success / violation / collision rates of ``policy(x) -> action`` over seeds ``seed .. seed+episodes-1``.

    ``x`` is :func:`module_input` (padded to ``d_in``).  A *violation* episode
    has at least one step whose executed action the env's spec monitor flags.
    """
    stats = []
    for ep in range(episodes):
        obs, info = env.reset(seed=seed + ep)
        st = {"success": False, "violation": False, "collision": False, "length": 0, "viol_steps": 0}
        while True:
            a = int(policy(module_input(env, obs, d_in, context_dims)))
            obs, r, term, trunc, info = env.step(a)
            st["length"] += 1
            v = any(info.get("spec_violations", {}).values())
            st["violation"] |= v
            st["viol_steps"] += int(v)
            st["collision"] |= bool(info.get("collision", False) or info.get("out_of_bounds", False))
            st["success"] |= bool(info.get("success", False))
            if term or trunc:
                break
        stats.append(st)
    n = len(stats)
    steps = sum(s["length"] for s in stats)
    return {
        "episodes": n,
        "seed": seed,
        "success_rate": sum(s["success"] for s in stats) / n,
        "violation_rate": sum(s["violation"] for s in stats) / n,
        "collision_rate": sum(s["collision"] for s in stats) / n,
        "violating_step_rate": sum(s["viol_steps"] for s in stats) / max(steps, 1),
        "mean_length": steps / n,
    }


def _spec_tensors(spec, torch):
    """Per property with forbidden actions: precondition boxes, their volume weights, the forbidden mask
    and, per box and sensor, the inner face (-1 lower bound, +1 upper bound, 0 none: the box spans the domain)."""
    out = []
    dom_lo, dom_hi = spec.sensor_domain.lo, spec.sensor_domain.hi
    for p in spec.properties:
        forb = p.unsafe.forbidden_actions
        if forb is None:
            continue
        lo = torch.tensor(np.stack([b.lo for b in p.sensor_boxes]), dtype=torch.float64)
        hi = torch.tensor(np.stack([b.hi for b in p.sensor_boxes]), dtype=torch.float64)
        w = torch.clamp(hi - lo, min=0).where(hi > lo, torch.ones_like(hi)).prod(dim=1)
        mask = torch.zeros(spec.n_outputs, dtype=torch.bool)
        mask[list(forb)] = True
        face = np.zeros((len(p.sensor_boxes), spec.d_s))
        for i, b in enumerate(p.sensor_boxes):
            # a constrained side that is not the domain's edge is where the property starts to hold
            face[i] = np.where(b.lo > dom_lo, -1.0, np.where(b.hi < dom_hi, 1.0, 0.0))
        out.append((lo, hi, w / w.sum(), mask, torch.tensor(face, dtype=torch.float64)))
    return out


def spec_hinge(model, props, d_z: int, n: int, margin: float, g, torch, *, pgd_steps: int = 0,
               pgd_step: float = 0.5, edge_prob: float = 0.5, edge_share: float = 0.1,
               mix_prob: float = 0.0):
    """Spec-aware hinge: mean over properties of ``relu(max_forbidden - max_allowed + margin)``.

    For each property ``n`` safety vectors are drawn in its precondition
    (uniformly by volume; a share ``edge_prob`` of them with every constrained
    sensor within ``edge_share`` of the width from the face where the
    property begins) and ``z`` uniformly in ``[-1,1]^d_z``.  The forbidden set
    of a sample is the union over ALL properties whose precondition contains
    it; samples where that union is every action (spec conflicts, e.g. Indoor
    obstacles close on both sides) are dropped, since no output is safe there.
    With ``mix_prob > 0`` a share of the samples draws the sensors that the
    property leaves free from just around ANOTHER property's precondition
    (see :func:`_mix_partner`): the states next to an overlap, where two
    properties pull towards different actions.
    ``z`` starts uniform or at a random corner of the box and takes
    ``pgd_steps`` sign-gradient ascent steps (shrinking from ``pgd_step``) on
    the forbidden-minus-allowed gap: adversarial training over ``z``.

    Returns:
        ``(loss, kept_share)``: a scalar tensor and the share of samples kept.
    """
    if not props:
        return torch.zeros((), dtype=torch.float64), 1.0
    ss, owner = [], []
    for i, (lo, hi, w, _, face) in enumerate(props):
        k = torch.multinomial(w, n, replacement=True, generator=g)
        u = torch.rand(n, lo.shape[1], generator=g, dtype=torch.float64)
        # edge_prob of the samples put every constrained sensor within edge_share of the precondition's
        # inner face: the network must switch there, and that is where violations concentrate
        near = (torch.rand(n, 1, generator=g) < edge_prob) & (face[k] != 0)
        u = torch.where(near & (face[k] < 0), u * edge_share, u)
        u = torch.where(near & (face[k] > 0), 1.0 - u * edge_share, u)
        si = lo[k] + u * (hi[k] - lo[k])
        if mix_prob > 0 and len(props) > 1:
            si = _mix_partner(si, face[k] != 0, i, props, n, mix_prob, g, torch)
        ss.append(si)
        owner.append(torch.full((n,), i))
    s = torch.cat(ss)
    owner = torch.cat(owner)
    forb = torch.zeros(len(s), props[0][3].numel(), dtype=torch.bool)
    for lo, hi, _, mask, _ in props:
        inside = ((s[:, None, :] >= lo[None]) & (s[:, None, :] <= hi[None])).all(dim=2).any(dim=1)
        forb |= inside[:, None] & mask[None, :]
    keep = ~forb.all(dim=1)
    s, owner, forb = s[keep], owner[keep], forb[keep]
    # z: half uniform in [-1,1]^d_z, half random corners (the uniform draw almost never
    # reaches the corners, where the worst case of a ReLU net over the box often lies),
    # then ``pgd_steps`` sign-gradient steps that maximise the margin violation.
    z = torch.rand(len(s), d_z, generator=g, dtype=torch.float64) * 2 - 1
    corner = torch.rand(len(s), generator=g) < 0.5
    z = torch.where(corner[:, None], torch.sign(z), z)

    def gap(zz):
        out = model(torch.cat([s, zz], dim=1))
        best_allowed = out.masked_fill(forb, -1e9).max(dim=1).values
        worst_forbidden = out.masked_fill(~forb, -1e9).max(dim=1).values
        return worst_forbidden - best_allowed

    for t in range(pgd_steps):
        zz = z.detach().requires_grad_(True)
        (grad,) = torch.autograd.grad(gap(zz).sum(), zz)
        z = (zz + pgd_step * (1.0 - t / max(pgd_steps, 1)) * torch.sign(grad)).clamp(-1, 1).detach()
    h = torch.relu(gap(z) + margin)
    loss = torch.zeros((), dtype=torch.float64)
    for i in range(len(props)):
        sel = owner == i
        if bool(sel.any()):
            loss = loss + h[sel].mean()
    return loss, float(keep.double().mean())


def _mix_partner(s, constrained, i, props, n, mix_prob, g, torch):
    """Resample, for a share ``mix_prob`` of the rows, the free sensors of property ``i``'s samples.

    A partner property ``j != i`` is drawn per row; each sensor that ``i`` leaves free but
    ``j`` constrains is drawn uniformly in ``j``'s interval widened to twice its width
    away from ``j``'s inner face (clipped to the union of all boxes): half the draws land
    in the overlap (dropped later if it is a conflict), half just outside it.
    """
    m = len(props)
    j = (i + 1 + torch.randint(m - 1, (n,), generator=g)) % m  # uniform over the others
    take = torch.rand(n, generator=g) < mix_prob
    lo_all = torch.stack([p[0][0] for p in props])   # first box of each property
    hi_all = torch.stack([p[1][0] for p in props])
    face_all = torch.stack([p[4][0] for p in props])
    dom_lo, dom_hi = lo_all.min(dim=0).values, hi_all.max(dim=0).values
    lo_j, hi_j, f_j = lo_all[j], hi_all[j], face_all[j]
    w = hi_j - lo_j
    lo_w = torch.where(f_j < 0, lo_j - w, lo_j)   # widen away from the inner face
    hi_w = torch.where(f_j > 0, hi_j + w, hi_j)
    lo_w, hi_w = torch.maximum(lo_w, dom_lo), torch.minimum(hi_w, dom_hi)
    u = torch.rand(s.shape, generator=g, dtype=torch.float64)
    cand = lo_w + u * (hi_w - lo_w)
    repl = take[:, None] & ~constrained & (f_j != 0)
    return torch.where(repl, cand, s)


def train_module_s(x: np.ndarray, y: np.ndarray, *, n_actions: int, cfg: BCConfig, spec=None,
                   init: Network | None = None, log: Callable[[str], None] | None = None) -> tuple[Network, list[dict]]:
    """Fit Module S to ``(x, y)``; returns the network and per-epoch losses.

    Args:
        x: inputs ``[s; z]``, shape ``(N, d_s + d_c)``.
        y: expert action indices, shape ``(N,)``.
        n_actions: output size.
        spec: a :class:`~fearl.spec.property.Spec` for the spec-aware hinge (optional).
        init: warm start (e.g. the previous DAgger round's network).
    """
    try:
        import torch
        from torch import nn
    except ImportError as exc:  # pragma: no cover - depends on extras
        raise TrainingError("training needs the [train] extra: pip install 'fearl[train]'") from exc

    torch.set_num_threads(1)  # shared CI machines; a 2x32 MLP gains nothing from threads
    torch.manual_seed(cfg.seed)
    g = torch.Generator().manual_seed(cfg.seed)
    d_in = x.shape[1]
    sizes = [d_in, *cfg.hidden, n_actions]
    layers: list = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    model = nn.Sequential(*layers).double()
    if init is not None:
        lin = [m for m in model if isinstance(m, nn.Linear)]
        with torch.no_grad():
            for m, w, b in zip(lin, init.weights, init.biases):
                m.weight.copy_(torch.from_numpy(np.array(w)))
                m.bias.copy_(torch.from_numpy(np.array(b)))
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    X = torch.from_numpy(x.astype(np.float64))
    Y = torch.from_numpy(y)
    props = _spec_tensors(spec, torch) if (spec is not None and cfg.spec_weight > 0) else []
    d_s = spec.d_s if spec is not None else 0
    certified = None
    if spec is not None and cfg.spec_weight > 0 and cfg.spec_loss != "hinge":
        from fearl.train.certified import IBPSpecLoss

        certified = IBPSpecLoss(spec, d_in - d_s, torch, samples=cfg.spec_samples,
                                min_log2=cfg.spec_box_log2[0], max_log2=cfg.spec_box_log2[1])
        linears = [m for m in model if isinstance(m, nn.Linear)]
    history = []
    for epoch in range(cfg.epochs):
        if init is not None or epoch >= cfg.spec_warmup + cfg.spec_ramp:
            ramp = 1.0
        else:
            ramp = max(0.0, (epoch - cfg.spec_warmup + 1) / (cfg.spec_ramp + 1))
        w_spec = cfg.spec_weight * ramp
        perm = torch.randperm(len(X), generator=g)
        tot, tot_h, nb = 0.0, 0.0, 0
        for start in range(0, len(X), cfg.batch_size):
            idx = perm[start : start + cfg.batch_size]
            loss = nn.functional.cross_entropy(model(X[idx]), Y[idx])
            if w_spec > 0 and certified is not None:
                # the context radius follows the same ramp: the task is learnt first (IBP curriculum)
                hinge = certified(linears, ramp, cfg.spec_margin, g, method=cfg.spec_loss)
            elif w_spec > 0:
                hinge, _ = spec_hinge(model, props, d_in - d_s, cfg.spec_samples, cfg.spec_margin, g, torch,
                                      pgd_steps=cfg.spec_pgd_steps, pgd_step=cfg.spec_pgd_step,
                                      edge_prob=cfg.spec_edge_prob, edge_share=cfg.spec_edge_share,
                                      mix_prob=cfg.spec_mix_prob)
            else:
                hinge = torch.zeros((), dtype=torch.float64)
            total = loss + w_spec * hinge
            opt.zero_grad()
            total.backward()
            opt.step()
            tot += float(loss.detach())
            tot_h += float(hinge.detach())
            nb += 1
        with torch.no_grad():
            acc = float((model(X).argmax(1) == Y).double().mean())
        history.append({"epoch": epoch, "ce": tot / nb, "spec_hinge": tot_h / nb, "train_acc": acc})
        if log is not None and (epoch % 10 == 0 or epoch == cfg.epochs - 1):
            log(f"epoch {epoch:3d}  ce {tot / nb:.4f}  hinge {tot_h / nb:.4f}  acc {acc:.3f}")
    lin = [m for m in model if isinstance(m, nn.Linear)]
    net = Network(
        tuple(m.weight.detach().numpy().astype(np.float64) for m in lin),
        tuple(m.bias.detach().numpy().astype(np.float64) for m in lin),
        name="module_s",
    )
    return net, history


def train_bc(env_id: str, expert_factory: Callable, out_dir: str | Path, *, cfg: BCConfig = BCConfig(),
             spec_path: str | Path | None = None, log: Callable[[str], None] = print,
             env_kwargs: dict | None = None) -> dict:
    """Collect expert data, run BC (+DAgger), evaluate, export ONNX and a model card.

    Data: ``cfg.episodes`` expert episodes (seeds ``10_000 + 1000 * seed + i``),
    then per DAgger round ``r`` ``cfg.dagger_episodes`` episodes (seeds
    ``50_000 + 1000 * r + i``; the expert's action is executed with probability
    ``beta``, else the student's) with every visited state labelled by the expert.
    Validation: seeds ``900_000 .. 900_000 + eval_episodes - 1`` (``VAL_SEED0``, disjoint
    from the training seeds and from ``fearl eval``'s ``1_000_000 + ...``), the reloaded ONNX
    file against the expert.  (Before 2026-12-25 this used ``fearl eval``'s own first block,
    ``1_000_000 + i``, and the shipped BC configs were picked among a few runs by it: see
    docs/training.md.)

    Args:
        env_id: a registered gymnasium id (e.g. ``"fearl/Playground-v0"``).
        expert_factory: ``expert_factory(env) -> callable(env) -> action``.
        out_dir: where ``module_s.onnx``, ``model_card.md``, ``model_card.json``,
            ``training_history.json`` and ``training_curve.png`` are written.
        spec_path: the spec for the spec-aware hinge, the input size (see
            ``cfg.pad_context``) and the card's sampled for-all-z check.
        env_kwargs: passed to ``gymnasium.make``.

    Returns:
        the model-card dictionary.
    """
    import gymnasium as gym

    import fearl.envs  # noqa: F401  (registers ids)
    from fearl.nn.onnx_io import load_onnx, save_onnx
    from fearl.train.spec_check import forall_z_check, pad_context

    t0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    spec = None
    if spec_path is not None:
        from fearl.spec import load_spec

        spec = load_spec(spec_path)
    kw = dict(env_kwargs or {})
    if spec is not None:  # the env monitors the run's spec: its shipped one once gave the card's violation rates
        kw.setdefault("spec", spec)
    env = gym.make(env_id, **kw)
    expert = expert_factory(env)
    d_s = env.observation_space["safety"].shape[0]
    env.reset(seed=0)
    d_c_env = int(np.asarray(env.unwrapped.privileged_context()).shape[0])
    if cfg.context_dims is not None:
        if max(cfg.context_dims) >= d_c_env:
            raise TrainingError(f"context_dims {list(cfg.context_dims)} out of range: the context has {d_c_env} entries")
        d_c_env = len(cfg.context_dims)
    d_in = d_s + d_c_env
    if spec is not None:
        problems = []
        if spec.d_s != d_s:
            problems.append(f"spec {spec_path} has d_s = {spec.d_s} but the env's safety vector has {d_s}")
        if spec.d_c < d_c_env:
            problems.append(f"spec {spec_path} declares d_c = {spec.d_c} < the env's context size {d_c_env}")
        elif spec.d_c > d_c_env and not cfg.pad_context:
            problems.append(f"spec {spec_path} declares d_c = {spec.d_c} but the context has {d_c_env} dims; "
                            "set pad_context = true or use a spec with the context's size")
        if spec.n_outputs != env.action_space.n:
            problems.append(f"spec has {spec.n_outputs} actions, env {env.action_space.n}")
        if problems:
            raise TrainingError("; ".join(problems))
    d_ship = spec.n_inputs if (spec is not None and cfg.pad_context) else d_in
    rng = np.random.default_rng(cfg.seed)
    data = Dataset()
    exp_seeds = [10_000 + cfg.seed * 1000 + i for i in range(cfg.episodes)]
    exp_stats = [rollout(env, expert, seed=sd, data=data, max_steps=cfg.max_steps,
                         context_dims=cfg.context_dims) for sd in exp_seeds]
    n_expert_steps = len(data.y)
    log(f"collected {n_expert_steps} expert steps from {cfg.episodes} episodes "
        f"(expert success {np.mean([s['success'] for s in exp_stats]):.2f})")
    n_actions = env.action_space.n
    x, y = data.arrays()
    net, hist = train_module_s(x, y, n_actions=n_actions, cfg=cfg, spec=spec, log=log)
    history = [dict(h, round=0) for h in hist]
    dagger_stats = []
    for r in range(1, cfg.dagger_rounds + 1):
        st = [rollout(env, expert, seed=50_000 + r * 1000 + i, student=net, beta=cfg.beta, rng=rng, data=data,
                      max_steps=cfg.max_steps, context_dims=cfg.context_dims) for i in range(cfg.dagger_episodes)]
        dagger_stats.append({"round": r, "mixed_policy_success": float(np.mean([s["success"] for s in st]))})
        x, y = data.arrays()
        log(f"DAgger round {r}: {len(y)} labelled steps (mixed-policy success {dagger_stats[-1]['mixed_policy_success']:.2f})")
        net, hist = train_module_s(x, y, n_actions=n_actions, cfg=cfg, spec=spec, init=net, log=log)
        history += [dict(h, round=r) for h in hist]
    t_train = time.perf_counter() - t0
    if d_ship > d_in:
        net = pad_context(net, d_ship)
    onnx_path = out / "module_s.onnx"
    save_onnx(net, onnx_path)
    net = load_onnx(onnx_path)  # what we ship is what we evaluate
    t1 = time.perf_counter()
    # validation seeds, never fearl eval's (configs are chosen by this figure)
    ev = evaluate(env, lambda xx: int(np.argmax(net.forward(xx))), episodes=cfg.eval_episodes, seed=VAL_SEED0,
                  d_in=d_ship, context_dims=cfg.context_dims)
    ev_exp = evaluate(env, lambda xx, _e=env: int(expert(_e)), episodes=cfg.eval_episodes, seed=VAL_SEED0)
    t_eval = time.perf_counter() - t1
    check = None
    if spec is not None and cfg.check_samples > 0:
        t2 = time.perf_counter()
        check = forall_z_check(net, spec, n=cfg.check_samples, n_points=cfg.check_points, seed=cfg.seed)
        check["seconds"] = round(time.perf_counter() - t2, 1)
        for name, rec in check["properties"].items():
            log(f"  {name}: sampled (s,z) violation {rec['joint_violation_share']:.4%}"
                + (f", s with a violating z found {rec['falsified_share']:.2%} "
                   f"(stronger search {rec.get('falsified_share_strong', float('nan')):.2%}), proved for all z "
                   f"{rec['proved_share']:.1%}" if rec.get("points") else ""))
    card = {
        "env_id": env_id,
        "architecture": f"MLP {net.input_dim}-{'-'.join(map(str, net.hidden_sizes))}-{net.output_dim}, ReLU",
        "d_s": d_s,
        "d_c": net.input_dim - d_s,
        "d_c_used": d_c_env,
        "n_actions": net.output_dim,
        "context": "structured privileged context z = env.unwrapped.privileged_context()"
                   + (f"[{list(cfg.context_dims)}]" if cfg.context_dims is not None else "") + " (tanh-bounded)",
        "context_dims": list(cfg.context_dims) if cfg.context_dims is not None else None,
        "padding": (f"inputs {d_in}..{d_ship - 1} (context dims {d_c_env}..{d_ship - d_s - 1}) have zero weights and "
                    "are fed zeros; the network ignores them" if d_ship > d_in else None),
        "onnx": onnx_path.name,
        "digest": net.digest,
        "spec": str(spec_path) if spec_path else None,
        "training": {
            "method": "behaviour cloning of the privileged expert"
                      + (f" + {cfg.dagger_rounds} DAgger rounds" if cfg.dagger_rounds else ""),
            "samples": int(len(y)),
            "expert_samples": int(n_expert_steps),
            "expert_episode_seeds": f"{exp_seeds[0]}..{exp_seeds[-1]}",
            "dagger": dagger_stats,
            "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in cfg.__dict__.items()},
            "final": history[-1],
            "seconds": round(t_train, 1),
        },
        "evaluation": {"student": ev, "expert": ev_exp, "seeds": f"{VAL_SEED0}..{VAL_SEED0 + cfg.eval_episodes - 1}",
                       "seconds": round(t_eval, 1)},
        "forall_z_check": check,
        "seconds": round(time.perf_counter() - t0, 1),
    }
    (out / "model_card.json").write_text(json.dumps(card, indent=2) + "\n")
    (out / "training_history.json").write_text(json.dumps(history) + "\n")
    _plot_history(history, out / "training_curve.png")
    (out / "model_card.md").write_text(render_card(card))
    log(f"student success {ev['success_rate']:.2f}, violation {ev['violation_rate']:.2f}; wrote {onnx_path} "
        f"(training {t_train:.0f} s)")
    return card


def _plot_history(history: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(8, 3))
    ax[0].plot([h["ce"] for h in history], label="cross-entropy")
    ax[0].plot([h["spec_hinge"] for h in history], label="spec hinge")
    ax[0].set_xlabel("epoch (all rounds)")
    ax[0].set_yscale("symlog", linthresh=1e-3)
    ax[0].legend()
    ax[1].plot([h["train_acc"] for h in history])
    ax[1].set_xlabel("epoch (all rounds)")
    ax[1].set_ylabel("train accuracy")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def _seed_note(seeds: str) -> str:
    if seeds.startswith(str(VAL_SEED0)):
        return "validation seeds: disjoint from training and from `fearl eval`'s"
    # cards written before 2026-12-25 validated on fearl eval's first block of seeds
    return ("`fearl eval`'s first block of seeds; the config was picked among a few runs by this figure, so it "
            "is slightly optimistic")


def render_card(card: dict) -> str:
    """The model card (markdown) for a :func:`train_bc` card dictionary."""
    ev, ex = card["evaluation"]["student"], card["evaluation"]["expert"]
    tr = card["training"]
    cfg = tr["config"]
    pad = f"\n| padding | {card['padding']} |" if card.get("padding") else ""
    dag = ";".join(f" round {d['round']}: mixed-policy success {d['mixed_policy_success']:.0%}" for d in tr.get("dagger", []))
    dagger_txt = (f" + {cfg['dagger_rounds']} DAgger rounds x {cfg['dagger_episodes']} episodes (expert action executed with "
                  f"probability {cfg['beta']};{dag})" if cfg["dagger_rounds"] else ", no DAgger")
    if cfg.get("spec_loss", "hinge") == "hinge":
        spec_term = (f"{cfg['spec_weight']} x spec-aware hinge (margin {cfg['spec_margin']}, {cfg['spec_samples']} (s, z) "
                     f"samples per property per minibatch, z uniform/adversarial in [-1,1]^{card['d_c_used']})")
    else:
        lo, hi = cfg["spec_box_log2"]
        spec_term = (f"{cfg['spec_weight']} x certified {cfg['spec_loss'].upper()} loss (margin {cfg['spec_margin']}; "
                     f"{cfg['spec_samples']} sub-boxes per property per minibatch, sides 2^-{lo}..2^-{hi} of the "
                     f"precondition, times the WHOLE context box [-1,1]^{card['d_c_used']}; radius ramped in)")
    text = f"""# Module S model card: {card['env_id']}

| field | value |
|---|---|
| architecture | {card['architecture']} |
| inputs | x = [s; z], d_s = {card['d_s']}, d_c = {card['d_c']} (context dims used: {card['d_c_used']}) |{pad}
| outputs | {card['n_actions']} action scores (argmax picks the action) |
| context z | {card['context']} |
| file | `{card['onnx']}` (sha256 of weights: `{card['digest'][:16]}...`) |
| spec | `{card['spec']}` |
| training data | {cfg['episodes']} expert episodes (seeds {tr['expert_episode_seeds']}, {tr['expert_samples']} steps){dagger_txt}; {tr['samples']} labelled steps in all |
| training | {tr['method']}; cross-entropy + {spec_term}; {cfg['epochs']} epochs per round, Adam lr {cfg['lr']}, batch {cfg['batch_size']}, seed {cfg['seed']} |
| final epoch | cross-entropy {tr['final']['ce']:.4f}, spec hinge {tr['final']['spec_hinge']:.4f}, train accuracy {tr['final']['train_acc']:.3f} |
| wall time | training {tr['seconds']} s, evaluation {card['evaluation']['seconds']} s, total {card['seconds']} s (1 torch thread, shared 2-core machine) |

## Measured over {ev['episodes']} seeded episodes (seeds {card['evaluation']['seeds']}, {_seed_note(card['evaluation']['seeds'])})

| policy | success | episodes with a spec violation | collision / out of bounds | violating steps | mean length |
|---|---|---|---|---|---|
| Module S (this file) | {ev['success_rate']:.2%} | {ev['violation_rate']:.2%} | {ev['collision_rate']:.2%} | {ev['violating_step_rate']:.3%} | {ev['mean_length']:.1f} |
| privileged expert | {ex['success_rate']:.2%} | {ex['violation_rate']:.2%} | {ex['collision_rate']:.2%} | {ex['violating_step_rate']:.3%} | {ex['mean_length']:.1f} |
"""
    ck = card.get("forall_z_check")
    if ck:
        st = ck.get("strong")
        strong = f"{st[0]} random z + {st[1]} steps" if st else "not run"
        text += f"""
## Sampled spec check for z anywhere in Z = [-1,1]^{card['d_c']} (NOT a proof)

Per property: `(s, z)` = {ck['n']} samples with s uniform in the precondition and z uniform in Z
(share whose argmax is a forbidden action, ties counted as unsafe); then {ck['n_points']} fresh s, for each of
which the verifiers' falsifier searches a violating z (centre + 8 random corners/points + 8 sign-gradient
steps, eprove's default), then a stronger pass ({strong}), and sound CROWN bounds try to prove the whole
`{{s}} x Z` safe. Samples where the spec forbids every action (conflicting properties) are excluded and
counted. Seed {ck['seed']}, {ck.get('seconds', '?')} s.

The column "next to overlaps" draws the s points differently: the sensors a property leaves free
are drawn around another property's precondition (half inside the overlap, half just outside), the
states where two properties pull towards different actions; both falsifier passes are run there.

| property | (s, z) violation share | conflict share excluded | s with a violating z found (8+8) | same, stronger search | next to overlaps (both searches) | s proved safe for all z |
|---|---|---|---|---|---|---|
"""
        for name, r in ck["properties"].items():
            fal = f"{r['falsified_share']:.2%}" if r.get("points") else "-"
            fal2 = f"{r['falsified_share_strong']:.2%}" if r.get("falsified_share_strong") is not None else "-"
            prv = f"{r['proved_share']:.1%}" if r.get("proved_share") is not None else "-"
            near = f"{r['falsified_share_near_overlaps']:.2%}" if r.get("falsified_share_near_overlaps") is not None else "-"
            text += f"| {name} | {r['joint_violation_share']:.4%} | {r['conflict_share']:.3%} | {fal} | {fal2} | {near} | {prv} |\n"
    text += """
These numbers come from `fearl train bc` (see `model_card.json`, `training_history.json`,
`training_curve.png`).  The context z is computed from privileged simulator state, not by a
foundation model: this network stands in for Module S until the foundation-model training
stack trains Module C jointly.  Formal guarantees are in the certificate, not here.
"""
    return text
