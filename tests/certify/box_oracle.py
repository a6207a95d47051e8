"""A brute-force, obviously-correct partition oracle for small box sets (tests only)."""

import itertools

import numpy as np

from fearl.box import Box


def _candidates(target: Box, boxes):
    """Per dim: every face inside the target and the midpoints between them (pinned dims: the value)."""
    out = []
    for j in range(target.dim):
        a, b = target.lo[j], target.hi[j]
        if a == b:
            out.append(([a], []))
            continue
        v = sorted({a, b} | {x for bx in boxes for x in (bx.lo[j], bx.hi[j]) if a < x < b})
        out.append((v, [(p + q) / 2 for p, q in zip(v, v[1:])]))
    return out


def partition_oracle(target: Box, boxes):
    """``(covered, pairs)``: does the union of closed ``boxes`` cover ``target``, and which index pairs
    overlap in positive measure inside it -- by testing every vertex, edge midpoint and cell centre of
    the grid of all faces (exact: every cell of that grid is inside or outside each box)."""
    cand = _candidates(target, boxes)
    pts = list(itertools.product(*[faces + mids for faces, mids in cand]))
    covered = all(any(bx.contains(np.array(p)) for bx in boxes) for p in pts)
    centres = list(itertools.product(*[mids if mids else faces for faces, mids in cand]))
    pairs = set()
    for c in centres:
        inn = [i for i, bx in enumerate(boxes) if bx.contains(np.array(c))]
        pairs |= {(i, j) for i, j in itertools.combinations(inn, 2)}
    return covered, pairs
