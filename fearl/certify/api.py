"""``certify(...)``: enumerate the safe region of every property of a spec.

Backends:

* ``"eprove"`` -- epsilon-ProVe for ALL z (probabilistic, sensor dims split
  only, every sampled ``s`` decided for every ``z``; boxes proved by bounds are
  certified soundly);
* ``"eprove-joint-z"`` -- the paper's joint sampling of ``(s, z)``: its
  guarantee covers the joint (s, z) volume, not "for all z" (kept to show
  the difference; see docs/eprove.md);
* ``"enumerate"`` -- exact enumeration: every box decided formally over
  ``box x Z``.

The result is a :class:`~fearl.certify.certificate.Certificate`.  No torch /
gymnasium import here.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

from fearl.certify import stats
from fearl.certify.certificate import Certificate
from fearl.certify.configs import CrossCheckConfig, EnumerateConfig, EproveConfig, resolve
from fearl.certify.eprove import region_volume
from fearl.errors import ConfigError
from fearl.pipeline import FairDeadline, ProgressBar, check_dims, load_model, load_spec, model_meta, spec_meta
from fearl.result import GuaranteeKind, combine
from fearl.solvers import registry
from fearl.versions import versions


def certify(
    net,
    spec,
    backend: str = "eprove",
    *,
    config=None,
    seed: int = 0,
    timeout: float | None = None,
    cross_check=None,
    progress: bool = False,
    model_path: str | None = None,
    workers: int | None = 1,
    ray: str | None = None,
) -> Certificate:
    """Certify the forall-z safe sensor region of every property of ``spec``.

    Args:
        net: Module S as a :class:`~fearl.nn.network.Network` (inputs ``[s; z]``,
            ``d_s + d_c``; outputs = action scores) or a path to an ONNX file.
        spec: a lowered :class:`~fearl.spec.property.Spec` or a path to one.
        backend: ``"eprove"``, ``"eprove-joint-z"`` or ``"enumerate"``.
        config: :class:`EproveConfig` / :class:`EnumerateConfig` or a mapping
            of its fields (unknown keys are a ConfigError).
        seed: seed of all randomness (same seed, same certificate bytes
            except timings).
        timeout: wall-clock seconds for the whole run (boxes stop
            :data:`WRAP_UP_SHARE` before it, to assemble the certificate), shared fairly: each
            property (each shard of it, with ``shards > 1`` in ``config``) gets
            the time left divided by those left (time one does not use passes
            on).  Open boxes then stay undecided and their properties report
            TIMEOUT.
        cross_check: ``None``, ``"exact"``/``"milp"``, a
            :class:`CrossCheckConfig` or mapping: re-decide accepted
            probabilistic boxes exactly and record the measured false-positive
            rate in each property's ``false_positive_check``.
        progress: show a rich progress bar with the certified share so far.
        model_path: recorded as ``model.path`` (default: the network's name).
        workers: properties -- or, with ``shards = K > 1`` in ``config``,
            shards of properties (:mod:`fearl.certify.shards`: ONE property
            spread over the workers) -- certified at once, each in its own
            process (:mod:`fearl.parallel`); ``1`` (default): one after the
            other here; ``None``: one per core.  Each property and shard draws
            from its own seeded stream, so the certificate is the same
            whatever the worker count (timings aside); each gets its fair share
            of the time left when it starts.
        ray: a Ray address (``"auto"``, ``"local"``, ``"host:6379"``): certify
            the properties (shards) on that cluster (needs ``fearl[distributed]``).

    Returns:
        The :class:`Certificate` (``.status``, ``.to_result_json()``, ``.save()``).

    Raises:
        ConfigError: unknown backend or bad configuration.
        VerificationError: network and spec dimensions disagree, or the network's ONNX constants were
            folded with rounding (:attr:`fearl.nn.network.Network.fold_error`).
    """
    t_start = time.perf_counter()
    if timeout is not None and not timeout > 0:
        raise ConfigError(f"certify: timeout must be > 0 seconds, got {timeout!r}")
    registry.check_backend(backend, "certify", what="certify backend")
    from fearl.parallel import check_workers

    check_workers(workers, "certify: workers")
    net, model_path = load_model(net, model_path)
    spec, spec_path = load_spec(spec)
    check_dims(net, spec)
    if net.fold_error is not None:
        from fearl.errors import VerificationError

        raise VerificationError(
            f"certify: {model_path or 'the model'} folds ONNX constants with float64 rounding (Div or Mul by "
            "constants, a Gemm alpha/beta, bias chains or consecutive affine layers), so its layers are not "
            "exactly the file's network; certification decides the stored layers only. Verify it with "
            "`fearl verify --backend exact|milp|z3|bounds`, which accounts for that rounding, or export the "
            "model as plain Gemm/MatMul+Add layers")
    if backend == "enumerate":
        cfg: Any = resolve(EnumerateConfig, config, "enumerate")
        resolved = cfg.resolved()
    else:
        cfg = resolve(EproveConfig, config, backend)
        if backend == "eprove-joint-z" and not cfg.joint_z:
            cfg = dataclasses.replace(cfg, joint_z=True)
        if cfg.joint_z:
            backend = "eprove-joint-z"
        resolved = cfg.resolved()
    cc = _cross_check_config(cross_check)
    timings: dict[str, float] = {}
    job = CertifyJob(net, spec, backend, cfg, cc)
    bars: list = []  # the progress bar, started once the workers are up (its thread must not be forked)

    def start_bar() -> None:
        bars.append(ProgressBar(progress, certified=True))

    # the boxes stop WRAP_UP_SHARE before the limit: what follows (the last chunk, the records built,
    # sent back by the workers and merged) must fit in the limit too
    work_s = None if timeout is None else timeout * (1.0 - WRAP_UP_SHARE)
    try:
        from fearl.parallel import Failed, executor

        n_shards = cfg.shards
        items = [(i, j) for i in range(len(spec.properties)) for j in range(n_shards)]
        # each shard of property i weighs shard_w[i] in the time limit (time_weights)
        shard_w = [w / n_shards for w in time_weights(spec.properties)]
        with executor(workers, ray) as ex:
            if ex.workers == 1 and ray is None or len(items) <= 1:
                # one process, in spec order: each shard gets the time left times its weight over the weight left
                start_bar()
                clock = FairDeadline(work_s, 1.0, start=t_start)
                props = []
                for i, prop in enumerate(spec.properties):
                    cb = bars[0].task(prop.name, 1.0)
                    parts = []
                    for j in range(n_shards):
                        scb = None if cb is None else (lambda c, d, b=_done_share(prop, parts): cb(b[0] + c, b[1] + d))
                        parts.append(certify_part(job, i, j, seed, clock.slot(shard_w[i]), scb, timings))
                        clock.done(shard_w[i])
                    props.append(finish_property(job, i, parts, seed, clock.deadline, timings))
            else:
                # one (property, shard) per worker, each with its own seeded stream: the single-process certificate
                cbs: list = []
                got_parts: dict[int, list] = {}

                def started() -> None:
                    start_bar()
                    cbs.extend(bars[0].task(p.name, 1.0) for p in spec.properties)

                def done(k: int, got) -> None:
                    i = items[k][0]
                    if isinstance(got, Failed):
                        return
                    got_parts.setdefault(i, []).append(got[0])
                    if cbs and cbs[i] is not None:
                        c, d = _done_share(spec.properties[i], got_parts[i])
                        cbs[i](c, d)

                got = ex.map(certify_property_item, items, shared=job, seed=seed, timeout=work_s, start=t_start,
                             weights=[shard_w[i] for i, _ in items], on_start=started, on_done=done)
                lost = sorted({spec.properties[items[k][0]].name for k, g in enumerate(got) if isinstance(g, Failed)})
                if lost:
                    from fearl.errors import VerificationError

                    why = next(g.reason for g in got if isinstance(g, Failed))
                    raise VerificationError(f"certify: the worker of propert{'y' if len(lost) == 1 else 'ies'} "
                                            f"{', '.join(lost)} died ({why}); no certificate")
                for _, tm in got:  # timings summed over the workers
                    for k, v in tm.items():
                        timings[k] = timings.get(k, 0.0) + v
                overall = None if timeout is None else t_start + timeout
                props = []
                for i in range(len(spec.properties)):  # in spec order, each property's shards in shard order
                    parts = [got[k][0] for k, (pi, _) in enumerate(items) if pi == i]
                    if n_shards == 1:  # finished in the worker: still check it answers for this property, all of it
                        from fearl.certify.shards import check_parts

                        check_parts(spec.properties[i], parts)
                        props.append(parts[0])
                    else:
                        props.append(finish_property(job, i, parts, seed, overall, timings))
    finally:
        for bar in bars:
            bar.close()
    timings["total"] = time.perf_counter() - t_start
    status = combine(p.status for p in props)
    statement = guarantee_statement(backend, cfg, len(props), props)
    return Certificate(
        model=model_meta(net, model_path),
        spec=spec_meta(spec, spec_path),
        backend=backend,
        config={**resolved, "timeout": timeout,
                **({"cross_check": dataclasses.asdict(cc)} if cc is not None else {})},
        seed=int(seed),
        versions=versions(),
        timings={k: float(v) for k, v in timings.items()},
        properties=tuple(props),
        status=status,
        guarantee_statement=statement,
    )


#: Share of ``timeout`` kept for wrapping up: the records of the last boxes are built, sent back by the
#: workers and merged after the boxes stop (measured on the shipped Indoor model, 2 workers on a loaded
#: 2-core machine: 1.1-1.2 s past a 30 s limit without it, 4.3 s past 76 s before the results were pickled
#: as stacked arrays).
WRAP_UP_SHARE = 0.03


@dataclasses.dataclass(frozen=True, eq=False)
class CertifyJob:
    """What every property of one certification shares (sent once per worker; see :mod:`fearl.parallel`).

    Attributes:
        net: Module S.
        spec: the lowered spec.
        backend: ``"enumerate"``, ``"eprove"`` or ``"eprove-joint-z"``.
        cfg: the resolved backend config.
        cross_check: the resolved cross-check config, or ``None``.
    """

    net: Any
    spec: Any
    backend: str
    cfg: Any
    cross_check: CrossCheckConfig | None = None


def time_weights(properties) -> list[float]:
    """Each property's share of a certification's time limit: half by its weight in the overall share, half equal.

    The certificate's overall shares weigh each property by its region volume
    (:meth:`Certificate.weighted_shares`), so time spent on a property with a
    large precondition moves them most; the equal half keeps a property with
    a small (or zero-measure) precondition from being starved.  Sums to 1.
    """
    vols = [float(region_volume(p)) for p in properties]
    n, total = len(vols), sum(vols)
    if not n:
        return []
    return [0.5 * (v / total if total > 0 else 1.0 / n) + 0.5 / n for v in vols]


def certify_part(job: CertifyJob, index: int, shard: int, seed: int, deadline: float | None, progress=None,
                 timings: dict | None = None):
    """The partial certificate of shard ``shard`` of property ``index`` (:func:`fearl.certify.shards.certify_shard`)."""
    from fearl.certify.shards import certify_shard

    return certify_shard(job.net, job.spec.properties[index], job.cfg, job.backend, shard, seed=seed,
                         deadline=deadline, progress=progress, timings=timings)


def finish_property(job: CertifyJob, index: int, parts: list, seed: int, overall: float | None,
                    timings: dict | None = None):
    """Property ``index``'s certificate from its shards' parts: merged, cross-checked when asked, conflicts labelled."""
    from fearl.certify.shards import merge

    prop = job.spec.properties[index]
    tm = timings if timings is not None else {}
    pc = merge(prop, parts)
    if job.cross_check is not None:
        from fearl.certify.crosscheck import cross_check_property, refute_found

        ts = time.perf_counter()
        found: list = []
        fp = cross_check_property(job.net, prop, pc, job.cross_check, seed=seed, deadline=overall, found=found)
        tm["cross_check"] = tm.get("cross_check", 0.0) + time.perf_counter() - ts
        # a replayed violation in a probabilistic box is a counterexample: that box is refuted, the
        # property violated (it used to stay "unknown", 100 % certified, exit 3)
        pc = refute_found(dataclasses.replace(pc, false_positive_check=fp), found)
    return _label_conflicts(job.spec, pc)


def certify_property_item(job: CertifyJob, item: tuple[int, int], seed: int, slot):
    """``(certificate part, its timings)`` of ``item = (property, shard)`` within ``slot``: the unit of
    :func:`certify` on several workers.  Unsharded (``shards = 1``) the part is the property's finished
    certificate (cross-checked in the worker); sharded, the caller merges and finishes the parts."""
    deadline, overall = slot.deadlines()
    tm: dict[str, float] = {}
    index, shard = item
    part = certify_part(job, index, shard, seed, deadline, None, tm)
    if job.cfg.shards == 1:
        part = finish_property(job, index, [part], seed, overall, tm)
    return part, tm


def _done_share(prop, parts) -> tuple[float, float]:
    """``(certified, decided)`` measure of ``parts`` as fractions of ``prop``'s precondition (progress bars)."""
    from fearl.certify.measure import measure_dim, measures_in

    if not parts:
        return 0.0, 0.0
    k = measure_dim(prop.sensor_boxes)
    total = region_volume(prop) or 1.0
    cert = sum(sum(measures_in([r.box for r in p.certified], k)) for p in parts)
    done = sum(sum(measures_in([r.box for r in p.records], k)) for p in parts)
    return cert / total, done / total


def _label_conflicts(spec, pc):
    """``pc`` with the spec conflicts of its refuted witnesses recorded (see ``PropertyCertificate.spec_conflict``)."""
    names: set[str] = set()
    n = 0
    for r in pc.refuted:
        c = spec.conflict_at(r.witness.x)
        if c:
            names.update(c)
            n += 1
    if not n:
        return pc
    order = tuple(p.name for p in spec.properties if p.name in names)
    return dataclasses.replace(pc, spec_conflict=order, conflict_boxes=n)


def guarantee_statement(backend: str, cfg, n_props: int, props=()) -> str:
    """The text printed with every result: what certified boxes mean, and how strongly."""
    exact = (
        "Boxes certified 'exact' or 'sound-incomplete' are proofs: no sensor point in them has any z in Z "
        "whose output is unsafe."
    )
    if backend == "enumerate":
        return exact + " Refuted boxes carry a replayed witness; undecided boxes hit the depth/box/time limit."
    n, k, rho, delta = cfg.points, cfg.box_budget, cfg.rho, cfg.delta
    joint = 1.0 - n_props * (1.0 - delta)
    what = (
        "of its joint (s, z) volume (box x Z) violates -- this is NOT a guarantee for all z (the forall-z trap)"
        if backend == "eprove-joint-z"
        else "of its sensor volume has ANY violating z in Z"
    )
    n_prob = sum(1 for p in props for r in p.certified if r.guarantee is not None and r.guarantee.kind is GuaranteeKind.PROBABILISTIC)
    return (
        f"{exact} Boxes certified 'probabilistic' are NOT proofs: with confidence >= {delta:.6g} per property "
        f"(>= {max(joint, 0):.6g} for all {n_props} properties together) over the verifier's randomness, in every such "
        f"box at most rho = {rho:.4g} {what}. Derivation: {n} uniform points per box, at most {k} sampled boxes "
        f"per property, union bound {k} x (1 - rho)^{n} = {k * stats.box_failure_probability(rho, n):.3g} "
        f"<= 1 - delta. This run certified {n_prob} boxes by sampling."
    )


# --------------------------------------------------------------------------- helpers
def _cross_check_config(cc) -> CrossCheckConfig | None:
    if cc is None or cc is False:
        return None
    if isinstance(cc, str):
        if cc not in ("exact", "milp"):
            raise ConfigError(f"cross_check must be 'exact' or 'milp' for certify backends, got {cc!r}")
        return CrossCheckConfig(engine=cc)
    return resolve(CrossCheckConfig, cc, "cross_check")


def load_net(net, model_path=None):
    """``(network, model_path)``: :func:`fearl.pipeline.load_model` (kept for callers of the old name)."""
    return load_model(net, model_path)


def load_spec_arg(spec):
    """A lowered :class:`~fearl.spec.property.Spec`, or the one loaded from path ``spec``."""
    return load_spec(spec)[0]
