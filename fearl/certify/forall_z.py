"""Deciding many sampled sensor points ``s`` FOR ALL contexts ``z`` at once.

A sensor point ``s`` is *forall-z safe* when no ``z`` in the context box ``Z``
makes ``f([s; z])`` unsafe.  Sampling ``z`` together with ``s`` does not decide
this (the "forall-z trap", docs/eprove.md); here each point is decided over the
degenerate box ``{s} x Z`` in three batched stages:

1. sound bounds (CROWN, :func:`fearl.solvers.bounds.prove_safe`) over all
   ``{s} x Z`` boxes of a batch in one call -> *safe* (proved);
2. a batched falsifier over ``z`` (box corners, uniform ``z``, and projected
   sign-gradient descent on the unsafe margin) -> *unsafe* with a concrete
   ``z`` whose float64 output is in the unsafe set;
3. batched splitting of ``Z`` for all open points together (each round one
   bounds call over all items of all points; :func:`split_z_prove`);
4. optionally the exact backend (:func:`fearl.solvers.bab.decide`) on the few
   points left, with a per-point time limit -> safe / unsafe / *open*.

Outputs are masks over the batch; polarity is in the names (``safe`` =
proved forall-z safe, ``unsafe`` = a violating ``z`` was found).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from fearl.box import Box
from fearl.nn.network import Network
from fearl.solvers.margin import margin_and_grad, unsafe_margin
from fearl.spec.property import UnsafeSet


@dataclass
class PointVerdicts:
    """Per-point outcome of :func:`decide_points` (``B`` points).

    Attributes:
        safe: ``(B,)`` bool, proved safe for every z (bounds or exact).
        unsafe: ``(B,)`` bool, a violating z was found (``z[i]`` holds it).
        z: ``(B, d_c)`` float64, the violating z where ``unsafe``.
        counts: how many points each stage decided.
    """

    safe: np.ndarray
    unsafe: np.ndarray
    z: np.ndarray
    counts: dict = field(default_factory=dict)

    @property
    def open(self) -> np.ndarray:
        return ~(self.safe | self.unsafe)


# --------------------------------------------------------------------------- margins
# One implementation of the margin and its gradient: fearl.solvers.margin
# (unsafe_margin is re-exported here for the certification modules).
__all__ = ["PointVerdicts", "decide_points", "falsify_boxes", "falsify_points", "joint_points_safe",
           "prove_all_unsafe", "prove_points", "split_z_prove", "unsafe_margin"]


def _margin_and_grad(net: Network, x: np.ndarray, unsafe: UnsafeSet) -> tuple[np.ndarray, np.ndarray]:
    """Unsafe margin and its (sub)gradient w.r.t. the inputs, batched (``(B,)``, ``(B, n_in)``)."""
    from fearl.solvers.bounds import unsafe_rows

    A, b, sl = unsafe_rows(unsafe)
    return margin_and_grad(net, x, A, b, sl)


# --------------------------------------------------------------------------- stages
def prove_points(net: Network, s: np.ndarray, z_box: Box, unsafe: UnsafeSet, *, method: str = "crown") -> np.ndarray:
    """``(B,)`` True where sound bounds prove ``{s_i} x Z`` safe (one batched call)."""
    from fearl.solvers.bounds import prove_safe

    B = s.shape[0]
    if B == 0:
        return np.zeros(0, dtype=bool)
    lo = np.concatenate([s, np.broadcast_to(z_box.lo, (B, z_box.dim))], axis=1)
    hi = np.concatenate([s, np.broadcast_to(z_box.hi, (B, z_box.dim))], axis=1)
    return np.asarray(prove_safe(net, lo, hi, unsafe, method=method), dtype=bool)


def split_z_prove(
    net: Network,
    s: np.ndarray,
    z_box: Box,
    unsafe: UnsafeSet,
    *,
    rounds: int = 6,
    max_items: int = 200_000,
    deadline: float | None = None,
    s_hi: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Batched input splitting over ``z`` for many points (or sensor boxes) at once (sound, incomplete).

    Each point starts with one item ``{s_i} x Z`` (with ``s_hi``: the box
    ``[s_i, s_hi_i] x Z``); every round halves every open item along the
    ``z`` side with the largest first-layer sensitivity
    ``sum_k |W1[k, j]| * width_j``, bounds all items of all points in ONE
    ``prove_safe`` call, drops proved items, and checks each open item's
    centre (a concrete violation makes the point unsafe and drops its items).

    Returns:
        ``(safe (B,), unsafe (B,), z (B, d_c))``: proved safe for all z (every
        item proved), or a violating ``z`` found at an item centre (at the
        sensor box's centre when ``s_hi`` is given).
    """
    from fearl.solvers.bounds import prove_safe

    B, d_s = s.shape
    d_c = z_box.dim
    s_lo = s
    s_hi = s if s_hi is None else np.asarray(s_hi, dtype=np.float64)
    s_c = 0.5 * (s_lo + s_hi)
    safe = np.zeros(B, dtype=bool)
    bad = np.zeros(B, dtype=bool)
    zw = np.zeros((B, d_c))
    if B == 0 or d_c == 0:
        return safe, bad, zw
    col = np.abs(net.weights[0][:, d_s:]).sum(axis=0)  # (d_c,) first-layer sensitivity per z side
    P = np.arange(B)
    zlo = np.broadcast_to(z_box.lo, (B, d_c)).copy()
    zhi = np.broadcast_to(z_box.hi, (B, d_c)).copy()
    for _ in range(rounds):
        if deadline is not None and time.perf_counter() >= deadline:
            break
        # split every open item along its most sensitive side
        idx = np.arange(len(P))
        j = np.argmax(col[None, :] * (zhi - zlo), axis=1)
        mid = 0.5 * (zlo[idx, j] + zhi[idx, j])
        hi_left = zhi.copy()
        hi_left[idx, j] = mid
        lo_right = zlo.copy()
        lo_right[idx, j] = mid
        P = np.concatenate([P, P])
        zlo = np.concatenate([zlo, lo_right])
        zhi = np.concatenate([hi_left, zhi])
        if len(P) > max_items:
            break
        lo = np.concatenate([s_lo[P], zlo], axis=1)
        hi = np.concatenate([s_hi[P], zhi], axis=1)
        proved = np.asarray(prove_safe(net, lo, hi, unsafe, method="crown"), dtype=bool)
        zc = 0.5 * (zlo + zhi)
        m = unsafe_margin(net, np.concatenate([s_c[P], zc], axis=1), unsafe)
        hit = (m <= 0) & ~proved
        if np.any(hit):
            hp = P[hit]
            bad[hp] = True
            zw[hp] = zc[hit]
        keep = ~proved & ~bad[P]
        # a point is safe once none of its items is left open
        left = np.zeros(B, dtype=bool)
        left[P[keep]] = True
        newly = ~left & ~bad & ~safe
        newly_pts = np.zeros(B, dtype=bool)
        newly_pts[np.unique(P)] = True
        safe |= newly & newly_pts
        P, zlo, zhi = P[keep], zlo[keep], zhi[keep]
        if len(P) == 0:
            break
    return safe, bad, zw


