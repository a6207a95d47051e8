"""Exact volume of a union of axis-aligned boxes.

Used for the "share of sensor space" a property's precondition covers.
Sweep along one axis at a time: between consecutive box faces the set of
active boxes is fixed, so the union's volume is a sum of slab width times the
(d-1)-dimensional volume of the active boxes' cross-section.  Axes on which
every box has the same extent contribute one factor, so a property that
constrains only a few of many sensors costs little.  Worst case is
exponential in the dimension (the problem is #P-hard in general); a step cap
raises :class:`VolumeTooExpensive`.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from fearl.box import Box


class VolumeTooExpensive(Exception):
    """The exact sweep would take more than ``max_steps`` slab evaluations."""


def union_volume(boxes: Sequence[Box], clip: Box | None = None, max_steps: int = 1_000_000) -> float:
    """Lebesgue volume of ``union(boxes)`` (optionally intersected with ``clip``).

    Args:
        boxes: boxes of one dimension ``d``; empty ones are ignored.
        clip: if given, every box is intersected with it first (e.g. the sensor domain).
        max_steps: cap on recursive slab evaluations.

    Returns:
        The volume (same units as the coordinates, to the power ``d``); ``1.0``
        for ``d == 0`` when any box is given (a point has unit measure there).

    Raises:
        VolumeTooExpensive: the sweep needs more than ``max_steps`` steps.
    """
    bs = [b.intersect(clip) if clip is not None else b for b in boxes]
    bs = [b for b in bs if not b.is_empty]
    if not bs:
        return 0.0
    lo = np.stack([b.lo for b in bs])
    hi = np.stack([b.hi for b in bs])
    if lo.shape[1] == 0:
        return 1.0
    steps = [0]
    return float(_sweep(lo, hi, steps, max_steps))


def _sweep(lo: np.ndarray, hi: np.ndarray, steps: list[int], max_steps: int) -> float:
    steps[0] += 1
    if steps[0] > max_steps:
        raise VolumeTooExpensive(f"union volume needs more than {max_steps} steps")
    n, d = lo.shape
    if n == 1:
        return float(np.prod(hi[0] - lo[0]))
    # peel axes where every box has the same extent: they are a plain factor
    same = np.all(lo == lo[0], axis=0) & np.all(hi == hi[0], axis=0)
    factor = float(np.prod(hi[0, same] - lo[0, same])) if np.any(same) else 1.0
    if np.all(same):
        return factor
    keep = ~same
    lo, hi = lo[:, keep], hi[:, keep]
    if factor == 0.0:
        return 0.0
    # sweep the axis with the fewest distinct faces
    faces = [np.unique(np.concatenate([lo[:, k], hi[:, k]])) for k in range(lo.shape[1])]
    ax = int(np.argmin([len(f) for f in faces]))
    cuts = faces[ax]
    rest_lo = np.delete(lo, ax, axis=1)
    rest_hi = np.delete(hi, ax, axis=1)
    total = 0.0
    for a, b in zip(cuts[:-1], cuts[1:]):
        active = (lo[:, ax] <= a) & (hi[:, ax] >= b)
        if not np.any(active):
            continue
        if rest_lo.shape[1] == 0:
            sub = 1.0
        else:
            sub = _sweep(rest_lo[active], rest_hi[active], steps, max_steps)
        total += (b - a) * sub
    return factor * total


def share(boxes: Sequence[Box], domain: Box, max_steps: int = 1_000_000) -> float | None:
    """``vol(union(boxes) & domain) / vol(domain)``; ``None`` if the domain has zero volume."""
    dv = domain.volume()
    if domain.dim == 0:
        return 1.0 if boxes else 0.0
    if dv <= 0.0:
        return None
    return union_volume(boxes, clip=domain, max_steps=max_steps) / dv
