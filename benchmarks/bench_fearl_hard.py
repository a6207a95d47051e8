"""FEARL-shaped hard queries: exact (portfolio) vs milp alone vs Marabou, side by side.

Family (24 queries): 2x32 heads of two kinds: generated (He-initialised,
biases N(0, 1), NOT trained) ``[d_s + 8, 32, 32, 4]`` with ``d_s`` in {2, 3, 11},
and the three shipped trained Module S heads (indoor d_s 11 / d_c 12, outdoor
3 / 128, playground 2 / 64).  Query: a sensor sub-box (side 0.25, 0.2 for 11
sensors, at a seeded corner of ``[0, 1]^d_s``) times the WHOLE context box
``[-1, 1]^d_c`` ("full") or a seeded half-width sub-box of it ("part"); one
seeded forbidden action (unsafe iff its score is >= every other, ties
unsafe).  Thin margins: a
strong falsifier (PGD from 256 starts) finds the most unsafe point it can;
the forbidden action's bias is then shifted so that this point is unsafe by
``eps`` ("fail" instances, violated for sure) or safe by ``eps`` ("thin"
instances: the property holds unless a deeper violation exists, which the
solvers decide).  ``eps = 0.01``.

Ground truth: the answers of the engines that decided (exact, milp, and Marabou
when ``maraboupy`` is installed) must agree; any disagreement is printed and
recorded as ``"disagree"``.  Every engine runs in its own forked process with
a hard wall-clock limit (``--timeout``, default 20 s), after one run of every
engine in the parent (:func:`warm_up`); ``--in-process`` runs them here instead.

Engines: ``exact`` (the portfolio), ``milp``, ``bab`` (``exact`` without the
raced MILP: the input-splitting search alone), ``marabou``; ``exact-thread``
and ``exact-process`` pin where ``exact`` races its MILP (``exact``'s
``"auto"`` picks a thread when a core is idle).

Usage: nice python benchmarks/bench_fearl_hard.py [--timeout 20] [--seed 0] [--engines exact,milp,bab,marabou] [--in-process]
Writes benchmarks/results/fearl_hard.json (``--in-process``: fearl_hard_in_process.json).
"""

from __future__ import annotations

import argparse
import os
import pickle
import select
import signal
import time
from pathlib import Path

import numpy as np

from fearl.bench import BenchRun
from fearl.box import Box
from fearl.nn.network import Network
from fearl.solvers.query import Query
from fearl.spec.property import UnsafeSet

N_ACT = 4


MODELS = {"indoor": (11, 12), "outdoor": (3, 128), "playground": (2, 64)}


def base_net(source: str, d_s: int, d_c: int, seed: int) -> Network:
    """A shipped trained head (``source`` a model name) or a generated one (``"generated"``).

    Generated heads are He-initialised ``[d_s + d_c, 32, 32, 4]`` nets with
    biases ~ N(0, 1) (a random net with small biases has nearly every neuron
    unstable on any box, unlike a trained head).
    """
    if source != "generated":
        from fearl.nn.onnx_io import load_network

        return load_network(Path(__file__).resolve().parents[1] / "models" / source / "module_s.onnx")
    rng = np.random.default_rng([seed, d_s, d_c])
    net = Network.random([d_s + d_c, 32, 32, N_ACT], rng)
    return Network(net.weights, tuple(rng.normal(0.0, 1.0, b.shape) for b in net.biases), name="generated")


