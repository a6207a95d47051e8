"""Training throughput of the decomposed policy with Module C in the loop (Playground).

Measures, with one torch thread, the Module C of ``--config`` (default: the shipped
``models/playground/train_config.toml``: all-MiniLM-L6-v2 text + ViT 96 px / patch 12 / hidden
64 / 2 layers + the 48 px agent-centred view, LoRA r=8 on both backbones):

* ``text_encode``: encoding a batch of 64 instructions drawn from the 30 prompts, with the
  per-batch de-duplication (what training does) vs. encoding every row (no de-duplication);
* ``ppo``: SB3 PPO env-steps/s over ``--steps`` steps (8 envs, 64-step rollouts, 4 epochs,
  minibatch 256: rollouts + updates + the certified steps);
* ``rollout``: policy inference + env steps only.

Usage: python benchmarks/bench_train.py [--steps 2048] [--config FILE]
Writes benchmarks/results/train.json.  The machine is shared: numbers are upper bounds of cost.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=2048)
    ap.add_argument("--config", default=str(Path(__file__).resolve().parents[1] / "models/playground/train_config.toml"))
    args = ap.parse_args()
    from fearl.bench import BenchRun

    run = BenchRun("train", args)

    from fearl.train.common import setup_torch

    torch = setup_torch(0, 1)
    import numpy as np

    from fearl.envs.prompts import PLAYGROUND_PROMPTS
    from fearl.policy.module_c import ModuleC
    from fearl.train.common import load_config
    from fearl.train.ppo import PPOConfig

    pcfg = load_config(PPOConfig, args.config)
    mc = ModuleC(pcfg.module_c)
    mc.add_lora(pcfg.lora)
    rng = np.random.default_rng(0)
    texts = [PLAYGROUND_PROMPTS[g][k] for g, k in zip(rng.integers(0, 3, 64), rng.integers(0, 10, 64))]
    res: dict = {"threads": 1, "config": Path(args.config).name, "vision_source": mc.vision.source}
    mc.train()
    t = time.perf_counter()
    for _ in range(3):
        e = mc.text(texts)
        e.sum().backward()
    dedup = (time.perf_counter() - t) / 3
    t = time.perf_counter()
    for _ in range(3):
        e = mc.text(texts, dedupe=False)
        e.sum().backward()
    full = (time.perf_counter() - t) / 3
    res["text_encode"] = {"batch": 64, "unique": len(set(texts)), "dedup_fwd_bwd_s": round(dedup, 3),
                          "all_rows_fwd_bwd_s": round(full, 3)}

    from stable_baselines3.common.env_util import make_vec_env

    from fearl.policy.sb3 import SB3Observation, policy_kwargs
    from fearl.train.common import make_env
    from fearl.train.ppo import attach_certified, certified_term, make_certified_ppo
    from fearl.spec import load_spec

    venv = make_vec_env(lambda: SB3Observation(make_env("fearl/Playground-v0", max_steps=500)), n_envs=8, seed=0)
    PPO = make_certified_ppo()
    model = PPO("MultiInputPolicy", venv, n_steps=64, batch_size=256, n_epochs=4, learning_rate=1e-4,
                policy_kwargs=policy_kwargs(mc), device="cpu", seed=0)
    cert = certified_term(pcfg.certified, load_spec(Path(__file__).resolve().parents[1] / "specs/playground.spec"),
                          mc.d_c, seed=0)
    if cert is not None:
        attach_certified(model, cert, pcfg.certified)
    t = time.perf_counter()
    model.learn(total_timesteps=args.steps)
    ppo_s = time.perf_counter() - t
    res["ppo"] = {"steps": int(model.num_timesteps), "seconds": round(ppo_s, 1),
                  "env_steps_per_s": round(model.num_timesteps / ppo_s, 1)}
    obs = venv.reset()
    t = time.perf_counter()
    n = 0
    while n < 1024:
        a, _ = model.predict(obs, deterministic=True)
        obs, *_ = venv.step(a)
        n += 8
    res["rollout"] = {"steps": n, "env_steps_per_s": round(n / (time.perf_counter() - t), 1)}
    out = Path(__file__).resolve().parent / "results" / "train.json"
    print(json.dumps(res, indent=2))
    run.write(out, **res)


if __name__ == "__main__":
    main()
