"""CPU cost per env step of the VLA Module C at the SmolVLM2-256M architecture (random init, no weights).

No SmolVLM weights are available offline, so this builds :class:`fearl.policy.vla.VLAModuleC`
from a config with the published SmolVLM2-256M-Video-Instruct sizes (SigLIP vision 768 wide,
12 layers, 512 px, patch 16, pixel-shuffle scale 4 -> 64 image tokens; SmolLM2 language model
576 wide, 30 layers, 9 heads / 3 KV heads, MLP 1536) -- the compute of the real model, with
FEARL's small word vocabulary instead of the 49k-token one (embedding lookups only) -- with
LoRA r=8 on the LM attention and the vision encoder frozen, and times:

* ``infer_s``: one forward pass for one observation (what a rollout step costs);
* ``train_s_per_sample``: forward + backward per sample of a PPO minibatch of ``--batch``;
* ``per_env_step_s``: ``infer_s + n_epochs * train_s_per_sample`` (PPO with ``--epochs``).

Usage: python benchmarks/bench_vla.py [--batch 2] [--epochs 4] [--threads 1]
Writes benchmarks/results/vla.json.  The machine is shared: numbers are upper bounds of cost.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

SMOLVLM2_256M = dict(image_size=512, patch_size=16, scale_factor=4, vision_hidden=768, vision_layers=12,
                     vision_heads=12, vision_intermediate=3072, text_hidden=576, text_layers=30, text_heads=9,
                     text_kv_heads=3, text_intermediate=1536)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, default=2)
    ap.add_argument("--epochs", type=int, default=4)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    from fearl.bench import BenchRun

    run = BenchRun("vla", args)

    from fearl.train.common import setup_torch

    torch = setup_torch(0, args.threads)
    from fearl.policy.vla import VLAConfig, VLAModuleC

    t0 = time.perf_counter()
    mc = VLAModuleC(VLAConfig(**SMOLVLM2_256M))
    build_s = time.perf_counter() - t0
    n_params = sum(p.numel() for p in mc.parameters())
    n_train = sum(p.numel() for p in mc.parameters() if p.requires_grad)
    img = (torch.rand(args.batch, 256, 256, 3) * 255).to(torch.uint8)
    texts = ["Go to the red region."] * args.batch
    mc.eval()
    with torch.no_grad():
        t0 = time.perf_counter()
        mc(img[:1], texts[:1])
        infer_s = time.perf_counter() - t0
    mc.train()
    t0 = time.perf_counter()
    z = mc(img, texts)
    z.sum().backward()
    train_s = (time.perf_counter() - t0) / args.batch
    res = {"architecture": "SmolVLM2-256M-Video-Instruct sizes, random init (no weights)", "sizes": SMOLVLM2_256M,
           "parameters": n_params, "trainable_parameters": n_train, "image_tokens": int(mc.backbone.image_seq_len),
           "threads": args.threads, "build_s": round(build_s, 2), "infer_s": round(infer_s, 3),
           "train_s_per_sample": round(train_s, 3), "ppo_epochs": args.epochs,
           "per_env_step_s": round(infer_s + args.epochs * train_s, 3),
           "note": "shared 2-core machine; upper bounds of cost"}
    print(json.dumps(res, indent=1))
    out = Path(__file__).parent / "results" / "vla.json"
    run.write(out, **res)


if __name__ == "__main__":
    main()
