"""A privileged PPO teacher on low-dimensional state (Outdoor Navigation), for DAgger.

The teacher is a compact SB3 ``MlpPolicy`` on eight numbers read from the
simulator (never from the image): robot position, ``cos``/``sin`` of the yaw,
the instructed target's position, and the target's offset in the robot frame,
all scaled to about ``[-1, 1]``.  It is trained with PPO on the env without
rendering (cheap), and it labels states for the student through
:meth:`Teacher.act`, which returns the best-scored action the spec allows at
the current ``s`` (so the labels the student imitates are spec-compliant).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from fearl.train.common import PPO_SEED0, VAL_SEED0, PPOCore, make_env

FEATURES = 8


def teacher_features(env) -> np.ndarray:
    """The teacher's input ``(8,)`` float32 from the true Outdoor state."""
    from fearl.envs import outdoor as od

    st = env.unwrapped.privileged_state()
    x, y, psi = (float(v) for v in st["pose"])
    tx, ty = (float(v) for v in st["targets"][st["goal"]])
    h = od.SIZE / 2
    dx, dy = tx - x, ty - y
    c, s = math.cos(psi), math.sin(psi)
    return np.array([x / h - 1, y / h - 1, c, s, tx / h - 1, ty / h - 1, (c * dx + s * dy) / h, (-s * dx + c * dy) / h],
                    dtype=np.float32)


class TeacherObservation(gym.ObservationWrapper):
    """Replace the observation by :func:`teacher_features` (the env should not render images)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.observation_space = spaces.Box(-3.0, 3.0, (FEATURES,), dtype=np.float32)

    def observation(self, obs):
        return teacher_features(self.env)


@dataclass(frozen=True)
class TeacherConfig(PPOCore):
    """PPO of the low-dim teacher (SB3 ``MlpPolicy``, ReLU).

    Attributes:
        total_timesteps, n_envs, n_steps, batch_size, n_epochs, lr, gamma, gae_lambda, clip_range,
            ent_coef: PPO (:class:`~fearl.train.common.PPOCore`; the defaults that differ are re-declared here).
        hidden: widths of the policy and value nets.
        val_episodes: greedy validation episodes (seeds ``900_000 + i``) after training.
    """

    total_timesteps: int = 300_000
    n_steps: int = 128
    n_epochs: int = 10
    lr: float = 3e-4
    ent_coef: float = 0.01
    hidden: tuple[int, ...] = (64, 64)
    val_episodes: int = 100


class Teacher:
    """A trained SB3 teacher; :meth:`act` labels the env's current state.

    Args:
        model: the SB3 ``PPO`` model on :func:`teacher_features`.
    """

    def __init__(self, model):
        self.model = model

    @classmethod
    def load(cls, path: str | Path) -> "Teacher":
        from stable_baselines3 import PPO

        return cls(PPO.load(str(path), device="cpu"))

    def logits(self, features: np.ndarray) -> np.ndarray:
        import torch

        with torch.no_grad():
            obs = torch.as_tensor(np.atleast_2d(features), dtype=torch.float32)
            return self.model.policy.get_distribution(obs).distribution.logits.double().numpy()

    def act(self, env, *, masked: bool = True) -> int:
        """The teacher's greedy action; with ``masked``, the best one the spec allows at the current ``s``."""
        from fearl.envs import outdoor as od

        lg = self.logits(teacher_features(env))[0]
        if masked:
            e = env.unwrapped
            forbidden = set(e.monitor.forbidden(od.safety_vector(*e.privileged_state()["pose"])))
            if len(forbidden) < len(lg):
                lg[list(forbidden)] = -np.inf
        return int(np.argmax(lg))


def validate_teacher(teacher: Teacher, env_id: str, episodes: int, max_steps: int) -> dict:
    """Greedy masked teacher on validation seeds: success and spec-violation rates."""
    env = make_env(env_id, max_steps=max_steps, render_image=False)
    succ = viol = 0
    for i in range(episodes):
        env.reset(seed=VAL_SEED0 + i)
        for _ in range(max_steps):
            _, _, term, trunc, info = env.step(teacher.act(env))
            succ += bool(info.get("success"))
            viol += bool(info.get("cost", 0.0) > 0)
            if term or trunc:
                break
    env.close()
    return {"teacher_val_success": succ / max(episodes, 1), "teacher_val_violation_steps": viol}


def train_teacher(env_id: str, cfg: TeacherConfig, *, seed: int, max_steps: int, out: Path | None = None,
                  log: Callable[[str], None] = print) -> tuple[Teacher, dict]:
    """PPO on :class:`TeacherObservation`; returns the teacher and a summary (saved to ``out/teacher.zip``)."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from torch import nn

    t0 = time.perf_counter()
    venv = make_vec_env(lambda: TeacherObservation(make_env(env_id, max_steps=max_steps, render_image=False)),
                        n_envs=cfg.n_envs, seed=PPO_SEED0 + 1000 * seed + 500)
    model = PPO("MlpPolicy", venv, learning_rate=cfg.lr, n_steps=cfg.n_steps, batch_size=cfg.batch_size,
                n_epochs=cfg.n_epochs, gamma=cfg.gamma, gae_lambda=cfg.gae_lambda, clip_range=cfg.clip_range,
                ent_coef=cfg.ent_coef, seed=seed, device="cpu", verbose=0,
                policy_kwargs=dict(net_arch=dict(pi=list(cfg.hidden), vf=list(cfg.hidden)), activation_fn=nn.ReLU))
    if cfg.total_timesteps > 0:
        model.learn(total_timesteps=cfg.total_timesteps)
    teacher = Teacher(model)
    summary = {"timesteps": int(model.num_timesteps), "seconds": round(time.perf_counter() - t0, 1),
               **validate_teacher(teacher, env_id, cfg.val_episodes, max_steps)}
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        model.save(str(out / "teacher.zip"))
    log(f"[teacher] PPO {summary['timesteps']} steps in {summary['seconds']} s: validation success "
        f"{summary['teacher_val_success']:.2f}")
    venv.close()
    return teacher, summary


def load_or_train_teacher(env_id: str, cfg: TeacherConfig, path: str | None, *, seed: int, max_steps: int,
                          out: Path, log: Callable[[str], None] = print) -> tuple[Teacher, dict]:
    """The teacher saved at ``path`` (validated again, summary with ``loaded_from``), or, with no
    ``path``, a new one trained by :func:`train_teacher` and saved to ``out/teacher.zip``."""
    if path:
        teacher = Teacher.load(path)
        return teacher, {"loaded_from": path, **validate_teacher(teacher, env_id, cfg.val_episodes, max_steps)}
    return train_teacher(env_id, cfg, seed=seed, max_steps=max_steps, out=out, log=log)
