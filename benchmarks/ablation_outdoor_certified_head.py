"""Ablation: the certified head stage on a DAgger student's frozen Module C (Outdoor, z in [-1,1]^128).

Loads a round checkpoint's Module C (CKPT/module_c), collects 150 teacher episodes, caches
[s; z] and fits a fresh Module S with fearl.train.imitation.fit_head under four settings
(no certified term; weight 1, margin 0.1; weight 0.2 for 100 epochs; weight 1, margin 0.02
for 100 epochs), then reports greedy validation success (30 episodes, seeds 900_000 + i) and
the sampled CROWN-IBP certified share.

Usage: python benchmarks/ablation_outdoor_certified_head.py CKPT TEACHER
Measured 2026-12-15 on the first run's round-0 checkpoint (ViT 64 px, 4 k states): every
certified setting reached a sampled share of 100 % (and `fearl verify --backend enumerate`
proves the weight-1 head for all z in 0.6 s) with per-step accuracy 0.195 and 0 % success;
without the term accuracy 0.745, sampled share 0 %, success 0 % (that Module C was too weak).
"""
import sys
import time, numpy as np, torch, sys
from dataclasses import replace
torch.set_num_threads(1)
from fearl.train.common import make_env, EXPERT_SEED0
from fearl.train.dagger import ResizeImage, collect, imitation_cfg
from fearl.train.teacher import Teacher
from fearl.train.imitation import Buffer, fit_head, validate
from fearl.train.losses import CertifiedTerm
from fearl.policy.module_c import ModuleC
from fearl.policy.module_s import ModuleS
from fearl.spec import load_spec
mc = ModuleC.load(sys.argv[1] + "/module_c")
teacher = Teacher.load(sys.argv[2])
env = ResizeImage(make_env("fearl/OutdoorNav-v0", max_steps=40), 64)
buf = Buffer(); rng = np.random.default_rng(0)
t=time.perf_counter()
for i in range(150): collect(env, teacher.act, buf, seed=EXPERT_SEED0+i, beta=1.0, rng=rng, max_steps=40)
print("collected", len(buf), time.perf_counter()-t, flush=True)
spec = load_spec("specs/outdoor_nav.spec")
for name, kw, cw in [("nospec", dict(head_spec_weight=0.0), 1.0), ("w1", {}, 1.0), ("w0.2_long", dict(head_spec_weight=0.2, head_epochs=100, head_spec_ramp=60), 1.0), ("w1_m0.02_long", dict(head_epochs=100, head_spec_ramp=60), 0.02)]:
    torch.manual_seed(0)
    head = ModuleS(3+128, (32,32), 4)
    cert = CertifiedTerm(spec, 128, samples=128, margin=cw, seed=0) if cw != 1.0 else CertifiedTerm(spec, 128, samples=128, margin=0.1, seed=0)
    cfg = replace(imitation_cfg(), **kw)
    t=time.perf_counter()
    fit_head(mc, head, buf, cfg=cfg, cert=cert, g=torch.Generator().manual_seed(0), log=print, stage=name, history=[], t0=t)
    v = validate(env, mc, head, 30, max_steps=40)
    print(name, v, "share", cert.share(head), round(time.perf_counter()-t,1), flush=True)