def instance(source: str, d_s: int, d_c: int, kind: str, seed: int, *, z_part: bool = False,
             eps: float = 0.01) -> tuple[Network, Query]:
    """One head and its query (see the module docstring)."""
    from fearl.solvers.bounds import unsafe_rows
    from fearl.solvers.falsify import pgd, scores

    net = base_net(source, d_s, d_c, seed)
    n_act = net.output_dim
    rng = np.random.default_rng([seed, d_s, d_c, int(z_part), 7])
    side = 0.2 if d_s > 3 else 0.25
    s_lo = rng.uniform(0, 1 - side, d_s)
    z_lo, z_hi = -np.ones(d_c), np.ones(d_c)
    if z_part:  # a random half-width sub-box of Z
        z_lo = rng.uniform(-1, 0, d_c)
        z_hi = z_lo + 1.0
    lo, hi = np.concatenate([s_lo, z_lo]), np.concatenate([s_lo + side, z_hi])
    forbid = int(rng.integers(n_act))
    unsafe = UnsafeSet.from_forbidden_actions([forbid], n_act)
    A, b, sl = unsafe_rows(unsafe)
    X = lo + rng.random((2048, lo.size)) * (hi - lo)
    S, _ = scores(net, X, A, b, sl)
    Xp = pgd(net, X[np.argsort(S, kind="stable")[:256]], lo, hi, A, b, sl, 100)
    best = float(scores(net, Xp, A, b, sl)[0].min())  # <= 0: unsafe by |best|
    delta = best + eps if kind == "fail" else best - eps  # new score of that point: -eps / +eps
    bs = [np.array(x) for x in net.biases]
    bs[-1][forbid] += delta
    name = f"{source}-{d_s}-{d_c}-{'zpart' if z_part else 'zfull'}-{kind}-{seed}"
    net = Network(net.weights, tuple(bs), name=name)
    return net, Query(Box(lo, hi), unsafe, name=name, d_s=d_s)


def _marabou(net: Network, q: Query, timeout: float) -> str:
    from maraboupy import Marabou, MarabouCore

    iq = MarabouCore.InputQuery()
    n_in = net.input_dim
    nvar = n_in + 2 * sum(net.hidden_sizes) + net.output_dim
    iq.setNumberOfVariables(nvar)
    for i in range(n_in):
        iq.setLowerBound(i, float(q.box.lo[i]))
        iq.setUpperBound(i, float(q.box.hi[i]))
    prev = list(range(n_in))
    nxt = n_in
    for k, (W, bias) in enumerate(zip(net.weights, net.biases)):
        last = k == net.n_layers - 1
        pre = list(range(nxt, nxt + W.shape[0]))
        nxt += W.shape[0]
        for r in range(W.shape[0]):
            eq = MarabouCore.Equation()
            for c in range(W.shape[1]):
                if W[r, c] != 0.0:
                    eq.addAddend(float(W[r, c]), prev[c])
            eq.addAddend(-1.0, pre[r])
            eq.setScalar(-float(bias[r]))
            iq.addEquation(eq)
        if last:
            prev = pre
            break
        post = list(range(nxt, nxt + W.shape[0]))
        nxt += W.shape[0]
        for a, p in zip(pre, post):
            MarabouCore.addReluConstraint(iq, a, p)
            iq.setLowerBound(p, 0.0)
        prev = post
    y = prev
    (P,) = q.polytopes  # one forbidden action: one polytope A y <= b
    for a_row, b_i in zip(P.A, P.b):
        eq = MarabouCore.Equation(MarabouCore.Equation.LE)
        for j in np.flatnonzero(a_row):
            eq.addAddend(float(a_row[j]), y[j])
        eq.setScalar(float(b_i))
        iq.addEquation(eq)
    opts = Marabou.createOptions(timeoutInSeconds=int(max(1, timeout)), verbosity=0)
    code, vals, _ = MarabouCore.solve(iq, opts, "")
    return {"sat": "violated", "unsat": "holds"}.get(code, code.lower() or "unknown")


def _run_engine(engine: str, net: Network, q: Query, timeout: float) -> str:
    if engine == "marabou":
        return _marabou(net, q, timeout)
    from fearl.solvers import bab, milp

    mod = milp if engine == "milp" else bab
    cfg = {"portfolio": False} if engine == "bab" else None  # "bab": the search alone, no raced MILP
    if engine.startswith("exact-"):  # "exact-thread" / "exact-process": where the raced MILP runs
        cfg = {"portfolio_engine": engine.split("-", 1)[1]}
    return mod.decide(net, q, deadline=time.perf_counter() + timeout, config=cfg).status.value


