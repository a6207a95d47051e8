"""Exact decision by a big-M MILP solved with HiGHS (backend ``"milp"``).

Encoding (one MILP per unsafe disjunct not already excluded by bounds):

* columns: the inputs ``x`` (bounded by the box), one ``h`` per hidden
  neuron that is not stably inactive, one binary ``d`` per unstable neuron;
* a stably active neuron (``l >= 0``) is the equality ``h = W h_prev + b``;
  a stably inactive one (``u <= 0``) is dropped (``h = 0``);
* an unstable neuron (``l < 0 < u``): ``h >= z``, ``h <= z - l (1 - d)``,
  ``h <= u d``, ``h >= 0`` with ``z = W h_prev + b`` and the CROWN/IBP
  bounds ``l, u`` of ``z`` on the box as big-M constants;
* the disjunct's rows ``A (W_L h + b_L) <= b``.

The constraint matrix is built with numpy and passed to HiGHS in one
``passModel`` call.  Tolerances: HiGHS works with primal feasibility and
integrality tolerances (``MilpConfig``, default 1e-9), so its "infeasible" is
a decision only up to those tolerances.  To keep ``HOLDS`` sound the MILP is
asked about the unsafe set *enlarged* by a margin ``tau_i = margin_rel (1 +
S_i)`` per row (``S_i`` bounds the row's magnitudes on the box, default
``margin_rel = 1e-6``, 1000x the tolerances): infeasible means every output
keeps a margin of ``tau`` from the unsafe set.  A feasible point is never
trusted: its ``x`` is replayed through the float64 network; if the replay
misses the closed polytope, an LP over the activation pattern of ``x`` looks
for the point deepest inside the polytope, which is then replayed.  No
replay, no VIOLATED.  A point that replays to neither answer lies within the
margin: the box is then re-decided exactly in rational arithmetic by z3
(``MilpConfig.recheck``) or reported ``UNKNOWN``.  Parameters smaller than
``MilpConfig.trust_small`` are zeroed before encoding and their effect on the
outputs is bounded and added to the margin (:func:`without_tiny`), so one tiny
weight does not make every answer untrusted.  See docs/soundness.md.
"""

from __future__ import annotations

import time

import numpy as np

from fearl.nn.network import Network
from fearl.result import EXACT, NO_GUARANTEE, Result, Status
from fearl.solvers.encoding import encode_network, new_highs, pass_model
from fearl.solvers.query import Query
from fearl.solvers.replay import replay

_INF = np.inf


#: The integrality tolerance of the second HiGHS solve that must confirm every "infeasible" (HiGHS's default).
#: Fifteenth pass: at ``mip_feasibility_tolerance = 1e-9`` HiGHS 1.16's MIP search (cuts, conflicts and
#: domain propagation judged against that absolute tolerance) declared a well-scaled 19-binary model
#: infeasible although a real point satisfies it with slack 5.5e-5 (the margin), and still did with the
#: margin raised tenfold (3 of 8 random seeds; every seed finds a point at 3e-9 and above). HiGHS's maintainers call 1e-9 "asking for trouble"
#: (ERGO-Code/HiGHS#2033, #3258). A looser tolerance only makes HiGHS accept more points (each still
#: replayed), so a disjunct counts as infeasible only when both solves say so.
CONFIRM_MIP_TOLERANCE = 1e-6


def _highs(cfg, time_limit: float | None, n_binaries: int = 0, mip_tol: float | None = None):
    h = new_highs()
    h.setOptionValue("output_flag", False)
    h.setOptionValue("threads", int(cfg.threads) if cfg is not None else 1)
    if cfg is not None:
        h.setOptionValue("mip_feasibility_tolerance",
                         float(cfg.mip_feasibility_tolerance if mip_tol is None else mip_tol))
        h.setOptionValue("primal_feasibility_tolerance", float(cfg.primal_feasibility_tolerance))
        pre = cfg.presolve if cfg.presolve != "auto" else ("on" if n_binaries > 24 else "off")
        h.setOptionValue("presolve", pre)
    if time_limit is not None:
        h.setOptionValue("time_limit", max(float(time_limit), 1e-3))
    return h


