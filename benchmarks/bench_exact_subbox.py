"""Exact decisions of narrow sensor boxes for ALL z (the enumeration hot path).

Module S stand-in: ``Network.random([27, 32, 32, 3], seed)`` (d_s = 11 sensors
in [0, 3], d_c = 16 context inputs in [-1, 1], 3 actions, action 0 forbidden:
unsafe iff y_0 >= y_1 and y_0 >= y_2).  Two nets: the raw random net, and
the same net with the forbidden action's output bias lowered so that about
half of the benchmark's boxes look safe under sampling + PGD, and two
variants lowered beyond the largest gap found on 200 calibration boxes by
+2 and +8 (nearly every box holds, with that much safety margin).  These are
stand-ins for a mostly-safe trained policy, not trained nets.  Each decision: sensor box of width 3/64 per
sensor on the 64-grid, z over all of [-1, 1]^16, backend "exact" (BaB).

Usage: python benchmarks/bench_exact_subbox.py [--n 50] [--seed 0] [--limit 3]
Prints median / p90 per net and writes benchmarks/results/exact_subbox.json.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from fearl.bench import BenchRun
from fearl.box import Box
from fearl.nn.network import Network
from fearl.solvers import bab
from fearl.solvers.query import Query
from fearl.spec.property import UnsafeSet

D_S, D_C, N_ACT = 11, 16, 3


def mostly_safe(net: Network, rng: np.random.Generator, target: float = 0.5, extra: float = 0.0) -> Network:
    """Lower output 0's bias so that on ~``target`` of the benchmark's boxes no sample is unsafe.

    Box-level calibration: for 200 random sensor cells (z over all of Z) the
    largest gap ``y_0 - max(y_1, y_2)`` found by sampling + PGD is computed;
    the bias drops by the ``target`` quantile of those maxima (search
    underestimates maxima, so fewer than ``target`` of the boxes really hold).
    """
    from fearl.solvers.bounds import _rows
    from fearl.solvers.falsify import pgd, scores

    A, b, sl = _rows(UnsafeSet.from_forbidden_actions([0], N_ACT))
    w = 3.0 / 64
    gaps = []
    for _ in range(200):
        s_lo = rng.integers(0, 64, D_S) * w
        lo, hi = np.concatenate([s_lo, -np.ones(D_C)]), np.concatenate([s_lo + w, np.ones(D_C)])
        X = lo + rng.random((500, D_S + D_C)) * (hi - lo)
        S, _ = scores(net, X, A, b, sl)
        Xp = pgd(net, X[np.argsort(S)[:8]], lo, hi, A, b, sl, 40)  # push the best samples uphill
        gaps.append(float(-scores(net, Xp, A, b, sl)[0].min()))
    shift = float(np.quantile(gaps, target)) + extra
    bs = list(net.biases)
    bs[-1] = bs[-1].copy()
    bs[-1][0] -= shift
    return Network(net.weights, tuple(bs), name=net.name + f"+bias-shift(q={target:g},+{extra:g})")


def run(net: Network, n: int, rng: np.random.Generator, limit: float) -> dict:
    unsafe = UnsafeSet.from_forbidden_actions([0], N_ACT)
    w = 3.0 / 64
    times, statuses, nodes, milps = [], [], [], []
    for i in range(n):
        cell = rng.integers(0, 64, D_S)
        s_lo = cell * w
        box = Box(np.concatenate([s_lo, -np.ones(D_C)]), np.concatenate([s_lo + w, np.ones(D_C)]))
        q = Query(box, unsafe, name=f"box{i}", d_s=D_S)
        t = time.perf_counter()
        r = bab.decide(net, q, deadline=time.perf_counter() + limit, seed=i)
        times.append(time.perf_counter() - t)
        statuses.append(r.status.value)
        nodes.append(int(r.stats.get("nodes", 0)))
        milps.append(int(r.stats.get("milp_calls", 0)))
    t = np.array(times)
    counts = {s: statuses.count(s) for s in sorted(set(statuses))}
    holds = np.array([s == "holds" for s in statuses])
    return {
        "net": net.name, "n": n, "status_counts": counts,
        "median_ms": float(np.median(t) * 1e3), "p90_ms": float(np.quantile(t, 0.9) * 1e3),
        "max_ms": float(t.max() * 1e3), "mean_ms": float(t.mean() * 1e3),
        "median_ms_holds": float(np.median(t[holds]) * 1e3) if holds.any() else None,
        "p90_ms_holds": float(np.quantile(t[holds], 0.9) * 1e3) if holds.any() else None,
        "median_nodes": float(np.median(nodes)), "max_nodes": int(max(nodes)), "milp_calls": int(sum(milps)),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=50)
    ap.add_argument("--limit", type=float, default=3.0, help="deadline per decision (s); TIMEOUT beyond")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    bench = BenchRun("exact_subbox", args)
    base = Network.random([D_S + D_C, 32, 32, N_ACT], args.seed)
    nets = [base, mostly_safe(base, np.random.default_rng(args.seed))]
    # every box safe by a margin of at least ~extra (PGD max over calibration boxes + extra)
    nets += [mostly_safe(base, np.random.default_rng(args.seed), target=1.0, extra=e) for e in (2.0, 8.0)]
    out = {"seed": args.seed, "results": []}
    for net in nets:
        res = run(net, args.n, np.random.default_rng(args.seed + 1), args.limit)
        res["limit_s"] = args.limit
        out["results"].append(res)
        print(f"{res['net']}: n={res['n']} median {res['median_ms']:.1f} ms, p90 {res['p90_ms']:.1f} ms, "
              f"max {res['max_ms']:.0f} ms; holds-only median {res['median_ms_holds']} ms; {res['status_counts']}; "
              f"median nodes {res['median_nodes']}, MILP calls {res['milp_calls']}")
    bench.write(Path(__file__).resolve().parent / "results" / "exact_subbox.json", **out)


if __name__ == "__main__":
    main()
