"""``fearl train sft indoor|outdoor``: SFT of the structured Module C, then Module S on the frozen Module C.

The loop, top to bottom (paper appendix, Indoor Navigation, custom Module C; Outdoor uses the
same stages with the ``"outdoor"`` layout of :mod:`fearl.policy.structured`):

1. **language SFT**: the BERT-family LM with LoRA + a 3-way head, cross-entropy on
   instruction -> goal index; instruction templates listed in
   ``text.held_out_templates`` are never trained on and give the held-out accuracy;
2. **vision SFT**: the ViT + a label head, MSE on simulator image -> labels
   (the env's ``privileged_context()[3:]``: Indoor goal centres, robot position, yaw;
   Outdoor target centres) over random layouts and poses; held-out layouts
   (validation seeds) give the errors in metres / degrees;
3. Module C frozen: ``z`` is computed once per env step inside the env wrapper
   (:class:`FrozenContext`), so PPO's updates never run Module C;
4. optional warm start of Module S by imitation of the labeller (the scripted expert,
   or with ``labeller = "teacher"`` the PPO teacher of :mod:`fearl.train.teacher`) on the
   cached ``[s; z]`` (CE + CROWN-IBP, :func:`fearl.train.imitation.fit_head`), then
   ``warm.rounds`` DAgger rounds of Module S alone (the student drives, the labeller
   labels); the head with the best greedy validation success is kept;
5. SB3 PPO (``MlpPolicy`` on ``[s; z]``, ReLU, the policy head IS Module S) with
   the CROWN-IBP steps after each update (:mod:`fearl.train.ppo`);
6. export ``module_c/`` (structured), ``module_s.onnx``, curve, config and card.
"""

from __future__ import annotations

import copy
import json
import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from fearl.config import to_dict
from fearl.errors import ConfigError
from fearl.policy.structured import LAYOUTS, StructuredCConfig
from fearl.train.common import DAGGER_SEED0, EXPERT_SEED0, PPO_SEED0, PPOHyper, REGION_SEED0, STATE_SEED0, VAL_SEED0, setup_torch, start_run
from fearl.train.imitation import ImitationConfig
from fearl.train.ppo import CertifiedSettings, attach_certified, certified_term
from fearl.train.teacher import TeacherConfig

SFT_ENVS = ("indoor", "outdoor", "playground")  # envs with a structured Module C layout (fearl.policy.structured.LAYOUTS)
LABELLERS = ("expert", "teacher", "plan")
TEXT_VOCABULARIES = ("base", "synonyms")


@dataclass(frozen=True)
class TextSFT:
    """Language SFT.

    Attributes:
        held_out_templates: indices into the env's templates (:data:`fearl.envs.prompts.INDOOR_TEMPLATES` /
            ``OUTDOOR_TEMPLATES``) never trained on; they give the held-out accuracy.
        vocabulary: ``"base"`` fills each template with the goal's colour word only; ``"synonyms"``
            with every word of :data:`fearl.envs.prompts.COLOR_SYNONYMS` (6x the sentences), so the
            LM learns a colour concept rather than three tokens (a base-vocabulary head read "emerald"
            and "navy" as red).
    """

    epochs: int = 40
    lr: float = 1e-3
    batch_size: int = 8
    held_out_templates: tuple[int, ...] = (6, 7)
    vocabulary: str = "base"

    def __post_init__(self) -> None:
        if self.vocabulary not in TEXT_VOCABULARIES:
            raise ConfigError(f"TextSFT: vocabulary must be one of {TEXT_VOCABULARIES}, got {self.vocabulary!r}")


@dataclass(frozen=True)
class VisionSFT:
    """Vision SFT: ``layouts`` random layouts x ``states_per_layout`` poses, held-out on
    ``val_layouts`` layouts with validation seeds.

    ``poses``: ``"walk"`` (a short random walk from the layout's start pose) or ``"uniform"``
    (Indoor: poses drawn uniformly over the free floor, heading uniform, so the views also show the
    robot where starts never are, e.g. on the goal discs it drives to; a ViT trained on ``"walk"``
    views mistook the robot's position by about 1 m there).
    """

    layouts: int = 400
    states_per_layout: int = 8
    val_layouts: int = 40
    epochs: int = 20
    batch_size: int = 64
    lr: float = 1e-3
    poses: str = "walk"

    def __post_init__(self) -> None:
        if self.poses not in ("walk", "uniform"):
            raise ConfigError(f"VisionSFT: poses must be 'walk' or 'uniform', got {self.poses!r}")


@dataclass(frozen=True)
class FrozenPPO(PPOHyper):
    """PPO of Module S on the frozen Module C (SB3 ``MlpPolicy`` on ``[s; z]``).

    The fields are :class:`~fearl.train.common.PPOHyper`'s (the defaults that differ are re-declared
    here), plus:

    Attributes:
        val_every: with ``> 0``, the head PPO starts from and the head after every ``val_every``-th
            update (and the last) are validated greedily (``val_episodes``, seeds ``900_000 + i``) and
            the best one is kept (ties keep the earlier: PPO must beat its start to replace it);
            ``0``: the last head is kept, unvalidated until the end.
    """

    total_timesteps: int = 100_000
    n_envs: int = 4
    n_steps: int = 256
    lr: float = 3e-4
    val_every: int = 0

    def __post_init__(self) -> None:
        if self.val_every < 0:
            raise ConfigError(f"ppo.val_every must be >= 0, got {self.val_every}")


