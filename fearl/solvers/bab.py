"""Input-splitting branch and bound with MILP leaves (backend ``"exact"``).

Loop over a stack of open sub-boxes, ``batch`` at a time:

1. bound the whole batch at once (CROWN cascade, :mod:`fearl.solvers.bounds`)
   and drop the boxes proved safe;
2. try to falsify the rest (box centres + a few uniform samples per box,
   then a short PGD on the most promising points); a replayed witness ends
   the search with VIOLATED;
3. a box with at most ``milp_unstable`` unstable ReLUs (or at ``max_depth``)
   is decided exactly by the big-M MILP (:mod:`fearl.solvers.milp`), using its
   own CROWN bounds as big-M constants;
4. every other box is split in two at the midpoint of one side: ``"smart"``
   picks the side with the largest ``width_i * |lam_i|`` where ``lam`` is the
   input coefficient vector of the CROWN lower bound of the best row of each
   unproved unsafe polytope (cf. ReluVal's smart splitting) plus the
   first-layer weight mass of the box's unstable neurons on that side
   (``BabConfig.unstable_weight``), among the sides split at most ~4 times
   more than the least-split one; ``"widest"`` the widest side.

Complete: depth is capped and every leaf at the cap goes to the MILP, so
the search ends with HOLDS or VIOLATED (or UNKNOWN if a leaf's answer lies
within the MILP's soundness margin and its exact re-check cannot decide it,
see :mod:`fearl.solvers.milp` and docs/soundness.md, or TIMEOUT at the
deadline).  Queries whose values could overflow float64 are UNKNOWN
(:mod:`fearl.solvers.numerics`).  Deterministic for a given seed.
"""

from __future__ import annotations

import time

import numpy as np

from fearl.nn.network import Network
from fearl.result import EXACT, Result, Status
from fearl.solvers import bounds as bd
from fearl.solvers.falsify import face_samples
from fearl.solvers.margin import first_replayed, pgd, scores
from fearl.solvers.query import Query


_PER_NODE_K = 64  # levels of at least this many nodes measure the bounding time per node
_PAIR_TRIAL = 4096  # pair bounds that completed no box of this many are turned off for the query
_GUARD = 16.0  # never split a side already split ~log2(_GUARD) more times than the least-split one


def _split_dims(lo, hi, lam, row, sl, mode: str, W0=None, l0=None, u0=None, root_w=None, s2_weight: float = 1.0) -> np.ndarray:
    """Dimension to split for each box ``(N,)``.

    ``"smart"``: the sum of two scores per side ``i``, each times the side's
    width and normalised by its largest value over the sides:
    ``|lam_i|`` (``lam``: input coefficients of the CROWN lower bound of the
    best row of each unproved polytope) and, weighted by ``s2_weight``,
    ``sum_j |W0[j, i]|`` over the first-layer neurons ``j`` unstable on the box
    (how much the side feeds relaxation error).  A side whose width relative
    to the root box is below ``1/_GUARD`` of the largest relative width is
    never chosen (VNN-COMP vdp_10: without the guard two sides were split down
    to 1e-5 while the third stayed 2.5 wide and the search timed out at 60 s;
    with it, HOLDS in ~1.5-3 s).
    """
    w = hi - lo
    widest = np.argmax(w, axis=1)
    if mode == "widest" or lam is None:
        return widest
    N = lo.shape[0]
    s1 = np.zeros_like(w)
    for s in sl:
        if s.stop == s.start:
            continue
        r = s.start + np.argmax(row[:, s], axis=1)
        unproved = row[np.arange(N), r] <= 0
        s1 += np.abs(lam[np.arange(N), r]) * unproved[:, None]
    s1 *= w
    score = s1 / np.maximum(s1.max(axis=1, keepdims=True), 1e-300)
    if W0 is not None and s2_weight > 0:
        uns = ((l0 < 0) & (u0 > 0)).astype(np.float64)
        s2 = (uns @ np.abs(W0)) * w
        score += s2_weight * s2 / np.maximum(s2.max(axis=1, keepdims=True), 1e-300)
    rel = w / root_w if root_w is not None else w
    score[rel < rel.max(axis=1, keepdims=True) / _GUARD] = -1.0
    d = np.argmax(score, axis=1)
    flat = ~(score.max(axis=1) > 0)
    d[flat] = widest[flat]
    return d


