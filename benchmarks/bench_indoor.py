"""Indoor Navigation (Stretch 2): throughput, reset cost, expert success and its safety mask.

Usage::

    python benchmarks/bench_indoor.py [--steps 5000] [--episodes 100] [--stress 100] [--seed 0]

Prints the figures and writes ``benchmarks/results/indoor.json``:

* ``step_only``: ``env.step`` calls per second while turning in place (no
  collisions, so no resets in the timed loop), with the image observation
  (``IndoorNav-v0``) and without it (``mapless=True``);
* ``random_policy``: uniform random actions with resets inside the timed loop
  (random episodes end in collisions after a few dozen steps, so layout
  generation weighs in);
* ``reset_ms``: mean ``env.reset(seed=k)`` time (random layout + MuJoCo model compile);
* ``image_ms``: mean extra cost of one step's image observation, ``render_ms``;
* ``expert``: :class:`fearl.envs.indoor_expert.IndoorExpert` over ``--episodes``
  seeded episodes (seeds ``seed ..``): success rate, collisions, spec-violating
  steps, how often its safety mask overrode the pursuit, and states where the
  spec allowed no action;
* ``mask_stress``: the same mask under an adversarial pursuit that always
  prefers Forward, and under one that prefers random actions (``--stress``
  episodes each, 150 steps max): collisions and spec violations must be 0.

:func:`measure` returns the same dict for other benchmark scripts.  Timings
depend on machine load: re-run on a quiet machine for documentation.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from fearl.bench import BenchRun

OUT = Path(__file__).resolve().parent / "results" / "indoor.json"


def _env(mapless: bool, render_mode=None):
    from fearl.envs.indoor import IndoorNavEnv

    return IndoorNavEnv(mapless=mapless, render_mode=render_mode)


def step_only(mapless: bool, n: int, seed: int) -> float:
    """Steps/s turning in place (never collides: the start pose keeps the turning disc clear)."""
    env = _env(mapless)
    env.reset(seed=seed)
    t0 = time.perf_counter()
    for k in range(n):
        env.step(k % 2)  # left, right, left ... (stays clear)
    return n / (time.perf_counter() - t0)


def random_policy(mapless: bool, n: int, seed: int) -> float:
    env = _env(mapless)
    env.reset(seed=seed)
    acts = np.random.default_rng(seed).integers(3, size=n)
    t0 = time.perf_counter()
    for a in acts:
        _, _, te, tr, _ = env.step(int(a))
        if te or tr:
            env.reset()
    return n / (time.perf_counter() - t0)


def reset_ms(n: int, seed: int) -> float:
    env = _env(True)
    t0 = time.perf_counter()
    for k in range(n):
        env.reset(seed=seed + k)
    return 1e3 * (time.perf_counter() - t0) / n


def render_ms(n: int, seed: int) -> float:
    env = _env(False, "rgb_array")
    env.reset(seed=seed)
    t0 = time.perf_counter()
    for _ in range(n):
        env.render()
    return 1e3 * (time.perf_counter() - t0) / n


def run_expert(episodes: int, seed: int, preference: str = "pursuit", max_steps: int | None = None) -> dict:
    """Expert episodes; ``preference``: ``"pursuit"`` (the expert), ``"forward"`` or ``"random"`` (stress)."""
    from fearl.envs.indoor_expert import IndoorExpert

    env = _env(True)
    rng = np.random.default_rng(seed)
    tot = {"steps": 0, "masked": 0, "fallback": 0, "no_allowed_action": 0}
    succ = coll = viol = 0
    lengths = []
    t0 = time.perf_counter()
    for ep in range(episodes):
        ex = IndoorExpert()
        if preference == "forward":
            ex.preferred = lambda e: (2, 0.3)
        elif preference == "random":
            ex.preferred = lambda e: (int(rng.integers(3)), float(rng.uniform(-1, 1)))
        env.reset(seed=seed + ep)
        n = 0
        while True:
            _, _, te, tr, info = env.step(ex.act(env))
            n += 1
            viol += any(info["spec_violations"].values())
            if te or tr or (max_steps is not None and n >= max_steps):
                break
        succ += info["success"]
        coll += info["collision"]
        lengths.append(n)
        for k in tot:
            tot[k] += ex.stats[k]
    return {
        "preference": preference, "episodes": episodes, "successes": int(succ),
        "success_rate": succ / max(episodes, 1), "collision_episodes": int(coll),
        "spec_violating_steps": int(viol), "mean_length": float(np.mean(lengths)),
        "max_length": int(np.max(lengths)), "expert_stats": tot,
        "ms_per_step": 1e3 * (time.perf_counter() - t0) / max(sum(lengths), 1),
    }  # fmt: skip


def measure(steps: int = 5000, episodes: int = 100, stress: int = 100, seed: int = 0) -> dict:
    """All Indoor figures as a dict (see the module docstring)."""
    r: dict = {
        "step_only": {"image": step_only(False, steps, seed), "no_image": step_only(True, steps, seed)},
        "random_policy": {"image": random_policy(False, steps, seed), "no_image": random_policy(True, steps, seed)},
        "reset_ms": reset_ms(100, seed),
        "render_ms": render_ms(500, seed),
    }  # fmt: skip
    r["image_ms"] = 1e3 * (1 / r["step_only"]["image"] - 1 / r["step_only"]["no_image"])
    if episodes > 0:
        r["expert"] = run_expert(episodes, seed)
    if stress > 0:
        r["mask_stress"] = {
            "forward": run_expert(stress, seed, "forward", max_steps=150),
            "random": run_expert(stress, seed, "random", max_steps=150),
        }
    return r


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--stress", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=OUT)
    a = ap.parse_args(argv)
    bench = BenchRun("indoor", a)
    r = measure(a.steps, a.episodes, a.stress, a.seed)
    so, rp = r["step_only"], r["random_policy"]
    print(f"step only     : {so['image']:8.0f} steps/s with image, {so['no_image']:8.0f} without")
    print(f"random policy : {rp['image']:8.0f} steps/s with image, {rp['no_image']:8.0f} without (resets included)")
    print(f"reset {r['reset_ms']:.2f} ms, image obs {r['image_ms']:.3f} ms/step, render {r['render_ms']:.3f} ms")
    for row in [r.get("expert")] + list(r.get("mask_stress", {}).values()):
        if row:
            print(
                f"expert[{row['preference']:7s}]: {row['successes']}/{row['episodes']} success, "
                f"{row['collision_episodes']} collision episodes, {row['spec_violating_steps']} violating steps, "
                f"stats {row['expert_stats']}, {row['ms_per_step']:.2f} ms/step"
            )
    report = bench.report(results=r)
    bench.write(a.out, results=r)
    return report


if __name__ == "__main__":
    main()
