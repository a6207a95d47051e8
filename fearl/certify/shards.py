"""Shards: one property's precondition cut into pieces certified independently (box-level scale-out).

With ``shards = K`` in the ``enumerate`` / ``eprove`` config, the
precondition's root boxes (:func:`~fearl.certify.eprove.root_nodes`) are
halved -- the largest piece first, on its widest side (relative to its
precondition box), at the midpoint -- until there are at least ``K`` pieces,
which are dealt round-robin into ``K`` shards.  Each shard is refined on its
own, with

* its own random stream (``[seed, property, shard]``),
* ``1/K`` of the box budget ``max_boxes`` (``eprove``: so the union bound over
  every box sampled for the property still counts at most ``max_boxes``
  boxes; ``enumerate``: the live-box work budget),
* the same depth limits (depth counts from the precondition, so the cuts
  made here count as splits).

The property's certificate is the union of its shards' records
(:func:`merge`).  So a certificate depends on ``K`` and the seed, never on
how many workers ran the shards or in which order: one process and eight
give the same boxes and verdicts when no time limit cuts the run.
``K = 1`` is the unsharded run, byte for byte.

No torch / gymnasium import here.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from fearl.certify.certificate import PropertyCertificate
from fearl.certify.eprove import Node, region_volume, root_nodes, split_widest
from fearl.certify.measure import VolumeTooExpensive, check_partition, measure_dim, measure_in
from fearl.errors import VerificationError
from fearl.result import Status
from fearl.spec.property import Property

__all__ = ["shard_roots", "shard_config", "certify_shard", "check_parts", "merge"]


def shard_roots(prop: Property, shards: int) -> list[list[Node]]:
    """The root boxes of each of ``shards`` shards of ``prop`` (in shard order).

    Args:
        prop: the property.
        shards: ``K >= 1``.

    Returns:
        ``K`` lists of nodes; together they partition the precondition (a
        shard is empty only when the precondition has fewer than ``K``
        pieces that can be halved, e.g. a single point).
    """
    nodes = root_nodes(prop)
    if shards <= 1:
        return [nodes]
    k = measure_dim(prop.sensor_boxes)
    while len(nodes) < shards:
        sizes = [measure_in(nd.box, k) if _splittable(nd) else -1.0 for nd in nodes]
        i = max(range(len(nodes)), key=lambda j: (sizes[j], -j))  # the largest; ties: the first
        if sizes[i] < 0:
            break
        nodes[i:i + 1] = list(split_widest(nodes[i]))
    return [nodes[j::shards] for j in range(shards)]


def shard_config(cfg, shards: int, index: int):
    """``cfg`` with shard ``index``'s part of the box budget (the parts sum to the whole).

    ``eprove``'s samples per box are pinned first (``n_points``), so a smaller
    budget does not change them.
    """
    if shards <= 1:
        return cfg
    if hasattr(cfg, "box_budget"):  # EproveConfig
        total, extra = cfg.box_budget, {"n_points": cfg.points}
    else:
        total, extra = cfg.max_boxes, {}
    share = total // shards + (1 if index < total % shards else 0)
    return dataclasses.replace(cfg, max_boxes=share, shards=1, **extra)  # one shard's run is unsharded


def certify_shard(net, prop: Property, cfg, backend: str, index: int, *, seed: int = 0,
                  deadline: float | None = None, progress=None, timings: dict | None = None) -> PropertyCertificate:
    """The partial certificate of shard ``index`` of ``prop`` (``cfg.shards`` shards).

    Args:
        net: Module S.
        prop: the property.
        cfg: the resolved :class:`~fearl.certify.configs.EnumerateConfig` /
            :class:`~fearl.certify.configs.EproveConfig` (its ``shards``).
        backend: ``"enumerate"``, ``"eprove"`` or ``"eprove-joint-z"``.
        index: the shard, ``0 <= index < cfg.shards``.
        seed, deadline, progress, timings: as for
            :func:`~fearl.certify.enumerate.enumerate_property`.  Progress is a
            fraction of the whole precondition.

    Returns:
        A :class:`PropertyCertificate` over the shard's boxes only (its shares
        are fractions of the shard); :func:`merge` makes the property's.
    """
    k = cfg.shards
    roots = shard_roots(prop, k)[index] if k > 1 else None
    stream = (index,) if k > 1 else ()
    scfg = shard_config(cfg, k, index)
    if backend == "enumerate":
        from fearl.certify.enumerate import enumerate_property as run
    else:
        from fearl.certify.eprove import eprove_property as run
    return run(net, prop, scfg, seed=seed, deadline=deadline, progress=progress, timings=timings,
               roots=roots, stream=stream)


def check_parts(prop: Property, parts: list[PropertyCertificate]) -> None:
    """Refuse shard results that do not cover their own shards of ``prop`` (parts in shard order).

    Each part must be ``prop``'s, every box of part ``j`` must lie inside a root box of shard ``j``
    (:func:`shard_roots`), the boxes inside each root must have the root's measure, and a root of
    measure zero (a point or face of a mixed precondition) must be covered exactly
    (:func:`~fearl.certify.measure.check_partition`).  Shares are fractions of the boxes present, so a
    part that lost boxes, or a worker's answer for another shard or property, would otherwise leave the
    rest "100 % certified" (and HOLDS) over a region nobody examined.  Cheap: no partition check of
    positive-measure roots (``fearl certificate check`` does the full one).

    Raises:
        VerificationError: naming the property and shard.
    """
    k = measure_dim(prop.sensor_boxes)
    roots = shard_roots(prop, len(parts)) if len(parts) > 1 else [root_nodes(prop)]
    for j, (part, rs) in enumerate(zip(parts, roots)):
        where = f"property {prop.name!r}" + (f", shard {j} of {len(parts)}" if len(parts) > 1 else "")
        if part.name != prop.name:
            raise VerificationError(f"{where}: the result is for property {part.name!r}")
        recs = part.records
        L = np.stack([r.box.lo for r in recs]) if recs else np.zeros((0, prop.d_s))
        H = np.stack([r.box.hi for r in recs]) if recs else np.zeros((0, prop.d_s))
        if L.shape[1] != prop.d_s:
            raise VerificationError(f"{where}: boxes of dimension {L.shape[1]}, the spec has {prop.d_s} sensors")
        owner = np.full(len(recs), -1)
        for r, nd in enumerate(rs):
            inside = (owner < 0) & np.all((L >= nd.lo) & (H <= nd.hi), axis=1)
            owner[inside] = r
            want = measure_in(nd.box, k)
            got = math.fsum(measure_in(recs[i].box, k) for i in np.flatnonzero(inside))
            if want > 0:
                ok = math.isclose(got, want, rel_tol=1e-9, abs_tol=1e-300)
            else:
                try:
                    ok = check_partition(nd.box, L[inside], H[inside], overlaps=False,
                                         max_steps=20 * int(inside.sum()) + 1000).gap is None
                except VolumeTooExpensive as exc:  # an arrangement FEARL never writes: refused, not trusted
                    raise VerificationError(f"{where}: the cover of its root box {nd.box!r} was not checked "
                                            f"({exc})") from None
            if not ok:
                raise VerificationError(f"{where}: its boxes do not cover its root box {nd.box!r} (measure "
                                        f"{got!r} of {want!r}); a shard lost part of its region")
        if (owner < 0).any():
            b = recs[int(np.flatnonzero(owner < 0)[0])].box
            raise VerificationError(f"{where}: box {b!r} lies outside the shard's region")


def merge(prop: Property, parts: list[PropertyCertificate]) -> PropertyCertificate:
    """The property's certificate: the union of its shards' records, in shard order.

    ``seconds`` is the sum over the shards (time spent on the property, not
    wall time when shards ran at once); a shard cut short (TIMEOUT / ERROR)
    makes the property's undecided boxes report that status.

    Raises:
        VerificationError: a part does not cover its shard (:func:`check_parts`).
    """
    check_parts(prop, parts)
    vol, k = region_volume(prop), measure_dim(prop.sensor_boxes)
    records = [r for p in parts for r in p.records]
    # shares are fractions of the boxes present: a part (from a worker) that lost boxes would leave the
    # rest "100 % certified" (and HOLDS) over a region they do not cover
    covered = math.fsum(measure_in(r.box, k) for r in records)
    if not math.isclose(covered, vol, rel_tol=1e-9, abs_tol=1e-300):
        raise VerificationError(f"property {prop.name!r}: its shards' boxes cover a measure of {covered!r}, "
                                f"not the precondition's {vol!r}; a shard lost part of its region")
    if len(parts) == 1:
        return parts[0]
    interrupted = next((s for s in (Status.ERROR, Status.TIMEOUT) if any(p.status is s for p in parts)), None)
    return PropertyCertificate.build(prop.name, vol, records, sum(p.seconds for p in parts),
                                     interrupted=interrupted, measure_dim=k)


def _splittable(nd: Node) -> bool:
    return bool(((nd.hi - nd.lo) > 0).any() and (nd.root_w > 0).any())