def timed(engine: str, net: Network, q: Query, timeout: float) -> tuple[str, float, float | None]:
    """``(status, seconds, solve_s)`` of one engine in a forked child, killed at ``timeout + 5`` s.

    ``seconds``: wall-clock time from the fork to the child's end (process
    start-up and exit included, the same for every engine: ~10 ms here);
    ``solve_s``: the time the engine's call took inside the child (``None``
    if the child was killed).
    """
    r, w = os.pipe()
    t0 = time.perf_counter()
    pid = os.fork()
    if pid == 0:
        try:
            os.close(r)
            t = time.perf_counter()
            st = _run_engine(engine, net, q, timeout)
            os.write(w, pickle.dumps((st, time.perf_counter() - t)))
        finally:
            os._exit(0)
    os.close(w)
    ready, _, _ = select.select([r], [], [], timeout + 5)
    st, solve = "timeout", None
    if ready:
        data = os.read(r, 1 << 16)
        st, solve = pickle.loads(data) if data else ("error", None)
    else:
        os.kill(pid, signal.SIGKILL)
    os.waitpid(pid, 0)
    os.close(r)
    dt = time.perf_counter() - t0
    return _settled(st, dt, timeout), dt, solve


def _settled(status: str, seconds: float, timeout: float) -> str:
    """An answer that is not a decision and came at the limit is a timeout."""
    if status in ("holds", "violated"):
        return status
    return "timeout" if seconds >= timeout else status


def median_time(call, runs: int = 3):
    """``(last answer, median seconds)`` of ``call()`` run here up to ``runs`` times (once it takes >= 0.5 s, no more)."""
    ts = []
    for _ in range(runs):
        t0 = time.perf_counter()
        out = call()
        ts.append(time.perf_counter() - t0)
        if ts[-1] >= 0.5:
            break
    return out, float(np.median(ts))


def in_process(engine: str, net: Network, q: Query, timeout: float) -> tuple[str, float, float]:
    """``(status, seconds, seconds)`` of one engine run here, the median of 3 runs if it answers in < 0.5 s."""
    st, dt = median_time(lambda: _run_engine(engine, net, q, timeout))
    return _settled(st, dt, timeout), dt, dt


