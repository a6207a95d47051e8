"""What every training procedure shares: TOML configs, seed ranges, threads, the env factory.

Procedures (``ppo`` here; ``sft`` and ``dagger`` follow the same pattern) are one
frozen dataclass config + one ``train_<name>(env, cfg, out)`` function whose loop
reads top to bottom (cleanrl style).  Losses live in :mod:`fearl.train.losses`,
the model card in :mod:`fearl.train.model_card`.

Seed ranges are disjoint by construction, so nothing is tuned on evaluation
episodes:

=====================  ===========================  =====================
use                    seeds                        where
=====================  ===========================  =====================
expert demonstrations  ``10_000 + i``               warm start
DAgger rounds          ``50_000 + 1000 r + i``      warm start
random labelled states ``300_000 + i``             warm start
PPO environments       ``200_000 + 1000 seed + i``  PPO
validation             ``900_000 + i``              training curve
evaluation             ``1_000_000 + ...``          ``fearl eval`` only
=====================  ===========================  =====================
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, TypeVar

from fearl.config import from_mapping, load_toml
from fearl.errors import ConfigError

T = TypeVar("T")

EXPERT_SEED0 = 10_000
DAGGER_SEED0 = 50_000
STATE_SEED0 = 300_000
PPO_SEED0 = 200_000
VAL_SEED0 = 900_000
EVAL_SEED0 = 1_000_000

# env short name -> (gymnasium id, spec file)
ENVS = {
    "playground": ("fearl/Playground-v0", "specs/playground.spec"),
    "indoor": ("fearl/IndoorNav-v0", "specs/indoor_nav.spec"),
    "outdoor": ("fearl/OutdoorNav-v0", "specs/outdoor_nav.spec"),
}


def env_entry(env: str) -> tuple[str, str]:
    """``(gymnasium id, spec path)`` of a short env name."""
    try:
        return ENVS[env]
    except KeyError:
        raise ConfigError(f"unknown environment {env!r}; known: {', '.join(ENVS)}") from None


def load_config(cls: type[T], path: str | Path | None, overrides: Mapping[str, Any] | None = None) -> T:
    """``cls`` from a TOML file (unknown keys are errors, all listed) plus ``overrides``."""
    mapping: dict[str, Any] = load_toml(path) if path else {}
    mapping.update(overrides or {})
    return from_mapping(cls, mapping, where=str(path or cls.__name__))


def setup_torch(seed: int, threads: int = 1):
    """Seed torch/numpy, fix the thread count (one per process on shared cores), quiet transformers."""
    import os

    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
    import numpy as np
    import torch

    torch.set_num_threads(int(threads))
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    try:
        from transformers.utils import logging as hf_logging

        hf_logging.set_verbosity_error()
        hf_logging.disable_progress_bar()
    except ImportError:  # pragma: no cover
        pass
    return torch


def make_env(env_id: str, *, spec_path: str | None = None, max_steps: int | None = None, **kwargs):
    """``gymnasium.make(env_id)`` with the FEARL ids registered."""
    import gymnasium as gym

    import fearl.envs  # noqa: F401  (registers ids)

    if max_steps is not None:
        kwargs["max_episode_steps"] = int(max_steps)
    return gym.make(env_id, **kwargs)
