"""Playground: how much of the PPO + LoRA policy's failure is greedy 2-cycles (a diagnostic, not a policy).

The shipped policy (``models/playground``, ``memory = 0``) acts greedily on probe
seeds ``950000 + i`` (neither the training validation seeds 900000+ nor the
evaluation seeds 1000000+), through :func:`fearl.evaluation.episodes.run_episodes`
(the loop ``fearl eval`` runs), twice: as shipped, and with a hand-written
filter that replaces a greedy action undoing the previous one (Left after
Right, ...) by the next-best score.  The filtered action is NOT Module S's
argmax, so no certificate covers it: this measures the ceiling of breaking
2-cycles, which is what ``ModuleCConfig.last_proposal`` (Module C remembers the
previous proposal) tried to let Module S learn (docs/reproduction.md).

Usage::

    python benchmarks/bench_playground_cycles.py [--episodes 200] [--policy models/playground]

Prints the figures and writes ``benchmarks/results/playground_cycles.json``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from fearl.bench import BenchRun

ROOT = Path(__file__).resolve().parents[1]
PROBE_SEED0 = 950_000


def run(policy: Path, episodes: int, no_reverse: bool) -> dict:
    import fearl.evaluation.episodes as ep
    from fearl.envs.playground import REVERSE_ACTIONS, PlaygroundEnv
    from fearl.policy.deployed import DeployedPolicy

    pol = DeployedPolicy(policy)
    last: dict = {}

    def scores(obs, keys):
        sc = pol.scores(obs, keys).copy()
        for r, k in enumerate(keys):
            a = int(np.argmax(sc[r]))
            if no_reverse and k in last and a == REVERSE_ACTIONS[last[k]]:
                sc[r, a] = -np.inf  # the diagnostic's filter: next-best action
                a = int(np.argmax(sc[r]))
            last[k] = a
        return sc

    cfg = ep.EvalConfig(episodes=episodes, seeds=1, seed0=PROBE_SEED0)  # probe seeds, never the evaluation seeds
    t0 = time.perf_counter()
    r = ep.run_episodes(PlaygroundEnv, scores, cfg)
    recs = r["records"]
    hits = sum(x["collision"] and not x["success"] for x in recs)
    return {"no_reverse_filter": no_reverse, "episodes": len(recs), "success_rate": r["success_rate"],
            "success_se": r["success_se"], "obstacle_hits": hits,
            "time_outs": sum(not x["success"] for x in recs) - hits, "wall_s": round(time.perf_counter() - t0, 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--policy", type=Path, default=ROOT / "models" / "playground")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "playground_cycles.json")
    args = ap.parse_args()
    bench = BenchRun("playground_cycles", args)
    rows = []
    for flt in (False, True):
        row = run(args.policy, args.episodes, flt)
        rows.append(row)
        print(f"{'no-reverse filter' if flt else 'as shipped       '}: success {100 * row['success_rate']:.1f} +- "
              f"{100 * row['success_se']:.1f} % ({row['obstacle_hits']} hits, {row['time_outs']} time-outs of "
              f"{row['episodes']}), {row['wall_s']} s", flush=True)
    bench.write(args.out, probe_seeds=f"{PROBE_SEED0} + i", rows=rows,
                note="the filtered action is not Module S's argmax: a diagnostic, no certificate covers it")


if __name__ == "__main__":
    main()
