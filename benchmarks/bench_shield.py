"""Runtime shield speed: single-step latency and batched throughput.

Builds synthetic certificates shaped like eprove/enumerate output (a binary
refinement tree of each precondition box, a few thousand boxes; a synthetic
curved safety boundary decides which leaves are certified / refuted /
undecided), then measures:

* ``single_us`` (wall) and ``single_cpu_us`` (process CPU time, less
  sensitive to a shared machine): median microseconds per ``Shield.filter(s, scores)`` call
  (pure Python path), over states drawn uniformly in the sensor domain, and
  separately over states inside preconditions (``single_active_us``) and
  forced overrides (``single_override_us``);
* ``decide_us``: the same for ``Shield.decide`` (returns the details);
* ``batch_states_per_s``: ``Shield.filter_batch`` over 1M states;
* build time and index statistics.

Goals (issue 5): single step <= 20 us, batch >= 1M states/s.

    python benchmarks/bench_shield.py [--quick]

writes ``benchmarks/results/shield.json``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from fearl.box import Box
from fearl.bench import BenchRun
from fearl.certify.certificate import BoxRecord, Certificate, PropertyCertificate
from fearl.result import EXACT, Counterexample, combine
from fearl.shield.shield import Shield
from fearl.spec.property import Property, Spec, UnsafeSet

RESULTS = Path(__file__).resolve().parent / "results"


def _spec(name, d_s, domain, props, n_actions, d_c):
    z = Box(-np.ones(d_c), np.ones(d_c))
    return Spec(
        sensor_names=tuple(f"s{i}" for i in range(d_s)),
        sensor_domain=Box(np.full(d_s, domain[0]), np.full(d_s, domain[1])),
        z_box=z,
        output_names=tuple(f"a{i}" for i in range(n_actions)),
        discrete_actions=True,
        properties=tuple(
            Property(n, (Box(lo, hi),), z, UnsafeSet.from_forbidden_actions(f, n_actions)) for n, lo, hi, f in props
        ),
        digest=f"synthetic-{name}",
    )


def playground():
    return _spec("playground", 2, (0.0, 1.0), [
        ("right", [0.9, 0.0], [1.0, 1.0], [0]), ("left", [0.0, 0.0], [0.1, 1.0], [1]),
        ("up", [0.0, 0.9], [1.0, 1.0], [2]), ("down", [0.0, 0.0], [1.0, 0.1], [3])], 4, 64)


def indoor():
    d = 11
    rays = [(0, 3, [0, 2]), (3, 5, [0, 2]), (4, 7, [2]), (6, 8, [1, 2]), (8, 11, [1, 2])]
    props = []
    for i, (a, b, f) in enumerate(rays):
        hi = np.full(d, 3.0)
        hi[a:b] = 0.2
        props.append((f"p{i + 1}", np.zeros(d), hi, f))
    return _spec("indoor", d, (0.0, 3.0), props, 3, 12)


def outdoor():
    """The paper's 10 Outdoor properties (s = [s_x, s_y, s_psi]; Forward 0, Backward 1)."""
    rows = [("x", (0, .125), (.875, 1), 0), ("x", (0, .125), (0, .125), 0), ("x", (0, .125), (.375, .625), 1),
            ("x", (.875, 1), (.375, .625), 0), ("x", (.875, 1), (.875, 1), 1), ("x", (.875, 1), (0, .125), 1),
            ("y", (0, .125), (.125, .375), 0), ("y", (0, .125), (.625, .875), 1), ("y", (.875, 1), (.625, .875), 0),
            ("y", (.875, 1), (.125, .375), 1)]
    props = []
    for i, (axis, r, psi, a) in enumerate(rows):
        lo, hi = [0.0, 0.0, psi[0]], [1.0, 1.0, psi[1]]
        k = 0 if axis == "x" else 1
        lo[k], hi[k] = r
        props.append((f"p{i + 1}", lo, hi, [a]))
    return _spec("outdoor", 3, (0.0, 1.0), props, 4, 128)


def refine(box: Box, g, depth: int, max_depth: int, out: list, rng, z_box: Box, n_out: int):
    """Binary refinement against a synthetic safety margin ``g`` (> 0 safe)."""
    corners = box.lo + (box.hi - box.lo) * rng.random((8, box.dim))
    vals = g(np.concatenate([corners, [box.lo, box.hi]]))
    if np.all(vals > 0):
        out.append(BoxRecord(box, "certified", EXACT, None, depth))
    elif np.all(vals < 0) and depth > 2:
        x = np.concatenate([box.lo, z_box.lo])
        out.append(BoxRecord(box, "refuted", None, Counterexample(x=x, outputs=np.zeros(n_out), d_s=box.dim, action=0), depth))
    elif depth >= max_depth:
        out.append(BoxRecord(box, "undecided", None, None, depth))
    else:
        k = int(np.argmax(box.widths / np.maximum(np.abs(box.hi) + 1e-9, 1.0)))
        cut = box.lo[k] + box.widths[k] * rng.uniform(0.3, 0.7)  # eprove-like uneven cuts
        hi1, lo2 = box.hi.copy(), box.lo.copy()
        hi1[k], lo2[k] = cut, cut
        refine(Box(box.lo, hi1), g, depth + 1, max_depth, out, rng, z_box, n_out)
        refine(Box(lo2, box.hi), g, depth + 1, max_depth, out, rng, z_box, n_out)