def _on_cancel(h, cancel) -> None:
    """Let ``cancel.set()`` from another thread stop ``h``'s MIP solve (HiGHS's user interrupt).

    HiGHS calls the MIP-interrupt callback at its node and limit checks (6-100
    times per decision on the trained 2x32 heads, measured), so holding the GIL
    there costs next to nothing; the solve then ends with ``kInterrupt``.
    """
    import highspy

    def interrupt(_type, _message, _out, data_in, _user) -> None:
        if cancel.is_set():
            data_in.user_interrupt = True

    h.setCallback(interrupt, None)
    h.startCallback(highspy.cb.HighsCallbackType.kCallbackMipInterrupt)


def _solve_disjunct(net, bld_args, xc, last_cols, last_keep, A, b, cfg, time_limit, cancel=None, mip_tol=None):
    """Add ``A y <= b`` to a copy of the encoding and solve; ``(status, x or None, nodes)``.

    ``cancel``: a ``threading.Event``; once set, the solve stops (``"cancelled"``).
    ``mip_tol``: HiGHS's integrality tolerance for this solve (default ``cfg``'s).
    """
    import highspy

    clo, cup, rlo, rup, r, c, v, cint = bld_args
    WL = net.weights[-1][:, last_keep]
    bL = net.biases[-1]
    nrow = rlo.size
    if A.shape[0]:
        G = A @ WL
        rr, cc = np.nonzero(G)
        r = np.concatenate([r, nrow + rr])
        c = np.concatenate([c, last_cols[cc]])
        v = np.concatenate([v, G[rr, cc]])
        rlo = np.concatenate([rlo, np.full(A.shape[0], -_INF)])
        rup = np.concatenate([rup, b - A @ bL])
    h = _highs(cfg, time_limit, int(cint.sum()), mip_tol)
    pass_model(h, np.zeros(clo.size), clo, cup, rlo, rup, r, c, v, cint)
    if cancel is not None:
        if cancel.is_set():
            return "cancelled", None, 0
        _on_cancel(h, cancel)
    h.run()
    st = h.getModelStatus()
    nodes = int(getattr(h.getInfo(), "mip_node_count", 0) or 0)
    S = highspy.HighsModelStatus
    if cancel is not None and (cancel.is_set() or st == S.kInterrupt):
        return "cancelled", None, nodes
    if st == S.kOptimal:
        x = np.asarray(h.getSolution().col_value, dtype=np.float64)[xc]
        return "feasible", x, nodes
    if st == S.kInfeasible:
        return "infeasible", None, nodes
    if st == S.kTimeLimit:
        return "timeout", None, nodes
    return f"highs status {h.modelStatusToString(st)}", None, nodes


