"""FEARL-shaped hard queries: exact (portfolio) vs milp alone vs Marabou, side by side.

Family: generated (He-initialised, NOT trained) 2x32 heads ``[d_s + d_c, 32, 32, 4]``
with ``d_s`` in {2, 3, 11} sensors and ``d_c`` in {8, 12, 64} context inputs.
Query: a sensor sub-box (side 0.25, 0.2 for 11 sensors, at a seeded corner of
``[0, 1]^d_s``) times the WHOLE context box ``[-1, 1]^d_c``; action 0 forbidden
(unsafe iff ``y_0 >= y_j`` for every ``j``, ties unsafe).  Thin margins: a
strong falsifier (PGD from 256 starts) finds the most unsafe point it can;
the forbidden action's bias is then shifted so that this point is unsafe by
``eps`` ("fail" instances, violated for sure) or safe by ``eps`` ("thin"
instances: the property holds unless a deeper violation exists, which the
solvers decide).  ``eps = 0.01``.

Ground truth: the answers of the engines that decided (exact, milp, and Marabou
when ``maraboupy`` is installed) must agree; any disagreement is printed and
recorded as ``"disagree"``.  Every engine runs in its own forked process with
a hard wall-clock limit (``--timeout``, default 20 s).

Usage: nice python benchmarks/bench_fearl_hard.py [--timeout 20] [--seed 0] [--engines exact,milp,marabou]
Writes benchmarks/results/fearl_hard.json.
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
UNSAFE = UnsafeSet.from_forbidden_actions([0], N_ACT)


def instance(d_s: int, d_c: int, kind: str, seed: int, eps: float = 0.01) -> tuple[Network, Query]:
    """One generated head and its query (see the module docstring)."""
    from fearl.solvers.bounds import unsafe_rows
    from fearl.solvers.falsify import pgd, scores

    rng = np.random.default_rng([seed, d_s, d_c])
    net = Network.random([d_s + d_c, 32, 32, N_ACT], rng)
    side = 0.2 if d_s > 3 else 0.25
    s_lo = rng.uniform(0, 1 - side, d_s)
    lo = np.concatenate([s_lo, -np.ones(d_c)])
    hi = np.concatenate([s_lo + side, np.ones(d_c)])
    A, b, sl = unsafe_rows(UNSAFE)
    X = lo + rng.random((2048, lo.size)) * (hi - lo)
    S, _ = scores(net, X, A, b, sl)
    Xp = pgd(net, X[np.argsort(S, kind="stable")[:256]], lo, hi, A, b, sl, 100)
    best = float(scores(net, Xp, A, b, sl)[0].min())  # <= 0: unsafe by |best|
    delta = best + eps if kind == "fail" else best - eps  # new score of that point: -eps / +eps
    bs = [np.array(x) for x in net.biases]
    bs[-1][0] += delta
    net = Network(net.weights, tuple(bs), name=f"hard-{d_s}-{d_c}-{kind}-{seed}")
    return net, Query(Box(lo, hi), UNSAFE, name=net.name, d_s=d_s)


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
    for j in range(1, N_ACT):  # unsafe: y_j - y_0 <= 0 for all j
        eq = MarabouCore.Equation(MarabouCore.Equation.LE)
        eq.addAddend(1.0, y[j])
        eq.addAddend(-1.0, y[0])
        eq.setScalar(0.0)
        iq.addEquation(eq)
    opts = Marabou.createOptions(timeoutInSeconds=int(max(1, timeout)), verbosity=0)
    code, vals, _ = MarabouCore.solve(iq, opts, "")
    return {"sat": "violated", "unsat": "holds"}.get(code, code.lower() or "unknown")


def _run_engine(engine: str, net: Network, q: Query, timeout: float) -> str:
    if engine == "marabou":
        return _marabou(net, q, timeout)
    from fearl.solvers import bab, milp

    mod = bab if engine == "exact" else milp
    return mod.decide(net, q, deadline=time.perf_counter() + timeout).status.value


def timed(engine: str, net: Network, q: Query, timeout: float) -> tuple[str, float]:
    """``(status, seconds)`` of one engine in a forked child, killed at ``timeout + 5`` s."""
    r, w = os.pipe()
    t0 = time.perf_counter()
    pid = os.fork()
    if pid == 0:
        try:
            os.close(r)
            st = _run_engine(engine, net, q, timeout)
            os.write(w, pickle.dumps(st))
        finally:
            os._exit(0)
    os.close(w)
    ready, _, _ = select.select([r], [], [], timeout + 5)
    st = "timeout"
    if ready:
        data = os.read(r, 1 << 16)
        st = pickle.loads(data) if data else "error"
    else:
        os.kill(pid, signal.SIGKILL)
    os.waitpid(pid, 0)
    os.close(r)
    dt = time.perf_counter() - t0
    if st not in ("holds", "violated"):
        st = "timeout" if dt >= timeout else st
    return st, dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--timeout", type=float, default=20.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--engines", default="exact,milp,marabou")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "fearl_hard.json")
    args = ap.parse_args()
    engines = [e for e in args.engines.split(",") if e]
    if "marabou" in engines:
        try:
            import maraboupy  # noqa: F401
        except ImportError:
            print("maraboupy not installed: Marabou skipped")
            engines.remove("marabou")
    run = BenchRun("fearl_hard", args)
    rows = []
    for d_s in (2, 3, 11):
        for d_c in (8, 12, 64):
            for kind in ("fail", "thin"):
                net, q = instance(d_s, d_c, kind, args.seed)
                row = {"d_s": d_s, "d_c": d_c, "kind": kind}
                for e in engines:
                    st, dt = timed(e, net, q, args.timeout)
                    row[e] = {"status": st, "seconds": round(dt, 3)}
                decided = {row[e]["status"] for e in engines} & {"holds", "violated"}
                row["truth"] = decided.pop() if len(decided) == 1 else ("disagree" if decided else "undecided")
                rows.append(row)
                print(f"d_s={d_s:2d} d_c={d_c:2d} {kind:4s} truth={row['truth']:9s} "
                      + "  ".join(f"{e}={row[e]['status']}/{row[e]['seconds']:.2f}s" for e in engines), flush=True)
    summary = {}
    for e in engines:
        ts = [r[e]["seconds"] for r in rows if r[e]["status"] in ("holds", "violated")]
        summary[e] = {"decided": len(ts), "of": len(rows), "median_s": float(np.median(ts)) if ts else None}
    if "exact" in engines and "milp" in engines:
        both = [(r["exact"]["seconds"], r["milp"]["seconds"]) for r in rows
                if r["milp"]["status"] in ("holds", "violated")]
        summary["exact_over_milp_max"] = round(max(a / b for a, b in both), 3) if both else None
    print(summary)
    run.write(args.out, rows=rows, summary=summary, engines=engines)


if __name__ == "__main__":
    main()