def falsify_points(
    net: Network,
    s: np.ndarray,
    z_box: Box,
    unsafe: UnsafeSet,
    *,
    rng: np.random.Generator,
    n_random: int = 8,
    pgd_steps: int = 8,
) -> tuple[np.ndarray, np.ndarray]:
    """Search, for every ``s_i``, a ``z`` in ``Z`` with ``f([s_i; z])`` unsafe.

    Starts: the centre of ``Z``, ``n_random`` points (half random corners of
    ``Z``, half uniform), then ``pgd_steps`` sign-gradient steps on the unsafe
    margin from the best start of each point, with a shrinking step.

    Returns:
        ``(found (B,), z (B, d_c))``; ``found[i]`` means ``z[i]`` is
        violating in float64 (the caller replays it into a Counterexample).
    """
    B, d_s = s.shape
    d_c = z_box.dim
    zs_lo, zs_hi = z_box.lo, z_box.hi
    found = np.zeros(B, dtype=bool)
    best_z = np.broadcast_to((zs_lo + zs_hi) / 2, (B, d_c)).copy()
    if B == 0:
        return found, best_z
    best_m = unsafe_margin(net, np.concatenate([s, best_z], axis=1), unsafe)
    R = n_random
    if R and d_c:
        n_corner = R // 2
        u = rng.random((B, R, d_c))
        if n_corner:
            u[:, :n_corner] = (u[:, :n_corner] < 0.5).astype(np.float64)
        zc = zs_lo + u * (zs_hi - zs_lo)
        xs = np.concatenate([np.repeat(s, R, axis=0), zc.reshape(B * R, d_c)], axis=1)
        m = unsafe_margin(net, xs, unsafe).reshape(B, R)
        j = np.argmin(m, axis=1)
        mj = m[np.arange(B), j]
        better = mj < best_m
        best_m = np.where(better, mj, best_m)
        best_z[better] = zc[np.arange(B), j][better]
    found = best_m <= 0
    width = zs_hi - zs_lo
    if pgd_steps and d_c and np.any(~found) and np.any(width > 0):
        idx = np.flatnonzero(~found)
        z = best_z[idx].copy()
        ss = s[idx]
        step0 = 0.25 * width
        for t in range(pgd_steps):
            x = np.concatenate([ss, z], axis=1)
            m, g = _margin_and_grad(net, x, unsafe)
            hit = m <= 0
            if np.any(hit):
                k = idx[hit]
                take = hit & (m < best_m[idx])
                best_m[idx[take]] = m[take]
                best_z[idx[take]] = z[take]
                found[k] = True
            live = ~hit
            if not np.any(live):
                break
            idx, z, ss, g = idx[live], z[live], ss[live], g[live]
            step = step0 * (1.0 - t / pgd_steps)
            z = np.clip(z - step * np.sign(g[:, d_s:]), zs_lo, zs_hi)
        if len(idx):
            m = unsafe_margin(net, np.concatenate([ss, z], axis=1), unsafe)
            hit = m <= 0
            best_z[idx[hit]] = z[hit]
            found[idx[hit]] = True
    return found, best_z


