"""Exact decisions of narrow sensor boxes for ALL z (the enumeration hot path).

Module S stand-in: ``Network.random([27, 32, 32, 3], seed)`` (d_s = 11 sensors
in [0, 3], d_c = 16 context inputs in [-1, 1], 3 actions, action 0 forbidden:
unsafe iff y_0 >= y_1 and y_0 >= y_2).  Two nets: the raw random net, and
the same net with the forbidden action's output bias lowered so it is the
argmax on only ~5% of uniform inputs ("mostly safe"; a stand-in for a trained
policy, not a trained one).  Each decision: sensor box of width 3/64 per
sensor on the 64-grid, z over all of [-1, 1]^16, backend "exact" (BaB).

Usage: python benchmarks/bench_exact_subbox.py [--n 200] [--seed 0]
Prints median / p90 per net and writes benchmarks/results/exact_subbox.json.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from fearl.box import Box
from fearl.nn.network import Network
from fearl.solvers import bab
from fearl.solvers.query import Query
from fearl.spec.property import UnsafeSet

D_S, D_C, N_ACT = 11, 16, 3


def mostly_safe(net: Network, rng: np.random.Generator, target: float = 0.05) -> Network:
    """Lower the bias of output 0 until it is the argmax on ~``target`` of uniform inputs."""
    X = np.hstack([rng.uniform(0, 3, (20000, D_S)), rng.uniform(-1, 1, (20000, D_C))])
    Y = net.forward(X)
    gap = Y[:, 0] - Y[:, 1:].max(axis=1)  # > 0 where action 0 wins
    shift = float(np.quantile(gap, 1 - target))
    bs = list(net.biases)
    bs[-1] = bs[-1].copy()
    bs[-1][0] -= shift
    return Network(net.weights, tuple(bs), name=net.name + "+mostly-safe")


def run(net: Network, n: int, rng: np.random.Generator) -> dict:
    unsafe = UnsafeSet.from_forbidden_actions([0], N_ACT)
    w = 3.0 / 64
    times, statuses, nodes, milps = [], [], [], []
    for i in range(n):
        cell = rng.integers(0, 64, D_S)
        s_lo = cell * w
        box = Box(np.concatenate([s_lo, -np.ones(D_C)]), np.concatenate([s_lo + w, np.ones(D_C)]))
        q = Query(box, unsafe, name=f"box{i}", d_s=D_S)
        t = time.perf_counter()
        r = bab.decide(net, q, deadline=time.perf_counter() + 60.0, seed=i)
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
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    base = Network.random([D_S + D_C, 32, 32, N_ACT], args.seed)
    nets = [base, mostly_safe(base, np.random.default_rng(args.seed))]
    out = {"benchmark": "exact_subbox", "seed": args.seed, "results": []}
    for net in nets:
        res = run(net, args.n, np.random.default_rng(args.seed + 1))
        out["results"].append(res)
        print(f"{res['net']}: n={res['n']} median {res['median_ms']:.1f} ms, p90 {res['p90_ms']:.1f} ms, "
              f"max {res['max_ms']:.0f} ms; holds-only median {res['median_ms_holds']} ms; {res['status_counts']}; "
              f"median nodes {res['median_nodes']}, MILP calls {res['milp_calls']}")
    path = Path(__file__).resolve().parent / "results" / "exact_subbox.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
