"""Speed of safe-region certification on paper-shaped Module S networks.

For Playground (d_s=2, d_c=64, 4 actions, 4 properties), Indoor (d_s=11,
d_c=12, 3 actions, 5 properties) and Outdoor (d_s=3, d_c=128, 4 actions, 10
properties) it runs

* ``eprove`` (forall z) with the paper's settings (3500 points, depth 20,
  rho = 0.5 %, delta = 99.99 %),
* ``enumerate`` (exact) with its defaults,
* optionally a cross-check of a random sample of the accepted probabilistic boxes,

and prints time and certified / refuted / undecided shares next to the
paper's times (22.7 s, 1521.6 s, 3271.2 s) and the goals (eprove <= 1/20 of
the paper; enumerate <= 2x eprove with a certified share at most 5 points
lower).  Results go to ``benchmarks/results/certify.json``.

Models: ``models/<env>/module_s.onnx`` when it exists, else a seeded synthetic
2x32 ReLU head made "mostly safe" by construction (see :func:`synthetic_net`);
the JSON says which.

    python benchmarks/bench_certify.py [--envs playground indoor_nav outdoor_nav] [--quick] [--cross-check N]

``--equal-time S1 S2 ...`` (issue 12) instead runs ``eprove`` (paper settings)
and ``enumerate`` at each of these wall-clock budgets, one after the other in
the same process, and records both certified shares per budget (goal on
Indoor: eprove >= 97 % certified in <= 76 s, and never below enumerate's share
at equal time):

    python benchmarks/bench_certify.py --envs indoor_nav --equal-time 20 40 76 \
        --out benchmarks/results/certify_equal_time.json

``--model-dir indoor_sft --workers 2`` runs the shipped SFT model with the CLI's default of one
process per core (``benchmarks/results/certify_equal_time_indoor_sft.json``).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fearl.certify.api import certify  # noqa: E402
from fearl.bench import BenchRun  # noqa: E402
from fearl.nn.network import Network  # noqa: E402
from fearl.spec import load_spec  # noqa: E402

PAPER_SECONDS = {"playground": 22.7, "indoor_nav": 1521.6, "outdoor_nav": 3271.2}
PAPER_CERTIFIED = {"playground": 0.994, "indoor_nav": 0.789, "outdoor_nav": 0.827}
MODEL_DIRS = {"playground": "playground", "indoor_nav": "indoor", "outdoor_nav": "outdoor"}
PAPER_EPROVE = {"n_points": 3500, "max_depth": 20, "rho": 0.005, "delta": 0.9999}


def synthetic_net(spec, seed: int = 0, hidden: int = 32, penalty: float = 0.6, slope: float = 40.0) -> Network:
    """A seeded 2x32 ReLU head over ``[s; z]`` that is mostly safe for ``spec`` by construction.

    One first-layer "detector" neuron per property ``relu(1 + slope * sum_j t_j(s))``
    (``t_j`` = normalised distance inside each constrained side of the
    precondition), copied through the second layer, subtracts ``penalty`` times
    the random part's worst-case score advantage ``R`` (a sound CROWN bound of
    ``max (y_a - y_b)`` over the whole sensor domain x Z) from the property's
    forbidden actions: deeper than ``(1/penalty - 1)/slope`` inside a precondition
    the head is safe for every z; near its inner edges it may not be.  The
    other neurons are He-initialised over all inputs (so the head depends on z
    and on every sensor); near the inner edges of a precondition the random
    part can still win: the head is mostly, not entirely, safe.
    """
    rng = np.random.default_rng(seed)
    d_s, d_c, n_out = spec.d_s, spec.d_c, spec.n_outputs
    n_in = d_s + d_c
    props = spec.properties
    P = len(props)
    dom_lo, dom_w = spec.sensor_domain.lo, np.maximum(spec.sensor_domain.widths, 1e-12)
    W1 = np.zeros((hidden, n_in))
    b1 = np.zeros(hidden)
    W1[P:] = rng.normal(0, np.sqrt(2.0 / n_in), (hidden - P, n_in))
    W1[P:, :d_s] /= dom_w  # sensors normalised to [0, 1]
    b1[P:] = rng.normal(0, 0.1, hidden - P) - W1[P:, :d_s] @ dom_lo
    for i, p in enumerate(props):
        box = p.sensor_boxes[0]
        b1[i] = 1.0
        for j in range(d_s):
            if box.lo[j] > dom_lo[j] + 1e-12:  # s_j >= lo_j
                W1[i, j] += slope / dom_w[j]
                b1[i] -= slope * box.lo[j] / dom_w[j]
            if box.hi[j] < dom_lo[j] + dom_w[j] - 1e-12:  # s_j <= hi_j
                W1[i, j] -= slope / dom_w[j]
                b1[i] += slope * box.hi[j] / dom_w[j]
    W2 = np.zeros((hidden, hidden))
    b2 = np.zeros(hidden)
    W2[:P, :P] = np.eye(P)
    W2[P:, P:] = rng.normal(0, np.sqrt(2.0 / (hidden - P)), (hidden - P, hidden - P))
    b2[P:] = rng.normal(0, 0.1, hidden - P)
    W3 = np.zeros((n_out, hidden))
    W3[:, P:] = rng.normal(0, np.sqrt(1.0 / (hidden - P)), (n_out, hidden - P))
    b3 = rng.normal(0, 0.1, n_out)
    # worst-case advantage of any action over any other, over the sensor domain x Z (sound CROWN bound)
    from fearl.solvers.bounds import linear_lower_bounds

    rand = Network.from_layers([(W1, b1), (W2, b2), (W3, b3)])
    C = np.array([np.eye(n_out)[b] - np.eye(n_out)[a] for a in range(n_out) for b in range(n_out) if a != b])
    lo = np.concatenate([spec.sensor_domain.lo, spec.z_box.lo])[None]
    hi = np.concatenate([spec.sensor_domain.hi, spec.z_box.hi])[None]
    R = float(-linear_lower_bounds(rand, lo, hi, C).min())
    for i, p in enumerate(props):
        for a in p.unsafe.forbidden_actions or ():
            W3[a, i] -= penalty * R
    return Network.from_layers([(W1, b1), (W2, b2), (W3, b3)], name=f"synthetic-{seed}")


def load_model(env: str, spec, seed: int, synthetic: bool = False, model_dir: str | None = None):
    path = ROOT / "models" / (model_dir or MODEL_DIRS[env]) / "module_s.onnx"
    if path.exists() and not synthetic:
        from fearl.nn.onnx_io import load_onnx

        return load_onnx(path), str(path.relative_to(ROOT))
    return synthetic_net(spec, seed), f"synthetic (seed {seed}, benchmarks/bench_certify.py:synthetic_net)"


def _probabilistic_share(pc) -> float:
    """Share of a property's precondition certified by sampling only (NOT proofs)."""
    from fearl.certify.measure import measure_in
    from fearl.result import GuaranteeKind

    if not pc.region_volume:
        return 0.0
    v = sum(measure_in(r.box, pc.measure_dim) for r in pc.certified
            if r.guarantee is not None and r.guarantee.kind is GuaranteeKind.PROBABILISTIC)
    return float(v / pc.region_volume)


