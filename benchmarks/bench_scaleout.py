"""Scale-out throughput, 1 vs 2 workers (issue 12 item 5; goal: >= 1.7x on 2 workers).

Two workloads, each run through the library entry point the CLI calls, once
with ``workers=1`` (one process, today's path) and once with ``workers=2``
(two local processes, :mod:`fearl.parallel`), wall time from the call to its
return (the pool's start-up included):

1. **sweep** -- ``--sweep-n`` ACAS Xu property-1 instances of the VNN-COMP kit
   (``$FEARL_SHARED/bench/vnncomp/acasxu`` or ``../shared/...``, the first lines of its
   ``instances.csv``; ~1 s each), :func:`fearl.vnncomp.solve_instances`,
   backend ``exact``, once as shipped (its MILP race may use a second
   process per instance) and once with ``portfolio = false`` (one process
   per instance).  Throughput = instances per wall second.
2. **certify** -- ``enumerate`` certification of the shipped Indoor Module S
   (``models/indoor``, ``specs/indoor_nav.spec``: 5 properties, 11 sensors,
   12 context dims) with a bounded box budget (``--max-boxes``,
   ``--box-timeout``) so that it finishes without a deadline,
   :func:`fearl.certify.certify`.  Throughput = properties per wall second.
3. **certify one property** -- the same with ONE property of that spec
   (``--one-property``, default ``p1_left_rays_close``) cut into ``--shards``
   shards (:mod:`fearl.certify.shards`, box-level scale-out): the unit of
   work is then a piece of the property's precondition.  Both runs use the
   same shards, so they must give the same certificate.

A **control** runs first: four equal pure-Python CPU-bound items through the
same executor, 1 vs 2 workers -- the parallelism the machine gives at that
moment (on an idle 2-core machine ~1.9x; a busy neighbour in another
scheduling group halves it).  A second control does the same with numpy
work shaped like the solvers' (batched 2x32 forward and backward passes),
whose two processes compete for more than the cores (caches, memory): on
2026-12-22 it gave 1.35-1.92x in three runs on a busy host, the Python
control 1.18-1.98x in the same runs.  Each run also records ``cores_used`` (CPU
seconds of the process and its children per wall second).

Both runs of a workload must give the same answers (verdicts per instance;
statuses, shares and the content digest of the certificate) -- the JSON says
whether they did.  On a shared machine the ratio is below what two idle cores
give: the machine's load average is recorded at the start and the end.

Usage::

    python benchmarks/bench_scaleout.py [--sweep-n 16] [--max-boxes 40] [--box-timeout 0.5] [--skip-certify]
        [--skip-one-property] [--skip-no-portfolio] [--file-order]

With several workers a sweep hands out the instances biggest first
(``solve_instances(order="estimate")``); ``--file-order`` also times the
CSV's order on 2 workers, in the same run.

Prints the figures and writes ``benchmarks/results/scaleout.json``.
"""

from __future__ import annotations

import argparse
import csv
import os
import tempfile
import time
from pathlib import Path

from fearl.bench import BenchRun, load_avg

ROOT = Path(__file__).resolve().parents[1]
KIT = Path(os.environ.get("FEARL_SHARED", ROOT.parent / "shared")) / "bench" / "vnncomp"


def _cpu() -> float:
    """CPU seconds of this process and its waited-for children (the pool's workers, the MILP races)."""
    import resource

    a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime


def busy(shared, item, seed, slot) -> float:
    """Pure-Python CPU work (the control): its CPU seconds."""
    t = time.process_time()
    x = 0
    for i in range(shared):
        x += i
    return time.process_time() - t


def busy_numpy(shared, item, seed, slot) -> float:
    """Numpy work shaped like the solvers' (the second control): batched 2x32 forward/backward passes."""
    import numpy as np

    from fearl.solvers.bounds import single_blas

    t = time.process_time()
    rng = np.random.default_rng(item)
    a, w1, w2 = rng.random((2048, 66)), rng.random((32, 66)), rng.random((32, 32))
    with single_blas():
        for _ in range(shared):
            h = np.maximum(np.maximum(a @ w1.T, 0.0) @ w2.T, 0.0)
            h @ w2
    return time.process_time() - t


def run_control(workers: int, n_loop: int, item=busy) -> dict:
    """4 equal CPU-bound items through the same executor: how many cores this machine gives now."""
    from fearl.parallel import executor

    c0, t0 = _cpu(), time.perf_counter()
    cpu = executor(workers).map(item, range(4), shared=n_loop)
    wall = time.perf_counter() - t0
    return {"workers": workers, "wall_s": round(wall, 3), "item_cpu_s": [round(c, 3) for c in cpu],
            "cores_used": round((_cpu() - c0) / wall, 3)}