def warm_up(engines: list[str]) -> None:
    """Run every engine once in the parent on a tiny query, so no child pays for first-call costs.

    Each engine runs in a child forked from this process.  What an engine does
    once per process (imports of highspy, scipy.sparse and z3, threadpoolctl's
    library scan, the package versions a result records: 30-50 ms for FEARL's
    engines) would otherwise be timed in every child.  Before 2026-12-22
    FEARL's engines were timed that way while Marabou was imported here.
    """
    import highspy  # noqa: F401
    import scipy.sparse  # noqa: F401

    from fearl.solvers import bab, falsify, milp, portfolio, smt  # noqa: F401

    rng = np.random.default_rng(0)
    net = Network.random([3, 8, 8, 2], rng)
    q = Query(Box(np.zeros(3), np.ones(3)), UnsafeSet.from_forbidden_actions([0], 2), name="warm-up", d_s=1)
    for e in engines:
        _run_engine(e, net, q, 5.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--timeout", type=float, default=20.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--engines", default="exact,milp,marabou")
    ap.add_argument("--in-process", action="store_true",
                    help="run each engine in this process (no fork; median of 3 runs for answers under 0.5 s): "
                         "the time a library user sees on a warm process; writes fearl_hard_in_process.json")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    if args.out is None:
        name = "fearl_hard_in_process.json" if args.in_process else "fearl_hard.json"
        args.out = Path(__file__).parent / "results" / name
    engines = [e for e in args.engines.split(",") if e]
    if "marabou" in engines:
        try:
            import warnings

            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # "Tensorflow parser is unavailable"
                import maraboupy.Marabou  # noqa: F401
        except ImportError:
            print("maraboupy not installed: Marabou skipped")
            engines.remove("marabou")
    warm_up(engines)
    run = BenchRun("fearl_hard", args)
    cells = [("generated", d_s, 8) for d_s in (2, 3, 11)] + [(m, *MODELS[m]) for m in MODELS]
    rows = []
    for source, d_s, d_c in cells:
        for z_part in (False, True):
            for kind in ("fail", "thin"):
                net, q = instance(source, d_s, d_c, kind, args.seed, z_part=z_part)
                row = {"source": source, "d_s": d_s, "d_c": d_c, "z": "part" if z_part else "full", "kind": kind}
                for e in engines:
                    st, dt, solve = (in_process if args.in_process else timed)(e, net, q, args.timeout)
                    row[e] = {"status": st, "seconds": round(dt, 3),
                              "solve_s": None if solve is None else round(solve, 4)}
                decided = {row[e]["status"] for e in engines} & {"holds", "violated"}
                row["truth"] = decided.pop() if len(decided) == 1 else ("disagree" if decided else "undecided")
                rows.append(row)
                print(f"{source:10s} d_s={d_s:2d} d_c={d_c:3d} z={row['z']} {kind:4s} truth={row['truth']:9s} "
                      + "  ".join(f"{e}={row[e]['status']}/{row[e]['seconds']:.2f}s" for e in engines), flush=True)
    summary = {}
    for e in engines:
        ts = [r[e]["seconds"] for r in rows if r[e]["status"] in ("holds", "violated")]
        ss = [r[e]["solve_s"] for r in rows if r[e]["status"] in ("holds", "violated")]
        summary[e] = {"decided": len(ts), "of": len(rows), "median_s": float(np.median(ts)) if ts else None,
                      "median_solve_s": float(np.median(ss)) if ss else None}
    if "exact" in engines and "milp" in engines:
        both = [(r["exact"]["seconds"], r["milp"]["seconds"]) for r in rows
                if r["milp"]["status"] in ("holds", "violated")]
        summary["exact_over_milp_max"] = round(max(a / b for a, b in both), 3) if both else None
    alone = [e for e in ("bab", "milp") if e in engines]
    if "exact" in engines and alone:
        # the goal: whatever one engine of the portfolio decides alone, exact decides within 1.2x
        ratios = []
        for r in rows:
            ts = [r[e]["seconds"] for e in alone if r[e]["status"] in ("holds", "violated")]
            if ts:
                ok = r["exact"]["status"] in ("holds", "violated")
                ratios.append(r["exact"]["seconds"] / min(ts) if ok else float("inf"))
        summary["exact_over_best_alone"] = {
            "max": (round(max(ratios), 3) if max(ratios) < float("inf") else "undecided") if ratios else None,
            "median": round(float(np.median(ratios)), 3) if ratios else None,
            "within_1.2x": sum(x <= 1.2 for x in ratios), "within_2x": sum(x <= 2.0 for x in ratios),
            "of": len(ratios)}
    peers = [e for e in ("marabou",) if e in engines]
    if "exact" in engines and peers:
        # the goal: on the instances a peer decides, exact's median <= 1/3 of the faster peer's
        on = [r for r in rows if any(r[p]["status"] in ("holds", "violated") for p in peers)]
        for key in ("seconds", "solve_s"):
            ex = [r["exact"][key] if r["exact"]["status"] in ("holds", "violated") else float("inf") for r in on]
            pe = [min(r[p][key] for p in peers if r[p]["status"] in ("holds", "violated")) for r in on]
            summary["on_peer_decided" if key == "seconds" else "on_peer_decided_solve_s"] = {
                "of": len(on), "exact_decided": sum(x < float("inf") for x in ex),
                "exact_median_s": float(np.median(ex)) if on else None,
                "peer_median_s": float(np.median(pe)) if on else None,
                "median_ratio": round(float(np.median([a / b for a, b in zip(ex, pe)])), 3) if on else None}
        # the goal: >= 90 % of the instances no peer decides (at 120 s: run with --timeout 120)
        off = [r for r in rows if not any(r[p]["status"] in ("holds", "violated") for p in peers)]
        summary["on_peer_undecided"] = {"of": len(off), "timeout_s": args.timeout,
                                        "exact_decided": sum(r["exact"]["status"] in ("holds", "violated") for r in off)}
    print(summary)
    run.write(args.out, rows=rows, summary=summary, engines=engines)


if __name__ == "__main__":
    main()
