"""When `exact`'s raced MILP should start: `BabConfig.portfolio_wait_attack` on the FEARL-shaped family.

Runs the 24 queries of ``bench_fearl_hard.py`` per seed, in this process, with
the thread race (``portfolio_engine = "thread"``) and each wait in ``--waits``
alternating per query (median of 3 runs for answers under 0.5 s), so every
setting sees the same machine state.  Prints, per setting, the median time and
the geometric mean of the per-query ratios to the first setting, over the
queries every setting decides.

Usage: python benchmarks/bench_race_start.py [--seeds 0 1 2] [--waits 0 0.01 10] [--timeout 8]
Writes benchmarks/results/race_start.json.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from bench_fearl_hard import MODELS, instance, warm_up
from fearl.bench import BenchRun
from fearl.solvers import bab


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--waits", type=float, nargs="+", default=[0.0, 0.01, 10.0])
    ap.add_argument("--timeout", type=float, default=8.0)
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "race_start.json")
    args = ap.parse_args()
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
                    for w in args.waits:
                        cfg = {"portfolio_engine": "thread", "portfolio_wait_attack": w}
                        ts = []
                        for _ in range(3):
                            t0 = time.perf_counter()
                            r = bab.decide(net, q, deadline=time.perf_counter() + args.timeout, config=cfg)
                            ts.append(time.perf_counter() - t0)
                            if ts[-1] >= 0.5:
                                break
                        decided = r.status.value in ("holds", "violated")
                        row["seconds"].append(round(float(np.median(ts)), 4) if decided else None)
                    rows.append(row)
                    print(seed, source, d_s, row["z"], kind, row["seconds"], flush=True)
    ok = [r["seconds"] for r in rows if all(x is not None for x in r["seconds"])]
    summary = []
    for j, w in enumerate(args.waits):
        ratios = [o[j] / o[0] for o in ok]
        summary.append({"wait_s": w, "median_s": round(float(np.median([o[j] for o in ok])), 4),
                        "geomean_ratio": round(float(np.exp(np.mean(np.log(ratios)))), 3),
                        "faster_than_0.67x": sum(x < 0.67 for x in ratios),
                        "slower_than_1.5x": sum(x > 1.5 for x in ratios),
                        "max_ratio": round(max(ratios), 2), "of": len(ok)})
        print(summary[-1])
    run.write(args.out, rows=rows, summary=summary)


if __name__ == "__main__":
    main()