def sweep_instances(n: int, kit: Path) -> list:
    """The first ``n`` ACAS Xu property-1 instances, with the kit's timeouts."""
    from fearl.vnncomp import read_instances_csv

    src = kit / "acasxu" / "instances.csv"
    rows = [r for r in csv.reader(src.read_text().splitlines()) if r and "prop_1." in r[1]][:n]
    tmp = Path(tempfile.mkdtemp(prefix="scaleout-")) / "instances.csv"
    tmp.write_text("".join(f"{src.parent / o.strip()},{src.parent / v.strip()},{t.strip()}\n" for o, v, t in rows))
    return read_instances_csv(tmp)


def run_sweep(todo, workers: int, seed: int, config=None, order: str = "estimate") -> dict:
    from fearl.vnncomp import solve_instances

    from fearl.parallel import start_method

    load0 = load_avg()
    how = start_method()  # fork (ms) or spawn (1-2 s per worker: fresh interpreters)
    c0, t0 = _cpu(), time.perf_counter()
    rows = solve_instances(todo, backend="exact", config=config, seed=seed, workers=workers, order=order)
    wall = time.perf_counter() - t0
    cores = (_cpu() - c0) / wall
    words = [r.word for _, r in rows]
    return {"workers": workers, "order": order, "start_method": how, "wall_s": round(wall, 3), "instances": len(rows),
            "throughput_per_s": round(len(rows) / wall, 4), "answers": words,
            "sum_instance_s": round(sum(r.seconds for _, r in rows), 3), "cores_used": round(cores, 3),
            "instance_s": [round(r.seconds, 3) for _, r in rows],
            "load_avg_start": load0,
            "load_avg_end": load_avg()}