def _warm() -> ImitationConfig:
    return ImitationConfig(episodes=0, rounds=0, max_steps=500, head_epochs=60, val_episodes=0)


@dataclass(frozen=True)
class SFTConfig:
    """``fearl train sft`` (one TOML file; unknown keys are errors).

    Attributes:
        seed, threads, spec: as in PPO.
        module_c: the structured Module C (its ``layout`` must be one for the env).
        text, vision: the two SFT stages.
        warm: the imitation of Module S on the frozen C (``episodes`` labeller episodes,
            ``head_*`` the certified head stage, then ``rounds`` DAgger rounds of
            ``round_episodes`` each with ``beta``; ``episodes = 0`` skips it).  With
            ``val_episodes > 0`` each fit is validated and the best head goes on.
        labeller: who acts and labels in ``warm``: ``"expert"`` (the env's scripted privileged
            expert), ``"teacher"`` (Outdoor: the low-dim PPO teacher, loaded from
            ``teacher_path`` or trained first with ``teacher``) or ``"plan"`` (layout
            ``"playground_plan"``: the frozen Module C's own plan, i.e. the moves of highest gain
            in its ``z``; no privileged state is read, and Module S learns to carry the plan out
            under the spec).
        teacher, teacher_path: the PPO teacher (``labeller = "teacher"`` only).
        region_states: extra labelled states in the warm buffer (before round 0) whose safety
            vector is drawn uniformly from the spec's preconditions, property by property in
            turn, on fresh layouts (seeds ``600_000 + i``); the labeller labels each.  The
            expert and the student rarely visit those regions (Outdoor's 2 m wall bands lie
            outside the start / target region), so without them the head's behaviour there is
            unconstrained extrapolation, which is exactly what the verifier quantifies over.
            Needs an env whose ``s`` is its pose (Outdoor: ``reset(options={"pose": ...})``; Playground:
            ``s`` is the agent's position, ``reset(options={"start": ...})``).
        ppo: PPO on the frozen C (``total_timesteps = 0`` skips it).
        certified: the CROWN-IBP settings.
        pi: Module S widths.
        max_steps: horizon ``T`` (paper: 500).
        val_episodes: greedy validation episodes (seeds ``900_000 + i``).
        module_c_from: a previous ``fearl train sft`` output folder: its ``module_c/`` is
            reused as the frozen Module C (both SFT stages skipped; ``module_c``, ``text`` and
            ``vision`` are then ignored) and its card's SFT figures are copied.  For retraining
            Module S alone on a Module C that is already trained.
        plan_rows: (``labeller = "plan"``) extra ``[s; z]`` rows for every head fit, not from episodes:
            ``s`` uniform over the sensor box, ``z`` a uniform pattern of gains in ``{-1, 0, 1}^A``
            with the moves the spec forbids at ``s`` set to -1 (as the planner does), labelled
            with the moves of highest gain (:func:`plan_rows`).  They teach Module S its whole job,
            carrying out any plan the planner can emit, also at ``(s, z)`` pairs no episode visits.
        module_c_layout: with ``module_c_from``: read the reused Module C out in this layout
            (same weights, same vision labels: ``"indoor_bearing"`` on an ``"indoor"`` Module C).
        module_s_from: a policy folder whose ``module_s.onnx`` is the head Module S starts from
            (its sizes must be ``d_s + d_c``, ``pi`` and the spec's actions); needs ``module_c_from``
            (a head is only meaningful on the Module C it was trained on) and ``warm.episodes = 0``.
            For PPO fine-tuning of a head trained by imitation / DAgger (SFT -> DAgger -> PPO).
    """

    seed: int = 0
    threads: int = 1
    spec: str | None = None
    module_c: StructuredCConfig = field(default_factory=StructuredCConfig)
    text: TextSFT = field(default_factory=TextSFT)
    vision: VisionSFT = field(default_factory=VisionSFT)
    warm: ImitationConfig = field(default_factory=_warm)
    ppo: FrozenPPO = field(default_factory=FrozenPPO)
    certified: CertifiedSettings = field(default_factory=CertifiedSettings)
    pi: tuple[int, ...] = (32, 32)
    max_steps: int = 500
    val_episodes: int = 20
    module_c_from: str | None = None
    module_c_layout: str | None = None
    labeller: str = "expert"
    teacher: TeacherConfig = field(default_factory=TeacherConfig)
    teacher_path: str | None = None
    region_states: int = 0
    plan_rows: int = 0
    module_s_from: str | None = None

    def __post_init__(self) -> None:
        problems = []
        if self.module_s_from is not None and (self.module_c_from is None or self.warm.episodes > 0):
            problems.append("module_s_from needs module_c_from (the Module C its head was trained on) and "
                            f"warm.episodes = 0, got module_c_from = {self.module_c_from!r}, "
                            f"warm.episodes = {self.warm.episodes}")
        if (self.ppo.n_envs * self.ppo.n_steps) % self.ppo.batch_size:
            problems.append(f"ppo.batch_size {self.ppo.batch_size} must divide n_envs * n_steps")
        if self.labeller not in LABELLERS:
            problems.append(f"labeller must be one of {LABELLERS}, got {self.labeller!r}")
        if self.module_c_layout is not None and (self.module_c_from is None or self.module_c_layout not in LAYOUTS):
            problems.append(f"module_c_layout needs module_c_from and one of {sorted(LAYOUTS)}, "
                            f"got {self.module_c_layout!r}")
        if self.region_states < 0:
            problems.append(f"region_states must be >= 0, got {self.region_states}")
        if self.plan_rows < 0 or (self.plan_rows and self.labeller != "plan"):
            problems.append(f"plan_rows needs labeller = 'plan' and must be >= 0, got {self.plan_rows}")
        if problems:
            raise ConfigError("SFTConfig: " + "; ".join(problems))


