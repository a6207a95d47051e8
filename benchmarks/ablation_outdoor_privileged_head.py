"""Ablation: Module S (2 x 32 ReLU) + DAgger from the PPO teacher with an EXACT target in z (no ViT).

Tells whether the Outdoor student's bottleneck is Module S / DAgger or the ViT's localisation:
z = the instructed target's (x, y) ("target") or its offset in the robot frame ("local")
from the simulator, 200 episodes per round, beta = 0.5^r, 150 epochs per round, greedy
validation on seeds 900_000 + i (50 episodes).  Needs a teacher: TEACHER (default
out/teacher_saved/teacher.zip, written by `fearl train dagger outdoor`).

Usage: python benchmarks/ablation_outdoor_privileged_head.py [TEACHER]
Measured 2026-12-15 (shared 2-core machine): target: round 0 50 %, rounds 1-3 100 %;
local: 100 % from round 0.
"""
import sys
import numpy as np, torch
torch.set_num_threads(1); torch.manual_seed(0)
from fearl.train.common import make_env, VAL_SEED0, EXPERT_SEED0, DAGGER_SEED0
from fearl.train.teacher import Teacher, teacher_features
from fearl.policy.module_s import ModuleS
teacher = Teacher.load(sys.argv[1] if len(sys.argv) > 1 else "out/teacher_saved/teacher.zip")
env = make_env("fearl/OutdoorNav-v0", max_steps=40, render_image=False)
def feats(env, mode):
    f = teacher_features(env); s = env.unwrapped.privileged_state()
    from fearl.envs.outdoor import safety_vector
    sv = safety_vector(*s["pose"])
    if mode == "target": z = f[4:6]
    elif mode == "local": z = f[6:8]
    return np.concatenate([sv, z]).astype(np.float32)
for mode in ["target", "local"]:
    X, Y = [], []
    head = ModuleS(5, (32,32), 4)
    opt = torch.optim.Adam(head.parameters(), lr=3e-3)
    rng = np.random.default_rng(0)
    for rnd in range(4):
        for i in range(200):
            env.reset(seed=(EXPERT_SEED0 if rnd == 0 else DAGGER_SEED0 + 1000*rnd) + i)
            for t in range(40):
                x = feats(env, mode); a_t = teacher.act(env); X.append(x); Y.append(a_t)
                a = a_t if rnd == 0 or rng.random() < 0.5**rnd else int(head(torch.from_numpy(x)[None]).argmax())
                _,_,te,tr,_ = env.step(a)
                if te or tr: break
        Xt, Yt = torch.from_numpy(np.stack(X)), torch.tensor(Y)
        for ep in range(150):
            perm = torch.randperm(len(Yt))
            for j in range(0, len(Yt), 256):
                idx = perm[j:j+256]
                loss = torch.nn.functional.cross_entropy(head(Xt[idx]), Yt[idx]); opt.zero_grad(); loss.backward(); opt.step()
        acc = float((head(Xt).argmax(1) == Yt).float().mean())
        succ = 0
        for i in range(50):
            env.reset(seed=VAL_SEED0+i)
            for t in range(40):
                a = int(head(torch.from_numpy(feats(env, mode))[None]).argmax())
                _,_,te,tr,info = env.step(a)
                if te or tr: break
            succ += info["success"]
        print(mode, rnd, len(Yt), "acc", round(acc,3), "val success", succ/50, flush=True)