def run_certify(workers: int, seed: int, max_boxes: int, box_timeout: float, shards: int = 1,
                only: str | None = None) -> dict:
    import dataclasses

    from fearl.certify import certify
    from fearl.spec import load_spec

    spec = load_spec(ROOT / "specs" / "indoor_nav.spec")
    if only is not None:
        spec = dataclasses.replace(spec, properties=tuple(p for p in spec.properties if p.name == only))
    load0 = load_avg()
    c0, t0 = _cpu(), time.perf_counter()
    cert = certify(ROOT / "models" / "indoor" / "module_s.onnx", spec, "enumerate",
                   config={"max_boxes": max_boxes, "box_timeout": box_timeout, "shards": shards}, seed=seed,
                   workers=workers)
    wall = time.perf_counter() - t0
    return {"workers": workers, "shards": shards, "wall_s": round(wall, 3),
            "cores_used": round((_cpu() - c0) / wall, 3), "properties": len(cert.properties),
            "throughput_per_s": round(len(cert.properties) / wall, 4),
            "per_property": [{"name": p.name, "status": p.status.value, "certified": round(p.certified_share, 6),
                              "refuted": round(p.refuted_share, 6), "seconds": round(p.seconds, 3)}
                             for p in cert.properties],
            "content_digest": cert.content_digest(), "load_avg_start": load0, "load_avg_end": load_avg()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sweep-n", type=int, default=16)
    ap.add_argument("--kit", type=Path, default=KIT)
    ap.add_argument("--max-boxes", type=int, default=40)
    ap.add_argument("--box-timeout", type=float, default=0.5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--control-loop", type=int, default=30_000_000, help="iterations of each control item")
    ap.add_argument("--control-numpy", type=int, default=1500, help="batches of each numpy control item")
    ap.add_argument("--skip-sweep", action="store_true")
    ap.add_argument("--skip-certify", action="store_true")
    ap.add_argument("--one-property", default="p1_left_rays_close", help="property of workload 3")
    ap.add_argument("--shards", type=int, default=8, help="shards of that property (workload 3)")
    ap.add_argument("--skip-one-property", action="store_true")
    ap.add_argument("--skip-no-portfolio", action="store_true", help="sweep: skip the portfolio = false runs")
    ap.add_argument("--file-order", action="store_true",
                    help="sweep: also run 2 workers in file order (--order file) beside the default biggest-first")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "scaleout.json")
    args = ap.parse_args()
    run = BenchRun("scaleout", args)
    out: dict = {}
    one, two = run_control(1, args.control_loop), run_control(2, args.control_loop)
    out["control"] = {"one": one, "two": two, "speedup": round(one["wall_s"] / two["wall_s"], 3)}
    print(f"control (4 pure-Python CPU items): 1 worker {one['wall_s']:.2f} s, 2 workers {two['wall_s']:.2f} s: "
          f"{out['control']['speedup']:.2f}x -- the parallelism this machine gives right now")
    one, two = run_control(1, args.control_numpy, busy_numpy), run_control(2, args.control_numpy, busy_numpy)
    out["control_numpy"] = {"one": one, "two": two, "speedup": round(one["wall_s"] / two["wall_s"], 3)}
    print(f"control (4 numpy items, 2x32 batches like the solvers'): 1 worker {one['wall_s']:.2f} s, "
          f"2 workers {two['wall_s']:.2f} s: {out['control_numpy']['speedup']:.2f}x")
    if not args.skip_sweep:
        todo = sweep_instances(args.sweep_n, args.kit)
        # the default exact races a MILP in a second process on hard queries; without the race one
        # instance is one process, which is what the executor's scaling is about
        runs = [("sweep", None, "exact (default: MILP race on)")]
        if not args.skip_no_portfolio:
            runs.append(("sweep_no_portfolio", {"portfolio": False}, "exact, portfolio off"))
        for key, cfg, what in runs:
            one, two = run_sweep(todo, 1, args.seed, cfg), run_sweep(todo, 2, args.seed, cfg)
            out[key] = {"backend": what, "one": one, "two": two, "speedup": round(one["wall_s"] / two["wall_s"], 3),
                        "same_answers": one["answers"] == two["answers"]}
            print(f"sweep of {len(todo)} ACAS Xu instances, {what}: 1 worker {one['wall_s']:.1f} s "
                  f"({one['throughput_per_s']:.2f}/s), 2 workers {two['wall_s']:.1f} s "
                  f"({two['throughput_per_s']:.2f}/s): {out[key]['speedup']:.2f}x, same answers: "
                  f"{out[key]['same_answers']}", flush=True)
            if args.file_order:
                two_f = run_sweep(todo, 2, args.seed, cfg, order="file")
                out[key].update(two_file_order=two_f, speedup_file_order=round(one["wall_s"] / two_f["wall_s"], 3),
                                same_answers_file_order=one["answers"] == two_f["answers"])
                print(f"  the same, 2 workers in file order: {two_f['wall_s']:.1f} s: "
                      f"{out[key]['speedup_file_order']:.2f}x", flush=True)
    if not args.skip_certify:
        one = run_certify(1, args.seed, args.max_boxes, args.box_timeout)
        two = run_certify(2, args.seed, args.max_boxes, args.box_timeout)
        same = [(p["status"], p["certified"], p["refuted"]) for p in one["per_property"]] == \
               [(p["status"], p["certified"], p["refuted"]) for p in two["per_property"]]
        out["certify"] = {"one": one, "two": two, "speedup": round(one["wall_s"] / two["wall_s"], 3),
                          "same_statuses_and_shares": same,
                          "same_content_digest": one["content_digest"] == two["content_digest"],
                          "ideal_speedup_by_property_times": _ideal(one["per_property"])}
        print(f"Indoor enumerate certification (5 properties): 1 worker {one['wall_s']:.1f} s, 2 workers "
              f"{two['wall_s']:.1f} s: {out['certify']['speedup']:.2f}x (best possible with these property "
              f"times: {out['certify']['ideal_speedup_by_property_times']:.2f}x), same statuses and shares: {same}, "
              f"same digest: {out['certify']['same_content_digest']}")
    if not args.skip_one_property:
        kw = dict(max_boxes=args.max_boxes, box_timeout=args.box_timeout, shards=args.shards, only=args.one_property)
        one, two = run_certify(1, args.seed, **kw), run_certify(2, args.seed, **kw)
        out["certify_one_property"] = {"property": args.one_property, "shards": args.shards, "one": one, "two": two,
                                       "speedup": round(one["wall_s"] / two["wall_s"], 3),
                                       "same_content_digest": one["content_digest"] == two["content_digest"]}
        p1 = one["per_property"][0]
        print(f"Indoor enumerate of {args.one_property} alone, {args.shards} shards ({p1['certified']:.4f} certified): "
              f"1 worker {one['wall_s']:.1f} s, 2 workers {two['wall_s']:.1f} s: "
              f"{out['certify_one_property']['speedup']:.2f}x, same digest: "
              f"{out['certify_one_property']['same_content_digest']}")
    run.write(args.out, cores=len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
                     note="2-core machine shared with other processes (a training run at low priority among "
                          "them); see load_avg_* per run", **out)


def _ideal(props) -> float:
    """Serial time / the makespan of the 2-worker schedule in spec order (the executor's order)."""
    times = [p["seconds"] for p in props]
    free = [0.0, 0.0]
    for t in times:
        k = free.index(min(free))
        free[k] += t
    return round(sum(times) / max(max(free), 1e-9), 3)


if __name__ == "__main__":
    main()
