"""epsilon-ProVe for ALL z: probabilistic enumeration of forall-z safe sensor boxes.

Breadth-first refinement of the property's precondition (sensor boxes only;
``Z`` is never split, so every record spans all of ``Z``).  With
``prove_boxes`` (the default, forall z) per depth level (:func:`_refine_loop`):

1. sound bounds try to PROVE each whole ``box x Z`` (one batched CROWN call;
   boxes made by a "try" split arrive bounded) -> certified with a SOUND
   guarantee (a proof, better than sampling);
2. a box falsifier over ``box x Z`` looks for a witness (children inherit
   their parent's); a box shown unsafe for every ``s`` at the witness's ``z``
   (or at ``max_depth``) is refuted with the replayed witness;
3. boxes without a witness from ``sample_from_depth`` on (default: only at
   ``max_depth``) draw ``n`` uniform sensor points (fresh per box); each point
   is decided for all z (points in a half-box the trial split proved are
   proved; the rest by :mod:`fearl.certify.forall_z`: bounds over ``{s} x Z``,
   falsifier over z, z-splitting, the exact backend on the few points left);
   all ``n`` safe -> certified, PROBABILISTIC(rho, delta, n); a violating
   point -> a replayed witness (refuted if fewer than ``drop_share`` of the
   decided points are safe or at ``max_depth``, else split);
4. every other box is split: a box with a witness along the side where the
   unsafe margin changes most at the witness (``split_witness="smart"``);
   otherwise ``refine="try"`` bounds both halves of the candidate sides (one
   batched call per chunk) and cuts the side whose halves have the largest
   summed worst margin; ``"widest"`` halves the widest side.

With ``prove_boxes=False`` or ``joint_z`` the reference loop
(:func:`_sampling_loop`) samples every open box and splits with ``split``
("distr" or "widest").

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
from fearl.certify.exact_box import decide_box
from fearl.certify.forall_z import joint_points_safe, unsafe_margin
from fearl.nn.network import Network
from fearl.result import EXACT, Guarantee, GuaranteeKind, SOUND, Status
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
    proved: bool | None = None  # box x Z already bounded when it was made (a "try" split): proved or not
    cand: np.ndarray | None = None  # a falsifier's violating input in box x Z, replayed only when a record needs it
    rank: np.ndarray | None = None  # sensor sides by the parent's trial score, best first ("try" split)
    margin: float | None = None  # worst sound margin of box x Z when it was bounded (> 0: proved)


    @property
    def box(self) -> Box:
        return Box(self.lo, self.hi)

    @property
    def splittable(self) -> bool:
        """Some side has positive width: halving a point (every side flat) gives two copies of it."""
        return bool(np.any(self.hi > self.lo))


def at_limit(nd: Node, max_depth: int) -> bool:
    """The box is split no further: the depth limit, or a point (a precondition pinned to one sensor
    vector: splitting it again and again only duplicated it until the time ran out)."""
    return nd.depth >= max_depth or not nd.splittable


# --------------------------------------------------------------------------- splitting
def split_widest(node: Node) -> tuple[Node, Node]:
    """Halve the widest side (relative to the precondition box's widths)."""
    w = node.hi - node.lo
    rel = np.where(node.root_w > 0, w / np.where(node.root_w > 0, node.root_w, 1.0), -1.0)
    j = int(np.argmax(rel))
    return _cut(node, j, node.lo[j] + 0.5 * w[j])


def split_smart(net: Network, nd: Node, x_best: np.ndarray, wit, Z, unsafe, *,
                fallback: Callable[[Node], tuple[Node, Node]] | None = None) -> tuple[Node, Node]:
    """Halve the sensor side along which the unsafe margin changes most.

    Score of side ``j``: ``|d margin / d s_j| * width_j`` at the witness (or
    the falsifier's best point), normalised, plus a 0.1-weighted relative
    width so that no side is starved; midpoint cut.  Used by ``enumerate`` for
    every box and by eprove (``split_witness = "smart"``) for boxes with a
    witness, where bounds that straddle zero say little about where to cut.

    Where the margin is flat in ``s`` at that point (a saturated region: no
    gradient tells a side apart) the cut is ``fallback(nd)`` if given, else
    the relatively widest side.
    """
    from fearl.solvers.bounds import unsafe_rows
    from fearl.solvers.falsify import gradients, scores

    w = nd.hi - nd.lo
    act = (w > 0) & (nd.root_w > 0)
    A, b, sl = unsafe_rows(unsafe)
    if not np.any(act) or A.shape[0] == 0:
        return split_widest(nd)
    x = (wit.x if wit is not None else x_best)[None, :]
    _, row = scores(net, x, A, b, sl)
    g = gradients(net, x, A[np.maximum(row, 0)])[0, : nd.lo.size]
    sens = np.where(act, np.abs(g) * w, 0.0)
    if not sens.max() > 0 and fallback is not None:
        return fallback(nd)
    rel = np.where(act, w / np.where(nd.root_w > 0, nd.root_w, 1.0), 0.0)
    score = (sens / sens.max() if sens.max() > 0 else 0.0) + 0.1 * rel / rel.max()
    score = np.where(act, score, -1.0)
    j = int(np.argmax(score))
    return _cut(nd, j, nd.lo[j] + 0.5 * w[j])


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
    roots: list[Node] | None = None,
    stream: tuple[int, ...] = (),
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
        roots: the boxes to refine (default: the whole precondition,
            :func:`root_nodes`); a shard's pieces (:mod:`fearl.certify.shards`).
            Progress stays a fraction of the whole precondition.
        stream: extra words of the random stream's key (a shard's index).

    Returns:
        The property's certificate part.
    """
    t0 = time.perf_counter()
    tm = timings if timings is not None else {}
    rng = np.random.default_rng([seed, _name_key(prop.name), *stream])
    n = cfg.points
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
    level = root_nodes(prop) if roots is None else list(roots)

    def emit(rec: BoxRecord) -> None:
        nonlocal cert_vol, done_vol
        records.append(rec)
        if progress is None:  # the shares are the certificate's; this running sum only feeds the bar
            return
        v = measure_in(rec.box, k_dim)
        done_vol += v
        if rec.verdict == "certified":
            cert_vol += v
        progress(cert_vol / total_vol, done_vol / total_vol)

    run = _Run(net, prop, cfg, rng, g_prob, emit, deadline, seed, tm, exact_boxes=cfg.exact_boxes_for(prop.z_box))
    from fearl.solvers.bounds import single_blas

    # one BLAS thread for the whole run: the falsifier's and the points' small products were measured
    # 2-4x slower with several threads on the shared 2-core machine (bounds calls already do this)
    with single_blas():
        if cfg.prove_boxes and not cfg.joint_z:
            _refine_loop(run, level)
        else:
            _sampling_loop(run, level)
    interrupted = run.interrupted
    sampled = run.sampled
    tm.setdefault("sampled_boxes", 0)
    tm["sampled_boxes"] += sampled
    pc = PropertyCertificate.build(
        prop.name, region_volume(prop), records, time.perf_counter() - t0, interrupted=interrupted, measure_dim=k_dim
    )
    return pc



@dataclass
class _Run:
    """State of one property run shared by the loops (sampling budget, deadline, record sink)."""

    net: Network
    prop: Property
    cfg: EproveConfig
    rng: np.random.Generator
    g_prob: Guarantee
    emit: Callable[[BoxRecord], None]
    deadline: float | None
    seed: int
    tm: dict
    sampled: int = 0
    interrupted: Status | None = None
    exact_boxes: str = "off"  # EproveConfig.exact_boxes_for(Z): "on", "stalled" or "off"

    node_s: float | None = None  # seconds per open box in the last refinement chunk

    def chunk_size(self) -> int:
        """Open boxes of the next refinement chunk: :data:`NODES_PER_CHUNK`, fewer when that many would not
        finish before the deadline at the last chunk's cost per box (a chunk is not interrupted, so a full
        one started late overran ``--timeout`` by seconds).  Without a deadline it is always the same."""
        if self.deadline is None or self.node_s is None or self.node_s <= 0:
            return NODES_PER_CHUNK
        fit = int((self.deadline - time.perf_counter()) / self.node_s)
        return max(MIN_NODES_PER_CHUNK, min(NODES_PER_CHUNK, fit))

    def late(self) -> bool:
        """True (and the run marked TIMEOUT) once the deadline has passed."""
        if self.deadline is not None and time.perf_counter() >= self.deadline:
            self.interrupted = Status.TIMEOUT
            return True
        return False

    def undecided(self, nodes) -> None:
        for nd in nodes:
            self.emit(BoxRecord(nd.box, "undecided", depth=nd.depth))


def _sampling_loop(run: _Run, level: list[Node]) -> None:
    """The reference's loop (``prove_boxes=False`` or ``joint_z``): every open box is sampled."""
    cfg, n = run.cfg, run.cfg.points
    while level:
        if run.late():
            run.undecided(level)
            break
        nxt: list[Node] = []
        per_chunk = max(1, POINTS_PER_CHUNK // max(n, 1))
        for c0 in range(0, len(level), per_chunk):
            chunk = level[c0 : c0 + per_chunk]
            if run.late():
                run.undecided(level[c0:])
                break
            take = []
            for nd in chunk:
                if run.sampled >= cfg.box_budget:  # union-bound budget spent: no more sampling
                    run.emit(BoxRecord(nd.box, "undecided", depth=nd.depth))
                else:
                    run.sampled += 1
                    take.append(nd)
            if not take:
                continue
            nxt.extend(_sample_chunk(run.net, run.prop, cfg, take, n, run.rng, run.g_prob, run.emit, run.deadline,
                                     run.seed, run.tm))
        level = nxt


#: Open boxes handled per refinement chunk (one trial-split bounds call per chunk; deadline checked between chunks).
NODES_PER_CHUNK = 512
#: The smallest chunk near the deadline.
MIN_NODES_PER_CHUNK = 16


def _refine_loop(run: _Run, level: list[Node]) -> None:
    """Sound refinement first, sampling only where it can pay (``prove_boxes`` and forall z).

    Per depth level: boxes not bounded yet (the roots) get one batched CROWN
    call over ``box x Z``; proved boxes are certified SOUND.  The open boxes,
    a chunk at a time: a box falsifier over ``box x Z`` looks for a witness
    (a child inherits its parent's when it contains it); a box with a witness
    that sound bounds show unsafe for EVERY ``s`` at the witness's ``z`` (or at
    ``max_depth``) is refuted.  Boxes without a witness from depth
    ``sample_from_depth`` on (and at ``max_depth``) are sampled (points
    decided for all z, see :func:`_sample_nodes`).  Every other box is split
    with ``cfg.refine``: ``"try"`` bounds both halves of every sensor side
    (one batched call for the chunk) and keeps the cut whose halves have the
    largest summed worst margin; the halves come out already bounded, so the
    next level needs no bounds call for them.
    """
    Z, unsafe = run.prop.z_box, run.prop.unsafe

    while level:
        if run.late():
            run.undecided(level)
            break
        todo = [nd for nd in level if nd.proved is None]
        if todo:
            ts = time.perf_counter()
            worst = _worst_margins(run.net, _with_z(todo, Z, "lo"), _with_z(todo, Z, "hi"), unsafe)
            for nd, m in zip(todo, worst):
                nd.proved, nd.margin = bool(m > 0), float(m)
            _add(run.tm, "prove_boxes", time.perf_counter() - ts)
        open_: list[Node] = []
        for nd in level:
            if nd.proved:
                run.emit(BoxRecord(nd.box, "certified", SOUND, None, nd.depth))
            else:
                open_.append(nd)
        nxt: list[Node] = []
        c0 = 0
        while c0 < len(open_):
            if run.late():
                run.undecided(open_[c0:])
                break
            size = run.chunk_size()
            ts = time.perf_counter()
            nxt.extend(_refine_chunk(run, open_[c0 : c0 + size]))
            run.node_s = (time.perf_counter() - ts) / len(open_[c0 : c0 + size])
            c0 += size
        level = nxt


def _worst_margins(net: Network, lo: np.ndarray, hi: np.ndarray, unsafe, method: str = "crown") -> np.ndarray:
    """``(B,)`` worst sound margin over the unsafe polytopes per box; ``> 0`` is
    :func:`fearl.solvers.bounds.prove_safe`'s "proved"."""
    from fearl.solvers.bounds import margins

    mg = margins(net, lo, hi, unsafe, method=method)
    return mg.min(axis=1) if mg.shape[1] else np.full(mg.shape[0], np.inf)


def _with_z(nodes: list[Node], Z: Box, side: str) -> np.ndarray:
    """``(len(nodes), d_s + d_c)`` corners of ``box x Z``."""
    s = np.stack([getattr(nd, side) for nd in nodes])
    return np.concatenate([s, np.broadcast_to(getattr(Z, side), (len(nodes), Z.dim))], axis=1)


def _refine_chunk(run: _Run, chunk: list[Node]) -> list[Node]:
    """Decide or split one chunk of open boxes (see :func:`_refine_loop`); returns the children."""
    from fearl.certify.forall_z import falsify_boxes, prove_all_unsafe

    cfg, net, prop, tm = run.cfg, run.net, run.prop, run.tm
    Z, unsafe = prop.z_box, prop.unsafe
    # 1. witnesses: inherited, else the box falsifier over box x Z
    need = [nd for nd in chunk if nd.witness is None and nd.cand is None]
    if need and cfg.box_falsify:
        ts = time.perf_counter()
        found, xs = falsify_boxes(net, _with_z(need, Z, "lo"), _with_z(need, Z, "hi"), unsafe, rng=run.rng,
                                  n_samples=cfg.box_falsify, pgd_steps=cfg.pgd_steps)
        for nd, f, x in zip(need, found, xs):
            if f:
                nd.cand = x  # replayed only if a refuted record needs it
        _add(tm, "box_falsify", time.perf_counter() - ts)
    # 2. refuted boxes that are wholly unsafe (at the witness's z) or at the depth limit are final
    wit = [nd for nd in chunk if nd.witness is not None or nd.cand is not None]
    final = set()
    if wit:
        ts = time.perf_counter()
        wholly = prove_all_unsafe(net, np.stack([nd.lo for nd in wit]), np.stack([nd.hi for nd in wit]),
                                  np.stack([_x_of(nd)[prop.d_s:] for nd in wit]), unsafe)
        for nd, w in zip(wit, wholly):
            if w or at_limit(nd, cfg.max_depth):
                final.add(id(nd))
                if nd.witness is None:
                    nd.witness = _witness(net, prop, nd, nd.cand)
                if nd.witness is not None:
                    run.emit(BoxRecord(nd.box, "refuted", None, nd.witness, nd.depth))
                else:  # the candidate did not replay (round-off): no refutation without a witness
                    run.emit(BoxRecord(nd.box, "undecided", depth=nd.depth))
        _add(tm, "wholly_unsafe", time.perf_counter() - ts)
    rest = [nd for nd in chunk if id(nd) not in final]
    # 2b. from exact_from_depth on: decide whole boxes exactly (proof, or a replayed witness to split on);
    # a point box (no side to split) is one exact query over Z: decide it so at once
    if run.exact_boxes == "on" or (run.exact_boxes == "stalled" and cfg.refine != "try"):
        rest = [nd for nd in rest if not _exact_box(run, nd)]
    rest = [nd for nd in rest if nd.splittable or not _exact_box(run, nd, force=True)]
    if not rest:
        return []
    # 3. bound both halves of every side of every remaining box (the split choice; reused by the points)
    ts = time.perf_counter()
    trial = (_trial_halves(net, rest, Z, unsafe, top=cfg.try_sides, full_every=cfg.try_full_every)
             if cfg.refine == "try" else None)
    _add(tm, "trial_split", time.perf_counter() - ts)
    # 3b. exact_boxes = "stalled": decide exactly the boxes on which cutting s stopped paying
    decided: dict[int, str] = {}
    if run.exact_boxes == "stalled" and trial is not None:
        for i, nd in enumerate(rest):
            if _stalled(nd, trial, i, cfg.stall_ratio) and _exact_box(run, nd):
                decided[i] = "certified"
    # 4. sample the boxes without a witness that are deep enough (budget permitting)
    to_sample = [i for i, nd in enumerate(rest) if nd.witness is None and nd.cand is None and i not in decided
                 and (nd.depth >= cfg.sample_from_depth or at_limit(nd, cfg.max_depth))]
    outcome: dict[int, str] = dict(decided)
    if to_sample:
        outcome.update(_sample_nodes(run, rest, to_sample, trial))
    # 5. split the rest (or leave it undecided at the limits)
    kids: list[Node] = []
    for i, nd in enumerate(rest):
        o = outcome.get(i)
        if o in ("certified", "refuted", "undecided"):
            continue
        if at_limit(nd, cfg.max_depth):
            if nd.witness is not None:  # found by the exact stage at the depth limit
                run.emit(BoxRecord(nd.box, "refuted", None, nd.witness, nd.depth))
            else:
                run.emit(BoxRecord(nd.box, "undecided", depth=nd.depth))
            continue
        x = _x_of(nd)
        chosen = (lambda nd_, i_=i: _split_chosen(nd_, trial, i_)) if trial is not None else split_widest
        if x is not None and cfg.split_witness == "smart":
            a, b = split_smart(net, nd, x, nd.witness, Z, unsafe, fallback=chosen)
        else:
            a, b = chosen(nd)
        for kid in (a, b):
            if x is not None and np.all(kid.lo <= x[: prop.d_s]) and np.all(x[: prop.d_s] <= kid.hi):
                kid.witness, kid.cand = nd.witness, nd.cand  # the same input, inside the child: still its witness
            kids.append(kid)
    return kids


def _stalled(nd: Node, trial: "_Trial", i: int, ratio: float) -> bool:
    """Whether the trial split of box ``i`` stalls: no tried half is proved, and the best half's worst
    margin is still at least ``ratio`` times the box's own (negative) margin -- the slack of the bounds
    comes from ``Z`` (or the unstable ReLUs), not from the width of ``s``, so cutting ``s`` further
    mostly buys more boxes.  A box whose own margin is unknown counts as stalled when no half is proved."""
    if trial.lo_ok[i].any() or trial.hi_ok[i].any():
        return False
    if nd.margin is None or not nd.margin < 0:
        return True
    tried = np.isfinite(trial.s1[i]) & np.isfinite(trial.s2[i])
    if not tried.any():
        return True
    best = float(np.max(np.maximum(trial.s1[i], trial.s2[i])[tried]))
    return best <= ratio * nd.margin


def _exact_box(run: _Run, nd: Node, force: bool = False) -> bool:
    """Decide ``nd x Z`` exactly (``cfg.exact_boxes``); True when the box is final (certified EXACT).

    A violated answer sets ``nd.witness`` (the engine's counterexample, replayed in float64 by it), so
    the box is split like any box with a witness; no answer in ``box_timeout`` leaves it as it was.
    """
    if nd.witness is not None or nd.cand is not None or (nd.depth < run.cfg.exact_from_depth and not force):
        return False
    res, secs = decide_box(run.net, run.prop, nd.box, box_timeout=run.cfg.box_timeout, deadline=run.deadline,
                           seed=run.seed)
    if res is None:
        return False
    _add(run.tm, "exact_boxes", secs)
    _add(run.tm, "exact_box_calls", 1)
    if res.status is Status.HOLDS:
        _add(run.tm, "exact_box_holds", 1)
        run.emit(BoxRecord(nd.box, "certified", EXACT, None, nd.depth))
        return True
    if res.status is Status.VIOLATED and res.counterexample is not None:
        _add(run.tm, "exact_box_violated", 1)
        nd.witness = res.counterexample
    return False


def _x_of(nd: Node) -> np.ndarray | None:
    """The node's violating input (replayed witness or raw candidate), if any."""
    return nd.witness.x if nd.witness is not None else nd.cand


def _witness(net: Network, prop: Property, nd: Node, x: np.ndarray):
    """The replayed Counterexample for ``x`` in ``nd``'s box x Z (``None`` if the replay fails)."""
    q = Query(nd.box.concat(prop.z_box), prop.unsafe, name=prop.name, d_s=prop.d_s)
    return replay(net, q, x)[0]


@dataclass
class _Trial:
    """Both halves of every side of a chunk of boxes, bounded over ``half x Z``.

    ``mid (N, d_s)``: the cut; ``s1``/``s2 (N, d_s)``: the worst sound margin
    of the lower/upper half (``-inf``: side not tried); ``key (N, d_s)``: the
    score of the cut (``-inf`` for sides that cannot be cut); ``best (N,)``:
    the chosen side.
    """

    mid: np.ndarray
    s1: np.ndarray
    s2: np.ndarray
    key: np.ndarray
    best: np.ndarray

    @property
    def lo_ok(self) -> np.ndarray:
        """``(N, d_s)``: the lower half is proved (prove_safe's rule: every polytope's margin > 0)."""
        return self.s1 > 0

    @property
    def hi_ok(self) -> np.ndarray:
        """``(N, d_s)``: the upper half is proved."""
        return self.s2 > 0


#: Trial half-boxes per bounds call (memory: ~ rows * n_in * 8 bytes per array).
TRIAL_ROWS = 16_384
#: Trial keys (summed worst margins) this close to the best, relative to 1 + |best|, are ties.
TRIAL_TIE = 1e-9


def _trial_halves(net: Network, nodes: list[Node], Z: Box, unsafe, method: str = "crown", top: int = 0,
                  full_every: int = 4) -> _Trial:
    """Bound both midpoint halves of every cuttable sensor side of every node (batched, sound)."""
    lo = np.stack([nd.lo for nd in nodes])
    hi = np.stack([nd.hi for nd in nodes])
    root_w = np.stack([nd.root_w for nd in nodes])
    N, d = lo.shape
    w = hi - lo
    act = (w > 0) & (root_w > 0)
    mid = lo + 0.5 * w
    if top:  # only the parent's best ``top`` sides (all sides every ``full_every`` levels)
        sel = np.zeros_like(act)
        for r, nd in enumerate(nodes):
            if nd.rank is None or nd.depth % full_every == 0:
                sel[r] = True
            else:
                sel[r, nd.rank[:top]] = True
        act_try = act & sel
        act_try[~act_try.any(axis=1)] = act[~act_try.any(axis=1)]
    else:
        act_try = act
    ii, jj = np.nonzero(act_try)
    m = len(ii)
    worst = np.empty(2 * m)
    for c0 in range(0, m, TRIAL_ROWS // 2):
        sl = slice(c0, min(m, c0 + TRIAL_ROWS // 2))
        i, j = ii[sl], jj[sl]
        r = np.arange(len(i))
        h1 = hi[i].copy()
        h1[r, j] = mid[i, j]
        l2 = lo[i].copy()
        l2[r, j] = mid[i, j]
        L = np.concatenate([np.vstack([lo[i], l2]), np.broadcast_to(Z.lo, (2 * len(i), Z.dim))], axis=1)
        H = np.concatenate([np.vstack([h1, hi[i]]), np.broadcast_to(Z.hi, (2 * len(i), Z.dim))], axis=1)
        wv = _worst_margins(net, L, H, unsafe, method=method)
        worst[c0 : sl.stop] = wv[: len(i)]
        worst[m + c0 : m + sl.stop] = wv[len(i) :]
    s1 = np.full((N, d), -np.inf)
    s2 = np.full((N, d), -np.inf)
    s1[ii, jj] = worst[:m]
    s2[ii, jj] = worst[m:]
    big = 1e300
    key = np.where(act_try, np.clip(s1, -big, big) + np.clip(s2, -big, big), -np.inf)
    # the best summed worst margin; ties go to the relatively widest side.  Keys within TRIAL_TIE of the
    # best are ties: the bounds' outward rounding (~1e-10 on unit-scale nets) is not a difference, and a
    # 1e-12 tolerance let it pick the side the net ignores forever (a violation only on a face s_j = c
    # was then cut along the other sides and refuted whole, where enumerate certified 75 %).
    rel = np.where(act, w / np.where(root_w > 0, root_w, 1.0), -1.0)
    kmax = key.max(axis=1, keepdims=True)
    tie = np.isfinite(key) & (key >= kmax - TRIAL_TIE * (1.0 + np.abs(np.where(np.isfinite(kmax), kmax, 0.0))))
    best = np.argmax(np.where(tie, rel, -np.inf), axis=1)
    none = ~act.any(axis=1)
    best[none] = -1
    return _Trial(mid, s1, s2, key, best)


def _split_chosen(nd: Node, trial: _Trial, i: int) -> tuple[Node, Node]:
    """The cut chosen by the trial for node ``i``; the halves carry their bounds verdicts."""
    j = int(trial.best[i])
    if j < 0:  # no side left to cut (a point box): the widest-side fallback
        return split_widest(nd)
    a, b = _cut(nd, j, float(trial.mid[i, j]))
    a.proved, b.proved = bool(trial.lo_ok[i, j]), bool(trial.hi_ok[i, j])
    a.margin, b.margin = float(trial.s1[i, j]), float(trial.s2[i, j])
    a.rank = b.rank = np.argsort(-trial.key[i], kind="stable")
    return a, b



def _sample_nodes(run: _Run, nodes: list[Node], idx: list[int], trial: _Trial | None) -> dict[int, str]:
    """Sample the boxes ``nodes[i]`` for ``i`` in ``idx`` (budget and deadline permitting).

    Returns ``{i: outcome}``: ``"certified"``/``"refuted"``/``"undecided"``
    (a record was emitted) or ``"split"`` (the box goes on; a witness found
    by its points is stored on the node).  Boxes past the budget are split
    (sound refinement goes on) or, at ``max_depth``, left undecided.
    """
    cfg, n = run.cfg, run.cfg.points
    out: dict[int, str] = {}
    take_all = []
    for i in idx:
        # union-bound budget spent (counting the boxes queued in this call): no more sampling
        if run.sampled + len(take_all) >= cfg.box_budget:
            if at_limit(nodes[i], cfg.max_depth):
                run.emit(BoxRecord(nodes[i].box, "undecided", depth=nodes[i].depth))
                out[i] = "undecided"
            continue
        take_all.append(i)
    per_chunk = max(1, POINTS_PER_CHUNK // max(n, 1))
    for c0 in range(0, len(take_all), per_chunk):
        if run.late():
            for i in take_all[c0:]:
                run.emit(BoxRecord(nodes[i].box, "undecided", depth=nodes[i].depth))
                out[i] = "undecided"
            break
        take = take_all[c0 : c0 + per_chunk]
        run.sampled += len(take)  # every box whose points are drawn counts in the union bound
        out.update(_sample_decide(run, nodes, take, trial))
    return out


def _proved_by_halves(s: np.ndarray, trial: _Trial, i: int) -> np.ndarray:
    """``(m,)`` True where point ``s[p]`` lies in a half of box ``i`` that the trial proved (for all z)."""
    mid, lo_ok, hi_ok = trial.mid[i], trial.lo_ok[i], trial.hi_ok[i]
    out = np.zeros(s.shape[0], dtype=bool)
    for j in np.flatnonzero(lo_ok):
        out |= s[:, j] <= mid[j]
    for j in np.flatnonzero(hi_ok):
        out |= s[:, j] >= mid[j]
    return out


def _sample_decide(run: _Run, nodes: list[Node], take: list[int], trial: _Trial | None) -> dict[int, str]:
    """Draw ``n`` fresh uniform sensor points per box, decide them for all z, classify the boxes.

    Points in a half-box the trial split proved are proved (sound, for all z);
    the others go through :func:`_decide_chunk`.  The first
    ``screen_points`` of every box are decided first; a box with a violating
    point among them cannot be certified, so its other points are not
    decided (its safe share is estimated from the decided points).
    """
    cfg, net, prop, tm, rng = run.cfg, run.net, run.prop, run.tm, run.rng
    Z, unsafe, n, d_s = prop.z_box, prop.unsafe, cfg.points, prop.d_s
    k = len(take)
    lo = np.stack([nodes[i].lo for i in take])
    hi = np.stack([nodes[i].hi for i in take])
    ts = time.perf_counter()
    s = lo[:, None, :] + rng.random((k, n, d_s)) * (hi - lo)[:, None, :]
    pre = np.zeros((k, n), dtype=bool)
    if trial is not None:
        for r, i in enumerate(take):
            pre[r] = _proved_by_halves(s[r], trial, i)
    _add(tm, "points_by_halves", int(pre.sum()))
    safe = pre.copy()
    bad = np.zeros((k, n), dtype=bool)
    done = np.zeros((k, n), dtype=bool)
    zw = np.zeros((k, n, Z.dim))
    m = min(n, max(1, cfg.screen_points))
    alive = np.ones(k, dtype=bool)
    for cols in (slice(0, m), slice(m, n)):
        rows = np.flatnonzero(alive)
        if cols.start >= cols.stop or not len(rows):
            continue
        width = cols.stop - cols.start
        sub = s[rows, cols].reshape(-1, d_s)
        sf, bd, z = _decide_chunk(net, sub, len(rows), width, Z, unsafe, cfg, rng, run.deadline, tm,
                                  pre=pre[rows, cols].reshape(-1))
        safe[rows, cols] = sf.reshape(len(rows), width)
        bad[rows, cols] = bd.reshape(len(rows), width)
        zw[rows, cols] = z.reshape(len(rows), width, Z.dim)
        done[rows, cols] = True
        alive[rows] = ~bad[rows].any(axis=1)
    _add(tm, "points_bounds_falsify", time.perf_counter() - ts)
    out: dict[int, str] = {}
    for r, i in enumerate(take):
        nd = nodes[i]
        sf, bd = safe[r], bad[r]
        if (cfg.exact_points and not bd.any() and not sf.all() and (~sf).sum() <= cfg.exact_points_max):
            # acceptance hinges on the open points: decide them exactly (stop at the first violation)
            ts = time.perf_counter()
            sf, bd, zi = _exact_points(net, prop, s[r], sf.copy(), bd.copy(), cfg, run.deadline, run.seed, tm)
            if zi is not None:
                zw[r, zi[0]] = zi[1]
            _add(tm, "points_exact", time.perf_counter() - ts)
        if sf.all():
            run.emit(BoxRecord(nd.box, "certified", run.g_prob, None, nd.depth))
            out[i] = "certified"
            continue
        wit = None
        if bd.any():
            pts = np.flatnonzero(bd)
            xs = np.concatenate([s[r, pts], zw[r, pts]], axis=1)
            j = pts[int(np.argmin(unsafe_margin(net, xs, unsafe)))]
            wit = _witness(net, prop, nd, np.concatenate([s[r, j], zw[r, j]]))
        share_safe = float(sf[done[r]].mean()) if done[r].any() else 0.0
        if wit is not None and (at_limit(nd, cfg.max_depth) or share_safe < cfg.drop_share):
            run.emit(BoxRecord(nd.box, "refuted", None, wit, nd.depth))
            out[i] = "refuted"
        elif at_limit(nd, cfg.max_depth):
            run.emit(BoxRecord(nd.box, "undecided", depth=nd.depth))
            out[i] = "undecided"
        else:
            nd.witness = wit if wit is not None else nd.witness
            out[i] = "split"
    return out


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
        final = at_limit(nd, cfg.max_depth) or (wit is not None and share_safe < cfg.drop_share)
        if final:
            emit(BoxRecord(nd.box, "refuted", None, wit, nd.depth) if wit is not None else BoxRecord(nd.box, "undecided", depth=nd.depth))
            continue
        if cfg.split == "distr":
            children.extend(split_distr(nd, s[i * n : (i + 1) * n][sf]))
        else:
            children.extend(split_widest(nd))
    return children


def _decide_chunk(net, s, k, n, Z, unsafe, cfg: EproveConfig, rng, deadline, tm, pre=None):
    """Forall-z decisions for the ``k * n`` points of a chunk, spending effort only where it can matter.

    Bounds decide every point not in ``pre`` (already proved; one batched call).  A box with more than
    ``rescue_max`` open points cannot be rescued by more work on them: only a
    random subsample of ``rescue_max`` of them goes to the falsifier (to find a
    witness); the open points of the other boxes all go to the falsifier, then
    to batched z-splitting.
    """
    from fearl.certify.forall_z import falsify_points, prove_points, split_z_prove

    if pre is None:
        safe = prove_points(net, s, Z, unsafe)
    else:  # points already proved (in a proved half-box) skip the bounds call
        safe = pre.copy()
        todo = np.flatnonzero(~pre)
        safe[todo] = prove_points(net, s[todo], Z, unsafe)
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
    _add(tm, "points_by_bounds", int(safe.sum()) - (0 if pre is None else int(pre.sum())))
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
    from fearl.certify.exact_box import decide_exactly

    Z = prop.z_box
    zi = None
    for j in np.flatnonzero(~(sf | bd)):
        now = time.perf_counter()
        if deadline is not None and now >= deadline:
            break
        dl = now + cfg.point_timeout if deadline is None else min(deadline, now + cfg.point_timeout)
        q = Query(Box(s_box[j], s_box[j]).concat(Z), prop.unsafe, name=prop.name, d_s=prop.d_s)
        r = decide_exactly(net, q, deadline=dl, seed=seed)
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