def _side_stream(rng: np.random.Generator) -> np.random.Generator:
    """A generator derived from ``rng`` that leaves ``rng``'s own stream untouched (deterministic)."""
    try:
        return rng.spawn(1)[0]
    except (AttributeError, TypeError, ValueError):  # numpy < 1.25, or a generator without a seed sequence
        return np.random.default_rng(0)


def _unstable_counts(layer_bounds) -> np.ndarray:
    n = 0
    for l, u in layer_bounds[:-1]:
        n = n + np.sum((l < 0.0) & (u > 0.0), axis=1)
    return np.asarray(n)


def search(net: Network, query: Query, cfg, deadline: float | None, rng: np.random.Generator):
    """The BaB loop; returns ``(status, cex, reason, stats)``.

    With ``cfg.portfolio`` the root-box MILP races beside the loop
    (:func:`fearl.solvers.portfolio.race`: a thread or a forked child); whichever engine decides first
    answers and the other is cancelled.
    """
    box: list = [None]  # the race, once _search has started it
    try:
        st, cex, why, stats = _search(net, query, cfg, deadline, rng, box)
        race = box[0]
        if race is not None and st is Status.UNKNOWN and race.running:
            # the search could not decide (an answer inside the MILP margin): let the MILP finish
            wait = None if deadline is None else max(0.0, deadline - time.perf_counter())
            race.resume()
            got = _race_answer(net, query, race, wait if wait is not None else 1e9, stats)
            if got is not None:
                return got
        if race is not None:
            stats.setdefault("winner", "bab")
            # a race that never ran (fork refused or unavailable) has no answer: "none", not a crash (ERROR)
            stats["race_milp"] = ("cancelled" if race.running else
                                  race.answer[0].value if race.answer is not None else "none")
            stats["race_sliced"] = race.sliced
            stats["race_given_s"] = round(race.given, 6)
        return st, cex, why, stats
    finally:
        if box[0] is not None:
            box[0].cancel()


def _race_answer(net, query, race, wait: float, stats: dict):
    """The raced MILP's decision as a search result (its witness re-replayed here), or ``None``."""
    ans = race.poll(wait)
    if ans is None:
        return None
    st, x, why, ms = ans
    out = dict(stats, winner="milp", race_milp=st.value, race_milp_nodes=ms.get("milp_nodes", 0),
               race_sliced=race.sliced, race_given_s=round(race.given, 6))
    if st is Status.HOLDS:
        return Status.HOLDS, None, "", out
    if st is Status.VIOLATED and x is not None:
        from fearl.solvers.replay import replay

        cex, _ = replay(net, query, x)
        if cex is not None:
            return Status.VIOLATED, cex, "", out
    return None


