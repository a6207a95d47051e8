"""Playground: greedy success of the shipped policy against Module C's memory (``ModuleCConfig.memory``).

The shipped weights (``models/playground``) acted with ``memory`` set to each
value given, on probe seeds ``950000 + i`` (neither the training validation
seeds 900000+ nor the evaluation seeds 1000000+), greedy, unshielded, through
:class:`fearl.policy.deployed.DeployedPolicy` and
:func:`fearl.evaluation.episodes.run_episodes` (the loop ``fearl eval`` runs).
Outcomes per episode: success, obstacle hit, or time-out (500 steps; the
greedy-action cycles).  This is how ``memory = 0`` was chosen for the shipped
policy (docs/reproduction.md).

Usage::

    python benchmarks/bench_playground_memory.py [--episodes 200] [--memory 1 0.05 0]

Prints the figures and writes ``benchmarks/results/playground_memory.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

from fearl.bench import BenchRun

ROOT = Path(__file__).resolve().parents[1]
PROBE_SEED0 = 950_000


def run(memory: float, episodes: int, policy: Path) -> dict:
    import fearl.evaluation.episodes as ep
    from fearl.envs.playground import PlaygroundEnv
    from fearl.policy.deployed import DeployedPolicy
    from fearl.policy.memory import EpisodeMemory, has_memory

    pol = DeployedPolicy(policy)
    pol.module_c.cfg = dataclasses.replace(pol.module_c.cfg, memory=memory)
    pol.memory = EpisodeMemory(pol.module_c) if has_memory(pol.module_c) else None
    cfg = ep.EvalConfig(episodes=episodes, seeds=1, seed0=PROBE_SEED0)  # probe seeds, never the evaluation seeds
    t0 = time.perf_counter()
    r = ep.run_episodes(PlaygroundEnv, pol.scores, cfg)
    wall = time.perf_counter() - t0
    recs = r["records"]
    hits = sum(x["collision"] and not x["success"] for x in recs)
    return {"memory": memory, "episodes": len(recs), "success_rate": r["success_rate"], "success_se": r["success_se"],
            "obstacle_hits": hits, "time_outs": sum(not x["success"] for x in recs) - hits,
            "mean_steps": r["mean_steps"], "wall_s": round(wall, 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--memory", type=float, nargs="+", default=[1.0, 0.3, 0.05, 0.0])
    ap.add_argument("--policy", type=Path, default=ROOT / "models" / "playground")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "playground_memory.json")
    args = ap.parse_args()
    bench = BenchRun("playground_memory", args)
    rows = []
    for m in args.memory:
        row = run(m, args.episodes, args.policy)
        rows.append(row)
        print(f"memory {m:g}: success {100 * row['success_rate']:.1f} +- {100 * row['success_se']:.1f} % "
              f"({row['obstacle_hits']} hits, {row['time_outs']} time-outs of {row['episodes']}), {row['wall_s']} s",
              flush=True)
    bench.write(args.out, probe_seeds=f"{PROBE_SEED0} + i", rows=rows)


if __name__ == "__main__":
    main()
