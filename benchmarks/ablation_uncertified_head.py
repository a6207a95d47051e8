"""Ablation: the shipped Module C with a Module S head trained WITHOUT the certified term.

Shows the gap between joint (s, z) sampling (the paper's eprove, ``eprove-joint-z``) and a
for-all-z decision on a head that was not certified-trained.  The head is fit by cross-entropy
only on ``--states`` labelled states (one per fresh layout, seeds 300000+, the warm start's
range: no evaluation seed), with ``z`` from the shipped Module C, same architecture (66-32-32-4),
same seed.  Writes ``out/ablation/module_s_uncertified.onnx``; the certificates come from
``fearl verify`` (see docs/reproduction.md).

Usage: python benchmarks/ablation_uncertified_head.py [--policy models/playground] [--states 4000]
"""

from __future__ import annotations

import argparse
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--policy", default="models/playground")
    ap.add_argument("--states", type=int, default=4000)
    ap.add_argument("--epochs", type=int, default=150)
    ap.add_argument("--out", default="out/ablation")
    args = ap.parse_args()

    from fearl.train.common import STATE_SEED0, make_env, setup_torch

    torch = setup_torch(0, 1)
    import numpy as np

    from fearl.envs.experts import expert_for
    from fearl.policy.deployed import DeployedPolicy
    from fearl.policy.module_s import ModuleS, export_onnx
    from fearl.train.losses import imitation_loss

    pol = DeployedPolicy(args.policy)
    env = make_env("fearl/Playground-v0")
    ex = expert_for(env)
    obs_l, acts = [], []
    for i in range(args.states):
        obs, _ = env.reset(seed=STATE_SEED0 + i)
        obs_l.append(obs)
        acts.append(ex.act(env.unwrapped))
    z = np.concatenate([pol.context(obs_l[i : i + 256]) for i in range(0, len(obs_l), 256)])
    s = np.stack([o["safety"] for o in obs_l]).astype(np.float64)
    x = torch.from_numpy(np.concatenate([s, z], 1)).float()
    y = torch.tensor(acts)
    head = ModuleS(x.shape[1], (32, 32), 4)
    opt = torch.optim.Adam(head.parameters(), lr=3e-3)
    g = torch.Generator().manual_seed(0)
    for _ in range(args.epochs):
        perm = torch.randperm(len(y), generator=g)
        for i in range(0, len(y), 512):
            idx = perm[i : i + 512]
            loss = imitation_loss(head(x[idx]), y[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
    acc = float((head(x).argmax(1) == y).float().mean())
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    export_onnx(head, out / "module_s_uncertified.onnx")
    print(f"train accuracy {acc:.3f} on {len(y)} states -> {out / 'module_s_uncertified.onnx'}")


if __name__ == "__main__":
    main()