def pattern_lp_witness(net: Network, query: Query, x0: np.ndarray, k: int, *, time_limit: float | None = None):
    """The point deepest inside unsafe disjunct ``k`` within the linear region of ``x0``.

    Fixes the activation pattern of ``x0`` (the net is affine there) and
    solves ``min t`` s.t. ``x`` in the box, each pre-activation keeps its sign,
    ``A_k y - b_k <= t``.  Returns the candidate ``x`` (to be replayed) or ``None``.
    """
    import highspy

    box = query.box
    pre = net.pre_activations(np.clip(x0, box.lo, box.hi))
    n = net.input_dim
    M, c = np.eye(n), np.zeros(n)
    sign_rows, sign_lo, sign_hi = [], [], []
    for j in range(net.n_layers - 1):
        M = net.weights[j] @ M
        c = net.weights[j] @ c + net.biases[j]
        act = pre[j] > 0.0
        sign_rows.append(M)
        sign_lo.append(np.where(act, -c, -_INF))
        sign_hi.append(np.where(act, _INF, -c))
        M = M * act[:, None]
        c = c * act
    M = net.weights[-1] @ M
    c = net.weights[-1] @ c + net.biases[-1]
    P = query.polytopes[k]
    if P.A.shape[0] == 0:
        return np.clip(x0, box.lo, box.hi)
    G = P.A @ M  # A y - b = G x + (A c - b) <= t
    rows_x = np.vstack(sign_rows + [G]) if sign_rows else G
    n_sign = rows_x.shape[0] - G.shape[0]
    # columns: x (n), t (1)
    D = np.hstack([rows_x, np.concatenate([np.zeros(n_sign), -np.ones(G.shape[0])])[:, None]])
    rlo = np.concatenate(sign_lo + [np.full(G.shape[0], -_INF)])
    rup = np.concatenate(sign_hi + [P.b - P.A @ c])
    rr, cc = np.nonzero(D)
    h = _highs(None, time_limit)
    cost = np.zeros(n + 1)
    cost[-1] = 1.0
    pass_model(h, cost, np.concatenate([box.lo, [-1e6]]), np.concatenate([box.hi, [1e6]]), rlo, rup, rr, cc, D[rr, cc], None)
    h.run()
    if h.getModelStatus() != highspy.HighsModelStatus.kOptimal:
        return None
    return np.asarray(h.getSolution().col_value, dtype=np.float64)[:n]


def confirm(net: Network, query: Query, x: np.ndarray, k: int, *, time_limit: float | None = None):
    """Replay ``x``; if it misses, replay the pattern-LP repair. ``(cex or None, reason)``."""
    cex, why = replay(net, query, x)
    if cex is not None:
        return cex, ""
    x2 = pattern_lp_witness(net, query, x, k, time_limit=time_limit)
    if x2 is not None:
        cex2, why2 = replay(net, query, x2)
        if cex2 is not None:
            return cex2, ""
        why = f"{why}; after pattern-LP repair: {why2}"
    return None, why


def without_tiny(net: Network, small: float, layer_bounds, lo: np.ndarray, hi: np.ndarray):
    """``net`` with its parameters below ``small`` in magnitude set to zero, and what that costs.

    HiGHS's answers are not trusted on a model with a nonzero value below its
    tolerances (``MilpConfig.trust_small``); a single tiny weight would make every
    MILP on the net ``UNKNOWN``.  Instead the MILP is asked about ``net'`` (tiny
    parameters zeroed) and the unsafe set is enlarged by ``|A| E``, where ``E``
    bounds ``|net(x) - net'(x)|`` on the box: with ``D_k, d_k`` the zeroed parts
    of ``W_k, b_k`` and ``e_k`` the bound on the layer-``k`` pre-activation gap,
    ``e_k <= |W'_k| e_{k-1} + |D_k| |h_{k-1}| + |d_k|`` (ReLU is 1-Lipschitz,
    ``e_0 = 0``, ``|h_{k-1}|`` from ``net``'s own bounds).  Then "``net'`` keeps
    ``A y' <= b + |A| E`` infeasible" implies "``net`` keeps ``A y <= b``
    infeasible", since ``A y <= A y' + |A| E``.  Witnesses are still replayed on
    ``net`` itself.

    Returns:
        ``(net', E)`` with ``E`` of shape ``(n_out,)``; ``(net, None)`` when no
        parameter is tiny.
    """
    tiny = [((np.abs(w) < small) & (w != 0), (np.abs(b) < small) & (b != 0)) for w, b in zip(net.weights, net.biases)]
    if not any(tw.any() or tb.any() for tw, tb in tiny):
        return net, None
    ws = tuple(np.where(tw, 0.0, w) for (tw, _), w in zip(tiny, net.weights))
    bs = tuple(np.where(tb, 0.0, b) for (_, tb), b in zip(tiny, net.biases))
    h = np.maximum(np.abs(lo), np.abs(hi))  # |h_0|
    e = np.zeros(net.input_dim)
    for k, (w, b, w2) in enumerate(zip(net.weights, net.biases, ws)):
        e = np.abs(w2) @ e + np.abs(w - w2) @ h + np.abs(b - bs[k])
        if k < net.n_layers - 1:
            h = np.maximum(layer_bounds[k][1], 0.0)  # |relu(z_k)| <= max(u_k, 0)
    # float64 round-off of the few products above is far below this allowance
    return Network(ws, bs, name=net.name), e * (1.0 + 1e-6) + 1e-300


