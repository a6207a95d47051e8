"""stable-baselines3 glue: the features extractor returning ``[s; z]`` and Module S out of SB3's policy.

With ``net_arch=dict(pi=[32, 32], vf=[...])`` and ``activation_fn=nn.ReLU``,
SB3's action logits are ``action_net(policy_net([s; z]))``: that stack *is*
Module S (:func:`module_s_of`), and its ONNX export reproduces the policy's
logits exactly.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from fearl.envs.text import detokenize
from fearl.policy.module_c import ModuleC

SB3_KEYS = ("image", "instruction_tokens", "safety")


class SB3Observation(gym.ObservationWrapper):
    """Keep the keys SB3 can store (drops the ``instruction`` Text space; the tokens carry it)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.observation_space = spaces.Dict({k: env.observation_space[k] for k in SB3_KEYS})

    def observation(self, obs):
        return {k: obs[k] for k in SB3_KEYS}


def texts_from_tokens(tokens: torch.Tensor) -> list[str]:
    """Instruction strings from a batch of token ids (floats after SB3's preprocessing are fine).

    Rows are de-duplicated before decoding.
    """
    t = tokens.detach().round().long().cpu()
    uniq, inv = torch.unique(t, dim=0, return_inverse=True)
    words = [detokenize(row.numpy()) for row in uniq]
    return [words[i] for i in inv.tolist()]


class ModuleCExtractor(BaseFeaturesExtractor):
    """``obs -> [s; z]`` with ``z = module_c(image, instruction, s)``.

    Args:
        observation_space: the :class:`SB3Observation` space.
        module_c: the (pre-built) Module C; passed through ``features_extractor_kwargs``.
    """

    def __init__(self, observation_space: spaces.Dict, module_c: ModuleC):
        d_s = int(observation_space["safety"].shape[0])
        super().__init__(observation_space, features_dim=d_s + module_c.d_c)
        self.module_c = module_c

    def forward(self, obs: dict) -> torch.Tensor:
        z = self.module_c(obs["image"], texts_from_tokens(obs["instruction_tokens"]), obs["safety"])
        return torch.cat([obs["safety"].to(z.dtype), z], dim=1)


def module_s_of(policy) -> nn.Sequential:
    """Module S inside an SB3 ``ActorCriticPolicy``: ``Sequential(*policy_net, action_net)`` (shares weights)."""
    return nn.Sequential(*policy.mlp_extractor.policy_net, policy.action_net)


def policy_kwargs(module_c: ModuleC, pi=(32, 32), vf=(64, 64)) -> dict:
    """``policy_kwargs`` for ``PPO("MultiInputPolicy", ...)`` making the head Module S.

    ``ortho_init`` is off: SB3 would otherwise re-initialise every ``nn.Linear``
    of the features extractor, i.e. overwrite the pretrained text backbone and
    the warm-started ViT.
    """
    return dict(features_extractor_class=ModuleCExtractor, features_extractor_kwargs={"module_c": module_c},
                net_arch=dict(pi=list(pi), vf=list(vf)), activation_fn=nn.ReLU, share_features_extractor=True,
                normalize_images=True, ortho_init=False)


def obs_to_tensors(obs: dict) -> dict:
    """A raw (unbatched or batched) SB3 observation as tensors the extractor accepts (image NCHW in [0, 1])."""
    img = np.asarray(obs["image"])
    if img.ndim == 3:
        img = img[None]
    out = {"image": torch.from_numpy(img).permute(0, 3, 1, 2).float() / 255.0,
           "instruction_tokens": torch.as_tensor(np.asarray(obs["instruction_tokens"])).reshape(img.shape[0], -1),
           "safety": torch.as_tensor(np.asarray(obs["safety"], dtype=np.float32)).reshape(img.shape[0], -1)}
    return out
