"""Greedy success of policy folders side by side on probe seeds (``950000 + i``), to choose between them.

Probe seeds are neither the training validation seeds (900000+) nor the evaluation seeds
(1000000+, ``fearl eval``): a candidate is chosen here, and only the chosen one is then
evaluated with ``fearl eval``.  Each folder acts greedily and unshielded through
:class:`fearl.policy.deployed.DeployedPolicy` and :func:`fearl.evaluation.episodes.run_episodes`
(the loop ``fearl eval`` runs), on the same episodes; the env monitors the given spec.

Usage::

    python benchmarks/bench_probe_policies.py ENV FOLDER [FOLDER ...] [--episodes 100] [--spec FILE]
        [--out benchmarks/results/probe_policies.json]

Prints success +- standard error, violations, collisions and mean episode length per folder,
and the per-episode outcome pairs where the folders disagree.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from fearl.bench import BenchRun

ROOT = Path(__file__).resolve().parents[1]
PROBE_SEED0 = 950_000


def probe(env: str, folder: Path, episodes: int, spec_path: str | None) -> dict:
    from fearl.evaluation.episodes import EvalConfig, run_episodes
    from fearl.policy.deployed import DeployedPolicy
    from fearl.spec import load_spec
    from fearl.train.common import env_entry, make_env

    env_id, default_spec = env_entry(env)
    spec = load_spec(spec_path or default_spec)
    cfg = EvalConfig(episodes=episodes, seeds=1, seed0=PROBE_SEED0)  # probe seeds, never the evaluation seeds
    pol = DeployedPolicy(folder)
    t0 = time.perf_counter()
    r = run_episodes(lambda: make_env(env_id, max_steps=cfg.max_steps, spec=spec), pol.scores, cfg)
    recs = r["records"]
    return {"folder": str(folder), "module_s_digest": pol.module_s.digest, "episodes": len(recs),
            "success_rate": r["success_rate"], "success_se": r["success_se"],
            "violations": sum(bool(x["violation"]) for x in recs),
            "collisions": sum(bool(x["collision"]) for x in recs), "mean_steps": r["mean_steps"],
            "success": [bool(x["success"]) for x in recs], "wall_s": round(time.perf_counter() - t0, 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("env")
    ap.add_argument("folders", type=Path, nargs="+")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--spec", default=None)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "probe_policies.json")
    args = ap.parse_args()
    bench = BenchRun("probe_policies", args)
    import torch

    torch.set_num_threads(1)
    rows = []
    for f in args.folders:
        row = probe(args.env, f, args.episodes, args.spec)
        rows.append(row)
        print(f"{f}: success {100 * row['success_rate']:.1f} +- {100 * row['success_se']:.1f} % of {row['episodes']}, "
              f"violations {row['violations']}, collisions {row['collisions']}, mean steps {row['mean_steps']:.0f}, "
              f"{row['wall_s']} s", flush=True)
    if len(rows) > 1:
        diff = [i for i in range(len(rows[0]["success"])) if len({r["success"][i] for r in rows}) > 1]
        print(f"episodes where the folders disagree: {len(diff)} "
              f"({', '.join(f'{PROBE_SEED0 + i}: ' + '/'.join('S' if r['success'][i] else 'F' for r in rows) for i in diff)})")
    bench.write(args.out, env=args.env, probe_seeds=f"{PROBE_SEED0} + i", rows=rows)


if __name__ == "__main__":
    main()
