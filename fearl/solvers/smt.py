"""The z3 backend (``"z3"``): an independent, exact SMT encoding of a :class:`Query`.

It answers the same question as the MILP and branch-and-bound backends (is
there ``x`` in the box with ``f(x)`` in the *unsafe* set?) with nothing in
common with them but :class:`~fearl.nn.network.Network` and
:func:`~fearl.solvers.replay.replay`:

* every float64 weight, bias, box corner and polytope coefficient is turned into
  the **exact rational** it denotes (:class:`fractions.Fraction`), so z3 decides
  the real-arithmetic network with exactly the stored weights (no tolerances);
* ReLUs are ``If(p >= 0, p, 0)`` (or an explicit disjunction, see
  :class:`SmtConfig`), plus the valid cuts ``h >= 0, h >= p``;
* stable neurons can be pre-fixed with this module's own interval arithmetic
  (outward-rounded, see :func:`interval_bounds_outward`), *not* H3a's bounds code,
  so a bug there cannot hide here;
* before z3 runs, a few hundred seeded float64 samples are tried: a replayed hit
  is returned as VIOLATED at once (sampling can only refute, never prove).

Scope: this is a second opinion for small cases (a few dozen unstable ReLUs).
It is not the main engine: on ACAS Xu (300 ReLUs) it times out.

Semantics: ``HOLDS`` is exact for the real-arithmetic network with the stored
weights; float64 evaluation of the same network differs by rounding (ulps).  A
``sat`` model is converted to float64 and replayed through the network; if the
exact witness sits on the boundary and float64 rounding pushes it out, the query
is re-solved with the unsafe polytopes shrunk by ``robust_margin`` so the new
witness survives replay; if that fails too the answer is ``UNKNOWN`` (never
``VIOLATED`` without a successful replay).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from fractions import Fraction
from typing import Any, Mapping

import numpy as np

from fearl.config import from_mapping
from fearl.errors import ConfigError
from fearl.nn.network import Network
from fearl.result import EXACT, Result, Status
from fearl.solvers.query import Query
from fearl.solvers.replay import replay

NAME = "z3"


@dataclass(frozen=True)
class SmtConfig:
    """Options of the z3 backend.

    Attributes:
        timeout_s: per-query z3 limit in seconds (``None``: only the caller's
            deadline applies; the tighter of the two is used).
        relu_encoding: ``"ite"`` (``h = If(p >= 0, p, 0)``) or ``"disjunction"``
            (``(p >= 0 and h = p) or (p <= 0 and h = 0)``).
        fix_stable: pre-fix neurons whose (outward-rounded) interval bounds show
            them always active / inactive.
        robust_margin: when a ``sat`` witness fails float64 replay, re-solve
            with every unsafe row tightened by this amount (times the row's
            scale) so the witness is strictly inside; ``0`` disables the retry.
        max_unstable: refuse (``UNKNOWN``) queries with more unstable ReLUs than
            this, instead of letting z3 run until the deadline (``None``: no cap).
        presample: float64 points (box centre plus seeded uniform samples) tried
            before z3; a replayed hit is returned as ``VIOLATED`` without
            calling z3 (``0``: always ask z3).  It can only find witnesses, so a
            ``HOLDS`` still comes from z3 alone.
    """

    timeout_s: float | None = None
    relu_encoding: str = "disjunction"
    fix_stable: bool = True
    robust_margin: float = 1e-7
    max_unstable: int | None = None
    presample: int = 256

    def __post_init__(self) -> None:
        if self.relu_encoding not in ("ite", "disjunction"):
            raise ValueError(f"relu_encoding must be 'ite' or 'disjunction', got {self.relu_encoding!r}")
        if self.timeout_s is not None and not self.timeout_s > 0:
            raise ValueError(f"timeout_s must be > 0, got {self.timeout_s!r}")
        if not self.robust_margin >= 0:
            raise ValueError(f"robust_margin must be >= 0, got {self.robust_margin!r}")
        if self.presample < 0:
            raise ValueError(f"presample must be >= 0, got {self.presample!r}")
        if self.max_unstable is not None and self.max_unstable < 0:
            raise ValueError(f"max_unstable must be >= 0, got {self.max_unstable!r}")


def _resolve_config(config: SmtConfig | Mapping[str, Any] | None) -> SmtConfig:
    if config is None:
        return SmtConfig()
    if isinstance(config, SmtConfig):
        return config
    if isinstance(config, Mapping):
        return from_mapping(SmtConfig, config, where="z3")
    raise ConfigError(f"z3: config must be an SmtConfig or a mapping, got {type(config).__name__}")


# --- independent interval arithmetic --------------------------------------------
_EPS = np.finfo(np.float64).eps


def interval_bounds_outward(net: Network, lo, hi) -> list[tuple[np.ndarray, np.ndarray]]:
    """Pre-activation interval bounds per layer, rounded outward.

    Each affine layer is evaluated in the corner form (``W+ lo + W- hi + b``; no
    halving, which is inexact for subnormal corners) and then widened by the
    classical a-priori error bound of a float64 dot product
    (``gamma_{n+2} * (|W| |x| + |b|)`` with ``gamma_k = k u / (1 - k u)``) plus
    the underflow allowance ``2 tiny``, so the returned intervals contain the
    exact real values.

    Args:
        net: the network.
        lo, hi: input box corners, shape ``(n_in,)``.

    Returns:
        ``[(lo_k, hi_k), ...]`` per layer (hidden layers, then the output), each
        of shape ``(n_k,)``.
    """
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    out = []
    last = net.n_layers - 1
    for i, (w, b) in enumerate(zip(net.weights, net.biases)):
        # the corner form w+ lo + w- hi + b, not centre/radius: halving a subnormal corner ((lo + hi) / 2)
        # rounds with an absolute error of 2^-1075 that |W| (up to 1e100) turns into far more than the
        # relative slack below (a box [0, 5e-324], W = 1e20: a neuron active at hi was fixed inactive and
        # z3 answered HOLDS on a violated query); the products' own underflow is at most n 2^-1075 < tiny
        wp, wn = np.maximum(w, 0.0), np.minimum(w, 0.0)
        mag = np.abs(w) @ np.maximum(np.abs(lo), np.abs(hi)) + np.abs(b)
        n = w.shape[1] + 4  # dot product, bias and the final +/-
        u = _EPS / 2.0
        slack = (n * u / (1.0 - n * u)) * mag * 4.0 + 2.0 * np.finfo(np.float64).tiny
        pl = (wp @ lo + wn @ hi + b) - slack
        ph = (wp @ hi + wn @ lo + b) + slack
        out.append((pl, ph))
        if i < last:
            lo, hi = np.maximum(pl, 0.0), np.maximum(ph, 0.0)
    return out


# --- encoding ------------------------------------------------------------------------
def _q(z3, v: float, ctx):
    f = Fraction(float(v))
    if f.denominator == 1:
        return z3.RealVal(f.numerator, ctx)
    return z3.RealVal(f"{f.numerator}/{f.denominator}", ctx)


def _affine(z3, w: np.ndarray, b: np.ndarray, h: list, ctx) -> list:
    rows = []
    for j in range(w.shape[0]):
        terms = [_q(z3, w[j, k], ctx) * h[k] for k in range(w.shape[1]) if w[j, k] != 0.0 and h[k] is not None]
        if b[j] != 0.0 or not terms:
            terms.append(_q(z3, b[j], ctx))
        rows.append(terms[0] if len(terms) == 1 else z3.Sum(*terms))
    return rows


@dataclass
class _Encoding:
    solver: Any
    x: list
    y: list
    n_unstable: int


def _encode(z3, net: Network, query: Query, cfg: SmtConfig, ctx, seed: int) -> _Encoding:
    # the bare "smt" tactic (no preprocessing) was the fastest of SolverFor("QF_LRA"),
    # Solver() and Tactic("smt") on small random 2-layer nets
    s = z3.Tactic("smt", ctx=ctx).solver()
    s.set("random_seed", int(seed) % (2**31))
    box = query.box
    x = [z3.Real(f"x{i}", ctx) for i in range(box.dim)]
    for i, v in enumerate(x):
        s.add(v >= _q(z3, box.lo[i], ctx), v <= _q(z3, box.hi[i], ctx))
    bounds = interval_bounds_outward(net, box.lo, box.hi) if cfg.fix_stable else None
    h: list = list(x)
    n_unstable = 0
    last = net.n_layers - 1
    for li, (w, b) in enumerate(zip(net.weights, net.biases)):
        pre = _affine(z3, w, b, h, ctx)
        if li == last:
            h = pre
            break
        nxt: list = []
        zero = z3.RealVal(0, ctx)
        for j, p in enumerate(pre):
            if bounds is not None and bounds[li][0][j] >= 0.0:
                nxt.append(p)  # always active: h = p (as an expression)
                continue
            if bounds is not None and bounds[li][1][j] <= 0.0:
                nxt.append(None)  # always inactive: h = 0, dropped from the next sums
                continue
            n_unstable += 1
            v = z3.Real(f"h{li}_{j}", ctx)
            if cfg.relu_encoding == "ite":
                s.add(v == z3.If(p >= 0, p, zero))
            else:
                s.add(z3.Or(z3.And(p >= 0, v == p), z3.And(p <= 0, v == 0)))
            s.add(v >= 0, v >= p)  # valid cuts that help the LRA core
            if bounds is not None:
                s.add(v <= _q(z3, max(float(bounds[li][1][j]), 0.0), ctx))
            nxt.append(v)
        h = nxt
    y = [z3.Real(f"y{k}", ctx) for k in range(len(h))]
    for k, e in enumerate(h):
        s.add(y[k] == e)
    return _Encoding(s, x, y, n_unstable)


def _unsafe_formula(z3, query: Query, y: list, ctx, margin: float):
    """Disjunction over the unsafe polytopes of ``A y <= b - margin * scale``."""
    disj = []
    for p in query.polytopes:
        conj = []
        for i in range(p.A.shape[0]):
            row = p.A[i]
            scale = max(1.0, float(np.abs(row).sum()), abs(float(p.b[i])))
            terms = [_q(z3, row[k], ctx) * y[k] for k in range(row.shape[0]) if row[k] != 0.0]
            lhs = z3.Sum(*terms) if len(terms) > 1 else (terms[0] if terms else z3.RealVal(0, ctx))
            rhs = _q(z3, p.b[i], ctx)
            if margin > 0.0:
                rhs = rhs - _q(z3, margin * scale, ctx)
            conj.append(lhs <= rhs)
        disj.append(z3.And(*conj) if conj else z3.BoolVal(True, ctx))
    return z3.Or(*disj) if len(disj) > 1 else disj[0]


def _witness(model, x: list) -> np.ndarray:
    vals = []
    for v in x:
        r = model.eval(v, model_completion=True)
        vals.append(float(Fraction(r.numerator_as_long(), r.denominator_as_long())))
    return np.asarray(vals, dtype=np.float64)


def decide(
    net: Network,
    query: Query,
    *,
    config: SmtConfig | Mapping[str, Any] | None = None,
    deadline: float | None = None,
    seed: int = 0,
) -> Result:
    """Decide ``query`` exactly with z3.

    Args:
        net: the network (``n_in`` inputs, ``n_out`` outputs).
        query: input box (dim ``n_in``) and *unsafe* output set.
        config: :class:`SmtConfig` or a mapping of its fields.
        deadline: absolute ``time.perf_counter()`` limit; ``TIMEOUT`` when hit.
        seed: z3 ``random_seed`` (z3 is deterministic for a fixed seed).

    Returns:
        ``HOLDS`` (guarantee EXACT: no input of the box reaches the unsafe set),
        ``VIOLATED`` with a float64-replayed counterexample, ``UNKNOWN``,
        ``TIMEOUT`` or ``ERROR`` (any exception, with the reason).
    """
    t0 = time.perf_counter()
    stats: dict[str, Any] = {}

    def done(status: Status, **kw) -> Result:
        return Result(status, backend=NAME, name=query.name, seconds=time.perf_counter() - t0, seed=seed,
                      stats=stats, **kw)

    try:
        cfg = _resolve_config(config)
    except ConfigError as exc:
        return done(Status.ERROR, reason=str(exc))
    try:
        import z3

        if not query.polytopes:
            return done(Status.HOLDS, guarantee=EXACT, reason="empty unsafe set")
        if query.box.is_empty:
            return done(Status.HOLDS, guarantee=EXACT, reason="empty input box")
        if query.box.dim != net.input_dim or query.unsafe.n_outputs != net.output_dim:
            return done(Status.ERROR, reason=(
                f"query is for {query.box.dim} inputs / {query.unsafe.n_outputs} outputs, "
                f"network has {net.input_dim} / {net.output_dim}"))
        if deadline is not None and time.perf_counter() >= deadline:
            return done(Status.TIMEOUT, reason="deadline already passed")
        from fearl.solvers.numerics import check_query

        why = check_query(net, query)
        if why is not None:  # the encoding itself is rational, but its float64 pre-fixing and replay are not
            return done(Status.UNKNOWN, reason=f"numeric range: {why}")
        if cfg.presample > 0:
            cex = _presample(net, query, cfg.presample, seed)
            if cex is not None:
                stats["witness_from"] = "sampling"
                return done(Status.VIOLATED, counterexample=cex)
        ctx = z3.Context()
        enc = _encode(z3, net, query, cfg, ctx, seed)
        stats["unstable_relus"] = enc.n_unstable
        stats["relus"] = int(sum(net.hidden_sizes))
        if cfg.max_unstable is not None and enc.n_unstable > cfg.max_unstable:
            return done(Status.UNKNOWN, reason=(
                f"{enc.n_unstable} unstable ReLUs exceed max_unstable={cfg.max_unstable}"))
        stats["t_encode"] = round(time.perf_counter() - t0, 6)

        margins = [0.0] + ([cfg.robust_margin] if cfg.robust_margin > 0 else [])
        last_reason = ""
        for attempt, margin in enumerate(margins):
            limit = _time_left(cfg, deadline)
            if limit is not None and limit <= 0:
                return done(Status.TIMEOUT, reason="deadline reached before z3 finished")
            s = enc.solver
            s.push()
            s.add(_unsafe_formula(z3, query, enc.y, ctx, margin))
            t_check = time.perf_counter()
            ans = _check(s, ctx, limit)
            t_check = time.perf_counter() - t_check
            stats["checks"] = attempt + 1
            if ans == z3.unsat:
                s.pop()
                if attempt == 0:
                    return done(Status.HOLDS, guarantee=EXACT)
                # exact witness exists only on the boundary and float64 rounding pushes it out
                return done(Status.UNKNOWN, reason=(
                    f"z3 found an exact boundary witness that fails float64 replay ({last_reason}); "
                    f"no witness with margin {margin:g}"))
            if ans == z3.unknown:
                why = s.reason_unknown()
                s.pop()
                if "keyboard" in why:  # z3 catches Ctrl-C inside check(): stop the whole run, as Python would
                    raise KeyboardInterrupt(f"z3: {why}")
                # z3 says "timeout", "canceled" or "interrupted" depending on which limit fired first
                if why in ("timeout", "canceled", "interrupted") or (limit is not None and t_check >= 0.99 * limit):
                    return done(Status.TIMEOUT, reason=f"z3: {why}")
                return done(Status.UNKNOWN, reason=f"z3 returned unknown: {why}")
            xw = _witness(s.model(), enc.x)
            s.pop()
            cex, last_reason = replay(net, query, xw)
            if cex is not None:
                stats["witness_from"] = "z3"
                stats["witness_margin_retry"] = attempt > 0
                return done(Status.VIOLATED, counterexample=cex)
        return done(Status.UNKNOWN, reason=f"z3 witness failed float64 replay: {last_reason}")
    except Exception as exc:  # a backend failure is ERROR, never HOLDS
        return done(Status.ERROR, reason=f"z3 backend failed: {type(exc).__name__}: {exc}")


def _presample(net: Network, query: Query, n: int, seed: int):
    """A float64-replayed witness among the box centre and ``n - 1`` seeded uniform points, or ``None``."""
    box = query.box
    rng = np.random.default_rng(seed)
    xs = np.vstack([(box.lo + box.hi) / 2.0, rng.uniform(box.lo, box.hi, size=(max(n - 1, 0), box.dim))])
    ys = net.forward(xs)
    m = np.min(np.stack([p.margin(ys) for p in query.polytopes]), axis=0)
    for i in np.flatnonzero(m <= 0.0)[:4]:
        cex, _ = replay(net, query, xs[i])
        if cex is not None:
            return cex
    return None


def _check(solver, ctx, limit: float | None):
    """``solver.check()`` under a hard wall-clock limit.

    z3's own ``timeout`` parameter is not always honoured promptly (measured:
    a 20 s limit overran to 300 s on a dense 2x32 net), so a timer thread also
    interrupts the context at the limit.
    """
    if limit is None:
        return solver.check()
    import threading

    solver.set("timeout", max(1, int(limit * 1000)))
    timer = threading.Timer(limit, ctx.interrupt)
    timer.daemon = True
    timer.start()
    try:
        return solver.check()
    finally:
        timer.cancel()


def _time_left(cfg: SmtConfig, deadline: float | None) -> float | None:
    lims = []
    if deadline is not None:
        lims.append(deadline - time.perf_counter())
    if cfg.timeout_s is not None:
        lims.append(cfg.timeout_s)
    return min(lims) if lims else None
