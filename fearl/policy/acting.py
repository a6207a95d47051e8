"""Acting with a torch policy ``(Module C, Module S)`` on raw env observations (no SB3)."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from fearl.policy.module_c import ModuleC


def batch_obs(obs_list: list[dict]) -> tuple[torch.Tensor, list[str], torch.Tensor]:
    """``(images uint8 (B, H, W, 3), instructions, s (B, d_s))`` from raw env observations."""
    img = torch.from_numpy(np.stack([np.asarray(o["image"]) for o in obs_list]))
    texts = [str(o["instruction"]) for o in obs_list]
    s = torch.from_numpy(np.stack([np.asarray(o["safety"], dtype=np.float32) for o in obs_list]))
    return img, texts, s


@torch.no_grad()
def context(module_c: ModuleC, obs_list: list[dict]) -> np.ndarray:
    """``z`` for each observation, ``(B, d_c)`` float64."""
    img, texts, s = batch_obs(obs_list)
    return module_c(img, texts, s).double().numpy()


@torch.no_grad()
def scores(module_c: ModuleC, head: nn.Module, obs_list: list[dict], memory=None, keys=None) -> np.ndarray:
    """Module S scores ``(B, n_actions)`` of the torch policy.

    Args:
        memory: an :class:`~fearl.policy.memory.EpisodeMemory` of ``module_c`` (one per group of
            episodes acted together; :func:`fearl.policy.memory.episode_memory`), with ``keys`` naming each
            observation's episode (default: ``range(B)``).  ``None``: memoryless.
    """
    img, texts, s = batch_obs(obs_list)
    if memory is None:
        z = module_c(img, texts, s)
        return head(torch.cat([s.to(z.dtype), z], 1)).double().numpy()
    keys = list(range(len(texts))) if keys is None else keys
    z = memory.z(img, texts, s, keys)
    sc = head(torch.cat([s.to(z.dtype), z], 1)).double().numpy()
    memory.propose(keys, sc)  # what the next step's Module C remembers (``last_proposal``)
    return sc