def run(env: str, backend: str, net, spec, config, seed: int, timeout: float | None, cross_check,
        workers: int = 1):
    t = time.perf_counter()
    cert = certify(net, spec, backend, config=config, seed=seed, timeout=timeout, cross_check=cross_check,
                   workers=workers)
    dt = time.perf_counter() - t
    c, r, u = cert.weighted_shares()
    prob = [_probabilistic_share(p) for p in cert.properties]
    vols = np.array([p.region_volume for p in cert.properties], dtype=np.float64)
    out = {
        "probabilistic_share": float(np.dot(vols / vols.sum(), prob)) if vols.sum() > 0 else 0.0,
        "backend": backend, "seconds": dt, "status": cert.status.value, "certified_share": c, "refuted_share": r,
        "undecided_share": u, "boxes": sum(p.n_boxes for p in cert.properties),
        "timings": {k: round(v, 4) for k, v in cert.timings.items()},
        "properties": [{"name": p.name, "status": p.status.value, "seconds": round(p.seconds, 4),
                        "certified_share": p.certified_share, "refuted_share": p.refuted_share,
                        "undecided_share": p.undecided_share, "boxes": p.n_boxes, "probabilistic_share": pr,
                        **({"false_positive_check": {k: v for k, v in p.false_positive_check.items() if k != "examples"}}
                           if p.false_positive_check else {})}
                       for p, pr in zip(cert.properties, prob)],
    }
    print(f"  {backend:15s} {dt:9.2f} s  certified {100*c:6.2f}%  refuted {100*r:6.2f}%  undecided {100*u:6.2f}%  "
          f"boxes {out['boxes']:6d}  status {cert.status.value}", flush=True)
    return out, cert


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--envs", nargs="+", default=list(PAPER_SECONDS))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="depth 12 instead of 20")
    ap.add_argument("--synthetic", action="store_true", help="use the synthetic head even where a shipped model exists")
    ap.add_argument("--no-joint", action="store_true", help="skip the eprove-joint-z (paper reading) run")
    ap.add_argument("--timeout", type=float, default=None, help="seconds per run")
    ap.add_argument("--model-dir", default=None, help="models/DIR instead of the env's default (e.g. indoor_sft)")
    ap.add_argument("--workers", type=int, default=1,
                    help="processes per certification (the CLI's default: one per core)")
    ap.add_argument("--cross-check", type=int, default=0, help="exactly re-decide this many sampled eprove boxes")
    ap.add_argument("--equal-time", type=float, nargs="+", default=None, metavar="S",
                    help="run eprove and enumerate at each of these budgets (seconds) and compare the shares")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "certify.json"))
    a = ap.parse_args(argv)
    bench = BenchRun("certify", a)
    if a.equal_time:
        return equal_time(a, bench)
    eprove_cfg = dict(PAPER_EPROVE)
    enum_cfg: dict = {}
    if a.quick:
        eprove_cfg["max_depth"] = 12
        enum_cfg["max_depth"] = 12
    results = {"settings": {"eprove": eprove_cfg, "enumerate": enum_cfg or "defaults", "seed": a.seed,
                            "quick": a.quick}, "envs": {}}
    for env in a.envs:
        spec = load_spec(ROOT / "specs" / f"{env}.spec")
        net, model = load_model(env, spec, a.seed, a.synthetic, a.model_dir)
        print(f"{env}: d_s={spec.d_s} d_c={spec.d_c} actions={spec.n_outputs} properties={len(spec.properties)}  "
              f"model: {model}  (paper: {PAPER_SECONDS[env]} s, {100*PAPER_CERTIFIED[env]:.1f}% certified)", flush=True)
        cc = {"engine": "exact", "max_boxes": a.cross_check, "box_timeout": 2.0, "volume_samples": 200} if a.cross_check else None
        ep, _ = run(env, "eprove", net, spec, eprove_cfg, a.seed, a.timeout, cc, a.workers)
        en, _ = run(env, "enumerate", net, spec, enum_cfg, a.seed, a.timeout, None, a.workers)
        jz = None
        if not a.no_joint:
            jcc = {"engine": "exact", "max_boxes": 10, "box_timeout": 2.0, "volume_samples": 200, "time_budget": 60.0}
            jz, _ = run(env, "eprove-joint-z", net, spec, eprove_cfg, a.seed, a.timeout, jcc if a.cross_check else None,
                        a.workers)
        goal_ep = PAPER_SECONDS[env] / 20
        row = {
            "model": model, "d_s": spec.d_s, "d_c": spec.d_c, "properties": len(spec.properties),
            "paper_seconds": PAPER_SECONDS[env], "goal_eprove_seconds": goal_ep,
            "eprove": ep, "enumerate": en, "eprove_joint_z": jz,
            # a run that timed out did not finish: it meets no goal
            "eprove_meets_goal": ep["seconds"] <= goal_ep and ep["status"] != "timeout" and ep["undecided_share"] < 0.5,
            "enumerate_within_2x": en["seconds"] <= 2 * ep["seconds"] and en["status"] != "timeout",
            "enumerate_share_gap_points": 100 * (ep["certified_share"] - en["certified_share"]),
        }
        row["enumerate_meets_goal"] = (row["enumerate_within_2x"] and row["enumerate_share_gap_points"] <= 5.0
                                       and en["undecided_share"] < 0.5 and row["eprove_meets_goal"])
        print(f"  goal eprove <= {goal_ep:.2f} s: {'met' if row['eprove_meets_goal'] else 'MISSED'}; enumerate/eprove "
              f"time {en['seconds'] / max(ep['seconds'], 1e-9):.2f}x, share gap {row['enumerate_share_gap_points']:.2f} points: "
              f"{'met' if row['enumerate_meets_goal'] else 'MISSED'}", flush=True)
        results["envs"][env] = row
    bench.write(a.out, **results)
    return 0


