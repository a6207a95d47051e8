"""``fearl.verify``: the library entry point of the verification pipeline.

Stages (each pure, each with its own error type)::

    load model (NetworkError) -> load spec (SpecError) -> check dims (VerificationError)
    -> lower every property to one Query per precondition box  (R_k x Z)
    -> decide each Query with the backend (a Result, never an exception)
    -> re-replay every witness in float64 -> optional cross-check -> VerificationReport

Time budget: ``timeout`` is one wall-clock limit for the whole call.  Queries
are decided in spec order; each gets a fair share of what is left,
``remaining / queries_left`` (with ``cross_check`` every query counts twice),
so time a quick query does not use passes to later ones.  Queries not started
before the limit are reported ``TIMEOUT``.

The loop itself (loading, dimension checks, fair deadlines, the backend
contract, reconciling two engines, the onnxruntime replay, progress,
metadata) is :mod:`fearl.pipeline`, shared with :mod:`fearl.vnncomp` and
:func:`fearl.certify.api.certify`.  ``verify`` always returns a
:class:`VerificationReport`; certification backends (``eprove``,
``enumerate``...) have their own entry point, :func:`fearl.certify.certify`, which
returns a Certificate.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any, Mapping

import numpy as np

from fearl.box import Box
from fearl.config import to_dict
from fearl.errors import ConfigError
from fearl.nn.network import Network
from fearl.pipeline import (
    FairDeadline,
    ProgressBar,
    check_dims,
    load_model,
    load_spec,
    model_meta,
    ort_replay,
    reconcile,
    safe_decide,
    spec_meta,
    timeout_result,
)
from fearl.result import (
    EXACT,
    RESULT_SCHEMA,
    NO_GUARANTEE,
    SOUND,
    Counterexample,
    Guarantee,
    GuaranteeKind,
    Result,
    Status,
    combine,
    jsonable,
)
from fearl.solvers import registry
from fearl.solvers.query import Query
from fearl.spec.property import Property
from fearl.versions import versions

__all__ = ["verify", "VerificationReport", "PropertyReport", "BoxReport", "lower_queries", "safe_decide",
           "reconcile", "check_dims", "verify_property_item"]



@dataclass(frozen=True, eq=False)
class BoxReport:
    """The decision of one precondition box ``R_k x Z`` of a property.

    Attributes:
        index: position of the box in the property's precondition (0-based).
        sensor_box: ``R_k`` (dim ``d_s``); the context box is the property's.
        result: the primary backend's :class:`Result` (after float64 re-replay
            and the cross-check verdict).
        cross_check: the second engine's result, if a cross-check ran.
        spec_conflict: for a ``VIOLATED`` box whose witness lies where the
            spec itself forbids every action, the properties active there
            (:meth:`fearl.spec.property.Spec.conflict_at`); ``()`` otherwise.
    """

    index: int
    sensor_box: Box
    result: Result
    cross_check: Result | None = None
    spec_conflict: tuple[str, ...] = ()

    def to_json(self, output_names: tuple[str, ...] = ()) -> dict:
        d = {"index": self.index, "sensor_box": self.sensor_box.to_json()}
        d.update(_result_json(self.result, output_names))
        d["spec_conflict"] = list(self.spec_conflict)
        if self.cross_check is not None:
            d["cross_check"] = _result_json(self.cross_check, output_names)
        return d


@dataclass(frozen=True, eq=False)
class PropertyReport:
    """Outcome of one property: ``combine`` of its boxes' statuses.

    Attributes:
        name: property name from the spec.
        status: ``HOLDS`` only if every box holds; ``VIOLATED`` if any box has a
            replayed witness (see :func:`fearl.result.combine` for the order).
        seconds: wall-clock time spent on its boxes.
        boxes: one :class:`BoxReport` per precondition box.
        counterexample: the first replayed witness (``VIOLATED`` only).
        guarantee: weakest guarantee over the boxes when ``HOLDS``
            (EXACT, or SOUND when a sound-incomplete backend proved a box).
        spec_conflict: the ``spec_conflict`` of the box of
            :attr:`counterexample`: non-empty when that witness lies where
            the spec forbids every action.
    """

    name: str
    status: Status
    seconds: float
    boxes: tuple[BoxReport, ...]
    counterexample: Counterexample | None = None
    guarantee: Guarantee = NO_GUARANTEE
    spec_conflict: tuple[str, ...] = ()

    @property
    def results(self) -> tuple[Result, ...]:
        """The primary result of each precondition box."""
        return tuple(b.result for b in self.boxes)

    def to_json(self, output_names: tuple[str, ...] = ()) -> dict:
        d: dict[str, Any] = {
            "name": self.name,
            "status": self.status.value,
            "seconds": round(self.seconds, 6),
            "guarantee": self.guarantee.to_json(),
            "n_boxes": len(self.boxes),
            "boxes": [b.to_json(output_names) for b in self.boxes],
            "counterexample": (_cex_json(self.counterexample, output_names)
                               if self.counterexample is not None else None),
            "spec_conflict": list(self.spec_conflict),
        }
        return d


@dataclass(frozen=True, eq=False)
class VerificationReport:
    """Everything ``fearl verify`` reports; :meth:`to_json` is the ``--json`` schema.

    Attributes:
        status: combined status of all properties.
        backend: primary backend name.
        model: ``{"path", "digest", "input_dim", "output_dim"}``.
        spec: ``{"path", "digest", "d_s", "d_c"}``.
        seconds: wall-clock time of the whole call.
        seed: seed passed to every backend call.
        config: resolved configuration (``{"backend": ..., "cross_check": ...}``
            dictionaries plus ``timeout``).
        properties: per-property reports in spec order.
        cross_check: name of the second engine, or ``None``.
        output_names: action / output names (for witness summaries).
        versions: library versions.
    """

    status: Status
    backend: str
    model: Mapping[str, Any]
    spec: Mapping[str, Any]
    seconds: float
    seed: int
    config: Mapping[str, Any]
    properties: tuple[PropertyReport, ...]
    cross_check: str | None = None
    output_names: tuple[str, ...] = ()
    versions: Mapping[str, str] = field(default_factory=versions)

    def property(self, name: str) -> PropertyReport:
        for p in self.properties:
            if p.name == name:
                return p
        raise KeyError(name)

    def to_json(self) -> dict:
        """The ``fearl verify --json`` document (see docs/result-schema.md)."""
        return {
            "schema": RESULT_SCHEMA,
            "mode": "query",
            "status": self.status.value,
            "backend": self.backend,
            "cross_check": self.cross_check,
            "model": dict(self.model),
            "spec": dict(self.spec),
            "seconds": round(self.seconds, 6),
            "seed": self.seed,
            "versions": dict(self.versions),
            "config": jsonable(dict(self.config)),
            "counts": {s.value: sum(p.status is s for p in self.properties) for s in Status},
            "n_boxes": sum(len(p.boxes) for p in self.properties),
            "properties": [p.to_json(self.output_names) for p in self.properties],
        }


def _cex_json(c: Counterexample, names: tuple[str, ...]) -> dict:
    d = c.to_json()
    if c.action is not None and c.action < len(names):
        d["action_name"] = names[c.action]
    return d


def _result_json(r: Result, names: tuple[str, ...]) -> dict:
    d: dict[str, Any] = {
        "status": r.status.value,
        "guarantee": r.guarantee.to_json(),
        "backend": r.backend,
        "seconds": round(r.seconds, 6),
        "stats": jsonable(dict(r.stats)),
    }
    if r.reason:
        d["reason"] = r.reason
    if r.counterexample is not None:
        d["counterexample"] = _cex_json(r.counterexample, names)
    return d


# --- stages ----------------------------------------------------------------------
def lower_queries(prop: Property) -> tuple[Query, ...]:
    """One :class:`Query` per precondition box ``R_k x Z`` (named ``<prop>[k]``)."""
    out = []
    for k in range(len(prop.sensor_boxes)):
        q = Query.from_property(prop, k)
        out.append(Query(q.box, q.unsafe, name=f"{prop.name}[{k}]", d_s=q.d_s))
    return tuple(out)


def _guarantee(results) -> Guarantee:
    kinds = [r.guarantee.kind for r in results]
    if all(k is GuaranteeKind.EXACT for k in kinds):
        return EXACT
    if all(k in (GuaranteeKind.EXACT, GuaranteeKind.SOUND_INCOMPLETE) for k in kinds):
        return SOUND
    return NO_GUARANTEE


# --- the entry point ---------------------------------------------------------------
def verify(model, spec, backend: str = "exact", *, timeout: float | None = None, config=None, seed: int = 0,
           cross_check: str | None = None, progress: bool = False, workers: int | None = 1,
           ray: str | None = None, **kw):
    """Verify every property of ``spec`` on ``model`` for every context ``z``.

    Args:
        model: ONNX/``.npz`` path or a :class:`~fearl.nn.network.Network`
            (inputs ``[s; z]``, ``d_s + d_c``; outputs: one score per action).
        spec: ``.spec`` / ``.vnnlib`` path or a lowered :class:`Spec`.
        backend: a query backend of :mod:`fearl.solvers.registry`:
            ``"exact"`` (default), ``"milp"``, ``"z3"``, ``"bounds"``
            (certification backends: :func:`fearl.certify.certify`).
        timeout: wall-clock seconds for the whole call (``None``: no limit).
        config: the backend's config dataclass or a mapping of its fields.
        seed: passed to every backend call (same seed, same answers).
        cross_check: a second query backend (``"z3"``, ``"milp"``, ``"exact"``)
            that re-decides every box; two different decided answers make that
            box ``ERROR`` with both answers in the reason.
        progress: show a progress bar on stderr.
        workers: properties decided at once, each in its own process
            (:mod:`fearl.parallel`); ``1`` (default): one process, every box
            sharing one fair clock; ``None``: one per core.  With several
            workers each property gets its fair share of the time left
            (weighted by its boxes) when it starts.  Same answers either way.
        ray: a Ray address (``"auto"``, ``"local"``, ``"host:6379"``): decide
            the properties on that cluster (needs ``fearl[distributed]``).
        **kw: ``cross_check_config`` (config of the second engine),
            ``model_path`` / ``spec_path`` (recorded in the report when objects
            are passed), ``ort_replay`` (``None``: automatic -- witnesses of a
            VNN-LIB spec on an ONNX model are also replayed through
            onnxruntime with the VNN-COMP tolerance 1e-4, see
            :mod:`fearl.vnncomp`; ``True`` / ``False`` force it on / off),
            ``semantics`` (``"real"``, the default: the network in real
            arithmetic over the stored weights; ``"float32"`` / ``"float64"``:
            a HOLDS also survives evaluation in that format, whatever the
            summation order -- every unsafe row is enlarged by a sound bound
            on the rounding error and a witness must violate when evaluated in
            that format; see docs/soundness.md and
            :mod:`fearl.solvers.semantics`).

    Returns:
        :class:`VerificationReport`.

    Raises:
        ConfigError: unknown or certification backend, bad config or unknown keyword.
        NetworkError / SpecError: the inputs cannot be loaded.
        VerificationError: network and spec dimensions disagree.
    """
    t_start = time.perf_counter()
    allowed_kw = {"cross_check_config", "model_path", "spec_path", "ort_replay", "semantics"}
    bad = sorted(set(kw) - allowed_kw)
    if bad:
        raise ConfigError(f"verify: unknown keyword argument(s) {', '.join(bad)}; known: {', '.join(sorted(allowed_kw))}")
    if timeout is not None and not timeout > 0:
        raise ConfigError(f"verify: timeout must be > 0 seconds, got {timeout!r}")
    if backend in registry.CERTIFY_BACKENDS:
        raise ConfigError(f"verify: {backend!r} is a certification backend; call fearl.certify.certify(model, spec, "
                          f"backend={backend!r}) (it returns a Certificate)")
    registry.check_backend(backend, "query")
    from fearl.parallel import check_workers

    check_workers(workers, "verify: workers")

    from fearl.solvers.semantics import SEMANTICS

    semantics = kw.get("semantics") or "real"
    if semantics not in SEMANTICS:
        raise ConfigError(f"verify: semantics must be one of {', '.join(SEMANTICS)}, got {semantics!r}")
    net, model_path = load_model(model, kw.get("model_path"))
    spec_obj, spec_path = load_spec(spec, kw.get("spec_path"))
    if isinstance(model, Network) and kw.get("model_path") is None:
        model_path = None  # a network object has no path (its name is not one)
    check_dims(net, spec_obj)

    if cross_check is not None:
        registry.check_backend(cross_check, "query", what="cross-check backend")
    registry.get_backend(backend)  # the workers look the backends up by name
    cfg = registry.resolve_config(backend, config)
    if cross_check:
        registry.get_backend(cross_check)
    cfg2 = registry.resolve_config(cross_check, kw.get("cross_check_config")) if cross_check else None

    ort_path = model_path if _ort_model(kw.get("ort_replay"), model_path, spec_path, probe=True) else None
    # under float32 semantics a witness is also evaluated by onnxruntime (the deployment runtime) when possible
    sem_path = model_path if semantics == "float32" and _ort_model(True, model_path, None, probe=True) else None
    job = _VerifyJob(net, spec_obj, backend, cfg, cross_check, cfg2, semantics, ort_path, sem_path)
    work = [(p, lower_queries(p)) for p in spec_obj.properties]
    n_boxes = sum(len(qs) for _, qs in work)
    units = 2 if cross_check else 1

    bars: list = []  # the progress bar, started once the workers are up (its thread must not be forked)

    def start_bar() -> None:
        bar = ProgressBar(progress, deadline=None if timeout is None else t_start + timeout)
        bars.append((bar, bar.task(work[0][0].name if work else "verifying", n_boxes)))

    def advance(n: int = 1, name: str | None = None) -> None:
        if bars and bars[0][1] is not None:
            bars[0][1](n, name=name)

    try:
        from fearl.parallel import Failed, executor

        with executor(workers, ray) as ex:
            if ex.workers == 1 and ray is None or len(work) <= 1:
                # one process: every box of every property shares one fair clock (today's path)
                start_bar()
                clock = FairDeadline(timeout, units * n_boxes, start=t_start)
                reports = [_decide_property(job, i, qs, clock, advance, seed=seed) for i, (_, qs) in enumerate(work)]
            else:
                # one property per worker; each gets its fair share of the time left (weighted by its boxes),
                # and one core: helper processes of the backends (the raced MILP) run on idle cycles only
                cfg = registry.sharing_cores(backend, cfg)
                cfg2 = registry.sharing_cores(cross_check, cfg2) if cross_check else None
                job = replace(job, cfg=cfg, cfg2=cfg2)
                got = ex.map(verify_property_item, range(len(work)), shared=job, seed=seed, timeout=timeout,
                             start=t_start, weights=[max(len(qs), 1) for _, qs in work], on_start=start_bar,
                             on_done=lambda i, r: advance(len(work[i][1]), name=work[i][0].name))
                reports = [_failed_property(job, work[i][0], work[i][1], seed, r.reason) if isinstance(r, Failed)
                           else _checked_report(job, work[i][0], work[i][1], seed, r) for i, r in enumerate(got)]
    finally:
        for bar, _ in bars:
            bar.close()

    resolved: dict[str, Any] = {"timeout": timeout, "semantics": semantics, backend: _cfg_dict(cfg)}
    if cross_check:
        resolved[f"cross_check.{cross_check}"] = _cfg_dict(cfg2)
    return VerificationReport(
        status=combine(p.status for p in reports),
        backend=backend,
        model=model_meta(net, model_path),
        spec=spec_meta(spec_obj, spec_path),
        seconds=time.perf_counter() - t_start,
        seed=seed,
        config=resolved,
        properties=tuple(reports),
        cross_check=cross_check,
        output_names=tuple(spec_obj.output_names),
    )


@dataclass(frozen=True, eq=False)
class _VerifyJob:
    """What every property of one ``verify`` call shares (sent once per worker; see :mod:`fearl.parallel`)."""

    net: Network
    spec: Any
    backend: str
    cfg: Any
    cross_check: str | None
    cfg2: Any
    semantics: str
    ort_path: str | None  # onnxruntime replay of witnesses (VNN-LIB tolerance), or None
    sem_path: str | None  # onnxruntime evaluation under float32 semantics, or None

    def runtimes(self):
        """``(ort_model, sem_eval)``, built once per process (onnxruntime sessions do not pickle)."""
        cache = self.__dict__.get("_rt")
        if cache is None:
            ort_model = _ort_model(True, self.ort_path, None) if self.ort_path else None
            sem = _ort_model(True, self.sem_path, None) if self.sem_path else None
            if sem is not None and sem.dtype is not np.float32:
                sem = None
            cache = (ort_model, sem)
            object.__setattr__(self, "_rt", cache)
        return cache

    def __getstate__(self):
        return {k: v for k, v in self.__dict__.items() if k != "_rt"}

    def __setstate__(self, state):
        self.__dict__.update(state)


def verify_property_item(job: _VerifyJob, index: int, seed: int, slot) -> "PropertyReport":
    """Property ``index`` of ``job.spec`` within ``slot``: the unit of :func:`verify` on several workers."""
    prop = job.spec.properties[index]
    queries = lower_queries(prop)
    clock = FairDeadline(slot.item_s, (2 if job.cross_check else 1) * len(queries))
    return _decide_property(job, index, queries, clock, None, seed=seed)


def _decide_property(job: _VerifyJob, index: int, queries, clock: FairDeadline, advance, *,
                     seed: int) -> "PropertyReport":
    """Decide every box of property ``index`` under ``clock`` (the one loop of both paths)."""
    prop = job.spec.properties[index]
    net, backend, cross_check, semantics = job.net, job.backend, job.cross_check, job.semantics
    decide = registry.get_backend(backend)
    decide2 = registry.get_backend(cross_check) if cross_check else None
    cfg, cfg2 = job.cfg, job.cfg2
    ort_model, sem_eval = job.runtimes()
    tp = time.perf_counter()
    boxes = []
    for k, q in enumerate(queries):
        if clock.expired():
            r, r2 = timeout_result(backend, q, seed), None
            clock.done(2 if cross_check else 1)
        else:
            qd, why = _semantic_query(net, q, semantics)
            r = (safe_decide(decide, backend, net, qd, config=cfg, deadline=clock.slot(), seed=seed)
                 if why is None else _range_result(backend, q, seed, why))
            r = _in_semantics(net, q, r, semantics, sem_eval)
            clock.done()
            r2 = None
            if decide2 is not None:
                if clock.expired():
                    r2 = timeout_result(cross_check, q, seed)
                elif why is not None:
                    r2 = _range_result(cross_check, q, seed, why)
                else:
                    r2 = safe_decide(decide2, cross_check, net, qd, config=cfg2, deadline=clock.slot(), seed=seed)
                    r2 = _in_semantics(net, q, r2, semantics, sem_eval)
                clock.done()
                r = reconcile(r, r2)
            if ort_model is not None:
                r = ort_replay(ort_model, q, r)
        conflict = job.spec.conflict_at(r.counterexample.x) if r.status is Status.VIOLATED else ()
        boxes.append(BoxReport(k, prop.sensor_boxes[k], r, r2, conflict))
        if advance is not None:
            advance(name=prop.name)
    return _property_report(prop, boxes, time.perf_counter() - tp)


def _property_report(prop: Property, boxes, seconds: float) -> "PropertyReport":
    status = combine(b.result.status for b in boxes)
    first = next((b for b in boxes if b.result.status is Status.VIOLATED), None)
    return PropertyReport(
        prop.name, status, seconds, tuple(boxes),
        first.result.counterexample if first is not None else None,
        _guarantee(b.result for b in boxes) if status is Status.HOLDS else NO_GUARANTEE,
        first.spec_conflict if first is not None else ())


def _checked_report(job: _VerifyJob, prop: Property, queries, seed: int, rep) -> "PropertyReport":
    """A worker's report, if it is one for ``prop`` with one box per query (in order); else every box ``ERROR``.

    A report with boxes missing would combine to ``HOLDS`` over the boxes it has (a report of no
    boxes at all is a vacuous ``HOLDS``), and one for another property would answer the wrong
    question: neither may stand in for this property's answer.
    """
    ok = (isinstance(rep, PropertyReport) and rep.name == prop.name and len(rep.boxes) == len(queries)
          and all(isinstance(b, BoxReport) and b.index == k for k, b in enumerate(rep.boxes)))
    if ok:
        return rep
    got = f"a report for {rep.name!r} with {len(rep.boxes)} boxes" if isinstance(rep, PropertyReport) else \
        f"a {type(rep).__name__}"
    return _failed_property(job, prop, queries, seed, f"the worker returned {got}, not one for {prop.name!r} "
                                                      f"with its {len(queries)} boxes")


def _failed_property(job: _VerifyJob, prop: Property, queries, seed: int, reason: str) -> "PropertyReport":
    """Every box ``ERROR``: the worker deciding this property died."""
    boxes = [BoxReport(k, prop.sensor_boxes[k], Result(Status.ERROR, backend=job.backend, name=q.name, seed=seed,
                                                        reason=reason))
             for k, q in enumerate(queries)]
    return _property_report(prop, boxes, 0.0)


def _semantic_query(net: Network, q: Query, semantics: str) -> tuple[Query, str | None]:
    """The query a backend decides for ``semantics`` (unsafe rows enlarged), or a reason it cannot."""
    if semantics == "real":
        return q, None
    from fearl.solvers.semantics import SemanticsRangeError, enlarge, evaluation_error_bound

    try:
        err = evaluation_error_bound(net, q.box.lo, q.box.hi, semantics)
    except SemanticsRangeError as exc:
        return q, str(exc)
    return enlarge(q, err), None


def _range_result(backend: str, q: Query, seed: int, why: str) -> Result:
    return Result(Status.UNKNOWN, backend=backend, name=q.name, seed=seed, reason=f"numeric range: {why}")


def _in_semantics(net: Network, q: Query, r: Result, semantics: str, runtime=None) -> Result:
    """Under a floating-point semantics a witness must violate when evaluated in that format.

    The evaluations tried: onnxruntime on the model file (``runtime``, float32
    models only), then numpy layer by layer in the format; the first one that
    lands in the unsafe set is the reported output.
    """
    if semantics == "real":
        return r
    stats = dict(r.stats)
    stats["semantics"] = semantics
    if r.status is not Status.VIOLATED:
        return Result(r.status, r.guarantee, backend=r.backend, name=r.name, seconds=r.seconds, seed=r.seed,
                      reason=r.reason, stats=stats, versions=r.versions)
    from fearl.solvers.replay import unsafe_disjunct
    from fearl.solvers.semantics import forward_in

    x = r.counterexample.x
    evals = []
    if runtime is not None:
        try:
            evals.append(("onnxruntime", np.asarray(runtime(x), dtype=np.float64).reshape(-1)))
        except Exception:  # noqa: BLE001 -- the numpy evaluation below still decides
            pass
    evals.append(("numpy", forward_in(net, x, semantics)))
    hit, why = None, "no evaluation has the property's output shape"
    for who, y in evals:
        if y.shape != (q.unsafe.n_outputs,):
            continue
        # exact membership: the rounded residual fl(A y - b) can put an output just outside onto a face
        hit, why = unsafe_disjunct(q.polytopes, y)
        if hit is not None:
            stats["witness_evaluated_by"] = who
            break
    if hit is None:
        return Result(Status.UNKNOWN, backend=r.backend, name=r.name, seconds=r.seconds, seed=r.seed, stats=stats,
                      reason=(f"a witness within the {semantics} rounding margin does not violate when evaluated "
                              f"in {semantics} ({why}); rounding could still hide or cause a violation"))
    k, margin = hit
    action = int(np.argmax(y)) if q.unsafe.forbidden_actions is not None else None
    cex = Counterexample(x=np.asarray(x, dtype=np.float64), outputs=y, d_s=q.d_s, action=action, disjunct=k,
                         margin=margin)
    return Result(Status.VIOLATED, backend=r.backend, counterexample=cex, name=r.name, seconds=r.seconds,
                  seed=r.seed, reason=r.reason, stats=stats, versions=r.versions)


def _ort_model(flag, model_path, spec_path, *, probe: bool = False):
    """onnxruntime model for the VNN-COMP replay, or ``None`` when not wanted / not possible.

    With ``probe`` only whether one is wanted (``True`` / ``None``), nothing is loaded.
    """
    def is_onnx(p):
        return p is not None and (str(p).endswith(".onnx") or str(p).endswith(".onnx.gz"))

    def is_vnnlib(p):
        return p is not None and (str(p).endswith(".vnnlib") or str(p).endswith(".vnnlib.gz"))

    if flag is False or not is_onnx(model_path) or (flag is None and not is_vnnlib(spec_path)):
        return None
    if probe:
        return True
    from fearl.nn.ort import OrtModel

    return OrtModel(model_path)


def _cfg_dict(cfg) -> Any:
    if cfg is None:
        return None
    try:
        return to_dict(cfg)
    except TypeError:
        return dict(cfg) if isinstance(cfg, Mapping) else repr(cfg)
