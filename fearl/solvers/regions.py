"""Linear-region walk: a falsifier that solves one LP per activation pattern (never a proof).

Fixing the on/off pattern of every ReLU makes the network affine, so over the
set of inputs with that pattern (a polytope: one linear inequality per hidden
neuron, intersected with the query box) the most unsafe point is the optimum
of one small LP::

    min t   s.t.   A_k (Y x + y0) - b_k <= t,   sign constraints of the pattern,   lo <= x <= hi

(``A_k y <= b_k`` the unsafe polytope, ``Y x + y0`` the network on the
pattern's region).  ``t <= 0`` there means the region holds an unsafe point.
Where it does not, the walk steps just past the LP's optimum, out of the
region through the face it stopped at, and solves the next region's LP.

Why: a thin violation (a few 1e-3 deep, in a corner of a wide context box)
defeats sampling and sign-gradient descent, whose steps overshoot it, while
the region LPs go straight to each region's best vertex.  On the generated
``bench_fearl_hard.py`` heads ("thin" queries over the whole context box) a
walk from the PGD attack's best points found the violations that took the
input-splitting search 7-8 s in 2-5 LPs (10-20 ms).

Soundness: nothing here is trusted.  The LP optima are candidates only; the
caller scores them with :func:`fearl.solvers.margin.scores` and reports a
violation only for a point whose canonical float64 replay is unsafe
(:func:`fearl.solvers.margin.first_replayed`).  An LP that HiGHS fails to
solve ends that walker; a missed violation costs time, never a verdict.
Deterministic: no randomness; the same starts give the same points.
"""

from __future__ import annotations

import time

import numpy as np

from fearl.nn.network import Network
from fearl.solvers.margin import scores

#: Relative length of the step past an LP optimum (of the query box's diagonal).
STEP = 1e-3

#: Largest region LP walked (hidden neurons x (inputs + 1) coefficients, dense): an LP of a wide
#: image network (thousands of neurons x 784 inputs) would cost more than the search it helps.
MAX_ENTRIES = 1 << 18


def pattern(net: Network, x: np.ndarray) -> list[np.ndarray]:
    """On/off pattern of every hidden ReLU at ``x`` ``(n_in,)``: one bool array per hidden layer."""
    out, h = [], np.asarray(x, dtype=np.float64)
    for w, b in zip(net.weights[:-1], net.biases[:-1]):
        z = w @ h + b
        out.append(z > 0.0)
        h = np.maximum(z, 0.0)
    return out


def _key(pat: list[np.ndarray]) -> bytes:
    return b"".join(np.packbits(p).tobytes() for p in pat)


def _affine(net: Network, pat: list[np.ndarray]):
    """Pre-activations as affine maps of the input on the pattern's region: ``[(G_k, g_k)]`` per layer."""
    G, g = np.eye(net.input_dim), np.zeros(net.input_dim)
    out = []
    for k, (w, b) in enumerate(zip(net.weights, net.biases)):
        Z, z0 = w @ G, w @ g + b
        out.append((Z, z0))
        if k < net.n_layers - 1:
            on = pat[k].astype(np.float64)
            G, g = Z * on[:, None], z0 * on
    return out


