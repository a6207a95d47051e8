"""How `exact` schedules its raced MILP: one `BabConfig` setting A/B'd on the FEARL-shaped family.

Runs the 24 queries of ``bench_fearl_hard.py`` per seed, in this process, with
the thread race (``portfolio_engine = "thread"``) and each value of ``--key``
in ``--values`` alternating per query (median of 3 runs for answers under
0.5 s), so every setting sees the same machine state.  Prints, per setting,
the median time and the geometric mean of the per-query ratios to the first
setting, over the queries every setting decides.

``--key`` is any numeric ``BabConfig`` field: ``portfolio_wait_attack``
(default: when the race starts) writes ``results/race_start.json``, another
key ``results/race_<key>.json``.

Usage: python benchmarks/bench_race_start.py [--seeds 0 1 2] [--key portfolio_wait_attack]
       [--values 0 0.01 10] [--timeout 8]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from bench_fearl_hard import MODELS, instance, median_time, warm_up
from fearl.bench import BenchRun
from fearl.solvers import bab


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--key", default="portfolio_wait_attack", help="a numeric BabConfig field")
    ap.add_argument("--values", "--waits", dest="values", type=float, nargs="+", default=None,
                    help="settings of --key (default for the wait: 0 0.01 10)")
    ap.add_argument("--timeout", type=float, default=8.0)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    from dataclasses import fields

    from fearl.solvers.configs import BabConfig

    kinds = {f.name: f.type for f in fields(BabConfig)}
    if kinds.get(args.key) not in ("int", "float", "float | None"):
        ap.error(f"--key must be a numeric BabConfig field, got {args.key!r}")
    if args.values is None:
        if args.key != "portfolio_wait_attack":
            ap.error("--values is required with --key")
        args.values = [0.0, 0.01, 10.0]
    if kinds[args.key] == "int":
        args.values = [int(v) for v in args.values]
    if args.out is None:
        name = "race_start.json" if args.key == "portfolio_wait_attack" else f"race_{args.key}.json"
        args.out = Path(__file__).parent / "results" / name
    warm_up(["exact"])
    run = BenchRun("race_start", args)
    cells = [("generated", d_s, 8) for d_s in (2, 3, 11)] + [(m, *MODELS[m]) for m in MODELS]
    rows = []
    for seed in args.seeds:
        for source, d_s, d_c in cells:
            for z_part in (False, True):
                for kind in ("fail", "thin"):
                    net, q = instance(source, d_s, d_c, kind, seed, z_part=z_part)
                    row = {"seed": seed, "source": source, "d_s": d_s, "z": "part" if z_part else "full",
                           "kind": kind, "seconds": []}
                    # the order of the settings turns per query: the one run second runs on warmer caches
                    # (with a fixed order the second of two settings ran 0.94x on the queries the setting did not
                    # change)
                    secs = {}
                    turn = len(rows) % len(args.values)
                    for j in list(range(turn, len(args.values))) + list(range(turn)):
                        w = args.values[j]
                        cfg = {"portfolio_engine": "thread", args.key: w}
                        r, dt = median_time(lambda: bab.decide(net, q, deadline=time.perf_counter() + args.timeout,
                                                               config=cfg))
                        decided = r.status.value in ("holds", "violated")
                        secs[j] = round(dt, 4) if decided else None
                    row["seconds"] = [secs[j] for j in range(len(args.values))]
                    rows.append(row)
                    print(seed, source, d_s, row["z"], kind, row["seconds"], flush=True)
    ok = [r["seconds"] for r in rows if all(x is not None for x in r["seconds"])]
    summary = []
    for j, w in enumerate(args.values):
        ratios = [o[j] / o[0] for o in ok]
        summary.append({"key": args.key, "value": w, "median_s": round(float(np.median([o[j] for o in ok])), 4),
                        "geomean_ratio": round(float(np.exp(np.mean(np.log(ratios)))), 3),
                        "faster_than_0.67x": sum(x < 0.67 for x in ratios),
                        "slower_than_1.5x": sum(x > 1.5 for x in ratios),
                        "max_ratio": round(max(ratios), 2), "of": len(ok)})
        by = {}
        for src in dict.fromkeys(r["source"] for r in rows):
            rs = [r["seconds"] for r in rows if r["source"] == src and all(x is not None for x in r["seconds"])]
            if rs:
                by[src] = round(float(np.exp(np.mean(np.log([o[j] / o[0] for o in rs])))), 3)
        summary[-1]["geomean_ratio_by_source"] = by
        print(summary[-1])
    run.write(args.out, rows=rows, summary=summary)


if __name__ == "__main__":
    main()
