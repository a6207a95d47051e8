"""epsilon-ProVe for ALL z: probabilistic enumeration of forall-z safe sensor boxes.

Breadth-first refinement of the property's precondition (sensor boxes only;
``Z`` is never split, so every record spans all of ``Z``).  Per depth level:

1. sound bounds try to PROVE each whole ``box x Z`` (one batched CROWN call)
   -> certified with a SOUND guarantee (a proof, better than sampling);
2. every other box draws ``n`` uniform sensor points (fresh per box); each
   point is decided for all z (:mod:`fearl.certify.forall_z`: bounds over
   ``{s} x Z`` batched over the whole level, falsifier over z, then the exact
   backend on the few points left in boxes that are not refuted anyway);
3. all ``n`` points forall-z safe -> certified, PROBABILISTIC(rho, delta, n);
   some point has a violating z -> the box holds a replayed witness; it is
   final (refuted) if fewer than ``drop_share`` of its points are safe or it
   is at ``max_depth``, else it is split in two (``split`` heuristic);
   points left open with no witness -> split, or undecided at the limit.

Guarantee (see :mod:`fearl.certify.stats`): at most ``max_boxes`` boxes are
sampled per property, so with confidence ``delta`` over the verifier's
randomness every probabilistically certified box has at most ``rho`` of its
sensor volume with ANY violating z.  ``joint_z=True`` samples ``(s, z)``
jointly instead (the paper's reading, backend ``"eprove-joint-z"``): its
guarantee covers the joint (s, z) volume only, not "for all z".
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from fearl.box import Box
from fearl.certify.certificate import BoxRecord, PropertyCertificate
from fearl.certify.measure import disjoint_pieces, measure_dim, measure_in, union_measure
from fearl.certify.configs import EproveConfig
from fearl.certify.forall_z import decide_points, joint_points_safe, unsafe_margin
from fearl.nn.network import Network
from fearl.result import Guarantee, GuaranteeKind, SOUND, Status
from fearl.solvers.query import Query
from fearl.solvers.replay import replay
from fearl.spec.property import Property

#: Sampled points handled per batched bounds/falsifier call.
POINTS_PER_CHUNK = 20_000

COVERS_FORALL_Z = "share of the box's sensor volume having SOME violating z in Z"
COVERS_JOINT = "share of the joint (s, z) volume of box x Z; NOT a statement for all z"

Progress = Callable[[float, float], None]  # (certified share so far, decided share so far)


@dataclass
class Node:
    """An open box of the refinement tree (sensor dims only)."""

    lo: np.ndarray
    hi: np.ndarray
    depth: int
    root_w: np.ndarray  # widths of the precondition box it came from (for normalised splits)
    witness: object = None  # a replayed Counterexample inherited from the parent (enumerate)

    @property
    def box(self) -> Box:
        return Box(self.lo, self.hi)


# --------------------------------------------------------------------------- splitting
def split_widest(node: Node) -> tuple[Node, Node]:
    """Halve the widest side (relative to the precondition box's widths)."""
    w = node.hi - node.lo
    rel = np.where(node.root_w > 0, w / np.where(node.root_w > 0, node.root_w, 1.0), -1.0)
    j = int(np.argmax(rel))
    return _cut(node, j, node.lo[j] + 0.5 * w[j])


def split_distr(node: Node, safe_pts: np.ndarray) -> tuple[Node, Node]:
    """The reference's "distr" cut, on the forall-z safe sample points ``(k, d_s)``.

    Cut the dimension where the safe samples stop short of a side (lowest
    relative max / highest relative min) at that point; if they reach every
    side, cut the widest side at the safe samples' median.
    """
    w = node.hi - node.lo
    act = (w > 0) & (node.root_w > 0)
    if safe_pts.shape[0] == 0 or not np.any(act):
        return split_widest(node)
    u = (safe_pts[:, act] - node.lo[act]) / w[act]
    relmax, relmin = u.max(axis=0), u.min(axis=0)
    dims = np.flatnonzero(act)
    score_hi, score_lo = relmax, 1.0 - relmin
    i_hi, i_lo = int(np.argmin(score_hi)), int(np.argmin(score_lo))
    if min(score_hi[i_hi], score_lo[i_lo]) < 0.9:
        if score_hi[i_hi] <= score_lo[i_lo]:
            j, t = dims[i_hi], relmax[i_hi]
        else:
            j, t = dims[i_lo], relmin[i_lo]
        t = float(np.clip(t, 0.01, 0.99))
    else:
        rel = np.where(act, w / np.where(node.root_w > 0, node.root_w, 1.0), -1.0)
        j = int(np.argmax(rel))
        t = float(np.clip(np.median(u[:, list(dims).index(j)]), 0.1, 0.9))
    return _cut(node, j, node.lo[j] + t * w[j])


def _cut(node: Node, j: int, at: float) -> tuple[Node, Node]:
    hi1 = node.hi.copy()
    hi1[j] = at
    lo2 = node.lo.copy()
    lo2[j] = at
    return (Node(node.lo.copy(), hi1, node.depth + 1, node.root_w), Node(lo2, node.hi.copy(), node.depth + 1, node.root_w))


def root_nodes(prop: Property) -> list[Node]:
    """The refinement's roots: the precondition's boxes cut into pieces that overlap only in null sets.

    Overlapping disjuncts of a DNF precondition are split
    (:func:`fearl.certify.measure.disjoint_pieces`), so the records partition
    the precondition and every point is decided in exactly one box (a point
    or face inside another box disappears).  Each piece keeps its source
    box's widths for normalised splits.
    """
    boxes = prop.sensor_boxes
    return [Node(q.lo.copy(), q.hi.copy(), 0, boxes[i].widths.copy()) for i, q in disjoint_pieces(boxes)]


def region_volume(prop: Property) -> float:
    """Measure of the precondition: the union of its sensor boxes, each overlap counted once.

    In the property's measure dimension (:func:`fearl.certify.measure.measure_dim`):
    a lower-dimensional disjunct (a point next to a box) adds nothing.
    """
    return union_measure([b for b in prop.sensor_boxes if not b.is_empty])


# --------------------------------------------------------------------------- main loop
def eprove_property(
    net: Network,
    prop: Property,
    cfg: EproveConfig,
    *,
    seed: int = 0,
    deadline: float | None = None,
    progress: Progress | None = None,
    timings: dict | None = None,
) -> PropertyCertificate:
    """Run epsilon-ProVe (for all z, or jointly if ``cfg.joint_z``) on one property.

    Args:
        net: Module S, inputs ``[s; z]`` (``d_s + d_c``), outputs = action scores.
        prop: the property (precondition sensor boxes, ``Z``, unsafe outputs).
        cfg: configuration (``n``, ``rho``, ``delta``, depth, budget).
        seed: seed of the sampling (same seed, same certificate).
        deadline: absolute ``time.perf_counter()`` limit; open boxes become
            undecided and the status TIMEOUT if boxes remain undecided.
        progress: callback ``(certified share, decided share)`` per chunk.
        timings: dict to which per-stage seconds are added.

    Returns:
        The property's certificate part.
    """
    t0 = time.perf_counter()
    tm = timings if timings is not None else {}
    rng = np.random.default_rng([seed, _name_key(prop.name)])
    Z, unsafe = prop.z_box, prop.unsafe
    d_s, d_c = prop.d_s, prop.d_c
    n = cfg.points
    budget = cfg.box_budget
    if cfg.time_budget is not None:
        tb = t0 + cfg.time_budget
        deadline = tb if deadline is None else min(deadline, tb)
    kind_covers = COVERS_JOINT if cfg.joint_z else COVERS_FORALL_Z
    g_prob = Guarantee(GuaranteeKind.PROBABILISTIC, rho=cfg.rho, delta=cfg.delta, n=n, covers=kind_covers)
    k_dim = measure_dim(prop.sensor_boxes)
    total_vol = region_volume(prop) or 1.0
    records: list[BoxRecord] = []
    cert_vol = 0.0
    done_vol = 0.0
    sampled = 0
    interrupted: Status | None = None
    level = root_nodes(prop)

    def emit(rec: BoxRecord) -> None:
        nonlocal cert_vol, done_vol
        records.append(rec)
        v = measure_in(rec.box, k_dim)
        done_vol += v
        if rec.verdict == "certified":
            cert_vol += v
        if progress is not None:
            progress(cert_vol / total_vol, done_vol / total_vol)

    while level:
        if deadline is not None and time.perf_counter() >= deadline:
            interrupted = Status.TIMEOUT
            for nd in level:
                emit(BoxRecord(nd.box, "undecided", depth=nd.depth))
            break
        # 1. try to prove whole boxes x Z (sound; consumes no samples)
        if cfg.prove_boxes and not cfg.joint_z:
            ts = time.perf_counter()
            from fearl.solvers.bounds import prove_safe

            lo = np.stack([np.concatenate([nd.lo, Z.lo]) for nd in level])
            hi = np.stack([np.concatenate([nd.hi, Z.hi]) for nd in level])
            proved = np.asarray(prove_safe(net, lo, hi, unsafe, method="crown"), dtype=bool)
            _add(tm, "prove_boxes", time.perf_counter() - ts)
            for nd, p in zip(level, proved):
                if p:
                    emit(BoxRecord(nd.box, "certified", SOUND, None, nd.depth))
            level = [nd for nd, p in zip(level, proved) if not p]
            # shallow boxes: refine soundly first (bounds are cheap, sampling is not)
            shallow = [nd for nd in level if nd.depth < cfg.sample_from_depth and nd.depth < cfg.max_depth]
            if shallow:
                level = [nd for nd in level if not (nd.depth < cfg.sample_from_depth and nd.depth < cfg.max_depth)]
                pre_split = [kid for nd in shallow for kid in split_widest(nd)]
            else:
                pre_split = []
        else:
            pre_split = []
        nxt: list[Node] = list(pre_split)
        per_chunk = max(1, POINTS_PER_CHUNK // max(n, 1))
        for c0 in range(0, len(level), per_chunk):
            chunk = level[c0 : c0 + per_chunk]
            if deadline is not None and time.perf_counter() >= deadline:
                interrupted = Status.TIMEOUT
                for nd in level[c0:]:
                    emit(BoxRecord(nd.box, "undecided", depth=nd.depth))
                break
            take = []
            for nd in chunk:
                if sampled >= budget:  # union-bound budget spent: no more sampling
                    emit(BoxRecord(nd.box, "undecided", depth=nd.depth))
                else:
                    sampled += 1
                    take.append(nd)
            if not take:
                continue
            nxt.extend(_sample_chunk(net, prop, cfg, take, n, rng, g_prob, emit, deadline, seed, tm))
        level = nxt
    tm.setdefault("sampled_boxes", 0)
    tm["sampled_boxes"] += sampled
    pc = PropertyCertificate.build(
        prop.name, region_volume(prop), records, time.perf_counter() - t0, interrupted=interrupted, measure_dim=k_dim
    )
    return pc


def _sample_chunk(net, prop: Property, cfg: EproveConfig, take: list[Node], n: int, rng, g_prob, emit, deadline, seed, tm):
    """Sample ``n`` points in each node of ``take``, decide them, classify the nodes; returns children."""
    Z, unsafe = prop.z_box, prop.unsafe
    d_s, d_c = prop.d_s, prop.d_c
    k = len(take)
    lo = np.stack([nd.lo for nd in take])
    hi = np.stack([nd.hi for nd in take])
    ts = time.perf_counter()
    s = (lo[:, None, :] + rng.random((k, n, d_s)) * (hi - lo)[:, None, :]).reshape(k * n, d_s)
    if cfg.joint_z:
        z = Z.lo + rng.random((k * n, d_c)) * (Z.hi - Z.lo)
        x = np.concatenate([s, z], axis=1)
        safe = joint_points_safe(net, x, unsafe)
        bad = ~safe
        zw = z
        _add(tm, "sample_eval", time.perf_counter() - ts)
    else:
        safe, bad, zw = _decide_chunk(net, s, k, n, Z, unsafe, cfg, rng, deadline, tm)
        _add(tm, "points_bounds_falsify", time.perf_counter() - ts)
    safe = safe.reshape(k, n)
    bad = bad.reshape(k, n)
    children: list[Node] = []
    for i, nd in enumerate(take):
        sf, bd = safe[i], bad[i]
        if (not cfg.joint_z and cfg.exact_points and not bd.any() and not sf.all()
                and (~sf).sum() <= cfg.exact_points_max):
            # acceptance hinges on the open points: decide them exactly (stop at the first violation)
            ts = time.perf_counter()
            sf, bd, zi = _exact_points(net, prop, s[i * n : (i + 1) * n], sf.copy(), bd.copy(), cfg, deadline, seed, tm)
            if zi is not None:
                zw[i * n + zi[0]] = zi[1]
            _add(tm, "points_exact", time.perf_counter() - ts)
        if sf.all():
            emit(BoxRecord(nd.box, "certified", g_prob, None, nd.depth))
            continue
        wit = None
        if bd.any():
            rows = np.flatnonzero(bd)
            xs = np.concatenate([s[i * n + rows], zw[i * n + rows]], axis=1)
            j = rows[int(np.argmin(unsafe_margin(net, xs, unsafe)))]
            q = Query(nd.box.concat(Z), unsafe, name=prop.name, d_s=d_s)
            wit, _reason = replay(net, q, np.concatenate([s[i * n + j], zw[i * n + j]]))
        share_safe = float(sf.mean())
        final = nd.depth >= cfg.max_depth or (wit is not None and share_safe < cfg.drop_share)
        if final:
            emit(BoxRecord(nd.box, "refuted", None, wit, nd.depth) if wit is not None else BoxRecord(nd.box, "undecided", depth=nd.depth))
            continue
        if cfg.split == "distr":
            children.extend(split_distr(nd, s[i * n : (i + 1) * n][sf]))
        else:
            children.extend(split_widest(nd))
    return children


def _decide_chunk(net, s, k, n, Z, unsafe, cfg: EproveConfig, rng, deadline, tm):
    """Forall-z decisions for the ``k * n`` points of a chunk, spending effort only where it can matter.

    Bounds decide every point (one batched call).  A box with more than
    ``rescue_max`` open points cannot be rescued by more work on them: only a
    random subsample of ``rescue_max`` of them goes to the falsifier (to find a
    witness); the open points of the other boxes all go to the falsifier, then
    to batched z-splitting.
    """
    from fearl.certify.forall_z import falsify_points, prove_points, split_z_prove

    safe = prove_points(net, s, Z, unsafe)
    bad = np.zeros(k * n, dtype=bool)
    zw = np.zeros((k * n, Z.dim))
    open_ = ~safe.reshape(k, n)
    n_open = open_.sum(axis=1)
    fals_idx, rescue_idx = [], []
    for i in range(k):
        rows = np.flatnonzero(open_[i]) + i * n
        if len(rows) == 0:
            continue
        if len(rows) <= cfg.rescue_max:
            fals_idx.append(rows)
            rescue_idx.append(rows)
        else:
            fals_idx.append(np.sort(rng.choice(rows, size=cfg.rescue_max, replace=False)))
    _add(tm, "points", k * n)
    _add(tm, "points_by_bounds", int(safe.sum()))
    if fals_idx:
        fi = np.concatenate(fals_idx)
        f, z = falsify_points(net, s[fi], Z, unsafe, rng=rng, n_random=cfg.falsify_random, pgd_steps=cfg.pgd_steps)
        bad[fi[f]] = True
        zw[fi[f]] = z[f]
        _add(tm, "points_by_falsifier", int(f.sum()))
        _add(tm, "points_falsified_tried", len(fi))
    if rescue_idx and cfg.z_split_rounds:
        ri = np.concatenate(rescue_idx)
        ri = ri[~bad[ri]]
        if len(ri):
            sf, bd, zb = split_z_prove(net, s[ri], Z, unsafe, rounds=cfg.z_split_rounds, deadline=deadline)
            safe[ri[sf]] = True
            bad[ri[bd]] = True
            zw[ri[bd]] = zb[bd]
            _add(tm, "points_by_z_split", int(sf.sum() + bd.sum()))
    return safe, bad, zw


def _exact_points(net, prop: Property, s_box: np.ndarray, sf, bd, cfg: EproveConfig, deadline, seed, tm):
    """Exact forall-z decision of the open points of one box; stops at the first violation."""
    from fearl.solvers import bab

    Z = prop.z_box
    zi = None
    for j in np.flatnonzero(~(sf | bd)):
        now = time.perf_counter()
        if deadline is not None and now >= deadline:
            break
        dl = now + cfg.point_timeout if deadline is None else min(deadline, now + cfg.point_timeout)
        q = Query(Box(s_box[j], s_box[j]).concat(Z), prop.unsafe, name=prop.name, d_s=prop.d_s)
        r = bab.decide(net, q, deadline=dl, seed=seed)
        _add(tm, "points_exact_calls", 1)
        if r.status is Status.HOLDS:
            sf[j] = True
        elif r.status is Status.VIOLATED and r.counterexample is not None:
            bd[j] = True
            zi = (int(j), r.counterexample.z)
            break
        else:
            break  # a point we cannot decide: the box cannot be accepted; split instead
    return sf, bd, zi


def _add(tm: dict, key: str, v: float) -> None:
    tm[key] = tm.get(key, 0) + v


def _name_key(name: str) -> int:
    """A stable integer from a property name (seeds each property's stream)."""
    import hashlib

    return int.from_bytes(hashlib.sha256(name.encode()).digest()[:4], "little")
