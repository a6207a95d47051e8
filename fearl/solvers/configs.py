"""Frozen configuration dataclasses of the core solver backends.

Each backend's ``decide(..., config=...)`` accepts one of these or a plain
mapping (resolved with :func:`fearl.config.from_mapping`, which rejects
unknown keys).  Times are seconds; tolerances are absolute in output units
unless stated otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Mapping, TypeVar

from fearl.config import from_mapping, resolve

T = TypeVar("T")

_BOUND_METHODS = ("ibp", "crown-ibp", "crown")


@dataclass(frozen=True)
class BoundsConfig:
    """Sound bound propagation (backend ``"bounds"``).

    Attributes:
        method: ``"ibp"`` (intervals), ``"crown-ibp"`` (interval intermediate
            bounds, linear back-substitution at the output) or ``"crown"``
            (back-substitution for every layer, intersected with IBP; the
            cheaper methods are tried first on each box, so ``"crown"``
            proves everything the others prove).
        chunk: boxes processed per vectorised chunk (bounds peak memory).
    """

    method: str = "crown"
    chunk: int = 4096

    def __post_init__(self) -> None:
        if self.method not in _BOUND_METHODS:
            raise ValueError(f"method must be one of {', '.join(_BOUND_METHODS)}, got {self.method!r}")
        if self.chunk < 1:
            raise ValueError("chunk must be >= 1")


@dataclass(frozen=True)
class MilpConfig:
    """Big-M MILP through HiGHS (backend ``"milp"``).

    Attributes:
        bounds: ``"crown"`` or ``"ibp"``: neuron bounds used as big-M constants
            and to eliminate stable neurons.
        mip_feasibility_tolerance: HiGHS integrality / MIP feasibility tolerance.
        primal_feasibility_tolerance: HiGHS LP primal feasibility tolerance.
            A MILP witness is never trusted as is: it is replayed in float64
            and, if needed, repaired by an LP over its activation pattern.
        threads: HiGHS threads (1: the machine is shared).
        presolve: HiGHS presolve ``"on"``, ``"off"`` or ``"auto"`` (off for
            models with at most 24 binaries, where presolve costs more than it
            saves: measured ~30 ms vs ~8 ms on a 16-binary model).
        margin_rel: soundness margin.  HiGHS decides feasibility only up to its
            tolerances, so ``HOLDS`` needs the unsafe set *enlarged* by
            ``margin_rel * (1 + S_i)`` per row (``S_i`` bounds ``|A_i| |y| + |b_i|``
            on the box) to be infeasible.  A point found only in the enlarged
            set (within the margin of the unsafe set) is replayed; if that
            fails the box is re-decided by ``recheck``.  The margin is raised,
            per row, so that the enlarged set is at least twice the tolerances
            thick along every neuron's axis (:func:`fearl.solvers.milp.tolerance_reach`).
        recheck: ``"z3"`` (exact rational SMT on the box) or ``"none"``
            (``UNKNOWN``) for answers inside the margin.
        recheck_timeout: seconds for one exact re-check.
        trust_scale: HiGHS's "infeasible" is trusted only while every value of
            the model (inputs, neuron bounds / big-M constants, output
            magnitudes) is at most this in absolute value; beyond it the
            tolerances are too coarse relative to the numbers (a 5e8 big-M
            model with a real violation was measured "infeasible") and a
            ``HOLDS`` is re-decided by ``recheck`` (``UNKNOWN`` if it cannot).
        trust_small: likewise when a nonzero coefficient or neuron bound of the
            model is below this in absolute value: HiGHS drops matrix entries
            below its ``small_matrix_value`` (1e-9) and cannot tell values near
            its tolerances from zero (a neuron with bounds +-5e-10 was measured
            "infeasible" on a violated query).
        lp_tighten_above: before the MILP, tighten the bounds of the unstable
            neurons of the second and later hidden layers by LP
            (:mod:`fearl.solvers.lp_bounds`: rigorous lower and upper bounds
            from the LP's duals, never HiGHS's optimum itself) when the model
            would have more than this many binaries (-1: always, for tests;
            a large number: never).  One LP pair per unstable neuron: ~1 ms
            each on a 2x32 head, so not worth it on the small models that
            HiGHS decides in milliseconds.
    """

    bounds: str = "crown"
    mip_feasibility_tolerance: float = 1e-9
    primal_feasibility_tolerance: float = 1e-9
    threads: int = 1
    presolve: str = "auto"
    margin_rel: float = 1e-6
    recheck: str = "z3"
    recheck_timeout: float = 10.0
    trust_scale: float = 1e6
    trust_small: float = 1e-7
    lp_tighten_above: int = 24

    def __post_init__(self) -> None:
        if self.lp_tighten_above < -1:
            raise ValueError("lp_tighten_above must be >= -1 (-1: always tighten)")
        if self.bounds not in ("crown", "ibp"):
            raise ValueError(f"bounds must be 'crown' or 'ibp', got {self.bounds!r}")
        if not (0 < self.mip_feasibility_tolerance < 1e-3 and 0 < self.primal_feasibility_tolerance < 1e-3):
            raise ValueError("tolerances must be in (0, 1e-3)")
        if self.threads < 1:
            raise ValueError("threads must be >= 1")
        if self.presolve not in ("auto", "on", "off"):
            raise ValueError(f"presolve must be 'auto', 'on' or 'off', got {self.presolve!r}")
        if not (999.0 * max(self.mip_feasibility_tolerance, self.primal_feasibility_tolerance)
                <= self.margin_rel < 1.0):
            raise ValueError("margin_rel must be in [1000 x the HiGHS tolerances, 1)")
        if self.recheck not in ("z3", "none"):
            raise ValueError(f"recheck must be 'z3' or 'none', got {self.recheck!r}")
        if not self.recheck_timeout > 0:
            raise ValueError("recheck_timeout must be > 0")
        if not self.trust_scale > 0:
            raise ValueError("trust_scale must be > 0")
        if not 0 <= self.trust_small < 1:
            raise ValueError("trust_small must be in [0, 1)")


@dataclass(frozen=True)
class FalsifyConfig:
    """The falsifier: corners, uniform samples, then PGD on the unsafe margin.

    Attributes:
        n_samples: uniform random inputs tried per query (besides the centre
            and up to ``max_corners`` corners).
        max_corners: random box corners tried.
        pgd_steps: projected sign-gradient steps.
        pgd_starts: starting points (the best samples) refined by PGD.
        batch: points evaluated per vectorised batch.
        face_pin: per coordinate, the chance that one of the ``n_samples``
            extra face samples lies on the box's lower or upper face
            (:func:`fearl.solvers.falsify.face_samples`; 0: no face samples).
    """

    n_samples: int = 256
    max_corners: int = 64
    pgd_steps: int = 30
    pgd_starts: int = 16
    batch: int = 4096
    face_pin: float = 0.4

    def __post_init__(self) -> None:
        for k in ("n_samples", "max_corners", "pgd_steps", "pgd_starts"):
            if getattr(self, k) < 0:
                raise ValueError(f"{k} must be >= 0")
        if self.batch < 1:
            raise ValueError("batch must be >= 1")
        if not 0.0 <= self.face_pin <= 1.0:
            raise ValueError("face_pin must be in [0, 1]")


@dataclass(frozen=True)
class BabConfig:
    """Input-splitting branch and bound (backend ``"exact"``).

    Attributes:
        split: ``"smart"`` (side with the largest width x bound-sensitivity
            product, from the CROWN coefficients) or ``"widest"``.
        milp_unstable: a node whose number of unstable ReLUs is at most this
            is handed to the MILP (complete leaf).
        max_depth: a node this deep goes to the MILP whatever its instability.
        batch: nodes bounded together per level (vectorised CROWN).
        falsify_every: run the sampling falsifier on open nodes every this
            many levels (0: only at the root).
        samples_per_node: random points tried per open node when falsifying.
        falsify_share: keep at least this share of the elapsed time on uniform
            samples over the whole undecided region (every open box, drawn by
            volume, so uniform over their union), topped up at each level
            (0: off), half of them on the boxes' faces.  The per-node samples
            follow the depth-first search: on ACAS Xu 1_9 prop 7, 3.6 M of them
            in 116 s never reached the violation (which the root's face
            samples now find at once).  Costs up to this share of the time
            on a property that holds.
        face_pin: per coordinate, the chance that a falsifier sample lies on
            a face of its box (:func:`fearl.solvers.falsify.face_samples`): as
            many face samples as uniform ones, at the root and in the
            ``falsify_share`` top-ups (0: none).
        pgd_steps: PGD steps of the falsifier at the root.
        unstable_weight: weight of the "unstable first-layer neurons" score
            in ``"smart"`` splitting (0: only the CROWN-coefficient score).
            Measured (load ~4): on 2x32 Module S boxes with z over all of Z,
            1.0 needed about half the nodes of 0.0; on ACAS Xu 1_1 prop 3,
            0.0-0.3 needed ~5,800 nodes and 1.0 about 23,000.
        root_pgd_starts: when the root box is neither proved nor a MILP leaf,
            a second, wider root attack: PGD from this many of the best of
            ``4 x`` as many uniform samples and as many corners (0: none).
            Measured: the playground "new user" property's violation is found
            by 256 starts x 100 steps in ~0.1 s, not by 64 x 50.  The attack
            runs an eighth of the starts first, on a random stream of its
            own, then all of them as it would without that stage: on the 96
            queries of ``bench_fearl_hard.py`` (seeds 0-3) the median decision
            took 0.84x the time (26 queries below 0.67x, 7 above 1.5x).
        root_pgd_steps: PGD steps of that attack.
        portfolio: race the MILP on the whole box (a thread or a child process) beside
            the search (:mod:`fearl.solvers.portfolio`) once the root is
            neither proved nor a MILP leaf; the first decision wins, the
            other engine is killed.  The status does not depend on it; the
            witness may (``False``: bit-reproducible single-process runs).
        portfolio_after: seconds of search before the race starts (at the
            end of the first level if this much time has passed by then,
            else at the first level after it; never if the root is proved
            or a MILP leaf).
        portfolio_share: ``None`` (default): the raced MILP runs beside the
            search, both at full priority, and the search never waits for
            it.  A number in (0, 1): time-slice instead: the MILP child is
            held stopped while the search runs and gets this fraction of the
            wall-clock time between search levels.
        portfolio_nice: niceness added to the raced MILP's process and its
            session (0-19; 0: the search's priority; 19: it runs on idle
            cycles only).  A pool of workers that fills the cores sets 19
            (:meth:`sharing_cores`).
        portfolio_engine: where the raced MILP runs: ``"thread"`` (a thread
            of this process; HiGHS releases the GIL, and no fork is paid:
            15 ms less per race on the trained heads), ``"process"`` (a
            forked child in a session of its own), or ``"auto"`` (default):
            a thread while the machine has an idle core, else a process; a
            sliced or niced race is always a process
            (:func:`fearl.solvers.portfolio.race`).
        portfolio_wait_attack: seconds of the wide root attack the race waits
            for (0: it starts before the attack, as before 2026-12-24).  It
            starts after that long, or once the attack's cheap first stage
            (``root_pgd_starts // 8`` starts) has found nothing, whichever
            comes first.  That stage decides most violated queries, and on the
            2-core machine a second busy core slowed it 1.6x (PGD took 20 ms
            alone, 33 ms beside a HiGHS thread: the vCPUs share a physical
            core's resources); docs/perf-solvers.md has the measurements.
        pair_bounds: also prove an unsafe polytope by a convex combination of
            two of its rows' CROWN lower bounds
            (:func:`fearl.solvers.bounds.pair_margins`): a box on the boundary
            between two better actions is proved without being split there.
            Turned off for the rest of a query once 4,096 boxes were tried
            without one completed (FEARL's 2x32 heads: no node saved, 2-11 %
            more time; ACAS Xu 1_1 prop 3: 22,931 -> 18,941 nodes, 54 -> 1
            leaf MILPs, 14.7 -> 10.7 s).
        region_lps: LPs of the linear-region walk over the whole query
            (:mod:`fearl.solvers.regions`: from the falsifier's best points, one
            LP per activation pattern finds the most unsafe point of that
            linear region; a falsifier only, its points are replayed).  0: off.
            Measured on ``bench_fearl_hard.py``: the thin violations over the
            whole context box that took the search 7-8 s were found in 2-5 LPs.
        region_nodes: after ``N`` nodes bounded the walk may have solved
            ``1 + floor(2 log2(1 + N / region_nodes))`` LPs (the first at the
            first open level; counted in nodes, not seconds, so that the same
            seed gives the same witness; logarithmic, because a walk that
            finds a violation needs a few LPs, and on a property that holds
            every LP is spent in vain: 4 % of ``bench_fearl_hard.py``'s slowest
            holding query).
        margin_splits: a leaf whose MILP answer falls within the MILP's soundness margin (a
            point that neither replays nor is ruled out) is split again, up to this many times,
            before the exact re-check (``MilpConfig.recheck``) decides it: the sub-boxes' tighter
            bounds shrink the margin.  (The margin grew in the eleventh soundness pass, and ACAS
            Xu 3_3 prop 9, 5.5 s before, became UNKNOWN after the z3 re-check timed out.)
        milp: configuration of the leaf MILPs (and of the raced MILP).
    """

    split: str = "smart"
    milp_unstable: int = 6
    max_depth: int = 40
    batch: int = 2048
    falsify_every: int = 1
    samples_per_node: int = 4
    falsify_share: float = 0.05
    face_pin: float = 0.4
    pgd_steps: int = 20
    unstable_weight: float = 1.0
    root_pgd_starts: int = 256
    root_pgd_steps: int = 100
    portfolio: bool = True
    portfolio_after: float = 0.0
    portfolio_share: float | None = None
    portfolio_nice: int = 0
    portfolio_engine: str = "auto"
    portfolio_wait_attack: float = 0.01
    pair_bounds: bool = True
    region_lps: int = 32
    region_nodes: int = 64
    margin_splits: int = 4
    milp: MilpConfig = MilpConfig()

    def __post_init__(self) -> None:
        if self.split not in ("smart", "widest"):
            raise ValueError(f"split must be 'smart' or 'widest', got {self.split!r}")
        if self.milp_unstable < 0 or self.max_depth < 1 or self.batch < 1:
            raise ValueError("milp_unstable >= 0, max_depth >= 1 and batch >= 1 are required")
        if self.unstable_weight < 0:
            raise ValueError("unstable_weight must be >= 0")
        if self.region_lps < 0 or self.region_nodes < 1:
            raise ValueError("region_lps must be >= 0 and region_nodes >= 1")
        if not self.portfolio_after >= 0:
            raise ValueError("portfolio_after must be >= 0")
        if self.portfolio_share is not None and not 0.0 < self.portfolio_share < 1.0:
            raise ValueError("portfolio_share must be None or in (0, 1)")
        if not 0 <= self.portfolio_nice <= 19:
            raise ValueError("portfolio_nice must be in 0..19")
        if not self.portfolio_wait_attack >= 0:
            raise ValueError("portfolio_wait_attack must be >= 0 (seconds)")
        if self.portfolio_engine not in ("auto", "thread", "process"):
            raise ValueError(f"portfolio_engine must be 'auto', 'thread' or 'process', got {self.portfolio_engine!r}")
        if self.root_pgd_starts < 0 or self.root_pgd_steps < 0:
            raise ValueError("root_pgd_starts and root_pgd_steps must be >= 0")
        if self.falsify_every < 0 or self.samples_per_node < 0 or self.pgd_steps < 0:
            raise ValueError("falsify_every, samples_per_node and pgd_steps must be >= 0")
        if not 0.0 <= self.falsify_share < 1.0:
            raise ValueError("falsify_share must be in [0, 1)")
        if not 0.0 <= self.face_pin <= 1.0:
            raise ValueError("face_pin must be in [0, 1]")

    def sharing_cores(self) -> "BabConfig":
        """This config for one of several workers that together fill the machine's cores.

        Each worker is given one core; a raced MILP at full priority beside
        every worker's search would put two engines on each core (measured,
        45 ACAS Xu instances on 2 cores: 2 workers took 317 s against 224 s
        for one, and two instances timed out).  So the race runs at
        ``portfolio_nice = 19``: on idle cycles only.  A config that already
        sets a nonzero ``portfolio_nice`` or a ``portfolio_share``, or has no race, is
        returned unchanged.
        """
        if not self.portfolio or self.portfolio_nice or self.portfolio_share is not None:
            return self
        return replace(self, portfolio_nice=19)