def decide_box(net: Network, query: Query, cfg, deadline: float | None, layer_bounds=None, disjuncts=None,
               cancel=None) -> tuple[Status, object, str, dict]:
    """Core MILP decision on ``query.box``; ``(status, cex, reason, stats)`` (no Result wrapping).

    ``cancel``: an optional ``threading.Event``; once another thread sets it,
    the decision stops at HiGHS's next check and returns ``UNKNOWN``
    ("cancelled") -- the raced MILP thread of :mod:`fearl.solvers.portfolio`.
    """
    from fearl.solvers import bounds as bd

    lo, hi = query.box.lo, query.box.hi
    lb_fn = bd.crown_layer_bounds if cfg.bounds == "crown" else bd.interval_bounds
    if layer_bounds is None:
        layer_bounds = [(p[0], q[0]) for p, q in lb_fn(net, lo[None], hi[None])]
    if disjuncts is None:
        A, b, sl = bd.unsafe_rows(query.unsafe)
        # rows of each disjunct proved by the output bounds need no MILP
        yl, yu = layer_bounds[-1]
        row = bd._interval_row_lb(A, yl[None], yu[None])[0] - b if A.shape[0] else np.zeros(0)
        disjuncts = [k for k, s in enumerate(sl) if not (s.stop > s.start and row[s].max() > 0)]
    true_net = net
    net, gap = without_tiny(net, cfg.trust_small, layer_bounds, lo, hi)
    if gap is not None:  # the encoding is of net' (tiny parameters zeroed): its own bounds
        layer_bounds = [(p[0], q[0]) for p, q in lb_fn(net, lo[None], hi[None])]
    enc_bounds, tight = layer_bounds, None
    n_bin = sum(int(np.sum((l < 0.0) & (u > 0.0))) for l, u in layer_bounds[:-1])
    if net.n_layers > 2 and n_bin > cfg.lp_tighten_above and disjuncts:
        # LP-tightened big-M constants (rigorous: lp_bounds.dual_bound); the margins and trust checks
        # below keep using layer_bounds, the looser CROWN/IBP ones
        from fearl.solvers.lp_bounds import tighten

        enc_bounds, tight = tighten(net, lo, hi, layer_bounds, deadline=deadline, cancel=cancel)
    # neuron bounds widened outward by 10 tolerances (a relaxation: every real point stays feasible): with
    # bounds that a violating point attains exactly (a box corner at the minimum, a constant neuron with
    # l == u), HiGHS's simplex without presolve declared the disjunct infeasible (hypothesis found it:
    # tests/solvers/test_milp.py::test_nets_with_many_tiny_parameters_are_decided_soundly, seed 131073)
    tol = max(cfg.primal_feasibility_tolerance, cfg.mip_feasibility_tolerance)
    enc_bounds = [(l - 10.0 * tol * (1.0 + np.abs(l)), u + 10.0 * tol * (1.0 + np.abs(u))) for l, u in enc_bounds]
    bld, xc, last_cols, st = encode_network(net, lo, hi, enc_bounds)
    args = bld.arrays()
    # a HiGHS "infeasible" of a model with binaries at a tight integrality tolerance needs a second opinion
    second_opinion = bool(args[7].any()) and cfg.mip_feasibility_tolerance < CONFIRM_MIP_TOLERANCE  # args[7]: integrality
    stats = {"unstable": st["unstable"], "milps": 0, "milp_nodes": 0}
    if tight is not None:
        stats["lp_tighten"] = tight
    if gap is not None:
        stats["tiny_parameters_zeroed"] = int(sum(int(np.sum(w != w2)) + int(np.sum(b != b2)) for w, w2, b, b2
                                                  in zip(true_net.weights, net.weights, true_net.biases, net.biases)))
    reasons = []
    near: list[str] = []
    # magnitudes of the outputs on the box: the margin is relative to them
    hmax = np.maximum(layer_bounds[-2][1], 0.0) if net.n_layers > 1 else np.maximum(np.abs(lo), np.abs(hi))
    ymag = np.abs(net.weights[-1]) @ hmax + np.abs(net.biases[-1])
    for k in disjuncts:
        tl = None if deadline is None else deadline - time.perf_counter()
        if tl is not None and tl <= 0:
            return Status.TIMEOUT, None, "deadline reached in the MILP", stats
        if cancel is not None and cancel.is_set():
            return Status.UNKNOWN, None, "cancelled", stats
        P = query.polytopes[k]
        tau = cfg.margin_rel * (1.0 + np.abs(P.A) @ ymag + np.abs(P.b)) if P.A.shape[0] else np.zeros(0)
        if P.A.shape[0]:
            # the margin must also cover how far HiGHS's own tolerances can move the unsafe rows through
            # the network: a violation thinner than that in some layer reads "infeasible" (measured: a
            # 2-1-1-5-4 net with weights 1.9e-6 .. 1.4e6, violated by 8e-17, HOLDS at margin 1e-6 and 1e-4)
            reach = tolerance_reach(net, P.A, enc_bounds, lo, hi, tol)
            stats["tolerance_reach"] = max(stats.get("tolerance_reach", 0.0), float(np.max(reach / tau)))
            tau = np.maximum(tau, 2.0 * reach)
        if gap is not None and P.A.shape[0]:
            tau = tau + np.abs(P.A) @ gap
        res, x, nodes = _solve_disjunct(net, args, xc, last_cols, st["last_keep"], P.A, P.b + tau, cfg, tl, cancel)
        stats["milps"] += 1
        stats["milp_nodes"] += nodes
        if res == "infeasible" and second_opinion:
            # confirmed at HiGHS's default tolerance (CONFIRM_MIP_TOLERANCE); a point it finds is replayed as usual
            tl = None if deadline is None else deadline - time.perf_counter()
            if tl is not None and tl <= 0:
                return Status.TIMEOUT, None, "deadline reached in the MILP", stats
            res, x, nodes = _solve_disjunct(net, args, xc, last_cols, st["last_keep"], P.A, P.b + tau, cfg, tl,
                                            cancel, mip_tol=CONFIRM_MIP_TOLERANCE)
            stats["confirm_milps"] = stats.get("confirm_milps", 0) + 1
            stats["milp_nodes"] += nodes
            if res != "infeasible":
                stats["confirm_disagreed"] = stats.get("confirm_disagreed", 0) + 1
        if res == "cancelled":
            return Status.UNKNOWN, None, "cancelled", stats
        if res == "infeasible":
            continue
        if res == "timeout":
            return Status.TIMEOUT, None, "HiGHS time limit reached", stats
        if res != "feasible":
            reasons.append(f"disjunct {k}: {res}")
            continue
        cex, why = confirm(true_net, query, x, k)
        if cex is not None:
            return Status.VIOLATED, cex, "", stats
        near.append(f"disjunct {k}: a MILP point within the margin failed replay ({why})")
    if reasons:
        return Status.UNKNOWN, None, "; ".join(reasons + near), stats
    if near:
        return _recheck(true_net, query, cfg, deadline, stats, "; ".join(near), cancel)
    scale = max([float(np.max(np.abs(lo), initial=0.0)), float(np.max(np.abs(hi), initial=0.0)),
                 float(np.max(ymag, initial=0.0))]
                + [float(max(np.max(np.abs(l), initial=0.0), np.max(np.abs(u), initial=0.0))) for l, u in layer_bounds[:-1]])
    if disjuncts and stats["milps"] and scale > cfg.trust_scale:
        return _recheck(true_net, query, cfg, deadline, stats,
                        f"values up to {scale:.3g} exceed trust_scale={cfg.trust_scale:g}: HiGHS's infeasibility "
                        "is not trusted at this scale", cancel)
    small = _smallest_nonzero([args[6], args[0], args[1], args[2], args[3]]
                              + [query.polytopes[k].A.reshape(-1) for k in disjuncts]
                              + [(query.polytopes[k].A @ net.weights[-1]).reshape(-1) for k in disjuncts])
    if disjuncts and stats["milps"] and small < cfg.trust_small:
        return _recheck(true_net, query, cfg, deadline, stats,
                        f"a model value of {small:.3g} is below trust_small={cfg.trust_small:g}: HiGHS's "
                        "infeasibility is not trusted near its tolerances", cancel)
    return Status.HOLDS, None, "", stats


