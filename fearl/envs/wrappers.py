"""Observation wrappers for the FEARL environments."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from fearl.errors import EnvError


class NoText(gym.ObservationWrapper):
    """Drops the ``instruction`` Text key (RL libraries such as SB3 cannot batch strings).

    The instruction stays available as its token ids (``instruction_tokens``)
    and, unchanged, as ``env.unwrapped.instruction``.

    Args:
        env: an env whose observation space is a ``spaces.Dict`` with an ``instruction`` key.
        key: the key to drop.
    """

    def __init__(self, env: gym.Env, key: str = "instruction"):
        super().__init__(env)
        space = env.observation_space
        if not isinstance(space, spaces.Dict) or key not in space.spaces:
            raise EnvError(f"NoText needs a Dict observation space with a {key!r} key")
        self._key = key
        self.observation_space = spaces.Dict({k: v for k, v in space.spaces.items() if k != key})

    def observation(self, observation: dict) -> dict:
        return {k: v for k, v in observation.items() if k != self._key}


class PrivilegedContext(gym.ObservationWrapper):
    """Adds ``context``: the env's structured, ``[-1, 1]``-bounded ``privileged_context()`` (float32).

    For training Module S on ground-truth structured context (the paper's
    Indoor "custom" Module C learns to predict exactly this kind of vector).

    Args:
        env: an env whose unwrapped class has ``privileged_context()``.
        dim: the context dimension; default: ``CONTEXT_DIM`` of the env's module.
        key: observation key to add.
    """

    def __init__(self, env: gym.Env, dim: int | None = None, key: str = "context"):
        super().__init__(env)
        base = env.unwrapped
        if not hasattr(base, "privileged_context"):
            raise EnvError(f"{type(base).__name__} has no privileged_context()")
        space = env.observation_space
        if not isinstance(space, spaces.Dict):
            raise EnvError("PrivilegedContext needs a Dict observation space")
        if dim is None:
            import importlib

            mod = importlib.import_module(type(base).__module__)
            dim = getattr(mod, "CONTEXT_DIM", None)
            if dim is None:
                raise EnvError(f"{mod.__name__} declares no CONTEXT_DIM; pass dim=...")
        self._key = key
        self.observation_space = spaces.Dict(
            {**space.spaces, key: spaces.Box(-1.0, 1.0, (int(dim),), dtype=np.float32)}
        )

    def observation(self, observation: dict) -> dict:
        z = np.asarray(self.env.unwrapped.privileged_context(), dtype=np.float32)
        return {**observation, self._key: z}