def equal_time(a, bench) -> int:
    """eprove (paper settings) vs enumerate at equal wall-clock budgets; writes ``a.out``."""
    from fearl.bench import load_avg

    eprove_cfg = dict(PAPER_EPROVE)
    results: dict = {"settings": {"eprove": eprove_cfg, "enumerate": "defaults", "seed": a.seed,
                                  "budgets_s": a.equal_time}, "envs": {}}
    for env in a.envs:
        spec = load_spec(ROOT / "specs" / f"{env}.spec")
        net, model = load_model(env, spec, a.seed, a.synthetic, a.model_dir)
        goal_s = PAPER_SECONDS[env] / 20
        print(f"{env}: model {model}; eprove vs enumerate at equal time (goal: >= 97 % certified in "
              f"<= {goal_s:.1f} s, never below enumerate)", flush=True)
        rows = []
        for t in a.equal_time:
            row = {"budget_s": t}
            for backend, cfg in (("eprove", eprove_cfg), ("enumerate", {})):
                load = load_avg()
                out, _ = run(env, backend, net, spec, cfg, a.seed, t, None, a.workers)
                out["load_avg_before"] = load
                row[backend] = out
            row["eprove_minus_enumerate_points"] = 100 * (row["eprove"]["certified_share"]
                                                          - row["enumerate"]["certified_share"])
            print(f"  budget {t:6.1f} s: eprove {100 * row['eprove']['certified_share']:6.2f} %  enumerate "
                  f"{100 * row['enumerate']['certified_share']:6.2f} %  ({row['eprove_minus_enumerate_points']:+.2f} "
                  f"points)", flush=True)
            rows.append(row)
        at_goal = [r for r in rows if r["budget_s"] <= goal_s]
        results["envs"][env] = {
            "model": model, "goal_eprove_seconds": goal_s, "rows": rows,
            "eprove_97_within_goal": any(r["eprove"]["certified_share"] >= 0.97 and r["eprove"]["seconds"] <= goal_s * 1.02
                                         for r in at_goal),
            "eprove_never_below_enumerate": all(r["eprove_minus_enumerate_points"] >= 0 for r in rows),
        }
    bench.write(a.out, **results)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
