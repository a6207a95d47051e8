"""Measure, disjoint pieces and exact partition checks of sensor boxes.

A property's precondition is a union of closed axis-aligned SENSOR boxes that
may overlap and may be lower-dimensional (a pinned sensor, a point).  Shares of
it are measured with the ``k``-dimensional (Hausdorff) measure ``H^k``, where
``k`` is the largest number of positive-width sides among its boxes
(:func:`measure_dim`):

* a box with exactly ``k`` positive widths measures their product;
* a box with fewer has measure zero (a point next to a box carries no share);
* boxes of ``k`` positive widths lying in different axis-parallel ``k``-flats
  (other free sides, or other pinned values) meet in a null set, so the measure
  of a union is the sum over flats of the union volume inside each flat
  (:func:`union_measure`, exact, via :func:`fearl.spec.volume.union_volume`).

For a full-dimensional precondition (``k = d_s``) this is the Lebesgue volume,
and lower-dimensional boxes have measure zero.

:func:`check_partition` decides EXACTLY (comparisons only, no arithmetic)
whether closed boxes cover a target box, and finds pairs of boxes whose overlap
has positive measure.  :func:`disjoint_pieces` splits overlapping precondition
boxes into pieces that overlap only in null sets.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from fearl.box import Box
from fearl.spec.volume import VolumeTooExpensive, union_volume

__all__ = [
    "VolumeTooExpensive",
    "PartitionCheck",
    "measure_dim",
    "measure_in",
    "measures_in",
    "union_measure",
    "disjoint_pieces",
    "subtract",
    "check_partition",
]


def free_count(box: Box) -> int:
    """Number of sides of positive width (``-1`` for an empty box)."""
    if box.is_empty:
        return -1
    return int(np.count_nonzero(box.widths > 0))


def measure_dim(boxes: Sequence[Box]) -> int:
    """``k``: the most positive-width sides of any non-empty box (``-1`` if all are empty)."""
    return max((free_count(b) for b in boxes), default=-1)


def measure_in(box: Box, k: int) -> float:
    """``H^k`` measure of one box: product of its positive widths if it has exactly ``k``, else 0.

    A box with more than ``k`` positive widths has infinite ``H^k`` measure:
    ``math.inf`` (callers measure boxes inside a ``k``-dimensional set only).
    """
    f = free_count(box)
    if f < 0 or f < k:
        return 0.0
    if f > k:
        return math.inf
    w = box.widths
    return float(np.prod(w[w > 0])) if f else 1.0


def measures_in(boxes: Sequence[Box], k: int) -> list[float]:
    """``[measure_in(b, k) for b in boxes]``, the same floats, batched.

    Boxes with ``k`` sides, all of positive width (every box of a
    certification of a full-dimensional precondition), are measured in one
    row-wise product -- the same product, in the same order, as
    :func:`measure_in`'s; any other box goes through :func:`measure_in`.
    """
    if not boxes:
        return []
    dims = {b.dim for b in boxes}
    if len(dims) != 1 or k != next(iter(dims)):
        return [measure_in(b, k) for b in boxes]
    w = np.stack([b.hi for b in boxes]) - np.stack([b.lo for b in boxes])
    full = np.all(w > 0, axis=1)
    prods = np.prod(w, axis=1) if k else np.ones(len(boxes))
    return [float(p) if f else measure_in(b, k) for p, f, b in zip(prods, full, boxes)]


def union_measure(boxes: Sequence[Box], k: int | None = None, max_steps: int = 1_000_000) -> float:
    """Exact ``H^k`` measure of ``union(boxes)`` (``k`` defaults to :func:`measure_dim`).

    Raises:
        VolumeTooExpensive: the union-volume sweep needs more than ``max_steps`` steps.
    """
    k = measure_dim(boxes) if k is None else k
    if k < 0:
        return 0.0
    groups: dict[tuple, list[Box]] = {}
    for b in boxes:
        if free_count(b) != k:
            if free_count(b) > k:
                return math.inf
            continue
        free = b.widths > 0
        # the flat is keyed by the pinned VALUES: ``+ 0.0`` maps -0.0 to 0.0, so the flats s_j = -0.0 and
        # s_j = 0 (one set, with different bytes) are measured together, not each in full
        key = (free.tobytes(), (b.lo[~free] + 0.0).tobytes())
        groups.setdefault(key, []).append(Box(b.lo[free], b.hi[free]))
    return math.fsum(union_volume(g, max_steps=max_steps) for g in groups.values())


# --------------------------------------------------------------------------- disjoint pieces
def subtract(q: Box, p: Box) -> list[Box]:
    """Closed pieces of ``q`` outside ``p``, overlapping ``p`` and each other only in null sets.

    Returns ``[]`` if ``q`` lies inside ``p``, ``[q]`` if ``q & p`` is a null set
    of ``q`` (fewer positive widths than ``q``), else up to ``2 * d`` slabs.
    """
    inter = q.intersect(p)
    if inter.is_empty:
        return [q]
    if np.all(q.lo >= p.lo) and np.all(q.hi <= p.hi):
        return []
    if free_count(inter) < free_count(q):
        return [q]
    out: list[Box] = []
    lo, hi = q.lo.copy(), q.hi.copy()
    for j in range(q.dim):
        if lo[j] < inter.lo[j]:
            h = hi.copy()
            h[j] = inter.lo[j]
            out.append(Box(lo.copy(), h))
        if inter.hi[j] < hi[j]:
            lw = lo.copy()
            lw[j] = inter.hi[j]
            out.append(Box(lw, hi.copy()))
        lo[j], hi[j] = inter.lo[j], inter.hi[j]
    return out


def disjoint_pieces(boxes: Sequence[Box]) -> list[tuple[int, Box]]:
    """Split (possibly overlapping) boxes into pieces whose pairwise overlaps are null sets.

    Boxes are processed by decreasing number of positive widths (then in
    order); each keeps only its part outside the pieces kept so far, so a
    lower-dimensional box inside a larger one disappears.  The union is
    unchanged and every piece lies inside the box it came from.

    Returns:
        ``(index of the source box, piece)`` in source order; boxes that do
        not overlap anything come back unchanged.
    """
    order = sorted((i for i, b in enumerate(boxes) if not b.is_empty), key=lambda i: -free_count(boxes[i]))
    kept: list[tuple[int, Box]] = []
    for i in order:
        parts = [boxes[i]]
        for _, p in kept:
            parts = [piece for q in parts for piece in subtract(q, p)]
            if not parts:
                break
        kept.extend((i, q) for q in parts)
    kept.sort(key=lambda t: t[0])  # stable: pieces of one box keep their order
    return kept


# --------------------------------------------------------------------------- partition check
@dataclass(frozen=True)
class PartitionCheck:
    """Outcome of :func:`check_partition`.

    Attributes:
        gap: a point of the target covered by no box (``None``: covered).
        overlaps: index pairs of boxes whose intersection has positive
            measure inside the target (at most ``limit``).
    """

    gap: np.ndarray | None
    overlaps: tuple[tuple[int, int], ...]


def check_partition(
    target: Box, lo: np.ndarray, hi: np.ndarray, *, overlaps: bool = True, limit: int = 5, max_steps: int = 200_000
) -> PartitionCheck:
    """Do the closed boxes ``[lo_i, hi_i]`` cover ``target``, and which overlap in positive measure?

    Exact: only comparisons of the given coordinates.  The target is cut at
    box faces strictly inside it -- a face no box straddles if there is one
    (a split tree is then retraced in near-linear time), else the median face;
    a region that no face cuts is covered iff one box contains it, and then
    every other box meeting it in positive measure (positive width in all of
    the region's free sides) overlaps that one.  Overlaps are looked for only
    in targets of full measure dimension (a lower-dimensional target has no
    positive-measure overlaps of ``k``-dimensional boxes).

    Args:
        target: the box to cover.
        lo, hi: ``(n, d)`` corners of the covering boxes.
        overlaps: look for positive-measure overlaps.
        limit: most overlap pairs reported.
        max_steps: cap on regions visited.

    Raises:
        VolumeTooExpensive: more than ``max_steps`` regions would be visited.
    """
    lo = np.asarray(lo, dtype=np.float64).reshape(-1, target.dim)
    hi = np.asarray(hi, dtype=np.float64).reshape(-1, target.dim)
    idx = np.arange(lo.shape[0])
    found: list[tuple[int, int]] = []
    steps = [0]
    stack = [(target.lo.copy(), target.hi.copy(), idx)]
    while stack:
        a, b, ids = stack.pop()
        steps[0] += 1
        if steps[0] > max_steps:
            raise VolumeTooExpensive(f"partition check needs more than {max_steps} steps")
        L, H = lo[ids], hi[ids]
        # boxes meeting the region's relative interior (touching its boundary covers no interior point;
        # the union of closed boxes is closed, so covering the relative interior covers the region)
        free = b > a
        meet = np.all(np.where(free, (L < b) & (H > a), (L <= a) & (H >= b)), axis=1)
        ids, L, H = ids[meet], L[meet], H[meet]
        if ids.size == 0:
            return PartitionCheck(0.5 * (a + b), tuple(found))
        full = np.flatnonzero(np.all((L <= a) & (H >= b), axis=1))
        if full.size:  # covered; any other box meeting it in positive measure overlaps full[0]
            if overlaps and len(found) < limit and ids.size > 1:
                c = full[0]
                w = np.minimum(H, b) - np.maximum(L, a)
                pos = np.all(w[:, free] > 0, axis=1)
                pos[c] = False
                for o in np.flatnonzero(pos):
                    pair = (int(min(ids[c], ids[o])), int(max(ids[c], ids[o])))
                    if pair not in found:
                        found.append(pair)
                    if len(found) >= limit:
                        break
            continue
        cut = _choose_cut(a, b, L, H, ((L > a) & (L < b), (H > a) & (H < b)))
        if cut is None:  # no face cuts the region and no box contains it: its centre is uncovered
            return PartitionCheck(0.5 * (a + b), tuple(found))
        j, t = cut
        b1 = b.copy()
        b1[j] = t
        a2 = a.copy()
        a2[j] = t
        stack.append((a2, b, ids))
        stack.append((a, b1, ids))
    return PartitionCheck(None, tuple(found))


def _choose_cut(a, b, L, H, inside) -> tuple[int, float] | None:
    """A face strictly inside ``[a, b]``: one that no box straddles and that balances, else the median."""
    in_lo, in_hi = inside
    best = None  # (imbalance, j, t)
    fallback = None  # (n faces, j, t)
    n = L.shape[0]
    for j in np.flatnonzero(np.any(in_lo | in_hi, axis=0)):
        faces = np.unique(np.concatenate([L[in_lo[:, j], j], H[in_hi[:, j], j]]))
        # t is straddled iff some box has L < t < H
        order = np.argsort(L[:, j], kind="stable")
        Ls, Hs = L[order, j], H[order, j]
        pmax = np.maximum.accumulate(Hs)
        k = np.searchsorted(Ls, faces, side="left")  # boxes with L < t
        reach = np.where(k > 0, pmax[np.maximum(k - 1, 0)], -np.inf)
        clean = reach <= faces
        if np.any(clean):
            ts = faces[clean]
            n_left = np.searchsorted(np.sort(H[:, j]), ts, side="right")  # boxes ending at or before t
            imb = np.abs(2 * n_left - n)
            m = int(np.argmin(imb))
            if best is None or imb[m] < best[0]:
                best = (int(imb[m]), int(j), float(ts[m]))
        if fallback is None or faces.size > fallback[0]:
            fallback = (faces.size, int(j), float(faces[faces.size // 2]))
    if best is not None:
        return best[1], best[2]
    if fallback is not None:
        return fallback[1], fallback[2]
    return None
