"""VNN-COMP style instances: ``fearl run-instance ONNX VNNLIB RESULT``.

An instance is an ONNX network and a VNN-LIB property in the VNN-COMP normal
form (:class:`fearl.spec.vnnlib.VnnlibInstance`): a list of (input box, unsafe
output polytopes).  It is ``sat`` iff some box has an input whose output lies
in one of its polytopes.  Each disjunct is one :class:`Query`, decided in file
order with a fair share of the remaining time (``remaining / disjuncts_left``)
until one is violated.

A ``sat`` answer is reported only after the witness passed **two** replays:
the float64 replay through our converted network (every backend does it), and
onnxruntime on the original ONNX file with the VNN-COMP tolerance
(:data:`VNNCOMP_ATOL`: the input within ``atol`` of the box, ``A y <= b + atol``
for the onnxruntime outputs).  A witness failing either is ``unknown``.

Result file (VNN-COMP 2022+ format)::

    unsat                 | sat                   | timeout | unknown | error
                          | ((X_0 0.25)
                          |  (X_1 -0.5)
                          |  (Y_0 1.0))
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from fearl.nn.ort import OrtModel
from fearl.pipeline import VNNCOMP_ATOL, FairDeadline, check_io, ort_check, safe_decide
from fearl.result import Result, Status, combine
from fearl.solvers import registry
from fearl.spec.property import UnsafeSet
from fearl.solvers.query import Query

__all__ = ["VNNCOMP_ATOL", "InstanceResult", "OrtModel", "ort_check", "solve_instance", "format_result",
           "write_result", "run_instance", "Instance", "read_instances_csv", "solve_instances", "RESULT_WORDS",
           "RESULTS_CSV_HEADER", "write_results_csv", "solve_sweep_item",
           "root_gap", "dispatch_weights"]

#: The words of a VNN-COMP result file / results.csv, in summary order.
RESULT_WORDS = ("sat", "unsat", "unknown", "timeout", "error")
#: Columns of the ``results.csv`` written by :func:`solve_instances` (``fearl run-instances``).
RESULTS_CSV_HEADER = ("onnx", "vnnlib", "timeout", "result", "seconds", "reason")


@dataclass(frozen=True, eq=False)
class InstanceResult:
    """Outcome of one VNN-COMP instance.

    Attributes:
        status: ``HOLDS`` (unsat), ``VIOLATED`` (sat), ``UNKNOWN``, ``TIMEOUT``, ``ERROR``.
        x: witness input (``sat`` only), shape ``(n_inputs,)``, float64.
        y: onnxruntime outputs at ``x`` (``sat`` only), shape ``(n_outputs,)``.
        reason: why it is not decided, or which check failed.
        seconds: wall-clock time including loading.
        results: the backend result of each disjunct that was decided.
    """

    status: Status
    x: np.ndarray | None = None
    y: np.ndarray | None = None
    reason: str = ""
    seconds: float = 0.0
    results: tuple[Result, ...] = field(default=())

    @property
    def word(self) -> str:
        """``unsat`` / ``sat`` / ``unknown`` / ``timeout`` / ``error``."""
        return self.status.vnncomp

    def to_json(self) -> dict[str, Any]:
        d: dict[str, Any] = {"result": self.word, "seconds": round(self.seconds, 6)}
        if self.reason:
            d["reason"] = self.reason
        if self.x is not None:
            d["x"] = self.x.tolist()
            d["y"] = self.y.tolist()
        d["disjuncts"] = [{"status": r.status.value, "seconds": round(r.seconds, 6), "reason": r.reason}
                          for r in self.results]
        return d


# --- solving --------------------------------------------------------------------------
def solve_instance(onnx_path, vnnlib_path, *, backend: str = "exact", timeout: float | None = None,
                   config=None, seed: int = 0) -> InstanceResult:
    """Decide one VNN-COMP instance (no file written).

    Args:
        onnx_path: the network (``.onnx`` or gzipped).
        vnnlib_path: the property (``.vnnlib`` or gzipped).
        backend: a query backend name (see :mod:`fearl.solvers.registry`).
        timeout: wall-clock seconds for the whole instance, loading included.
        config: the backend's config (dataclass or mapping).
        seed: passed to the backend.

    Raises:
        NetworkError / VnnlibError / VerificationError / ConfigError: bad inputs.
    """
    from fearl.nn.onnx_io import load_onnx
    from fearl.spec.vnnlib import read_vnnlib

    t0 = time.perf_counter()
    decide = registry.get_backend(backend)
    cfg = registry.resolve_config(backend, config)
    net = load_onnx(onnx_path)
    inst = read_vnnlib(vnnlib_path)
    check_io(net, inst.n_inputs, inst.n_outputs, f"{vnnlib_path} on network {onnx_path}")
    ort_model = OrtModel(onnx_path)
    results: list[Result] = []
    n = len(inst.disjuncts)
    clock = FairDeadline(timeout, n, start=t0)
    for i, (box, polys) in enumerate(inst.disjuncts):
        if clock.expired():
            return InstanceResult(Status.TIMEOUT, reason=f"timeout before disjunct {i} of {n}",
                                  seconds=clock.elapsed(), results=tuple(results))
        q = Query(box, UnsafeSet(tuple(polys), inst.n_outputs), name=f"disjunct {i}")
        r = safe_decide(decide, backend, net, q, config=cfg, deadline=clock.slot(), seed=seed)
        clock.done()
        if r.status is Status.VIOLATED:
            y, why = ort_check(ort_model, q, r.counterexample.x)
            if y is None:
                r = Result(Status.UNKNOWN, backend=r.backend, name=q.name, seconds=r.seconds, seed=seed,
                           stats=r.stats, reason=f"witness failed the onnxruntime replay: {why}")
            else:
                results.append(r)
                return InstanceResult(Status.VIOLATED, x=r.counterexample.x, y=y,
                                      seconds=time.perf_counter() - t0, results=tuple(results))
        results.append(r)
    status = combine(r.status for r in results)
    reason = next((r.reason for r in results if r.status is status and r.reason), "")
    return InstanceResult(status, reason=reason, seconds=time.perf_counter() - t0, results=tuple(results))


def format_result(res: InstanceResult) -> str:
    """The VNN-COMP result file text for ``res``."""
    if res.status is not Status.VIOLATED:
        return res.word + "\n"
    pairs = [f"(X_{i} {float(v)!r})" for i, v in enumerate(res.x)]
    pairs += [f"(Y_{j} {float(v)!r})" for j, v in enumerate(res.y)]
    return "sat\n(" + "\n ".join(pairs) + ")\n"


def write_result(path, res: InstanceResult) -> Path:
    """Write the result file atomically (parent folders are created).

    The text goes to a temporary file beside ``path`` that is renamed over it,
    so a reader (or a run killed at its deadline) never sees half a file.
    """
    import os
    import tempfile

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", dir=p.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(format_result(res))
        os.replace(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return p


def run_instance(onnx_path, vnnlib_path, result_path, *, backend: str = "exact", timeout: float | None = None,
                 config=None, seed: int = 0) -> InstanceResult:
    """Solve one instance and write its result file; never raises for backend failures."""
    res = solve_instance(onnx_path, vnnlib_path, backend=backend, timeout=timeout, config=config, seed=seed)
    write_result(result_path, res)
    return res


# --- instances.csv --------------------------------------------------------------------
@dataclass(frozen=True)
class Instance:
    """One line of a VNN-COMP ``instances.csv``: ``onnx,vnnlib,timeout``.

    Attributes:
        onnx: the network, resolved against the CSV's folder.
        vnnlib: the property, resolved the same way.
        timeout: seconds the competition gives the instance.
        line: the CSV line (1-based), for messages.
        onnx_text, vnnlib_text: the paths as written in the CSV.
    """

    onnx: Path
    vnnlib: Path
    timeout: float
    line: int
    onnx_text: str = ""
    vnnlib_text: str = ""


def read_instances_csv(path, *, check_files: bool = True) -> list[Instance]:
    """Read a VNN-COMP ``instances.csv`` (no header; ``onnx,vnnlib,timeout`` per line).

    Relative paths are relative to the CSV's folder (as in the competition's
    benchmark folders).  A line whose first character other than blanks is an
    unquoted ``#`` is a comment (a quoted ``"#n.onnx"`` is a path).  Every problem is
    reported at once, located ``file:line:col``: a wrong number of columns, a
    timeout that is not a finite number > 0, a missing file, a field with a line
    break (a quoted field may span lines in CSV; no instance path does).

    Raises:
        ConfigError / ErrorList: the problems.
    """
    import csv
    import io
    import math

    from fearl.errors import ConfigError, ErrorList, SourceLocation

    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read instances file: {getattr(exc, 'strerror', None) or exc}") from None
    base = path.parent
    out: list[Instance] = []
    errors = []
    # comments go before the CSV reader sees them (a quote in a comment must not open a field), blanked so
    # that line numbers stay those of the file; the reader then keeps a quoted field's line breaks
    lines = text.splitlines(keepends=True)
    body = "".join("\n" if ln.lstrip().startswith("#") else ln for ln in lines)
    reader = csv.reader(io.StringIO(body, newline=""))
    next_line = 1
    for row in reader:
        lineno, next_line = next_line, reader.line_num + 1  # the row's first physical line
        if not row or all(not c.strip() for c in row):
            continue

        def err(msg: str, col: int = 1) -> None:
            errors.append(ConfigError(msg, SourceLocation(str(path), lineno, col)))

        if any("\n" in c or "\r" in c for c in row):
            err("a field holds a line break (a quoted field spans lines): no instance path does")
            continue
        if len(row) != 3:
            err(f"expected 3 columns onnx,vnnlib,timeout, got {len(row)}")
            continue
        onnx_s, vnnlib_s, t_s = (c.strip() for c in row)
        col_t = len(row[0]) + len(row[1]) + 3
        try:
            timeout = float(t_s)
        except ValueError:
            err(f"timeout {t_s!r} is not a number", col_t)
            continue
        if not math.isfinite(timeout) or timeout <= 0:
            err(f"timeout must be a finite number of seconds > 0, got {t_s}", col_t)
            continue
        onnx, vnnlib = (base / onnx_s), (base / vnnlib_s)
        bad = False
        for what, p, col in (("onnx", onnx, 1), ("vnnlib", vnnlib, len(row[0]) + 2)):
            if check_files and not p.is_file():
                err(f"{what} file not found: {p}", col)
                bad = True
        if not bad:
            out.append(Instance(onnx, vnnlib, timeout, lineno, onnx_s, vnnlib_s))
    ErrorList.raise_if_any(errors)
    if not out:
        raise ConfigError(f"{path}: no instances")
    return out


#: Instances whose files are larger than this are not estimated by :func:`dispatch_weights` (bytes).
ESTIMATE_MAX_ONNX = 4 << 20
ESTIMATE_MAX_VNNLIB = 1 << 20


def root_gap(inst: Instance) -> float:
    """How far sound bounds on the whole input box are from proving ``inst``: a cheap size estimate.

    The sum over the disjuncts of ``max(-margin, 0)``, where ``margin`` is the
    CROWN margin of the disjunct's box (:func:`fearl.solvers.bounds.margins`:
    ``> 0`` proved).  Zero for an instance the root bounds already prove,
    larger for one further from it; on the kit's 45 ACAS Xu property-1
    instances its rank correlation with the time ``exact`` takes is 0.63
    (docs/performance.md).  Only an ordering hint: it decides nothing.

    Args:
        inst: a line of :func:`read_instances_csv`.

    Returns:
        The gap (``>= 0``, ``inf`` where the bounds are not finite), or ``0.0``
        for files too large to estimate cheaply or that fail to load (their
        errors are reported when the instance itself runs).
    """
    from fearl.nn.onnx_io import load_onnx
    from fearl.solvers.bounds import margins
    from fearl.spec.vnnlib import read_vnnlib

    try:
        if inst.onnx.stat().st_size > ESTIMATE_MAX_ONNX or inst.vnnlib.stat().st_size > ESTIMATE_MAX_VNNLIB:
            return 0.0
        net = load_onnx(inst.onnx)
        spec = read_vnnlib(inst.vnnlib)
        gap = 0.0
        for box, polys in spec.disjuncts:
            m = margins(net, box.lo[None], box.hi[None], UnsafeSet(tuple(polys), spec.n_outputs), method="crown")
            gap += float(np.sum(np.maximum(-m, 0.0)))
        return gap
    except Exception:  # noqa: BLE001 - a hint must never stop a sweep; the instance reports its own error
        return 0.0


def dispatch_weights(instances, *, budget_s: float = 5.0) -> list[float]:
    """Relative expected size of each instance, for biggest-first dispatch over several workers.

    A pool hands out the biggest items first (:meth:`fearl.parallel.Executor.map`),
    so the sweep does not end with one long instance on one worker while the
    others idle.  Instances are ranked by their timeout, then by
    :func:`root_gap`; equal keys keep file order.  Estimating stops after
    ``budget_s`` seconds (the rest rank by timeout alone).  Only the order of
    dispatch depends on this: each instance's answer and time limit do not.

    Args:
        instances: from :func:`read_instances_csv`.
        budget_s: the most seconds spent estimating.

    Returns:
        One weight per instance (``1, 2, ...``: the rank of its key).
    """
    instances = list(instances)
    end = time.perf_counter() + float(budget_s)
    keys = [(inst.timeout, root_gap(inst) if time.perf_counter() < end else 0.0) for inst in instances]
    rank = {k: r for r, k in enumerate(sorted(set(keys)), start=1)}
    return [float(rank[k]) for k in keys]


def solve_instances(instances, *, backend: str = "exact", timeout_scale: float = 1.0, config=None, seed: int = 0,
                    results_dir=None, on_result=None, workers: int | None = 1,
                    ray: str | None = None, order: str = "estimate") -> list[tuple[Instance, InstanceResult]]:
    """Decide every instance with its own (scaled) timeout; a failing instance is an ``error`` row.

    Args:
        instances: from :func:`read_instances_csv`.
        backend, config, seed: as for :func:`solve_instance`.
        timeout_scale: each instance gets ``timeout * timeout_scale`` seconds.
        results_dir: if given, one VNN-COMP result file per instance is written
            there (``<line>_<onnx stem>_<vnnlib stem>.txt``).
        on_result: called with ``(instance, result)`` after each instance
            (in completion order when several run at once).
        workers: instances decided at once, each in its own process
            (:mod:`fearl.parallel`; 1: one after the other in this process,
            ``None``: one per core).  Each still gets its own timeout.
        ray: a Ray address (``"auto"``...): send the instances to that cluster
            instead (the files must be readable at the same paths there).
        order: how several workers are handed the instances: ``"estimate"``
            (the biggest first by :func:`dispatch_weights`) or ``"file"``.
            One worker always runs them in file order.

    Returns:
        ``(instance, result)`` pairs in file order (the same answers for any
        ``workers`` / ``ray``).
    """
    from fearl.parallel import Failed, executor

    if order not in ("estimate", "file"):
        raise ValueError(f"order must be 'estimate' or 'file', got {order!r}")
    instances = list(instances)
    job = _SweepJob(backend, float(timeout_scale), config)

    def result_path(inst: Instance) -> Path:
        return Path(results_dir) / f"{inst.line}_{_stem(inst.onnx)}_{_stem(inst.vnnlib)}.txt"

    if results_dir is not None:
        # an earlier sweep's answers go before any instance runs: an interrupted sweep must not leave an old
        # "unsat" beside this run's files
        for inst in instances:
            result_path(inst).unlink(missing_ok=True)

    def done(i: int, res) -> None:
        inst = instances[i]
        if isinstance(res, Failed):
            res = InstanceResult(Status.ERROR, reason=res.reason)
        if results_dir is not None:
            write_result(result_path(inst), res)
        results[i] = res
        if on_result is not None:
            on_result(inst, res)

    results: list = [None] * len(instances)
    with executor(workers, ray) as ex:
        if ex.workers > 1 or ray is not None:  # one core per instance: helper processes run on idle cycles only
            job = replace(job, config=registry.sharing_cores(backend, config))
        weights = dispatch_weights(instances) if order == "estimate" and (ex.workers > 1 or ray is not None) else None
        ex.map(solve_sweep_item, instances, shared=job, seed=seed, weights=weights, on_done=done)
    return list(zip(instances, results))


@dataclass(frozen=True)
class _SweepJob:
    """What every instance of a sweep shares (sent once per worker)."""

    backend: str
    timeout_scale: float
    config: Any = None


def solve_sweep_item(job: _SweepJob, inst: Instance, seed: int, slot=None) -> InstanceResult:
    """One instance of :func:`solve_instances` (the unit of its :mod:`fearl.parallel` map).

    Its own ``timeout * timeout_scale`` applies from the moment it starts; any
    error becomes an ``error`` result (a bug on one instance must not lose the
    others' rows).
    """
    from fearl.errors import FearlError

    t0 = time.perf_counter()
    try:
        return solve_instance(inst.onnx, inst.vnnlib, backend=job.backend, timeout=inst.timeout * job.timeout_scale,
                              config=job.config, seed=seed)
    except FearlError as exc:
        return InstanceResult(Status.ERROR, reason=str(exc).splitlines()[0], seconds=time.perf_counter() - t0)
    except Exception as exc:  # noqa: BLE001 - a bug on one instance must not lose the others' rows
        return InstanceResult(Status.ERROR, reason=f"internal error: {type(exc).__name__}: {exc}",
                              seconds=time.perf_counter() - t0)


def _stem(p: Path) -> str:
    name = p.name
    for suffix in (".gz", ".onnx", ".vnnlib"):
        name = name.removesuffix(suffix)
    return name


def write_results_csv(path, rows) -> Path:
    """``results.csv``: :data:`RESULTS_CSV_HEADER` then one row per instance (paths as in the input CSV)."""
    import csv
    import io

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(RESULTS_CSV_HEADER)
    for inst, res in rows:
        w.writerow([inst.onnx_text or str(inst.onnx), inst.vnnlib_text or str(inst.vnnlib), f"{inst.timeout:g}",
                    res.word, f"{res.seconds:.3f}", res.reason])
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(buf.getvalue())
    return p