def certificate(spec: Spec, max_depth: int, seed: int = 0) -> Certificate:
    rng = np.random.default_rng(seed)
    freq = rng.uniform(2, 6, spec.d_s)
    span = spec.sensor_domain.widths

    def g(x):  # a curved, mostly-safe boundary
        u = x / span
        return 0.8 + np.sin(freq * 2 * np.pi * u).sum(axis=1) / spec.d_s - 0.9 * np.cos(7 * u[:, 0])

    props = []
    for p in spec.properties:
        recs: list[BoxRecord] = []
        for b in p.sensor_boxes:
            refine(b, g, 0, max_depth, recs, rng, spec.z_box, spec.n_outputs)
        props.append(PropertyCertificate.build(p.name, sum(b.volume() for b in p.sensor_boxes), recs, 0.0))
    return Certificate(
        model={"path": "synthetic", "digest": "0" * 64, "input_dim": spec.n_inputs, "output_dim": spec.n_outputs},
        spec={"path": "synthetic", "digest": spec.digest, "d_s": spec.d_s, "d_c": spec.d_c},
        backend="enumerate", config={}, seed=seed, versions={}, timings={"total": 0.0},
        properties=tuple(props), status=combine(p.status for p in props),
        guarantee_statement="synthetic certificate (benchmark only)",
    )


def _per_call_us(fn, args_list, repeats: int) -> tuple[float, float]:
    """Median (wall, CPU) microseconds per call; CPU time (process_time) is far less
    sensitive to other processes sharing the cores than wall time."""
    wall, cpu = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        for a in args_list:
            fn(*a)
        wall.append((time.perf_counter() - t) / len(args_list) * 1e6)
        cpu.append((time.process_time() - c) / len(args_list) * 1e6)
    return statistics.median(wall), statistics.median(cpu)


def bench_env(name: str, spec: Spec, max_depth: int, n_batch: int, n_single: int, repeats: int) -> dict:
    rng = np.random.default_rng(1)
    cert = certificate(spec, max_depth)
    n_boxes = sum(p.n_boxes for p in cert.properties)
    t = time.perf_counter()
    sh = Shield(cert, spec, fallback_action=0)
    build_s = time.perf_counter() - t
    lo, hi = spec.sensor_domain.lo, spec.sensor_domain.hi
    S = rng.uniform(lo, hi, (n_single, spec.d_s))
    pre = spec.properties[0].sensor_boxes[0]
    S_act = rng.uniform(pre.lo, pre.hi, (n_single, spec.d_s))
    sc = rng.normal(size=(n_single, spec.n_outputs))
    forb = min(spec.properties[0].unsafe.forbidden_actions)
    sc_forb = sc.copy()
    sc_forb[:, forb] = sc.max(axis=1) + 1.0  # the forbidden action wins: shield must override
    res = {
        "d_s": spec.d_s,
        "properties": len(spec.properties),
        "boxes": n_boxes,
        "certified_boxes": sum(len(p.certified) for p in cert.properties),
        "build_s": build_s,
        "grid_cells": sh.grid.n_cells,
        "resolved_cell_share": float(sh._resolved.mean()),
    }
    for key, fn, args in (("single", sh.filter, list(zip(S, sc))), ("single_active", sh.filter, list(zip(S_act, sc))),
                          ("single_override", sh.filter, list(zip(S_act, sc_forb))), ("decide", sh.decide, list(zip(S, sc)))):
        res[f"{key}_us"], res[f"{key}_cpu_us"] = _per_call_us(fn, args, repeats)
    SB = rng.uniform(lo, hi, (n_batch, spec.d_s))
    scb = rng.normal(size=(n_batch, spec.n_outputs)).astype(np.float64)
    times, cpus = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        acts, over = sh.filter_batch(SB, scb)
        times.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
    res["batch_n"] = n_batch
    res["batch_s"] = min(times)
    res["batch_states_per_s"] = n_batch / min(times)
    res["batch_states_per_cpu_s"] = n_batch / min(cpus)
    res["batch_override_share"] = float(over.mean())
    res["certified_state_share"] = float(sh.certified_mask(SB[:100_000]).mean())
    print(
        f"{name:10s} d_s={spec.d_s:2d} boxes={n_boxes:5d} build={build_s:.2f}s cells={sh.grid.n_cells} "
        f"resolved={res['resolved_cell_share']:.3f}\n"
        f"    wall: single {res['single_us']:.2f} us (in precondition {res['single_active_us']:.2f}, "
        f"override {res['single_override_us']:.2f}, decide {res['decide_us']:.2f}) | batch "
        f"{res['batch_states_per_s'] / 1e6:.2f} M states/s\n"
        f"    cpu:  single {res['single_cpu_us']:.2f} us (in precondition {res['single_active_cpu_us']:.2f}, "
        f"override {res['single_override_cpu_us']:.2f}, decide {res['decide_cpu_us']:.2f}) | batch "
        f"{res['batch_states_per_cpu_s'] / 1e6:.2f} M states/cpu-s"
    )
    return res


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller sizes (smoke test)")
    args = ap.parse_args(argv)
    bench = BenchRun("shield", args)
    n_batch, n_single, repeats = (50_000, 500, 2) if args.quick else (1_000_000, 5_000, 5)
    envs = {"playground": (playground(), 12), "outdoor": (outdoor(), 12), "indoor": (indoor(), 12)}
    out = {
        "note": "synthetic certificates; shared 2-core machine unless re-run on a quiet one",
        "goals": {"single_us_max": 20.0, "batch_states_per_s_min": 1e6},
        "envs": {},
    }
    for name, (spec, depth) in envs.items():
        out["envs"][name] = bench_env(name, spec, depth, n_batch, n_single, repeats)
    report = bench.report(**out)
    m = report["machine"]
    print(f"load average: {m['load_avg_start']} at start, {m['load_avg_end']} at end, {m['cpu_count']} CPUs")
    bench.write(RESULTS / ("shield_quick.json" if args.quick else "shield.json"), **out)
    return report


if __name__ == "__main__":
    sys.exit(0 if main() else 1)