def _search(net: Network, query: Query, cfg, deadline: float | None, rng: np.random.Generator, race_box: list):
    from fearl.solvers import milp

    t_start = time.perf_counter()
    A, b, sl = bd.unsafe_rows(query.unsafe)
    box = query.box
    n = box.dim
    stats = {"nodes": 0, "proved": 0, "max_depth": 0, "milp_calls": 0, "milp_nodes": 0, "levels": 0,
             "t_bounds": 0.0, "t_falsify": 0.0, "t_milp": 0.0}
    unknown: list[str] = []

    def timed_out() -> bool:
        return deadline is not None and time.perf_counter() >= deadline

    def raced():
        """The raced MILP's decision, if it has one now (``None`` otherwise).

        A sliced race first gets its share of the time the search has had
        since the race started (``cfg.portfolio_share``).
        """
        race = race_box[0]
        if race is None or (race.answer is None and not race.running):
            return None
        if race.sliced and race.running:
            now = time.perf_counter()
            searched = (now - race.started) - race.given
            owed = cfg.portfolio_share / (1.0 - cfg.portfolio_share) * searched - race.given
            if deadline is not None:
                owed = min(owed, deadline - now)
            if owed > 0:
                race.give(owed)
        return _race_answer(net, query, race, 0.0, _fin(stats, t_start))

    def race_due() -> bool:
        """A race is wanted, has not started, the root is open and ``portfolio_after`` has passed."""
        return (cfg.portfolio and race_box[0] is None and root_lbs is not None
                and time.perf_counter() - t_start >= cfg.portfolio_after)

    def start_race(root_lbs) -> None:
        from fearl.solvers.portfolio import race

        race_box[0] = race(net, query, cfg.milp, deadline, layer_bounds=root_lbs,
                           sliced=cfg.portfolio_share is not None, nice=cfg.portfolio_nice,
                           engine=cfg.portfolio_engine)
        stats["race_started"] = round(time.perf_counter() - t_start, 6)

    # root falsification (corners, samples, PGD)
    t = time.perf_counter()
    from fearl.solvers.falsify import falsify

    walk = None
    if cfg.region_lps > 0 and A.shape[0]:
        from fearl.solvers.regions import RegionWalk

        walk = RegionWalk(net, box.lo, box.hi, A, b, sl, max_lps=cfg.region_lps)
    cex = falsify(net, query, rng=rng, n_samples=64, pgd_steps=cfg.pgd_steps, max_corners=16, pgd_starts=8,
                  face_pin=cfg.face_pin, offer=None if walk is None else walk.offer)
    stats["t_falsify"] += time.perf_counter() - t
    if cex is not None:
        return Status.VIOLATED, cex, "", _fin(stats, t_start)
    if walk is not None and not walk.spent:
        # the walk's first LP before the root is bounded: a witness there saves the bounding (the
        # FEARL-shaped queries' thin violations); a root the bounds prove pays one LP (~1 ms)
        cex = _walked(net, query, walk, 1, deadline, A, b, sl, stats)
        if cex is not None:
            return Status.VIOLATED, cex, "", _fin(stats, t_start)

    LO, HI, D = [box.lo[None].copy()], [box.hi[None].copy()], [np.zeros(1, dtype=np.int64)]
    lo_s, hi_s, d_s = np.vstack(LO), np.vstack(HI), np.concatenate(D)
    m_s = np.zeros(1, dtype=np.int64)  # per box: splits made because its MILP answer lay within the margin
    near_cfg = None  # the leaf MILP config without the exact re-check (a box that may still be split)
    per_node = 0.0  # seconds of bounding per node, from the last level of >= _PER_NODE_K nodes
    root_w = np.where(box.hi > box.lo, box.hi - box.lo, 1.0)
    root_lbs = None  # neuron bounds of the root box (the raced MILP's big-M constants), once it is open
    rate_u = 0.0  # uniform falsification samples scored per second (measured on the first batch)
    while lo_s.shape[0]:
        if race_due():
            start_race(root_lbs)
        got = raced()
        if got is not None:
            return got
        if timed_out():
            return Status.TIMEOUT, None, f"deadline reached with {lo_s.shape[0]} open boxes", _fin(stats, t_start)
        stats["levels"] += 1
        k = min(cfg.batch, lo_s.shape[0])
        if deadline is not None and per_node > 0:
            # keep one level's bounding well inside the remaining time (hard deadline)
            k = max(1, min(k, int(0.5 * (deadline - time.perf_counter()) / per_node)))
        lo, hi, dep, msp = lo_s[-k:], hi_s[-k:], d_s[-k:], m_s[-k:]
        lo_s, hi_s, d_s, m_s = lo_s[:-k], hi_s[:-k], d_s[:-k], m_s[:-k]
        stats["nodes"] += k
        stats["max_depth"] = max(stats["max_depth"], int(dep.max()))
        # 1. bounds
        t = time.perf_counter()
        # pair bounds until they have been tried on _PAIR_TRIAL boxes without completing one
        pairs = cfg.pair_bounds and (stats.get("pair_proved", 0) > 0 or stats.get("pair_tried", 0) < _PAIR_TRIAL)
        marg, lbs, lam_idx, lam, row = bd._margins_chunk(net, lo, hi, A, b, sl, "crown", pairs=stats if pairs else False)
        ok = np.all(marg > 0, axis=1)
        dt = time.perf_counter() - t
        stats["t_bounds"] += dt
        if k >= _PER_NODE_K or per_node == 0.0:
            # the last large level, not the worst level ever: one level slowed by a busy machine
            # (or the small levels' fixed cost per level) no longer caps every later batch
            # (ACAS Xu 1_9 prop 2 with the race beside it: 150 levels instead of 48, timeout)
            per_node = dt / k
        stats["proved"] += int(ok.sum())
        open_ = np.flatnonzero(~ok)
        if open_.size == 0:
            continue
        # lam is given for the boxes that reached the last cascade stage: all open ones
        pos = np.full(k, -1)
        pos[lam_idx] = np.arange(lam_idx.size)
        lo, hi, dep, row, msp, mg = lo[open_], hi[open_], dep[open_], row[open_], msp[open_], marg[open_]
        lam = lam[pos[open_]] if lam is not None and np.all(pos[open_] >= 0) else None
        lbs = [(p[open_], q[open_]) for p, q in lbs]
        # 2. falsify: centres + samples per box, then short PGD on the best few
        if cfg.falsify_every and stats["levels"] % cfg.falsify_every == 0:
            t = time.perf_counter()
            m = open_.size
            pts = [0.5 * (lo + hi)]
            owner = [np.arange(m)]
            if cfg.samples_per_node:
                rep = np.repeat(np.arange(m), cfg.samples_per_node)
                pts.append(lo[rep] + rng.random((rep.size, n)) * (hi[rep] - lo[rep]))
                owner.append(rep)
            X, own = np.vstack(pts), np.concatenate(owner)
            S, _ = scores(net, X, A, b, sl)
            cex = first_replayed(net, query, X, S)
            if cex is None and cfg.pgd_steps:
                top = np.argsort(S, kind="stable")[: min(8, S.size)]
                Xp = pgd(net, X[top], lo[own[top]], hi[own[top]], A, b, sl, max(3, cfg.pgd_steps // 4))
                Sp, _ = scores(net, Xp, A, b, sl)
                cex = first_replayed(net, query, Xp, Sp)
                if walk is not None:
                    walk.offer(Xp, Sp, 1)
            if walk is not None:
                walk.offer(X, S, 1)
            if cex is None and cfg.falsify_share > 0:
                owed = cfg.falsify_share * (t - t_start) - stats["t_falsify"]
                if owed > 0:
                    cex, rate_u, drawn = _sample_open(net, query, A, b, sl, np.vstack([lo, lo_s]),
                                                      np.vstack([hi, hi_s]), owed, rate_u, root_w, rng, cfg.face_pin)
                    stats["uniform_samples"] = stats.get("uniform_samples", 0) + drawn
            stats["t_falsify"] += time.perf_counter() - t
            if cex is not None:
                return Status.VIOLATED, cex, "", _fin(stats, t_start)
        # 2b. linear-region walk from the best points so far (one LP per activation pattern)
        if walk is not None and not walk.spent:
            # counted in nodes, not seconds (deterministic); logarithmic: a walk that works needs few LPs
            owed = 1 + int(2.0 * np.log2(1.0 + stats["nodes"] / cfg.region_nodes)) - walk.lps
            if owed > 0:
                cex = _walked(net, query, walk, owed, deadline, A, b, sl, stats)
                if cex is not None:
                    return Status.VIOLATED, cex, "", _fin(stats, t_start)
        # 3. MILP leaves
        nun = _unstable_counts(lbs)
        leaf = (nun <= cfg.milp_unstable) | (dep >= cfg.max_depth) | np.all(hi - lo <= 0, axis=1) | (msp > 0)
        resplit = np.zeros(leaf.shape, dtype=bool)
        # with a wide root attack to come, the race may wait for part of it (portfolio_wait_attack)
        late = cfg.portfolio_wait_attack > 0 and cfg.root_pgd_starts > 0
        if cfg.portfolio and stats["levels"] == 1 and not leaf[0]:
            root_lbs = [(p[0], q[0]) for p, q in lbs]
            if time.perf_counter() - t_start >= cfg.portfolio_after and not late:
                start_race(root_lbs)
        if stats["levels"] == 1 and not leaf[0] and cfg.root_pgd_starts:
            # the root is open and no MILP leaf: a wider attack before splitting (~0.1 s on a 66-32-32-4 head)
            t = time.perf_counter()
            due = t + cfg.portfolio_wait_attack  # a race not started yet starts then (checked between PGD steps)

            def stop() -> bool:
                if race_box[0] is None:
                    if time.perf_counter() >= due and race_due():
                        start_race(root_lbs)
                    return False
                ans = race_box[0].poll()  # only a decision ends the attack, not the MILP giving up
                return ans is not None and ans[0] in (Status.HOLDS, Status.VIOLATED)
            # an eighth of the starts first, on a stream of its own (the full attack then draws what it
            # drew without this stage): a violation found there costs 1/8 of the time, one not found 1/8 more
            few = max(1, cfg.root_pgd_starts // 8)
            stages = [(_side_stream(rng), few)] if few < cfg.root_pgd_starts else []
            for g, starts in stages + [(rng, cfg.root_pgd_starts)]:
                cex = falsify(net, query, rng=g, n_samples=4 * starts, pgd_steps=cfg.root_pgd_steps,
                              max_corners=starts, pgd_starts=starts, stop=stop, face_pin=cfg.face_pin,
                              offer=None if walk is None else walk.offer)
                if cex is not None or stop():
                    break
                if late and race_due():
                    start_race(root_lbs)  # the cheap stage found nothing: now the MILP too
            stats["t_falsify"] += time.perf_counter() - t
            if cex is not None:
                return Status.VIOLATED, cex, "", _fin(stats, t_start)
        got = raced()
        if got is not None:
            return got
        for i in np.flatnonzero(leaf):
            got = raced()
            if got is not None:
                return got
            if timed_out():
                return Status.TIMEOUT, None, "deadline reached before a leaf MILP", _fin(stats, t_start)
            t = time.perf_counter()
            sub = Query(box.__class__(lo[i], hi[i]), query.unsafe, name=query.name, d_s=query.d_s)
            lb_i = [(p[i], q[i]) for p, q in lbs]
            disj = [j for j in range(len(sl)) if not mg[i, j] > 0]  # the polytopes the bounds did not exclude
            can_split = msp[i] < cfg.margin_splits and bool(np.any(hi[i] > lo[i]))
            if can_split and near_cfg is None:
                import dataclasses

                near_cfg = dataclasses.replace(cfg.milp, recheck="none")
            st, cex, why, ms = milp.decide_box(net, sub, near_cfg if can_split else cfg.milp, deadline,
                                               layer_bounds=lb_i, disjuncts=disj)
            stats["t_milp"] += time.perf_counter() - t
            stats["milp_calls"] += 1
            stats["milp_nodes"] += ms.get("milp_nodes", 0)
            if st is Status.VIOLATED:
                # the witness lies in the sub-box, hence in the query box: re-replay against the query
                from fearl.solvers.replay import replay

                cex2, why2 = replay(net, query, cex.x)
                if cex2 is not None:
                    return Status.VIOLATED, cex2, "", _fin(stats, t_start)
                unknown.append(f"leaf witness failed replay on the query: {why2}")
            elif st is Status.TIMEOUT:
                return Status.TIMEOUT, None, "deadline reached in a leaf MILP", _fin(stats, t_start)
            elif st is not Status.HOLDS:
                if can_split and why.startswith(milp.NEAR_MARGIN):
                    resplit[i] = True  # smaller boxes, tighter bounds, a smaller margin: try again
                    stats["margin_splits"] = stats.get("margin_splits", 0) + 1
                else:
                    unknown.append(why)
        # 4. split the rest
        go = np.flatnonzero(~leaf | resplit)
        if go.size == 0:
            continue
        m_go = msp[go] + resplit[go]
        lo, hi, dep, row = lo[go], hi[go], dep[go], row[go]
        lam = lam[go] if lam is not None else None
        dims = _split_dims(lo, hi, lam, row, sl, cfg.split, net.weights[0], lbs[0][0][go], lbs[0][1][go], root_w, cfg.unstable_weight)
        r = np.arange(go.size)
        mid = 0.5 * (lo[r, dims] + hi[r, dims])
        hi1 = hi.copy()
        hi1[r, dims] = mid
        lo2 = lo.copy()
        lo2[r, dims] = mid
        lo_s = np.vstack([lo_s, lo, lo2])
        hi_s = np.vstack([hi_s, hi1, hi])
        d_s = np.concatenate([d_s, dep + 1, dep + 1])
        m_s = np.concatenate([m_s, m_go, m_go])
    stats = _fin(stats, t_start)
    if unknown:
        return Status.UNKNOWN, None, "; ".join(sorted(set(unknown)))[:2000], stats
    return Status.HOLDS, None, "", stats


def _walked(net, query, walk, lps: int, deadline, A, b, sl, stats: dict):
    """Up to ``lps`` LPs of the region walk (counted into ``stats``); its first point whose replay is unsafe, or ``None``."""
    P = walk.run(lps, deadline)
    stats["region_lps"], stats["t_region"] = walk.lps, walk.seconds
    if P.shape[0] == 0:
        return None
    S, _ = scores(net, P, A, b, sl)
    return first_replayed(net, query, P, S)


def _sample_open(net, query, A, b, sl, lo, hi, seconds: float, rate: float, root_w, rng, face_pin: float):
    """Samples over the union of the open boxes ``lo, hi`` (disjoint), for about ``seconds``.

    Boxes are drawn by volume (over the root's non-degenerate axes), then a
    point inside: half uniformly, half on the box's faces
    (:func:`fearl.solvers.falsify.face_samples`).  ``rate`` (points per second; 0 before the first
    batch) sizes the batch.  Returns ``(counterexample or None, rate, points drawn)``.
    """
    n_pts = 4096 if rate <= 0 else int(min(1 << 20, max(256, seconds * rate)))
    t = time.perf_counter()
    w = np.where(root_w > 0, np.maximum(hi - lo, 0.0) / root_w, 1.0)
    with np.errstate(divide="ignore"):
        logv = np.sum(np.log(w), axis=1)
    if not np.any(np.isfinite(logv)):
        return None, rate, 0
    p = np.exp(logv - np.max(logv))
    pick = rng.choice(lo.shape[0], size=n_pts, p=p / p.sum())
    half = n_pts // 2 if face_pin > 0 else n_pts  # half uniform in the box, half on its faces (thin violations sit there)
    X = np.vstack([lo[pick[:half]] + rng.random((half, lo.shape[1])) * (hi[pick[:half]] - lo[pick[:half]]),
                   face_samples(lo[pick[half:]], hi[pick[half:]], n_pts - half, rng, face_pin)])
    cex = None
    for i in range(0, n_pts, 65536):
        S, _ = scores(net, X[i:i + 65536], A, b, sl)
        cex = first_replayed(net, query, X[i:i + 65536], S)
        if cex is not None:
            break
    dt = time.perf_counter() - t
    return cex, (n_pts / dt if dt > 0 else rate), n_pts


def _fin(stats: dict, t0: float) -> dict:
    stats = dict(stats)
    stats["seconds"] = time.perf_counter() - t0
    for k in ("t_bounds", "t_falsify", "t_milp", "t_region", "seconds"):
        if k not in stats:
            continue
        stats[k] = round(stats[k], 6)
    return stats


def decide(net: Network, query: Query, *, config=None, deadline: float | None = None, seed: int = 0) -> Result:
    """Backend ``"exact"``: complete decision of ``query`` by branch and bound.

    Args:
        net: the network.
        query: box + unsafe set (HOLDS = no input of the box is unsafe).
        config: :class:`fearl.solvers.configs.BabConfig` or a mapping.
        deadline: absolute ``time.perf_counter()`` limit; TIMEOUT when hit.
        seed: seeds the falsifier's sampling (the decision itself does not
            depend on it; the witness and the statistics may).

    Returns:
        HOLDS (EXACT) / VIOLATED (replayed witness) / UNKNOWN / TIMEOUT / ERROR,
        with stats ``nodes, proved, max_depth, milp_calls, milp_nodes, levels,
        t_bounds, t_falsify, t_milp, seconds`` and, where those stages ran,
        ``region_lps, t_region`` (the linear-region walk) and ``pair_tried,
        pair_proved`` (boxes the pair bounds were tried on / completed).
    """
    from fearl.errors import FearlError
    from fearl.result import NO_GUARANTEE
    from fearl.solvers.configs import BabConfig, resolve

    cfg = resolve(BabConfig, config, "exact")
    t0 = time.perf_counter()
    try:
        if deadline is not None and t0 >= deadline:
            return Result(Status.TIMEOUT, backend="exact", name=query.name, seed=seed, reason="deadline passed before start")
        if query.box.is_empty:
            return Result(Status.HOLDS, EXACT, backend="exact", name=query.name, seed=seed, reason="empty input box")
        if query.box.dim != net.input_dim:
            return Result(Status.ERROR, backend="exact", name=query.name, seed=seed,
                          reason=f"query box has {query.box.dim} inputs, network expects {net.input_dim}")
        from fearl.solvers.numerics import check_query

        with bd.single_blas():  # the range check too: a tiny product on several BLAS threads took 4 ms
            why = check_query(net, query)
            if why is not None:
                return Result(Status.UNKNOWN, backend="exact", name=query.name, seed=seed,
                              seconds=time.perf_counter() - t0, reason=f"numeric range: {why}")
            status, cex, reason, stats = search(net, query, cfg, deadline, np.random.default_rng(seed))
    except FearlError:
        raise
    except Exception as exc:
        return Result(Status.ERROR, backend="exact", name=query.name, seconds=time.perf_counter() - t0, seed=seed, reason=f"{type(exc).__name__}: {exc}")
    return Result(
        status, EXACT if status is Status.HOLDS else NO_GUARANTEE, backend="exact", counterexample=cex,
        name=query.name, seconds=time.perf_counter() - t0, seed=seed, reason=reason, stats=stats,
    )