def tolerance_reach(net: Network, A: np.ndarray, layer_bounds, lo: np.ndarray, hi: np.ndarray, tol: float) -> np.ndarray:
    """How far solver tolerances can move each unsafe row ``A y`` (shape ``(m,)``).

    HiGHS's feasibility tolerances are absolute: a variable (an input, a hidden
    value, an output) within ``tol`` of feasible counts as feasible, and a
    binary within ``tol`` of 0 or 1 lets an unstable neuron's value move by up
    to ``tol max(|l|, u)`` through its big-M rows.  A value of layer ``j``
    moved by ``t`` moves row ``i`` by up to ``t g_j`` per neuron, with
    ``g_j = |A_i| |W_L| K_{L-1} ... K_{j+1} |W_{j+1}|`` and ``K`` the 0/1 mask of
    the neurons the encoding keeps (a stably inactive neuron, ``u <= 0`` in
    ``layer_bounds``, has no column: nothing moves it, nothing passes through
    it).  So the unsafe set enlarged by a margin ``tau`` is at least
    ``tau / g_j`` thick along every encoded axis around any violating point.
    Returned: ``max_{j, neuron} t g_j`` per row; a margin of twice it keeps
    every axis at least ``2 tol`` thick.  Without it, a violation in a
    hidden-layer sliver thinner than the tolerance read "infeasible" (weights
    1.9e-6 .. 1.4e6: ``tau / g`` was 1.8e-12).

    Args:
        net: the network.
        A: unsafe rows ``(m, n_out)``.
        layer_bounds: the bounds the encoding used (``[(l_k, u_k)]``, hidden layers first).
        lo, hi: the box (its inputs move by ``tol`` too).
        tol: HiGHS's largest feasibility / integrality tolerance.
    """
    g = np.abs(A)
    reach = tol * g.max(axis=1, initial=0.0)  # the outputs' own rows
    for j in range(net.n_layers - 1, -1, -1):
        g = g @ np.abs(net.weights[j])  # now with respect to layer j's input: h_{j-1}, or x for j = 0
        if j == 0:
            break
        l, u = layer_bounds[j - 1]
        kept = u > 0.0
        g = g * kept[None, :]
        move = tol * np.where((l < 0.0) & kept, np.maximum(1.0, np.maximum(-l, u)), 1.0)
        reach = np.maximum(reach, (g * move[None, :]).max(axis=1, initial=0.0))
    return np.maximum(reach, tol * g.max(axis=1, initial=0.0))