def decide_points(
    net: Network,
    s: np.ndarray,
    z_box: Box,
    unsafe: UnsafeSet,
    *,
    rng: np.random.Generator,
    n_random: int = 8,
    pgd_steps: int = 8,
    exact: bool = True,
    point_timeout: float = 0.5,
    deadline: float | None = None,
    seed: int = 0,
    exact_mask: np.ndarray | None = None,
    prove: bool = True,
    z_rounds: int = 0,
) -> PointVerdicts:
    """Decide every row of ``s`` (shape ``(B, d_s)``) for all z in ``z_box``.

    Args:
        exact: run the exact backend on points bounds and falsifier leave open.
        exact_mask: ``(B,)`` bool, restrict the exact stage to these points
            (e.g. only boxes that are not refuted anyway).
        deadline: absolute ``time.perf_counter()`` limit; points not reached stay open.
        prove: run the bounds stage (off only for testing the other stages).
        z_rounds: rounds of batched z-splitting (:func:`split_z_prove`) on the
            points bounds and falsifier leave open, before the exact stage.
    """
    s = np.asarray(s, dtype=np.float64)
    B = s.shape[0]
    safe = prove_points(net, s, z_box, unsafe) if prove else np.zeros(B, dtype=bool)
    counts = {"points": B, "bounds": int(safe.sum()), "falsifier": 0, "exact": 0, "exact_calls": 0}
    unsafe_m = np.zeros(B, dtype=bool)
    zw = np.zeros((B, z_box.dim))
    rest = np.flatnonzero(~safe)
    if len(rest):
        f, z = falsify_points(net, s[rest], z_box, unsafe, rng=rng, n_random=n_random, pgd_steps=pgd_steps)
        unsafe_m[rest[f]] = True
        zw[rest[f]] = z[f]
        counts["falsifier"] = int(f.sum())
    if z_rounds:
        rest = np.flatnonzero(~(safe | unsafe_m))
        if len(rest):
            sf, bd, zb = split_z_prove(net, s[rest], z_box, unsafe, rounds=z_rounds, deadline=deadline)
            safe[rest[sf]] = True
            unsafe_m[rest[bd]] = True
            zw[rest[bd]] = zb[bd]
            counts["z_split"] = int(sf.sum() + bd.sum())
    if exact:
        todo = np.flatnonzero(~(safe | unsafe_m) & (exact_mask if exact_mask is not None else True))
        if len(todo):
            from fearl.certify.exact_box import decide_exactly
            from fearl.solvers.query import Query
            from fearl.result import Status

            for i in todo:
                now = time.perf_counter()
                if deadline is not None and now >= deadline:
                    break
                dl = now + point_timeout if deadline is None else min(deadline, now + point_timeout)
                q = Query(Box(s[i], s[i]).concat(z_box), unsafe, d_s=s.shape[1])
                r = decide_exactly(net, q, deadline=dl, seed=seed)
                counts["exact_calls"] += 1
                if r.status is Status.HOLDS:
                    safe[i] = True
                    counts["exact"] += 1
                elif r.status is Status.VIOLATED and r.counterexample is not None:
                    unsafe_m[i] = True
                    zw[i] = r.counterexample.z
                    counts["exact"] += 1
    return PointVerdicts(safe=safe, unsafe=unsafe_m, z=zw, counts=counts)


