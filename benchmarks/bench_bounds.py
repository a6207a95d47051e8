"""Throughput of the batched sound bounds (prove_safe) on a 2x32 Module S.

Net: ``Network.random([27, 32, 32, 3], 0)`` (11 sensors + 16 context
inputs, 3 actions, action 0 forbidden).  Two box families of ``--n`` boxes
(default 100,000):

* ``sensor-narrow, z-full``: sensor sides 3/64 on the [0, 3] 64-grid, z over
  all of [-1, 1]^16 (the ALL-z enumeration case; nearly every ReLU unstable);
* ``all-narrow``: every side 1/64 of its domain (a fine grid over s and z).

For each method (ibp, crown-ibp, crown) it reports the best-of-``--repeat``
wall time and the fraction proved safe.  BLAS runs single-threaded (see
``fearl.solvers.bounds.single_blas``).

Usage: python benchmarks/bench_bounds.py [--n 100000] [--repeat 3]
Writes benchmarks/results/bounds.json.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from fearl.bench import BenchRun
from fearl.nn.network import Network
from fearl.solvers import bounds as bd
from fearl.spec.property import UnsafeSet


def boxes(kind: str, n: int, rng: np.random.Generator):
    s_cell = rng.integers(0, 64, (n, 11)) * (3 / 64)
    if kind == "sensor-narrow, z-full":
        lo = np.hstack([s_cell, -np.ones((n, 16))])
        hi = np.hstack([s_cell + 3 / 64, np.ones((n, 16))])
    else:
        z_cell = -1 + rng.integers(0, 64, (n, 16)) * (2 / 64)
        lo = np.hstack([s_cell, z_cell])
        hi = np.hstack([s_cell + 3 / 64, z_cell + 2 / 64])
    return lo, hi


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=100_000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    run = BenchRun("bounds", args)
    net = Network.random([27, 32, 32, 3], 0)
    unsafe = UnsafeSet.from_forbidden_actions([0], 3)
    rng = np.random.default_rng(0)
    out = {"n": args.n, "net": net.name, "results": []}
    for kind in ("sensor-narrow, z-full", "all-narrow"):
        lo, hi = boxes(kind, args.n, rng)
        for method in ("ibp", "crown-ibp", "crown"):
            ts = []
            for _ in range(args.repeat):
                t = time.perf_counter()
                p = bd.prove_safe(net, lo, hi, unsafe, method=method)
                ts.append(time.perf_counter() - t)
            res = {"boxes": kind, "method": method, "seconds": min(ts), "seconds_all": ts,
                   "proved_share": float(p.mean()), "us_per_box": min(ts) / args.n * 1e6}
            out["results"].append(res)
            print(f"{kind:22s} {method:9s}: {min(ts):7.3f} s for {args.n} boxes "
                  f"({res['us_per_box']:.2f} us/box), proved {100 * p.mean():.1f}%")
        # full CROWN layer bounds without the cascade (every box pays the full price)
        t = time.perf_counter()
        bd.crown_layer_bounds(net, lo, hi)
        dt = time.perf_counter() - t
        out["results"].append({"boxes": kind, "method": "crown_layer_bounds (no cascade)", "seconds": dt})
        print(f"{kind:22s} crown_layer_bounds, no cascade: {dt:.3f} s")
    run.write(Path(__file__).resolve().parent / "results" / "bounds.json", **out)


if __name__ == "__main__":
    main()
