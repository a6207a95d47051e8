"""Module C with memory over an episode (``ModuleCConfig.memory < 1``): the scene read once, or averaged.

A memoryless head on a context that moves with the agent can cycle: on
Playground the whole-image ViT's estimate of the instructed goal was off by
40-80 px *and moved with the agent* (the agent is drawn in the image), so
between two neighbouring lattice points the head went Left, Right, Left...
until the episode timed out (docs/reproduction.md).  The goals do not move;
with ``memory = 0`` the whole-image view's features are those of the
episode's first frame, and only the agent-centred view (``VisionConfig.ego``)
and ``s`` change from step to step.  ``0 < memory < 1`` is a running
average, ``h <- memory * h_t + (1 - memory) * h``.

With ``ModuleCConfig.last_proposal = n`` the memory also holds Module S's
previous greedy proposal per episode, and the features end with its one-hot
(zeros at an episode's first step).  Whoever acts records each step's scores
with :meth:`EpisodeMemory.propose` (:meth:`fearl.policy.deployed.DeployedPolicy.scores`
and :func:`fearl.policy.acting.scores` do).

Where it applies: acting (training validation, ``fearl eval``, a deployed
policy).  The losses of imitation and PPO see single frames.  The
certificate is unchanged: it holds for every ``z`` in ``[-1, 1]^d_c``,
however Module C computed it.
"""

from __future__ import annotations

from typing import Hashable, Sequence

import numpy as np
import torch

from fearl.policy.acting import batch_obs

__all__ = ["EpisodeMemory", "episode_memory", "has_memory"]


def has_memory(module_c) -> bool:
    """Whether ``module_c`` keeps state over an episode (a :class:`~fearl.policy.module_c.ModuleC` with
    ``cfg.memory < 1`` or ``cfg.last_proposal > 0``; structured and VLA Module C are memoryless)."""
    cfg = getattr(module_c, "cfg", None)
    return float(getattr(cfg, "memory", 1.0)) < 1.0 or int(getattr(cfg, "last_proposal", 0)) > 0


def episode_memory(module_c) -> "EpisodeMemory | None":
    """A fresh :class:`EpisodeMemory` when ``module_c`` has memory, else ``None`` (memoryless acting)."""
    return EpisodeMemory(module_c) if has_memory(module_c) else None


class EpisodeMemory:
    """The per-episode state of a Module C with memory, for a batch of episodes running at once.

    Args:
        module_c: a :class:`~fearl.policy.module_c.ModuleC` (with ``cfg.memory < 1`` it remembers;
            with ``1`` this is the plain ``module_c(...)``).

    Example::

        mem = EpisodeMemory(module_c)
        z = mem.context(obs_list, keys)   # keys: one per episode, new key = new episode
        mem.propose(keys, scores)         # Module S's scores on that z (needed with last_proposal)

    Every call must carry every running episode (as batched acting does): the state of an episode
    whose key is missing from a call is dropped.
    """

    def __init__(self, module_c) -> None:
        self.module_c = module_c
        self.alpha = float(getattr(module_c.cfg, "memory", 1.0))
        self.n_proposal = int(getattr(module_c.cfg, "last_proposal", 0))
        self._h: dict[Hashable, torch.Tensor] = {}
        self._last: dict[Hashable, int] = {}

    def context(self, obs_list: list[dict], keys: Sequence[Hashable]) -> np.ndarray:
        """``z`` ``(B, d_c)`` float64 for the observations of episodes ``keys`` (a key seen for the first time
        starts an episode)."""
        return self.z(*batch_obs(obs_list), keys).double().numpy()

    @torch.no_grad()
    def z(self, img: torch.Tensor, texts: list[str], s: torch.Tensor, keys: Sequence[Hashable]) -> torch.Tensor:
        """:meth:`context` on an already batched observation (:func:`fearl.policy.acting.batch_obs`); a tensor."""
        return torch.tanh(self.module_c.adapter(self.features(img, texts, s, keys)))

    @torch.no_grad()
    def features(self, img: torch.Tensor, texts: list[str], s: torch.Tensor, keys: Sequence[Hashable]) -> torch.Tensor:
        """The features ``h`` ``(B, feature_dim)`` as remembered (``z = tanh(adapter(h))``)."""
        if len(keys) != len(texts):
            raise ValueError(f"{len(texts)} observations but {len(keys)} episode keys")
        mc = self.module_c
        h = mc.encode(img, texts, s)
        if self.alpha < 1.0:
            n = mc.vision.whole_dim
            rows = []
            for r, k in enumerate(keys):
                prev = self._h.get(k)
                cur = h[r, :n] if prev is None else self.alpha * h[r, :n] + (1.0 - self.alpha) * prev
                rows.append(cur)
            self._h = dict(zip(keys, rows))  # finished episodes are the ones not in this call
            h = torch.cat([torch.stack(rows), h[:, n:]], dim=1)
        if self.n_proposal:
            k = self.n_proposal
            onehot = h.new_zeros(len(keys), k)
            for r, key in enumerate(keys):
                a = self._last.get(key)
                if a is not None:
                    onehot[r, a] = 1.0
            self._last = {key: self._last[key] for key in keys if key in self._last}
            h = torch.cat([h[:, :-k], onehot], dim=1)
        return h

    def propose(self, keys: Sequence[Hashable], scores) -> None:
        """Record Module S's scores ``(B, n_actions)`` for episodes ``keys``: their first argmax is the
        proposal the next :meth:`features` call of each episode reads (``last_proposal`` only)."""
        if not self.n_proposal:
            return
        sc = np.asarray(scores.detach().cpu() if isinstance(scores, torch.Tensor) else scores, dtype=np.float64)
        if sc.ndim != 2 or sc.shape[0] != len(keys) or sc.shape[1] != self.n_proposal:
            raise ValueError(f"scores of shape {sc.shape} for {len(keys)} episodes of {self.n_proposal} actions")
        for key, row in zip(keys, sc):
            self._last[key] = int(np.argmax(row))

    def forget(self) -> None:
        """Drop every episode's state."""
        self._h.clear()
        self._last.clear()