def _smallest_nonzero(arrays) -> float:
    """Smallest nonzero finite ``|value|`` over the arrays (``inf`` if none)."""
    best = np.inf
    for a in arrays:
        a = np.abs(np.asarray(a, dtype=np.float64).reshape(-1))
        a = a[(a > 0) & np.isfinite(a)]
        if a.size:
            best = min(best, float(a.min()))
    return best


#: How the reason of an UNKNOWN answer within the soundness margin begins (``recheck = "none"``).
NEAR_MARGIN = "answer within the MILP soundness margin"


def _recheck(net: Network, query: Query, cfg, deadline: float | None, stats: dict, why: str, cancel=None):
    """Re-decide a box whose MILP answer fell inside the soundness margin, exactly (z3) or UNKNOWN.

    A cancelled decision (``cancel`` set) does not start the re-check; one
    already running ends at its own limit (``recheck_timeout``).
    """
    stats["recheck"] = cfg.recheck
    if cancel is not None and cancel.is_set():
        return Status.UNKNOWN, None, "cancelled", stats
    if cfg.recheck == "none":
        return Status.UNKNOWN, None, f"{NEAR_MARGIN}: {why}", stats
    from fearl.solvers import smt

    limit = cfg.recheck_timeout if deadline is None else min(cfg.recheck_timeout, deadline - time.perf_counter())
    if limit <= 0:
        return Status.TIMEOUT, None, "deadline reached before the exact re-check", stats
    r = smt.decide(net, query, config={"presample": 0}, deadline=time.perf_counter() + limit)
    stats["recheck_status"] = r.status.value
    if r.status in (Status.HOLDS, Status.VIOLATED):
        return r.status, r.counterexample, "", stats
    return Status.UNKNOWN, None, f"{why}; exact re-check (z3) {r.status.value}: {r.reason}", stats


