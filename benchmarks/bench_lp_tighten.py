"""LP-tightened big-M constants (`MilpConfig.lp_tighten_above`): the MILP, or `exact`, with and without.

Runs the generated heads of ``bench_fearl_hard.py`` (2x32, 2 / 3 / 11 sensors
+ 8 context inputs, full and partial Z, "fail" and "thin"; 48-64 binaries, so
the default tightens them) per seed, in this process, with tightening off
(``lp_tighten_above`` = 10**9) and on (the default, 24), the order of the two
turning from query to query so neither runs on warmer caches.  ``--engine
exact`` runs the portfolio (the raced MILP gets the setting) with the median of
3 runs for answers under 0.5 s.  Prints the decided counts and the geometric
mean of the per-query time ratio on / off over the queries both decide.

Usage: python benchmarks/bench_lp_tighten.py [--engine milp|exact] [--seeds 0 1] [--timeout 12]
Writes benchmarks/results/lp_tighten_<engine>.json.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from bench_fearl_hard import instance, median_time, warm_up
from fearl.bench import BenchRun

OFF, ON = 10**9, 24


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--engine", choices=["milp", "exact"], default="milp")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--timeout", type=float, default=12.0)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    if args.out is None:
        args.out = Path(__file__).parent / "results" / f"lp_tighten_{args.engine}.json"
    from fearl.solvers import bab, milp

    warm_up([args.engine])
    run = BenchRun("lp_tighten", args)
    decide = milp.decide if args.engine == "milp" else bab.decide
    cfg = (lambda v: {"lp_tighten_above": v}) if args.engine == "milp" else (lambda v: {"milp": {"lp_tighten_above": v}})
    rows = []
    for seed in args.seeds:
        for d_s in (2, 3, 11):
            for z_part in (False, True):
                for kind in ("fail", "thin"):
                    net, q = instance("generated", d_s, 8, kind, seed, z_part=z_part)
                    got = {}
                    for name in (("off", "on") if len(rows) % 2 == 0 else ("on", "off")):
                        r, dt = median_time(lambda: decide(net, q, config=cfg(OFF if name == "off" else ON),
                                                           deadline=time.perf_counter() + args.timeout),
                                            runs=1 if args.engine == "milp" else 3)
                        # the MILP's own LP time (exact's raced MILP does not report it)
                        tight = r.stats.get("lp_tighten") or {}
                        got[name] = {"status": r.status.value, "seconds": round(dt, 4), "tighten_s": tight.get("seconds")}
                    rows.append({"seed": seed, "d_s": d_s, "z": "part" if z_part else "full", "kind": kind, **got})
                    print(seed, d_s, rows[-1]["z"], kind, got["off"], got["on"], flush=True)
    dec = lambda r, k: r[k]["status"] in ("holds", "violated")  # noqa: E731
    both = [r for r in rows if dec(r, "off") and dec(r, "on")]
    ratios = [r["on"]["seconds"] / r["off"]["seconds"] for r in both]
    summary = {"engine": args.engine, "of": len(rows), "timeout_s": args.timeout,
               "decided_off": sum(dec(r, "off") for r in rows), "decided_on": sum(dec(r, "on") for r in rows),
               "both_decided": len(both),
               "geomean_on_over_off": round(float(np.exp(np.mean(np.log(ratios)))), 3) if ratios else None,
               "faster_than_0.67x": sum(x < 0.67 for x in ratios), "slower_than_1.5x": sum(x > 1.5 for x in ratios)}
    print(summary)
    run.write(args.out, rows=rows, summary=summary)


if __name__ == "__main__":
    main()