# --------------------------------------------------------------------------- whole boxes x Z
# (shared by fearl.certify.eprove and fearl.certify.enumerate)
def falsify_boxes(
    net: Network, lo: np.ndarray, hi: np.ndarray, unsafe, *, rng: np.random.Generator, n_samples: int, pgd_steps: int
) -> tuple[np.ndarray, np.ndarray]:
    """Batched search for an unsafe input in each full-input box ``(B, n_in)``.

    Returns ``(found (B,), x (B, n_in))``; ``found[i]``: ``x[i]`` is in box ``i``
    and its float64 output is unsafe (the caller replays it).
    """
    from fearl.solvers.bounds import unsafe_rows
    from fearl.solvers.falsify import pgd, scores

    B, n_in = lo.shape
    A, b, sl = unsafe_rows(unsafe)
    found = np.zeros(B, dtype=bool)
    best = 0.5 * (lo + hi)
    if B == 0:
        return found, best
    k = max(1, n_samples)
    u = rng.random((B, k, n_in))
    u[:, : k // 4] = np.round(u[:, : k // 4])  # some corners of the box
    X = (lo[:, None, :] + u * (hi - lo)[:, None, :]).reshape(B * k, n_in)
    X = np.vstack([best, X])
    S, _ = scores(net, X, A, b, sl)
    S0, S1 = S[:B], S[B:].reshape(B, k)
    j = np.argmin(S1, axis=1)
    s1 = S1[np.arange(B), j]
    x1 = X[B:].reshape(B, k, n_in)[np.arange(B), j]
    take = s1 < S0
    best = np.where(take[:, None], x1, best)
    sb = np.where(take, s1, S0)
    found = sb <= 0
    if pgd_steps and np.any(~found) and A.shape[0]:
        idx = np.flatnonzero(~found)
        Xp = pgd(net, best[idx], lo[idx], hi[idx], A, b, sl, pgd_steps)
        Sp, _ = scores(net, Xp, A, b, sl)
        hit = Sp <= 0
        best[idx[hit]] = Xp[hit]
        found[idx[hit]] = True
    return found, best


def prove_all_unsafe(net: Network, s_lo: np.ndarray, s_hi: np.ndarray, z: np.ndarray, unsafe) -> np.ndarray:
    """``(B,)`` True where EVERY ``s`` of sensor box ``i`` is unsafe at the fixed context ``z[i]``.

    Sound: some polytope ``A y <= b`` has every row's sound upper bound of
    ``A_r f(s, z_i) - b_r`` at most 0 over the box (ties count as unsafe).
    Such a refuted box is wholly unsafe: splitting it cannot certify anything.
    """
    from fearl.solvers.bounds import unsafe_rows, linear_lower_bounds

    A, b, sl = unsafe_rows(unsafe)
    B = s_lo.shape[0]
    if B == 0 or A.shape[0] == 0:
        return np.zeros(B, dtype=bool)
    lo = np.concatenate([s_lo, z], axis=1)
    hi = np.concatenate([s_hi, z], axis=1)
    lb = linear_lower_bounds(net, lo, hi, -A)  # lb of -A y  =>  A y <= -lb
    ok = (-lb - b) <= 0
    out = np.zeros(B, dtype=bool)
    for part in sl:
        if part.stop > part.start:
            out |= np.all(ok[:, part], axis=1)
    return out


def joint_points_safe(net: Network, x: np.ndarray, unsafe: UnsafeSet) -> np.ndarray:
    """``(B,)`` True where the sampled joint point ``x = [s; z]`` is safe (float64 evaluation only)."""
    return unsafe_margin(net, x, unsafe) > 0
