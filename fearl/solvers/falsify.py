"""Falsifier: search for a replayed counterexample (never a proof of anything).

Candidates are the box centre, box corners, uniform samples, samples on the
box's faces (:func:`face_samples`), then a
projected sign-gradient attack (PGD) on the margin of the *most violated*
unsafe polytope.  The margin of polytope ``k`` at ``x`` is
``max_i (A_k,i f(x) - b_k,i)`` (``<= 0``: ``f(x)`` is inside, i.e. unsafe);
the net is piecewise linear so its gradient is one backward matrix pass per
point.  Everything is batched numpy (margin, gradient and PGD live in
:mod:`fearl.solvers.margin`, shared with the for-all-z decisions: BLAS
screening, sign-exact against the canonical forward); only witnesses that pass
:func:`fearl.solvers.replay.replay` are returned.
"""

from __future__ import annotations

import numpy as np

from fearl.nn.network import Network
from fearl.result import Counterexample
from fearl.solvers.margin import first_replayed, gradients, pgd, scores
from fearl.solvers.query import Query

__all__ = ["face_samples", "falsify", "gradients", "pgd", "scores"]

#: Default chance, per coordinate, that a face sample puts it on the box's lower or upper face.
FACE_PIN = 0.4


def _stack(query_or_unsafe):
    from fearl.solvers.bounds import unsafe_rows

    unsafe = getattr(query_or_unsafe, "unsafe", query_or_unsafe)
    return unsafe_rows(unsafe)


def face_samples(lo: np.ndarray, hi: np.ndarray, n: int, rng: np.random.Generator, pin: float = FACE_PIN) -> np.ndarray:
    """``n`` points of the box ``[lo, hi]`` (``(n_in,)`` or per point ``(n, n_in)``) on random faces.

    Each coordinate is, with probability ``pin``, put on its lower or upper
    bound (even odds), else drawn uniformly.  A piecewise-linear margin takes
    its minimum over each linear region at a vertex of the region, and thin
    violations of ReLU networks sit on the box's faces far more often than
    inside: on ACAS Xu 1_9 prop 7, 1 in 3.5 M uniform points violates and 1 in
    1,400 of these (``pin = 0.4``); the box's corners (every coordinate on a
    face) hold none.
    """
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    d = lo.shape[-1]
    u = rng.random((n, d))
    on = rng.random((n, d)) < pin
    u = np.where(on, (rng.random((n, d)) < 0.5).astype(np.float64), u)
    return np.clip(lo + u * (hi - lo), lo, hi)


def _corners(lo: np.ndarray, hi: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    n = lo.size
    if k <= 0:
        return np.zeros((0, n))
    if n <= 12 and 2**n <= k:
        bits = ((np.arange(2**n)[:, None] >> np.arange(n)) & 1).astype(bool)
    else:
        bits = rng.random((k, n)) < 0.5
    return np.where(bits, hi, lo)


def falsify(
    net: Network,
    query: Query,
    *,
    rng: np.random.Generator,
    n_samples: int = 256,
    pgd_steps: int = 30,
    batch: int = 4096,
    max_corners: int = 64,
    pgd_starts: int = 16,
    face_pin: float = FACE_PIN,
    config=None,
    stop=None,
    offer=None,
) -> Counterexample | None:
    """Look for an input of ``query.box`` whose output is unsafe.

    Args:
        net: the network.
        query: box and unsafe set.
        rng: randomness (same generator state, same result).
        n_samples: uniform samples.
        pgd_steps: PGD steps from the ``pgd_starts`` best candidates.
        batch: points evaluated per vectorised batch.
        max_corners: random corners (all corners when ``2**n_in <= max_corners``).
        pgd_starts: number of PGD starting points.
        face_pin: ``n_samples`` more points on the box's faces, each coordinate on
            a face with this chance (:func:`face_samples`; 0: none).
        config: a :class:`fearl.solvers.configs.FalsifyConfig` (or mapping);
            when given, its values replace the keyword arguments above.
        stop: optional callable, checked between PGD steps: true ends the
            search early (another engine has answered).
        offer: optional callable ``offer(X, S)``, given the scored candidates
            and the PGD attack's end points when no witness was found among
            them (e.g. :meth:`fearl.solvers.regions.RegionWalk.offer`: starts
            for a later stage).

    Returns:
        A replayed :class:`~fearl.result.Counterexample`, or ``None`` (which
        proves nothing).
    """
    from fearl.solvers.bounds import single_blas

    if config is not None:
        from fearl.solvers.configs import FalsifyConfig, resolve

        c = resolve(FalsifyConfig, config, "falsify")
        n_samples, pgd_steps, batch, max_corners, pgd_starts = c.n_samples, c.pgd_steps, c.batch, c.max_corners, c.pgd_starts
        face_pin = c.face_pin
    with single_blas():
        return _falsify(net, query, rng, n_samples, pgd_steps, batch, max_corners, pgd_starts, stop, face_pin, offer)


def _falsify(net, query, rng, n_samples, pgd_steps, batch, max_corners, pgd_starts, stop=None, face_pin=FACE_PIN,
              offer=None):
    box = query.box
    lo, hi = box.lo, box.hi
    if box.is_empty or not query.polytopes:
        return None
    A, b, sl = _stack(query)
    cands = [0.5 * (lo + hi)[None], _corners(lo, hi, max_corners, rng)]
    if n_samples > 0:
        cands.append(lo + rng.random((n_samples, lo.size)) * (hi - lo))
        if face_pin > 0:
            cands.append(face_samples(lo, hi, n_samples, rng, face_pin))
    X = np.vstack(cands)
    S = np.concatenate([scores(net, X[i : i + batch], A, b, sl)[0] for i in range(0, X.shape[0], batch)])
    cex = first_replayed(net, query, X, S)
    if cex is None and offer is not None:
        offer(X, S)
    if cex is not None or pgd_steps <= 0 or pgd_starts <= 0:
        return cex
    start = X[np.argsort(S, kind="stable")[:pgd_starts]]
    # one witness is enough: stop at the first unsafe score; if none of those replays, run every step
    Xp = pgd(net, start, lo, hi, A, b, sl, pgd_steps, stop=stop, until_unsafe=True)
    Sp, _ = scores(net, Xp, A, b, sl)
    cex = first_replayed(net, query, Xp, Sp)
    if cex is None and Sp.min() < 0.0:
        Xp = pgd(net, start, lo, hi, A, b, sl, pgd_steps, stop=stop)
        Sp, _ = scores(net, Xp, A, b, sl)
        cex = first_replayed(net, query, Xp, Sp)
    if cex is None and offer is not None:
        offer(Xp, Sp)
    return cex
