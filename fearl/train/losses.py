"""Losses shared by the training procedures (torch).

* :func:`imitation_loss` -- cross-entropy to expert actions (BC, DAgger, SFT);
* :func:`set_imitation_loss` -- the same to the *set* of equally good expert actions;
* :func:`aux_loss` -- regression of an auxiliary head to simulator labels;
* :class:`CertifiedTerm` -- the CROWN-IBP spec term of
  :mod:`fearl.train.certified` on Module S's layers (float64), with the usual
  radius ramp; :meth:`CertifiedTerm.share` is a *sampled* share of sub-boxes it
  proves (a training signal, not a certificate).
"""

from __future__ import annotations

from types import SimpleNamespace

import torch
from torch import nn

from fearl.train.certified import IBPSpecLoss


def imitation_loss(logits: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """Mean cross-entropy of ``logits`` ``(B, A)`` to expert ``actions`` ``(B,)``."""
    return nn.functional.cross_entropy(logits, actions)


def set_imitation_loss(logits: torch.Tensor, allowed: torch.Tensor) -> torch.Tensor:
    """Mean ``-log P(a in allowed)`` under ``softmax(logits)``.

    Args:
        logits: ``(B, A)`` scores.
        allowed: ``(B, A)`` bool, at least one ``True`` per row: the actions the
            expert rates equally best (ties of its cost-to-go).  With one ``True``
            per row this is the cross-entropy of :func:`imitation_loss`.
    """
    inside = torch.logsumexp(logits.masked_fill(~allowed, float("-inf")), dim=1)
    return (torch.logsumexp(logits, dim=1) - inside).mean()


def aux_loss(pred: torch.Tensor | None, target: torch.Tensor, groups: tuple[int, ...] = ()) -> torch.Tensor:
    """Sum over label groups (columns split at ``groups``) of each group's mean squared error.

    Returns 0 without an auxiliary head.
    """
    if pred is None:
        return torch.zeros((), dtype=target.dtype)
    cuts = [0, *[g for g in groups if 0 < g < pred.shape[1]], pred.shape[1]]
    return sum(nn.functional.mse_loss(pred[:, a:b], target[:, a:b]) for a, b in zip(cuts[:-1], cuts[1:]))


class CertifiedTerm:
    """CROWN-IBP loss over random sub-boxes of each ``forbid`` precondition x the whole ``Z``.

    Args:
        spec: the lowered spec.
        d_z: context inputs of Module S.
        samples, min_log2, max_log2: sub-box sampling (see :class:`~fearl.train.certified.IBPSpecLoss`).
        margin: required logit margin.
        seed: generator seed.
    """

    def __init__(self, spec, d_z: int, *, samples: int = 128, min_log2: int = 1, max_log2: int = 6,
                 margin: float = 0.1, seed: int = 0):
        self.ibp = IBPSpecLoss(spec, d_z, torch, samples=samples, min_log2=min_log2, max_log2=max_log2)
        self.margin = float(margin)
        self.g = torch.Generator().manual_seed(seed)

    @staticmethod
    def _layers(head: nn.Module):
        return [SimpleNamespace(weight=m.weight.double(), bias=m.bias.double())
                for m in head.modules() if isinstance(m, nn.Linear)]

    def __call__(self, head: nn.Module, radius: float = 1.0) -> torch.Tensor:
        """The loss for ``head`` (a Linear/ReLU stack on ``[s; z]``) at context radius ``radius``."""
        return self.ibp(self._layers(head), float(radius), self.margin, self.g, method="crown-ibp")

    @torch.no_grad()
    def share(self, head: nn.Module, n: int = 512, seed: int = 12345) -> float:
        """Sampled share of sub-boxes x ``Z`` that CROWN-IBP proves (over all properties; not a proof)."""
        g = torch.Generator().manual_seed(seed)
        layers = self._layers(head)
        ok = tot = 0
        for lo, hi, C in self.ibp.props:
            k = torch.randint(len(lo), (n,), generator=g)
            L, H = lo[k], hi[k]
            frac = 2.0 ** (-torch.randint(self.ibp.min_log2, self.ibp.max_log2 + 1, (n, 1), generator=g).double())
            w = (H - L) * frac
            c = L + torch.rand(n, self.ibp.d_s, generator=g, dtype=torch.float64) * (H - L)
            s_lo, s_hi = torch.maximum(L, c - w / 2), torch.minimum(H, c + w / 2)
            ub = torch.minimum(self.ibp.upper_gaps(layers, s_lo, s_hi, 1.0, C),
                               self.ibp.crown_upper_gaps(layers, s_lo, s_hi, 1.0, C))
            ok += int((ub.min(dim=2).values < 0).all(dim=1).sum())
            tot += n
        return ok / tot if tot else 1.0
