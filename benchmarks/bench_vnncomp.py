"""Real external check: FEARL's backends on the VNN-COMP kit, against ground truth and reference verifiers.

    python benchmarks/bench_vnncomp.py                      # seeded sample: 3 instances per benchmark family
    python benchmarks/bench_vnncomp.py --reference          # the 14 instances of reference_verifier_timings.csv
    python benchmarks/bench_vnncomp.py --all --timeout 60   # every one of the 563 instances (hours: quiet machine only)
    python benchmarks/bench_vnncomp.py --family acasxu --sample 10 --backend exact
    python benchmarks/bench_vnncomp.py --all --family safenlp --log sweep.jsonl   # resumable: re-run continues

For each instance: our result word (sat/unsat/timeout/unknown/error), the
label in ground_truth.csv, wall seconds (loading included).  ``correct`` counts
solved instances that match the label; ``wrong`` must be 0 (a wrong answer is
a soundness bug).  Per family: n, solved, correct, wrong, total and median
seconds.  For the instances in reference_verifier_timings.csv the table shows
nnenum / abcrown / marabou seconds (measured on this kind of machine, whole
process) next to ours.  By default ours is timed in-process (loading the files
included, Python start-up and imports not); ``--subprocess`` times a fresh
``fearl run-instance`` process per instance, which is the fair comparison.

Writes benchmarks/results/vnncomp.json (or --out).  The kit is found at
$FEARL_SHARED/bench/vnncomp or ../shared/bench/vnncomp relative to the repo.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import statistics
import sys
import time
from collections import defaultdict
from pathlib import Path

from fearl.bench import BenchRun

ROOT = Path(__file__).resolve().parents[1]
KIT = Path(os.environ.get("FEARL_SHARED", ROOT.parent / "shared")) / "bench" / "vnncomp"


def load_rows(kit: Path) -> list[dict]:
    with open(kit / "ground_truth.csv", newline="") as f:
        return list(csv.DictReader(f))


def load_reference(kit: Path) -> dict[tuple[str, str], dict[str, tuple[str, float]]]:
    ref: dict[tuple[str, str], dict[str, tuple[str, float]]] = defaultdict(dict)
    p = kit / "reference_verifier_timings.csv"
    if p.exists():
        with open(p, newline="") as f:
            for r in csv.DictReader(f):
                ref[(r["onnx"], r["vnnlib"])][r["tool"]] = (r["result"], float(r["wall_s"]))
    return ref


def select(rows, ref, args) -> list[dict]:
    import numpy as np

    if args.family:
        rows = [r for r in rows if r["benchmark"] in args.family]
    if args.reference:
        return [r for r in rows if (r["onnx"], r["vnnlib"]) in ref]
    if args.no_run and not args.log:
        raise SystemExit("--no-run needs --log")
    if args.all:
        return rows
    rng = np.random.default_rng(args.seed)
    by = defaultdict(list)
    for r in rows:
        by[r["benchmark"]].append(r)
    out = []
    for fam in sorted(by):
        idx = rng.choice(len(by[fam]), size=min(args.sample, len(by[fam])), replace=False)
        out += [by[fam][i] for i in sorted(idx)]
    return out


def run_one(kit: Path, row: dict, backend: str, timeout: float | None, subprocess_mode: bool = False) -> dict:
    from fearl.errors import FearlError
    from fearl.vnncomp import solve_instance

    t0 = time.perf_counter()
    limit = float(row["timeout"]) if timeout is None else timeout
    if subprocess_mode:  # like the VNN-COMP harness: a fresh `fearl run-instance` process per instance
        import subprocess
        import tempfile

        with tempfile.TemporaryDirectory() as d:
            res_file = Path(d) / "result.txt"
            cmd = [sys.executable, "-m", "fearl.cli.main", "run-instance", str(kit / row["onnx"]),
                   str(kit / row["vnnlib"]), str(res_file), "--timeout", str(limit), "--backend", backend]
            try:
                p = subprocess.run(cmd, capture_output=True, text=True, timeout=limit + 30)
                word = res_file.read_text().split("\n", 1)[0].strip() if res_file.exists() else "error"
                reason = p.stderr.strip()[-300:]
            except subprocess.TimeoutExpired:
                word, reason = "timeout", "killed: process overran its timeout by 30 s"
    else:
        try:
            res = solve_instance(kit / row["onnx"], kit / row["vnnlib"], backend=backend, timeout=limit)
            word, reason = res.word, res.reason
        except FearlError as exc:
            word, reason = "error", str(exc)
    sec = time.perf_counter() - t0
    solved = word in ("sat", "unsat")
    return {
        "benchmark": row["benchmark"], "onnx": row["onnx"], "vnnlib": row["vnnlib"],
        "expected": row["expected"], "result": word, "seconds": round(sec, 4), "timeout": limit,
        "solved": solved, "correct": solved and word == row["expected"],
        "wrong": solved and word != row["expected"], "reason": reason[:300],
    }


def _read_log(path: Path, backend: str) -> dict[tuple[str, str, float], dict]:
    """Results already in a ``--log`` JSONL file, keyed by ``(onnx, vnnlib, timeout)`` (this backend only)."""
    out = {}
    if path.exists():
        for line in path.read_text().splitlines():
            if line.strip():
                r = json.loads(line)
                r.setdefault("mode", "in-process")
                if r.pop("backend", None) == backend:
                    out[(r["onnx"], r["vnnlib"], float(r["timeout"]))] = r
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--backend", default="exact")
    ap.add_argument("--timeout", type=float, default=None, help="seconds per instance (default: the kit's)")
    ap.add_argument("--family", action="append", help="benchmark family (repeatable)")
    ap.add_argument("--sample", type=int, default=3, help="instances per family (seeded)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--all", action="store_true", help="every instance (long)")
    ap.add_argument("--reference", action="store_true", help="the instances with reference verifier timings")
    ap.add_argument("--subprocess", action="store_true",
                    help="time a fresh `fearl run-instance` process per instance (start-up and imports included, "
                         "as the reference verifiers' times are)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "vnncomp.json")
    ap.add_argument("--log", type=Path, default=None,
                    help="append each instance's result to this JSONL file as soon as it is decided; instances "
                         "already in it (same onnx, vnnlib, backend, timeout) are not run again (resumable sweeps)")
    ap.add_argument("--no-run", action="store_true",
                    help="with --log: only summarise what the log holds (instances not in it are counted as not run)")
    args = ap.parse_args(argv)
    bench = BenchRun("vnncomp", args)

    if not KIT.is_dir():
        print(f"VNN-COMP kit not found at {KIT}", file=sys.stderr)
        return 2
    rows, ref = load_rows(KIT), load_reference(KIT)
    todo = select(rows, ref, args)
    print(f"{len(todo)} instances, backend {args.backend}, timeout {args.timeout or 'per kit'}", flush=True)
    results = []
    done = _read_log(args.log, args.backend) if args.log else {}
    not_run: list[dict] = []
    for i, row in enumerate(todo):
        limit = float(row["timeout"]) if args.timeout is None else args.timeout
        r = done.get((row["onnx"], row["vnnlib"], limit))
        if r is None and args.no_run:
            not_run.append(row)
            continue
        if r is None:
            r = run_one(KIT, row, args.backend, args.timeout, args.subprocess)
            if args.log:
                with open(args.log, "a") as f:
                    f.write(json.dumps({**r, "backend": args.backend,
                                        "mode": "subprocess" if args.subprocess else "in-process"}) + "\n")
        results.append(r)
        tools = ref.get((row["onnx"], row["vnnlib"]), {})
        refs = "  ".join(f"{t}={res}/{s:.1f}s" for t, (res, s) in sorted(tools.items()))
        flag = "WRONG" if r["wrong"] else ("ok" if r["correct"] else "-")
        print(f"[{i + 1:3d}/{len(todo)}] {r['onnx']} {Path(r['vnnlib']).name}: {r['result']:7s} "
              f"(expected {r['expected']}) {r['seconds']:8.2f}s {flag:5s} {refs}", flush=True)

    fams = defaultdict(list)
    for r in results:
        fams[r["benchmark"]].append(r)
    summary = {}
    print(f"\n{'family':20s} {'n':>4s} {'solved':>6s} {'correct':>7s} {'wrong':>5s} {'total s':>9s} {'median s':>9s}")
    for fam, rs in sorted(fams.items()):
        secs = [r["seconds"] for r in rs]
        s = {"n": len(rs), "solved": sum(r["solved"] for r in rs), "correct": sum(r["correct"] for r in rs),
             "wrong": sum(r["wrong"] for r in rs), "total_s": round(sum(secs), 3),
             "median_s": round(statistics.median(secs), 3)}
        summary[fam] = s
        print(f"{fam:20s} {s['n']:4d} {s['solved']:6d} {s['correct']:7d} {s['wrong']:5d} {s['total_s']:9.2f} "
              f"{s['median_s']:9.2f}")

    comparison = []
    for r in results:
        tools = ref.get((r["onnx"], r["vnnlib"]))
        if not tools:
            continue
        solved_times = [s for res, s in tools.values() if res == r["expected"]]
        fastest = min(solved_times) if solved_times else None
        comparison.append({"onnx": r["onnx"], "vnnlib": r["vnnlib"], "ours": r["result"], "ours_s": r["seconds"],
                           "reference": {t: {"result": res, "seconds": s} for t, (res, s) in tools.items()},
                           "fastest_reference_s": fastest,
                           "faster_than_fastest": bool(r["correct"] and (fastest is None or r["seconds"] < fastest))})
    if comparison:
        n_fast = sum(c["faster_than_fastest"] for c in comparison)
        print(f"\nreference instances: {len(comparison)}; solved correctly and faster than the fastest reference "
              f"verifier: {n_fast}")
    wrong = sum(r["wrong"] for r in results)
    doc = {
        "backend": args.backend, "timeout": args.timeout, "seed": args.seed,
        "mode": "subprocess" if args.subprocess else "in-process (loading included, interpreter start-up not)",
        "selection": "all" if args.all else ("reference" if args.reference else f"sample {args.sample}/family"),
        "note": "timings on a shared machine are noisy; re-run on a quiet one for reporting",
        "selected": len(todo), "not_run": len(not_run),
        "not_run_per_family": {f: sum(1 for r in not_run if r["benchmark"] == f) for f in sorted({r["benchmark"] for r in not_run})},
        "n": len(results), "solved": sum(r["solved"] for r in results),
        "correct": sum(r["correct"] for r in results), "wrong": wrong,
        "families": summary, "reference_comparison": comparison, "instances": results,
    }
    bench.write(args.out, **doc)
    return 1 if wrong else 0


if __name__ == "__main__":
    sys.exit(main())