class RegionWalk:
    """Walkers over the linear regions of ``net`` inside the box ``[lo, hi]``, LP by LP.

    Args:
        net: the network.
        lo, hi: the query box ``(n_in,)``.
        A, b, sl: the stacked unsafe polytopes (:func:`fearl.solvers.bounds.unsafe_rows`).
        max_lps: LPs allowed over the object's life (all walkers together; 0
            for a network whose region LPs would exceed :data:`MAX_ENTRIES`).
        patience: a walker stops after this many regions in a row without a
            lower LP optimum.

    Use :meth:`offer` to give start points (the best-scored points of a
    sampling or PGD pass) and :meth:`run` to spend LPs on them.
    """

    def __init__(self, net: Network, lo, hi, A, b, sl, *, max_lps: int = 64, patience: int = 3):
        self.net, self.A, self.b, self.sl = net, A, b, sl
        self.lo, self.hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
        self.max_lps, self.patience = int(max_lps), int(patience)
        if sum(net.hidden_sizes) * (net.input_dim + 1) > MAX_ENTRIES:
            self.max_lps = 0  # too large to walk (MAX_ENTRIES)
        self.lps = 0
        self.seconds = 0.0
        self._seen: set[bytes] = set()
        self._pool: list[tuple[float, int, np.ndarray]] = []  # (score, order, point): starts not walked yet
        self._order = 0
        self._walker = None  # (x, its pattern, polytope, best t, regions without improvement)
        self._diag = float(np.linalg.norm(self.hi - self.lo))
        self._h = None

    @property
    def spent(self) -> bool:
        """No LP left to spend."""
        return self.lps >= self.max_lps

    def offer(self, X: np.ndarray, S: np.ndarray, k: int = 2) -> None:
        """Keep the ``k`` best-scored points of ``X`` (scores ``S``) as future starts."""
        if X.shape[0] == 0 or self.spent:
            return
        for i in np.argsort(S, kind="stable")[:k]:
            self._pool.append((float(S[i]), self._order, np.array(X[i], dtype=np.float64)))
            self._order += 1
        self._pool.sort(key=lambda e: (e[0], e[1]))
        del self._pool[16:]

    def run(self, lps: int, deadline: float | None = None) -> np.ndarray:
        """Solve up to ``lps`` more region LPs; returns the LP optima found unsafe.

        Stops at the first unsafe point, at ``deadline`` (absolute
        ``time.perf_counter()``), or when no start is left.  The returned points
        ``(P, n_in)`` have a BLAS score ``<= 0``: candidates for the caller's
        replay, nothing more.  Empty when none was found.
        """
        t0 = time.perf_counter()
        found: list[np.ndarray] = []
        stop = min(self.max_lps, self.lps + int(lps))
        while self.lps < stop and (self._walker is not None or self._pool):
            if deadline is not None and time.perf_counter() >= deadline:
                break
            if self._walker is None:
                _, _, x = self._pool.pop(0)
                self._walker = (x, pattern(self.net, x), None, np.inf, 0)
            x = self._step()
            if x is not None:
                found.append(x)
                break
        self.seconds += time.perf_counter() - t0
        return np.array(found).reshape(-1, self.lo.size)

    # ------------------------------------------------------------------ one region
    def _step(self) -> np.ndarray | None:
        x, pat, poly, best_t, stale = self._walker
        key = _key(pat)
        if key in self._seen:
            self._walker = None
            return None
        self._seen.add(key)
        if poly is None:
            poly = self._closest_polytope(x)
            if poly is None:
                self._walker = None
                return None
        self.lps += 1
        xs, t = self._solve(pat, poly)
        if xs is None:
            self._walker = None
            return None
        s, _ = scores(self.net, xs[None], self.A, self.b, self.sl)
        if s[0] <= 0.0:
            self._walker = None
            return xs
        stale = 0 if t < best_t - 1e-12 * (1.0 + abs(best_t)) else stale + 1
        if stale >= self.patience:
            self._walker = None
            return None
        nxt = self._past(x, xs, key)
        self._walker = None if nxt is None else (*nxt, poly, min(best_t, t), stale)
        return None

    def _closest_polytope(self, x: np.ndarray) -> int | None:
        """The polytope ``x`` is least far from (:func:`scores`' minimising one); ``None`` if it has no rows."""
        _, row = scores(self.net, x[None], self.A, self.b, self.sl)
        return next((k for k, s in enumerate(self.sl) if s.start <= row[0] < s.stop), None)

    def _past(self, x: np.ndarray, xs: np.ndarray, key: bytes):
        """``(point, its pattern)`` just past ``xs``, going on from ``x``, in another region (or ``None``)."""
        d = xs - x
        n = float(np.linalg.norm(d))
        if not n > 0.0:
            return None
        d /= n
        step = STEP * self._diag
        for _ in range(4):  # grow the step until the point leaves the region (or give up)
            y = np.clip(xs + step * d, self.lo, self.hi)
            pat = pattern(self.net, y)
            if _key(pat) != key:
                return y, pat
            step *= 4.0
        return None

    def _solve(self, pat, poly: int):
        """The region LP (module docstring): ``(x*, t*)``, or ``(None, None)`` if HiGHS did not solve it."""
        import highspy

        from fearl.solvers.encoding import new_highs, pass_dense_lp

        net, n = self.net, self.net.input_dim
        maps = _affine(net, pat)
        rows, rup = [], []
        for k in range(net.n_layers - 1):
            Z, z0 = maps[k]
            sgn = np.where(pat[k], -1.0, 1.0)  # on: -z <= 0; off: z <= 0
            rows.append(np.hstack([sgn[:, None] * Z, np.zeros((Z.shape[0], 1))]))
            rup.append(-sgn * z0)
        Y, y0 = maps[-1]
        s = self.sl[poly]
        Ak = self.A[s]
        rows.append(np.hstack([Ak @ Y, -np.ones((Ak.shape[0], 1))]))
        rup.append(self.b[s] - Ak @ y0)
        M = np.vstack(rows)
        ub = np.concatenate(rup)
        if not (np.all(np.isfinite(M)) and np.all(np.isfinite(ub))):
            return None, None
        cost = np.zeros(n + 1)
        cost[-1] = 1.0
        if self._h is None:
            self._h = new_highs()
            self._h.setOptionValue("output_flag", False)
            self._h.setOptionValue("threads", 1)
            self._h.setOptionValue("presolve", "off")  # a small dense LP: presolve cost 0.3-1 ms of 0.6-2.4
        h = self._h
        pass_dense_lp(h, cost, np.append(self.lo, -np.inf), np.append(self.hi, np.inf), np.full(ub.size, -np.inf), ub, M)
        h.run()
        if h.getModelStatus() != highspy.HighsModelStatus.kOptimal:
            return None, None
        v = np.asarray(h.getSolution().col_value, dtype=np.float64)
        return np.clip(v[:n], self.lo, self.hi), float(v[n])