def decide(net: Network, query: Query, *, config=None, deadline: float | None = None, seed: int = 0) -> Result:
    """Backend ``"milp"``: exact decision of ``query`` by big-M MILP (HiGHS).

    Args:
        net: the network.
        query: box + unsafe set.
        config: :class:`fearl.solvers.configs.MilpConfig` or a mapping.
        deadline: absolute ``time.perf_counter()`` limit; TIMEOUT when hit.
        seed: unused (the MILP is deterministic); recorded in the result.

    Returns:
        HOLDS (EXACT) / VIOLATED (replayed witness) / UNKNOWN / TIMEOUT / ERROR.
    """
    from fearl.errors import FearlError
    from fearl.solvers.configs import MilpConfig, resolve

    cfg = resolve(MilpConfig, config, "milp")
    t0 = time.perf_counter()
    try:
        if deadline is not None and t0 >= deadline:
            return Result(Status.TIMEOUT, backend="milp", name=query.name, seed=seed, reason="deadline passed before start")
        if query.box.is_empty:
            return Result(Status.HOLDS, EXACT, backend="milp", name=query.name, seed=seed, reason="empty input box")
        from fearl.solvers.bounds import single_blas
        from fearl.solvers.numerics import check_query

        with single_blas():  # the range check too (tiny products on several BLAS threads: ms each)
            why = check_query(net, query)
            if why is not None:
                return Result(Status.UNKNOWN, backend="milp", name=query.name, seed=seed,
                              seconds=time.perf_counter() - t0, reason=f"numeric range: {why}")
            status, cex, reason, stats = decide_box(net, query, cfg, deadline)
    except FearlError:
        raise
    except Exception as exc:
        return Result(Status.ERROR, backend="milp", name=query.name, seconds=time.perf_counter() - t0, seed=seed, reason=f"{type(exc).__name__}: {exc}")
    return Result(
        status, EXACT if status is Status.HOLDS else NO_GUARANTEE, backend="milp", counterexample=cex,
        name=query.name, seconds=time.perf_counter() - t0, seed=seed, reason=reason, stats=stats,
    )
