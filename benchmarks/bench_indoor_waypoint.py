"""What the ``indoor_waypoint`` Module C hands Module S, and what a reactive head can do with it.

Two measurements, on validation-free seeds (50_000+ / 90_000+; never the evaluation seeds):

* ``pose``: the ViT's robot-pose error and the error after :meth:`WaypointPlanner.refine_pose`
  (LiDAR scan matching on the image's map), on every 10th state of ``--episodes`` expert episodes;
  with it, the time per refinement.
* ``controller``: closed-loop success of a scripted reactive controller (turn toward the bearing
  when it is off by more than ``--tol`` rad, else drive forward; the spec's forbidden actions
  masked, as a certified Module S would) fed with (a) the true goal's bearing, (b) the expert's path
  point from the true pose, (c) the same with Gaussian noise on the pose and goal, and, with
  ``--module-c``, (d) ``z[11]`` of that Module C.  This bounds what a reactive head gets from each
  readout; it is not the trained Module S.

Usage: python benchmarks/bench_indoor_waypoint.py [--module-c RUN/module_c] [--episodes 40]
Writes benchmarks/results/indoor_waypoint.json.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np

TL, TR, FW = 0, 1, 2


def controller(env, bearing, episodes: int, tol: float, seed0: int) -> dict:
    """Success / collision rates of the masked pursuit controller; ``bearing(env, obs) -> rad``."""
    succ = coll = steps = 0
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed0 + ep)
        for _ in range(env.max_steps):
            err = bearing(env, obs)
            a = (TL if err > 0 else TR) if abs(err) > tol else FW
            forb = env.monitor.forbidden(obs["safety"])
            if a in forb:
                order = [TL if err > 0 else TR, TR if err > 0 else TL, FW]
                a = next((b for b in order if b not in forb), order[0])
            obs, _, term, trunc, info = env.step(a)
            steps += 1
            if term or trunc:
                succ += bool(info["success"])
                coll += bool(info["collision"])
                break
    return {"episodes": episodes, "success": succ / episodes, "collision": coll / episodes,
            "success_se": math.sqrt(max(succ / episodes * (1 - succ / episodes), 1e-12) / episodes), "steps": steps}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--module-c", default=None, help="a structured Module C folder (an Indoor SFT run's module_c/)")
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--tol", type=float, default=0.25)
    ap.add_argument("--noise", type=float, nargs=2, default=(0.15, 0.14), metavar=("M", "RAD"))
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "indoor_waypoint.json"))
    args = ap.parse_args()
    from fearl.bench import BenchRun

    run = BenchRun("indoor_waypoint", args)
    from fearl.envs.indoor import IndoorNavEnv
    from fearl.envs.indoor_expert import IndoorExpert
    from fearl.policy.waypoint import WaypointPlanner

    env = IndoorNavEnv(image_size=96)
    expert, planner, rng = IndoorExpert(), WaypointPlanner(localize=False), np.random.default_rng(0)

    def wrap(a):
        return (a + math.pi) % (2 * math.pi) - math.pi

    def true_goal(e, obs):
        x, y, yaw = e.pose
        gx, gy = e.layout.goals[e.goal]
        return wrap(math.atan2(gy - y, gx - x) - yaw)

    def true_path(e, obs):
        x, y, yaw = e.pose
        tx, ty = expert.target(e)
        return wrap(math.atan2(ty - y, tx - x) - yaw)

    def noisy_path(e, obs):
        sp, sy = args.noise
        x, y, yaw = np.asarray(e.pose) + rng.normal(size=3) * (sp, sp, sy)
        g = e.layout.goals[e.goal] + rng.normal(size=2) * sp
        w, _ = planner.plan(obs["image"], obs["safety"], g, (x, y, yaw))
        return wrap(math.atan2(w[1] - y, w[0] - x) - yaw)

    res: dict = {"controller": {}}
    for name, fn in (("true_goal_bearing", true_goal), ("true_path_point", true_path), ("noisy_path_point", noisy_path)):
        res["controller"][name] = controller(env, fn, args.episodes, args.tol, 50_000)
        print(name, res["controller"][name], flush=True)

    if args.module_c:
        import torch

        from fearl.policy.structured import StructuredModuleC

        torch.set_num_threads(1)
        mc = StructuredModuleC.load(args.module_c)
        wp = mc.with_layout("indoor_waypoint")
        refiner = WaypointPlanner()
        errs = {"vit": [], "refined": []}
        spent = 0.0
        for ep in range(args.episodes):
            obs, _ = env.reset(seed=90_000 + ep)
            for t in range(300):
                if t % 10 == 0:
                    with torch.no_grad():
                        c = mc.labels(torch.from_numpy(obs["image"][None]))[0].double().numpy()
                    prior = (c[6] * 3, c[7] * 3, c[8] * math.pi)
                    t0 = time.perf_counter()
                    ref = refiner.refine_pose(obs["image"], obs["safety"], prior)
                    spent += time.perf_counter() - t0
                    x, y, yaw = env.pose
                    for k, p in (("vit", prior), ("refined", ref)):
                        errs[k].append((math.hypot(p[0] - x, p[1] - y), abs(math.degrees(wrap(p[2] - yaw)))))
                obs, _, term, trunc, _ = env.step(expert.act(env))
                if term or trunc:
                    break
        res["pose"] = {"views": len(errs["vit"]), "ms_per_refinement": 1000 * spent / max(len(errs["vit"]), 1)}
        for k, v in errs.items():
            a = np.asarray(v)
            res["pose"][k] = {f"{q}_{u}": float(np.percentile(a[:, i], p)) for i, u in enumerate(("m", "deg"))
                              for q, p in (("median", 50), ("p90", 90), ("p99", 99))}
        print("pose", res["pose"], flush=True)

        def module_c(e, obs):
            with torch.no_grad():
                z = wp(torch.from_numpy(obs["image"][None]), [obs["instruction"]], torch.from_numpy(obs["safety"][None]))
            return float(z[0, 11]) * math.pi

        res["controller"]["module_c_waypoint"] = controller(env, module_c, args.episodes, args.tol, 50_000)
        print("module_c_waypoint", res["controller"]["module_c_waypoint"], flush=True)
    run.write(args.out, **res)


if __name__ == "__main__":
    main()