class LastObservation(gym.Wrapper):
    """Keeps the last observation (``last_obs``) for a labeller that reads it (``labeller = "plan"``)."""

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.last_obs = obs
        return obs, info

    def step(self, action):
        obs, *rest = self.env.step(action)
        self.last_obs = obs
        return (obs, *rest)


def plan_rows(spec, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``n`` rows ``(x = [s; z] (n, d_s + A), first label (n,), label sets (n, A))`` for ``plan_rows``:
    ``s`` uniform over the spec's sensor box, ``z`` uniform in ``{-1, 0, 1}^A`` with the moves the spec
    forbids at ``s`` set to -1, labelled with the allowed moves of highest gain (:class:`PlanLabeller`'s rule)."""
    from fearl.envs.spec_monitor import SpecMonitor

    monitor = SpecMonitor(spec)
    lo, hi = (np.asarray(b, dtype=np.float64).reshape(-1) for b in (spec.sensor_domain.lo, spec.sensor_domain.hi))
    n_act = spec.n_outputs
    s = rng.uniform(lo, hi, size=(n, lo.size))
    z = rng.integers(-1, 2, size=(n, n_act)).astype(np.float64)
    sets = np.zeros((n, n_act), dtype=bool)
    for i in range(n):
        allowed = _allowed(monitor, s[i], n_act)
        z[i, ~allowed] = -1.0
        sets[i] = _best_allowed(z[i], allowed)
    first = sets.argmax(axis=1)
    return np.concatenate([s, z], axis=1).astype(np.float32), first, sets


def _allowed(monitor, s: np.ndarray, n_act: int) -> np.ndarray:
    forbidden = monitor.forbidden(np.asarray(s, dtype=np.float64))
    return np.array([a not in forbidden for a in range(n_act)])


def _best_allowed(z: np.ndarray, allowed: np.ndarray) -> np.ndarray:
    """The allowed moves of highest gain (every move if none is allowed)."""
    if not allowed.any():
        return np.ones_like(allowed)
    best = np.full(z.shape, False)
    top = z[allowed].max()
    best[allowed] = z[allowed] == top
    return best


class PlanLabeller:
    """Labels a state with the frozen planning Module C's own choice: the moves whose gain in ``z``
    (``playground_plan``: +1 / 0 / -1 down / level / up the plan) is highest.

    Args:
        module_c: a structured Module C with layout ``"playground_plan"`` (frozen).
    """

    def __init__(self, module_c):
        self.module_c = module_c
        self._last = (None, None)

    def action_set(self, env) -> np.ndarray:
        """``(4,)`` bool: the moves of highest gain on ``env.last_obs`` among those the env's spec allows
        at its ``s`` (every move if it allows none)."""
        from fearl.policy.acting import context

        obs = env.last_obs
        if self._last[0] is not obs:
            z = context(self.module_c, [obs])[0]
            allowed = _allowed(env.unwrapped.monitor, obs["safety"], z.size)
            self._last = (obs, _best_allowed(z, allowed))
        return self._last[1].copy()

    def act(self, env) -> int:
        """The first move of :meth:`action_set`."""
        return int(np.flatnonzero(self.action_set(env))[0])


class FrozenContext(gym.ObservationWrapper):
    """Observation ``[s; z]`` (float32) with ``z`` from a frozen Module C (computed once per step).

    Args:
        env: an env whose observations carry ``image``, ``instruction`` and ``safety``.
        module_c: any Module C (``module_c(images uint8 (B,H,W,3), texts, s) -> z``), frozen.
        d_s: length of ``safety``.
    """

    def __init__(self, env: gym.Env, module_c, d_s: int):
        super().__init__(env)
        self.module_c = module_c
        self.observation_space = spaces.Box(-np.inf, np.inf, (d_s + module_c.d_c,), dtype=np.float32)

    def observation(self, obs):
        from fearl.policy.acting import context

        z = context(self.module_c, [obs])[0]
        return np.concatenate([np.asarray(obs["safety"], dtype=np.float32), z.astype(np.float32)])


# ---------------------------------------------------------------- SFT stages
def text_split(held_out: tuple[int, ...], env: str = "indoor",
               vocabulary: str = "base") -> tuple[list[tuple[str, int]], list[tuple[str, int]]]:
    """``(train, held_out)`` instruction -> goal pairs over ``env``'s templates (template order).

    With ``vocabulary = "synonyms"`` every template is filled with each colour word of
    :data:`~fearl.envs.prompts.COLOR_SYNONYMS` (templates that name no colour once); held-out
    templates stay held out whatever word fills them.
    """
    from fearl.envs.prompts import GOAL_COLORS, PLAYGROUND_PROMPTS, instructions

    if vocabulary not in TEXT_VOCABULARIES:
        raise ConfigError(f"vocabulary must be one of {TEXT_VOCABULARIES}, got {vocabulary!r}")
    train, test = [], []
    if env == "playground":  # the paper's 30 prompts, verbatim: "template" k is each goal's k-th prompt
        if vocabulary != "base":
            raise ConfigError("playground's prompts are the paper's, verbatim: vocabulary must be 'base'")
        for g, prompts in enumerate(PLAYGROUND_PROMPTS):
            for k, t in enumerate(prompts):
                (test if k in held_out else train).append((t, g))
        return train, test
    for k in range(len(instructions(env, 0))):
        for g in range(len(GOAL_COLORS)):
            texts = instructions(env, g, colors=vocabulary, template=k)  # the vocabularies are its colour modes
            (test if k in held_out else train).extend((t, g) for t in texts)
    return train, test


def sft_text(module_c, cfg: TextSFT, *, env: str, g, log: Callable[[str], None]) -> dict:
    """Cross-entropy SFT of LoRA + the goal head; returns train / held-out accuracy."""
    import torch

    train, test = text_split(cfg.held_out_templates, env, cfg.vocabulary)
    if not train:
        raise ConfigError("text SFT: every template is held out")
    params = [p for p in list(module_c.text.parameters()) + list(module_c.text_head.parameters()) if p.requires_grad]
    opt = torch.optim.Adam(params, lr=cfg.lr)
    texts = [t for t, _ in train]
    y = torch.tensor([g_ for _, g_ in train])
    module_c.text.train()
    for ep in range(cfg.epochs):
        perm = torch.randperm(len(texts), generator=g)
        for i in range(0, len(texts), cfg.batch_size):
            idx = perm[i : i + cfg.batch_size]
            loss = torch.nn.functional.cross_entropy(module_c.goal_logits([texts[j] for j in idx]), y[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
    module_c.text.eval()

    def acc(pairs):
        if not pairs:
            return None
        with torch.no_grad():
            pred = module_c.goal_logits([t for t, _ in pairs]).argmax(1)
        return float((pred == torch.tensor([g_ for _, g_ in pairs])).float().mean())

    out = {"train_instructions": len(train), "held_out_instructions": len(test), "train_accuracy": acc(train),
           "held_out_accuracy": acc(test), "held_out_templates": list(cfg.held_out_templates),
           "vocabulary": cfg.vocabulary}
    log(f"[sft text] train acc {out['train_accuracy']:.3f}, held-out acc {out['held_out_accuracy']} "
        f"({len(test)} unseen instructions)")
    return out


def walk_probabilities(n_actions: int) -> list[float]:
    """The random walk's action distribution: Indoor's 3 actions (forward, left, right) favour
    driving forward; otherwise uniform."""
    return [0.3, 0.3, 0.4] if n_actions == 3 else [1.0 / n_actions] * n_actions


def collect_views(env, layouts: int, per_layout: int, seed0: int, rng: np.random.Generator, n_labels: int = 9,
                  poses: str = "walk"):
    """Images and labels (``privileged_context()[3 : 3 + n_labels]``) over random layouts, at poses
    along a random walk from the start or (``poses = "uniform"``, Indoor) drawn uniformly over the free floor."""
    imgs, labels = [], []
    p = walk_probabilities(int(env.action_space.n))
    for i in range(layouts):
        obs, _ = env.reset(seed=seed0 + i)
        if poses == "uniform":
            from fearl.envs.indoor_world import draw_pose

            layout = env.unwrapped.layout
            for k in range(per_layout):
                obs, _ = env.reset(options={"layout": replace(layout, start=draw_pose(layout, rng))})
                imgs.append(np.asarray(obs["image"]))
                labels.append(np.asarray(env.unwrapped.privileged_context()[3 : 3 + n_labels], dtype=np.float32))
            continue
        for k in range(per_layout):
            imgs.append(np.asarray(obs["image"]))
            labels.append(np.asarray(env.unwrapped.privileged_context()[3 : 3 + n_labels], dtype=np.float32))
            for _ in range(int(rng.integers(1, 6))):
                obs, _, term, trunc, _ = env.step(int(rng.choice(len(p), p=p)))
                if term or trunc:
                    obs, _ = env.reset(seed=seed0 + i)  # same layout, start pose again
                    break
    return np.stack(imgs), np.stack(labels)


def label_errors(pred: np.ndarray, target: np.ndarray, env: str = "indoor") -> dict:
    """Held-out errors: goal-centre error in metres (Outdoor also its 90th percentile; Indoor also the
    position error in metres and the circular yaw error in degrees; Playground in px, with its 90th
    percentile)."""
    from fearl.envs.indoor_world import ARENA_HALF
    from fearl.envs.outdoor import SIZE
    from fearl.envs.playground import ARENA

    if env == "playground":
        goal = np.linalg.norm((pred[:, :6] - target[:, :6]).reshape(-1, 3, 2) * (ARENA / 2), axis=2)
        return {"goal_centre_error_px": float(goal.mean()), "goal_centre_error_p90_px": float(np.quantile(goal, 0.9)),
                "mse": float(np.mean((pred - target) ** 2))}

    scale = SIZE / 2 if env == "outdoor" else ARENA_HALF  # metres per label unit
    goal = np.linalg.norm((pred[:, :6] - target[:, :6]).reshape(-1, 3, 2) * scale, axis=2)
    out = {"goal_centre_error_m": float(goal.mean())}
    if env == "outdoor":
        out["goal_centre_error_p90_m"] = float(np.quantile(goal, 0.9))
    else:
        dyaw = (pred[:, 8] - target[:, 8]) * math.pi
        dyaw = np.abs((dyaw + math.pi) % (2 * math.pi) - math.pi)
        out["position_error_m"] = float(np.linalg.norm((pred[:, 6:8] - target[:, 6:8]) * scale, axis=1).mean())
        out["yaw_error_deg"] = float(np.degrees(dyaw).mean())
    out["mse"] = float(np.mean((pred - target) ** 2))
    return out


def sft_vision(module_c, env, cfg: VisionSFT, *, name: str, g, rng, log: Callable[[str], None]) -> dict:
    """MSE SFT of the ViT + label head; returns held-out errors (and those of predicting the mean).

    ``name``: the env's short name (picks the error units of :func:`label_errors`)."""
    import torch

    img, lab = collect_views(env, cfg.layouts, cfg.states_per_layout, STATE_SEED0, rng, module_c.n_labels, cfg.poses)
    vimg, vlab = collect_views(env, cfg.val_layouts, cfg.states_per_layout, VAL_SEED0, rng, module_c.n_labels,
                               cfg.poses)
    params = module_c.vision_parameters()
    opt = torch.optim.Adam(params, lr=cfg.lr)
    n = len(lab)
    module_c.vision.train()
    for ep in range(cfg.epochs):
        perm = torch.randperm(n, generator=g).numpy()
        tot = nb = 0
        for i in range(0, n, cfg.batch_size):
            idx = perm[i : i + cfg.batch_size]
            loss = module_c.label_loss(torch.from_numpy(img[idx]), torch.from_numpy(lab[idx]))
            opt.zero_grad()
            loss.backward()
            opt.step()
            tot, nb = tot + float(loss.detach()), nb + 1
        log(f"[sft vision] epoch {ep} mse {tot / max(nb, 1):.4f} ({n} images)")
    module_c.vision.eval()
    with torch.no_grad():
        pred = torch.cat([module_c.labels(torch.from_numpy(vimg[i : i + 256])) for i in range(0, len(vimg), 256)])
    out = {"train_images": n, "held_out_images": len(vlab), "held_out": label_errors(pred.numpy(), vlab, name),
           "held_out_predict_mean": label_errors(np.broadcast_to(lab.mean(0), vlab.shape), vlab, name)}
    log(f"[sft vision] held-out {out['held_out']} (predicting the mean: {out['held_out_predict_mean']})")
    return out


# ---------------------------------------------------------------- the procedure
def train_sft(env: str, cfg: SFTConfig, out: str | Path, *, log: Callable[[str], None] = print,
              config_text: str | None = None) -> dict:
    """SFT of the structured Module C, then Module S on it frozen (imitation / DAgger, PPO); exports;
    returns the model card."""
    torch = setup_torch(cfg.seed, cfg.threads)
    from stable_baselines3.common.env_util import make_vec_env
    from torch import nn

    from fearl.policy.module_s import ModuleS, export_onnx
    from fearl.policy.sb3 import module_s_of
    from fearl.policy.structured import StructuredModuleC
    from fearl.train import model_card, sft_card
    from fearl.train.dagger import ResizeImage
    from fearl.train.imitation import Buffer, fit_head, run_episode, validate
    from fearl.train.ppo import copy_head, make_certified_ppo

    if env not in SFT_ENVS:
        raise ConfigError(f"fearl train sft supports {SFT_ENVS} (the structured Module C), got {env!r}")
    if cfg.module_c_from is None and LAYOUTS[cfg.module_c.layout].env != env:
        raise ConfigError(f"fearl train sft {env}: set [module_c] layout = {env!r} (got {cfg.module_c.layout!r})")
    if cfg.region_states and env not in ("outdoor", "playground"):
        raise ConfigError(f"region_states needs an env whose safety vector is its pose (outdoor, playground), "
                          f"not {env!r}")
    if cfg.labeller == "teacher" and env != "outdoor":
        raise ConfigError(f"labeller 'teacher' (the low-dim PPO teacher) exists for outdoor only, not {env!r}")
    reused = StructuredModuleC.load(Path(cfg.module_c_from) / "module_c") if cfg.module_c_from is not None else None
    if reused is not None and cfg.module_c_layout is not None:
        reused = reused.with_layout(cfg.module_c_layout)
    if reused is not None and LAYOUTS[reused.cfg.layout].env != env:
        raise ConfigError(f"{cfg.module_c_from}: its Module C has layout {reused.cfg.layout!r}, not one for {env!r}")
    if cfg.labeller == "plan" and (reused.cfg if reused is not None else cfg.module_c).layout != "playground_plan":
        raise ConfigError("labeller 'plan' needs the layout 'playground_plan' (a Module C that plans)")
    d_c = reused.d_c if reused is not None else cfg.module_c.d_c
    run = start_run(env, cfg.spec, out, d_c=d_c, d_c_source="the structured Module C gives d_c =")
    t0, out, env_id, spec_path, spec = run.t0, run.out, run.env_id, run.spec_path, run.spec
    g = torch.Generator().manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    history: list[dict] = []
    size = cfg.module_c.vision.image_size

    def small_env():
        e = ResizeImage(run.make_env(max_steps=cfg.max_steps), size)
        return LastObservation(e) if cfg.labeller == "plan" else e

    # 1-2. the two SFT stages (or a Module C trained by an earlier run)
    if cfg.module_c_from is not None:
        src = Path(cfg.module_c_from)
        module_c = reused
        size = module_c.cfg.vision.image_size
        reused_training = json.loads((src / "model_card.json").read_text())["training"]
        text_res = {**reused_training["sft_text"], "from": str(src)}
        vision_res = {**reused_training["sft_vision"], "from": str(src)}
        log(f"[sft] Module C reused from {src} (both SFT stages skipped)")
    else:
        module_c = StructuredModuleC(cfg.module_c)
        text_res = sft_text(module_c, cfg.text, env=env, g=g, log=log)
        history.append({"stage": "sft-text", "wall_s": round(time.perf_counter() - t0, 1),
                        "val_success": text_res["held_out_accuracy"]})
        venv_views = small_env()
        vision_res = sft_vision(module_c, venv_views, cfg.vision, name=env, g=g, rng=rng, log=log)
        history.append({"stage": "sft-vision", "wall_s": round(time.perf_counter() - t0, 1),
                        "aux": vision_res["held_out"]["mse"]})

    # 3. freeze Module C (and save it now: a later stage that fails keeps the SFT's result on disk)
    module_c.requires_grad_(False)
    module_c.eval()
    module_c.save(out / "module_c")
    head = ModuleS(spec.d_s + module_c.d_c, cfg.pi, spec.n_outputs)
    head_from = None
    if cfg.module_s_from is not None:
        head, head_from = start_head(cfg.module_s_from, spec.d_s + module_c.d_c, cfg.pi, spec.n_outputs)
        log(f"[sft] Module S starts from {cfg.module_s_from}/module_s.onnx")
    cert = certified_term(cfg.certified, spec, module_c.d_c, seed=cfg.seed)
    t_sft = time.perf_counter() - t0

    # 4. warm start of Module S on cached [s; z]
    warm = None
    if cfg.warm.episodes > 0:
        buf = Buffer()
        e = small_env()
        act, labeller, act_set = make_labeller(cfg, e, run, log, module_c)
        eps = [run_episode(e, seed=EXPERT_SEED0 + i, expert=act, buffer=buf, expert_set=act_set,
                           max_steps=cfg.warm.max_steps) for i in range(cfg.warm.episodes)]
        warm = {"labeller": labeller, "expert_episodes": cfg.warm.episodes,
                "expert_success": float(np.mean([x["success"] for x in eps])), "rounds": []}
        if cfg.region_states:
            warm["region_states"] = add_region_states(e, spec, cfg.region_states, act, buf, rng, act_set)
            log(f"[warm] + {cfg.region_states} labelled states in the spec's preconditions")
        extra = plan_rows(spec, cfg.plan_rows, rng) if cfg.plan_rows else None
        if extra is not None:
            warm["plan_rows"] = cfg.plan_rows
            log(f"[warm] + {cfg.plan_rows} plan rows (uniform s, random gains) in every head fit")
        best = {"val_success": -1.0}
        # round 0 fits the labeller's episodes; round r >= 1 is DAgger of Module S alone: the student
        # drives (the labeller with probability beta), the labeller labels every visited state, the head
        # is refitted on everything (Module C stays frozen)
        for r in range(cfg.warm.rounds + 1):
            mixed = [run_episode(e, seed=DAGGER_SEED0 + 1000 * r + i, expert=act,
                                 module_c=module_c, head=head, beta=cfg.warm.beta, rng=rng, buffer=buf,
                                 expert_set=act_set, max_steps=cfg.warm.max_steps)
                     for i in range(cfg.warm.round_episodes if r else 0)]
            fit_head(module_c, head, buf, cfg=cfg.warm, cert=cert, g=g, log=log, extra=extra,
                     stage=f"dagger{r}-head" if r else "warm-head", history=history, t0=t0)
            if cfg.warm.val_episodes <= 0:
                continue
            val = validate(e, module_c, head, cfg.warm.val_episodes, max_steps=cfg.max_steps)
            history[-1].update(val)
            warm["rounds"].append({"round": r, "samples": len(buf), **val, "mixed_policy_success":
                                   float(np.mean([x["success"] for x in mixed])) if mixed else None})
            log(f"[dagger {r}] {len(buf)} labelled steps, validation success {val['val_success']:.2f}")
            if val["val_success"] > best["val_success"]:  # ties keep the earlier (smaller-data) head
                best = {"val_success": val["val_success"], "round": r, "s": copy.deepcopy(head.state_dict())}
        if "s" in best:
            head.load_state_dict(best["s"])
            warm["kept_round"] = best["round"]
            log(f"[warm] keeping round {best['round']} (validation success {best['val_success']:.2f})")
        warm["samples"] = len(buf)

    # 5. PPO on the frozen Module C
    p = cfg.ppo
    venv = make_vec_env(lambda: FrozenContext(small_env(), module_c, spec.d_s), n_envs=p.n_envs,
                        seed=PPO_SEED0 + 1000 * cfg.seed)
    CertifiedPPO = make_certified_ppo()
    model = CertifiedPPO("MlpPolicy", venv, learning_rate=p.lr, n_steps=p.n_steps, batch_size=p.batch_size,
                         n_epochs=p.n_epochs, gamma=p.gamma, gae_lambda=p.gae_lambda, clip_range=p.clip_range,
                         ent_coef=p.ent_coef, target_kl=p.target_kl, seed=cfg.seed, device="cpu", verbose=0,
                         policy_kwargs=dict(net_arch=dict(pi=list(cfg.pi), vf=list(p.vf)), activation_fn=nn.ReLU,
                                            ortho_init=False))
    copy_head(head, model.policy)
    sb3_head = module_s_of(model.policy)
    if cert is not None:
        attach_certified(model, cert, cfg.certified)
    val_env = small_env()
    keeper = None
    if p.val_every and p.total_timesteps > 0:
        keeper = BestHead(model, lambda: validate(val_env, module_c, sb3_head, cfg.val_episodes,
                                                  max_steps=cfg.max_steps),
                          every=p.val_every, history=history, t0=t0, log=log,
                          share=(lambda: cert.share(sb3_head, n=2048)) if cert is not None else None)
    t_ppo0 = time.perf_counter()
    if p.total_timesteps > 0:
        model.learn(total_timesteps=p.total_timesteps, callback=keeper.callback() if keeper else None)
        if keeper is not None:
            keeper.restore()
    t_ppo = time.perf_counter() - t_ppo0
    final_val = (keeper.best["figures"] if keeper is not None
                 else validate(val_env, module_c, sb3_head, cfg.val_episodes, max_steps=cfg.max_steps))
    share = cert.share(sb3_head, n=2048) if cert is not None else None
    history.append({"stage": "final", "wall_s": round(time.perf_counter() - t0, 1), **final_val,
                    **({"certified_share_sampled": share} if share is not None else {})})
    log(f"[ppo] {model.num_timesteps} steps: validation success {final_val['val_success']:.2f}, "
        f"sampled certified share {share}")

    # 6. export (module_c/ was saved when it was frozen, step 3)
    export_onnx(copy.deepcopy(sb3_head), out / "module_s.onnx")
    (out / "train_config.toml").write_text(config_text if config_text is not None else model_card.to_toml(cfg))
    wall = time.perf_counter() - t0
    card = model_card.build(
        env_id=env_id, spec_path=spec_path, module_c=module_c, onnx_path=out / "module_s.onnx", cfg=to_dict(cfg),
        training={"procedure": sft_card.procedure_name(None if warm is None else cfg.warm.rounds,
                                                       int(model.num_timesteps), cfg.module_s_from),
                  "sft_text": text_res, "sft_vision": vision_res,
                  "module_s_warm_start": warm, "lora_parameters": {"text": module_c.lora_params},
                  "ppo_timesteps": int(model.num_timesteps), "final_validation": final_val,
                  **({"module_s_from": head_from} if head_from is not None else {}),
                  **({"best_checkpoint_step": keeper.best["step"]} if keeper is not None else {}),
                  "certified_share_sampled": share,
                  "seconds": {"sft": round(t_sft, 1), "ppo": round(t_ppo, 1), "total": round(wall, 1)},
                  "env_steps_per_s": round(model.num_timesteps / t_ppo, 2) if t_ppo > 0 and model.num_timesteps else None,
                  "threads": cfg.threads})
    card["notes"] = sft_card.notes(text_res, vision_res, env, module_c.cfg.layout)
    (out / "training_history.json").write_text(json.dumps(history, indent=1) + "\n")
    model_card.plot_history(history, out / "training_curve.png")
    model_card.write(card, out)
    log(f"done in {wall:.0f} s -> {out}")
    return card


def start_head(folder: str | Path, d_in: int, pi: tuple[int, ...], n_actions: int):
    """``(ModuleS, card entry)``: the head of ``folder/module_s.onnx`` (``module_s_from``), checked against
    the sizes this run needs; the entry records the folder and the network's digest."""
    from fearl.nn.onnx_io import load_onnx
    from fearl.policy.module_s import from_network

    path = Path(folder) / "module_s.onnx"
    if not path.is_file():
        raise ConfigError(f"module_s_from: {path} does not exist")
    net = load_onnx(path)
    want = (d_in, tuple(pi), n_actions)
    got = (net.input_dim, tuple(net.hidden_sizes), net.output_dim)
    if got != want:
        raise ConfigError(f"module_s_from: {path} has sizes (inputs, hidden, actions) = {got}, this run needs {want}")
    return from_network(net), {"folder": str(folder), "module_s_digest": net.digest}


class BestHead:
    """Greedy validation of Module S during PPO (``ppo.val_every``); keeps the best head.

    The head PPO starts from is validated first and competes: ties keep the earlier head, so PPO
    replaces its start only by doing better on the validation episodes.

    Args:
        model: the SB3 PPO model (its policy's state is snapshotted and restored).
        validate: ``() -> {"val_success": ..., ...}`` on the current head.
        every: updates between validations (the last update is always validated).
        history: the run's training curve (one row per validation is appended).
        t0: the run's start (``time.perf_counter()``).
        log: progress lines.
        share: optional ``() -> float``, the sampled certified share of the current head.
    """

    def __init__(self, model, validate: Callable[[], dict], *, every: int, history: list, t0: float,
                 log: Callable[[str], None], share: Callable[[], float] | None = None):
        self.model, self.validate, self.every = model, validate, every
        self.history, self.t0, self.log, self.share = history, t0, log, share
        # "figures": the kept head's validation (greedy on fixed seeds, so validating it again gives the same)
        self.best = {"val_success": -1.0, "step": 0, "state": None, "figures": None}
        self._check(0)

    def _snapshot(self) -> dict:
        return {k: v.detach().clone() for k, v in self.model.policy.state_dict().items()}

    def _check(self, step: int) -> None:
        figures = self.validate()
        row = {"stage": "ppo", "timesteps": step, "wall_s": round(time.perf_counter() - self.t0, 1), **figures}
        if self.share is not None:
            row["certified_share_sampled"] = self.share()
        self.history.append(row)
        self.log(f"[ppo] {step} steps: validation success {row['val_success']:.2f}, "
                 f"sampled certified share {row.get('certified_share_sampled')}")
        if row["val_success"] > self.best["val_success"]:
            self.best = {"val_success": row["val_success"], "step": step, "state": self._snapshot(), "figures": figures}

    def callback(self):
        """The SB3 callback that validates after every ``every``-th rollout (and the last)."""
        from stable_baselines3.common.callbacks import BaseCallback

        keeper = self

        class Validate(BaseCallback):
            def __init__(self):
                super().__init__()
                self.updates = 0

            def _on_step(self) -> bool:
                return True

            def _on_rollout_end(self) -> None:
                # SB3 calls this before the update on the rollout, so the head validated here is the one
                # the previous updates made; the head after the last update is validated in restore()
                self.updates += 1
                if self.updates > 1 and (self.updates - 1) % keeper.every == 0:
                    keeper._check(int(self.num_timesteps) - keeper.model.n_steps * keeper.model.n_envs)

        return Validate()

    def restore(self) -> None:
        """Validate the final head, then load the best one into the policy (if it is not the final one)."""
        step = int(self.model.num_timesteps)
        self._check(step)
        if self.best["step"] != step:
            self.model.policy.load_state_dict(self.best["state"])
            self.log(f"[ppo] keeping the best validation checkpoint (step {self.best['step']}, "
                     f"success {self.best['val_success']:.2f})")


def add_region_states(env, spec, n: int, act: Callable, buf, rng: np.random.Generator,
                      act_set: Callable | None = None) -> dict:
    """Label ``n`` states whose ``s`` is uniform in the spec's preconditions (property ``i % P`` for state
    ``i``, one of its sensor boxes at random), each on a fresh layout (Outdoor: ``reset(seed=REGION_SEED0
    + i, options={"pose": ...})``; Playground: ``options={"start": ...}``, drawn again while the agent
    disc would overlap an obstacle); ``act_set`` also stores the labeller's action set.  Returns
    ``{"states": n, "per_property": [...]}`` for the card."""
    from fearl.train.imitation import aux_labels

    props = [p for p in spec.properties if p.sensor_boxes]
    if not props:
        raise ConfigError("region_states: the spec has no property with a sensor precondition")
    options = _region_options(env)
    per = [0] * len(props)
    for i in range(n):
        k = i % len(props)
        box = props[k].sensor_boxes[int(rng.integers(len(props[k].sensor_boxes)))]
        lo, hi = np.asarray(box.lo, dtype=np.float64).reshape(-1), np.asarray(box.hi, dtype=np.float64).reshape(-1)
        obs, _ = env.reset(seed=REGION_SEED0 + i, options=options(REGION_SEED0 + i, lo, hi, rng))
        buf.add(obs, int(act(env)), aux_labels(env), None if act_set is None else act_set(env))
        per[k] += 1
    return {"states": n, "per_property": per}


def _region_options(env) -> Callable:
    """``(seed, lo, hi, rng) -> reset options`` putting the agent at an ``s`` drawn uniformly in ``[lo, hi]``."""
    from fearl.envs.playground import PlaygroundEnv

    base = env.unwrapped
    if isinstance(base, PlaygroundEnv):
        from fearl.envs import playground as pg

        def start(seed, lo, hi, rng):
            base.reset(seed=seed)  # the layout that reset(seed=seed) draws, to find a free start in it
            obstacles = base.privileged_state()["obstacles"]
            a = np.clip(np.ceil(lo * pg.ARENA), 0, pg.ARENA).astype(int)  # integer px inside the box
            b = np.clip(np.floor(hi * pg.ARENA), 0, pg.ARENA).astype(int)
            for _ in range(1000):
                x, y = (int(v) for v in rng.integers(a, b + 1))
                if not any(pg.disc_hits_rect(x, y, pg.AGENT_RADIUS, o) for o in obstacles):
                    return {"start": (x, y)}
            raise ConfigError(f"region_states: no free start in the box {lo.tolist()}..{hi.tolist()} (seed {seed})")

        return start
    from fearl.envs.outdoor import pose_from_safety

    return lambda seed, lo, hi, rng: {"pose": pose_from_safety(rng.uniform(lo, hi))}


def make_labeller(cfg: SFTConfig, env, run, log: Callable[[str], None],
                  module_c=None) -> tuple[Callable, dict, Callable | None]:
    """The warm stage's ``act(env) -> action``, a summary of who it is (for the card) and, with
    ``[warm] labels = "set"``, ``action_set(env) -> (A,) bool`` (the labeller's equally good actions).
    ``labeller = "plan"`` reads ``module_c``'s ``z`` on the env's last observation (``env`` is a
    :class:`LastObservation`)."""
    if cfg.labeller == "plan":
        plan = PlanLabeller(module_c)
        act_set = plan.action_set if cfg.warm.labels == "set" else None
        return plan.act, {"kind": "Module C's own plan (the moves of highest gain in z)"}, act_set
    if cfg.labeller == "expert":
        from fearl.envs.experts import expert_for

        expert = expert_for(env, clearance=cfg.warm.expert_clearance)
        if cfg.warm.labels == "set" and not hasattr(expert, "action_set"):
            raise ConfigError(f"[warm] labels = 'set': {type(expert).__name__} gives one action, not a set")
        act_set = (lambda en: expert.action_set(en.unwrapped)) if cfg.warm.labels == "set" else None
        summary = {"kind": "scripted expert", "class": type(expert).__name__,
                   **({"clearance_px": cfg.warm.expert_clearance} if cfg.warm.expert_clearance else {})}
        return (lambda en: expert.act(en.unwrapped)), summary, act_set
    from fearl.train.teacher import load_or_train_teacher

    teacher, summary = load_or_train_teacher(run.env_id, cfg.teacher, cfg.teacher_path, seed=cfg.seed,
                                             max_steps=cfg.max_steps, out=run.out / "teacher", log=log)
    if cfg.warm.labels == "set":
        raise ConfigError("[warm] labels = 'set' needs the scripted expert (the PPO teacher gives one action)")
    return teacher.act, {"kind": "PPO teacher (low-dim privileged state)", **summary}, None
