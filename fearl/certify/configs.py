"""Frozen configurations of the safe-region enumerators and the cross-check.

Times are wall-clock seconds; ``rho`` is a fraction of box volume; ``delta``
the confidence over the verifier's own randomness.  Build them from mappings
with :func:`fearl.config.from_mapping` (unknown keys are errors) or
:func:`resolve`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, TypeVar

import numpy as np

from fearl.certify import stats
from fearl.config import from_mapping, resolve
from fearl.errors import ConfigError

T = TypeVar("T")

SPLITS = ("distr", "widest")
REFINES = ("try", "widest")
EXACT_BOX_MODES = ("on", "stalled", "off")  # EproveConfig.exact_boxes, after "auto" is resolved


def _check_shards(shards, errs: list) -> None:
    if isinstance(shards, bool) or not isinstance(shards, int) or shards < 1:
        errs.append(f"shards must be an integer >= 1, got {shards!r}")


@dataclass(frozen=True)
class EproveConfig:
    """epsilon-ProVe for all z (backend ``"eprove"``; ``joint_z`` -> ``"eprove-joint-z"``).

    Attributes:
        rho: promised maximal violating share of each accepted box's volume.
        delta: confidence of the whole run (union bound over sampled boxes).
        n_points: sensor points sampled per box (paper: 3500).  ``None``:
            the smallest count that gives ``delta`` over ``max_boxes``.
        max_boxes: most boxes that may be *sampled* in one property run (the
            union-bound budget).  ``None``: the most that ``n_points`` covers
            at ``delta``.  Giving both with too few points is an error.
        max_depth: deepest split (paper: 20).
        drop_share: a box whose safe sample share is below this is final
            (refuted with its witness) instead of split (reference: 1 %).
        split: ``"distr"`` (cut where the safe samples end, else the widest
            side at their median; the reference's default) or ``"widest"``
            (widest side, normalised by the precondition, at the midpoint).
        prove_boxes: first try to prove each whole box x Z with sound bounds
            (CROWN); such boxes are certified with a SOUND guarantee.
        sample_from_depth: boxes shallower than this that bounds cannot prove
            are split without sampling (a bounds call per box is thousands of
            times cheaper than ``n`` forall-z point decisions); needs
            ``prove_boxes``.  Measured on the shipped Indoor model (paper
            settings, 60 s cap, loaded 2-core machine): 4 -> 64 % certified in
            140 s before; 12 -> 61 %, 16 -> 77 %, 20 -> 74 % in 60 s (the
            sampled points were 99.7 % proved by bounds anyway: whole
            sub-boxes are decided far more cheaply than 3500 points).  With
            ``refine="try"`` (issue 12, 76 s, loaded machine): 16 -> 96.9 %,
            20 (= the paper's depth: only boxes at the depth limit are
            sampled) -> 97.6 % certified; the open boxes near the edge of
            the safe set mostly hold violations, so sampling them is wasted.
        refine: how boxes are split when ``prove_boxes`` is on (forall z):
            ``"try"`` bounds both midpoint halves of every sensor side (one
            batched CROWN call per chunk of boxes) and cuts the side whose
            halves have the largest summed worst margin -- the halves come
            out bounded, and points in a proved half need no decision;
            ``"widest"`` halves the widest side (relative to the
            precondition).  Measured on the shipped Indoor model (sound
            refinement alone, 15 s per property, loaded 2-core machine):
            ``"try"`` certified 93.3 / 99.4 % of p2 / p4 where ``"widest"``
            certified 82.0 / 88.3 %.
        try_sides: with ``"try"``, only the parent's best this many sides
            (by its trial scores) are tried (0: every side); every
            ``try_full_every`` levels all sides are tried again.  Measured on
            Indoor p2 (15 s, loaded machine): all sides 92.8 %, 4 -> 93.7 %,
            3 -> 95.5 %, 2 -> 96.2 %, 1 -> 89.7 % certified.
        try_full_every: see ``try_sides``.
        split_witness: how a box with a witness (a falsifier's or the exact
            stage's violating input) is split: ``"smart"`` halves the side
            along which the unsafe margin changes most at the witness
            (:func:`fearl.certify.eprove.split_smart`, ``enumerate``'s cut);
            ``"trial"`` uses ``refine``'s cut like any other box.  Measured
            (2026-12-22, 15 s per property, in-process, 2-core machine):
            ``"smart"`` certified as much or more on all 8 properties tried
            (``models/indoor_sft`` p1 / p2 / p4 / p5: 95.5 -> 96.7, 95.5 ->
            95.6, 84.4 -> 90.7, 98.6 -> 99.3 %; ``models/indoor``: 97.3 ->
            98.1, 96.5 -> 96.7, 99.3 -> 99.4, 98.5 -> 99.1 %) with 15-50 %
            fewer boxes: near a witness the bounds straddle zero, so the
            trial's margins do not say where the unsafe part is.
        box_falsify: random points of ``box x Z`` (plus sign-gradient
            steps) searched for a witness in every open box before it is
            sampled or split (0: none); a box with a witness is not sampled.
        screen_points: the first this many points of a sampled box are
            decided first; a box with a violating one is not decided further
            (it cannot be certified).
        z_split_rounds: rounds of batched z-splitting (all open points of a
            chunk together, one bounds call per round) after the falsifier.
        rescue_max: a box with more points open after bounds than this gets
            only this many of them falsified (to find a witness) and no
            z-splitting: it cannot be accepted cheaply, it is split.
        exact_points: decide sampled points that bounds and the falsifier
            leave open with the exact backend (else the box is not accepted).
        exact_points_max: only when a box has at most this many open points
            (more: the box is split instead; exact calls are costly).
        point_timeout: seconds of the exact backend per such point.
        falsify_random: random z tried per sampled point.
        pgd_steps: projected sign-gradient steps over z per point.
        joint_z: sample ``(s, z)`` jointly (the paper's reading): the
            guarantee then covers the joint (s, z) volume, NOT "for all z".
        time_budget: seconds for the whole run (``None``: no limit beyond
            ``timeout``); open boxes become undecided when it runs out.
        exact_boxes: ``"on"``: from ``exact_from_depth`` on, an open box
            without a witness is decided over ``box x Z`` by the exact backend
            (branch and bound, then the MILP; ``box_timeout`` seconds) before it
            is sampled or split: certified EXACT (a proof), or it gets a
            replayed witness and is split.  This is
            :mod:`fearl.certify.enumerate`'s step inside eprove's sound
            refinement.  ``"stalled"``: only boxes on which the trial split
            stalls -- no tried half is proved and the best half's worst margin
            is still at least ``stall_ratio`` times the box's own (negative)
            margin, i.e. cutting ``s`` removes little of the bounds' slack
            (with ``refine = "widest"`` there is no trial: every such box, as
            ``"on"``).  ``"off"``: never.  ``"auto"`` (default): ``"on"`` when
            ``Z`` has at most ``exact_auto_max_dc`` dimensions of nonzero width,
            else ``"stalled"``.
            Measured (2-core machine, docs/eprove.md "Exact boxes"): Outdoor
            (``d_c = 2``) 62.0 -> 87.0 % certified in 163 s with ``"on"``
            (``enumerate``: 90.7 % beside it).  Indoor (``d_c = 12``, 76 s,
            2026-12-22, with ``split_witness = "smart"``): ``models/indoor_sft``
            off 94.07 %, on 96.88 %, stalled 96.65-96.81 % (three runs;
            ``enumerate`` 96.84-96.88 % back to back);
            ``models/indoor`` stalled 98.10 % (off 97.98 % before the smart
            split; on was worse per property: 94.7 against 98.1 % on p1 in
            15 s, where each exact call costs ~55 ms and decides one small box
            that a few more batched trial splits would have proved).
        exact_from_depth: see ``exact_boxes``.
        exact_auto_max_dc: see ``exact_boxes``.
        stall_ratio: see ``exact_boxes`` (``"stalled"``).  Measured per
            property (15 s, 2026-12-22): 0.8 left ``models/indoor_sft`` p4 at
            89.8 % (0.5: 96.5 %), and calling exact on every box whose trial
            proved no half (no ratio test) cost ``models/indoor`` 1-2 points
            on p1 / p2 / p5.
        box_timeout: seconds of the exact backend per box (``exact_boxes``).
        shards: cut each property's precondition into this many pieces,
            certified independently (:mod:`fearl.certify.shards`), so that
            ``workers`` processes can share ONE property.  Each piece gets its
            own random stream and ``1/shards`` of ``max_boxes`` (the union
            bound still counts every sampled box of the property).  The
            certificate depends on ``shards``, never on the worker count.
    """

    rho: float = 0.005
    delta: float = 0.9999
    n_points: int | None = 3500
    max_boxes: int | None = None
    max_depth: int = 20
    drop_share: float = 0.01
    split: str = "distr"
    prove_boxes: bool = True
    refine: str = "try"
    try_sides: int = 2
    try_full_every: int = 4
    split_witness: str = "smart"
    box_falsify: int = 32
    screen_points: int = 256
    sample_from_depth: int = 20
    z_split_rounds: int = 2
    rescue_max: int = 64
    exact_points: bool = True
    exact_points_max: int = 8
    point_timeout: float = 0.1
    falsify_random: int = 8
    pgd_steps: int = 8
    joint_z: bool = False
    time_budget: float | None = None
    exact_boxes: str = "auto"
    exact_from_depth: int = 6
    exact_auto_max_dc: int = 4
    stall_ratio: float = 0.5
    box_timeout: float = 0.5
    shards: int = 1

    def __post_init__(self) -> None:
        errs = []
        _check_shards(self.shards, errs)
        if self.exact_boxes not in EXACT_BOX_MODES + ("auto",):
            errs.append(f"exact_boxes must be 'auto', 'on', 'stalled' or 'off', got {self.exact_boxes!r}")
        if not 0 < self.stall_ratio <= 1:
            errs.append(f"stall_ratio must be in (0, 1], got {self.stall_ratio!r}")
        if self.exact_from_depth < 0 or self.exact_auto_max_dc < 0:
            errs.append("exact_from_depth >= 0 and exact_auto_max_dc >= 0 are required")
        if self.box_timeout <= 0:
            errs.append(f"box_timeout must be > 0, got {self.box_timeout!r}")
        if not 0 < self.rho < 1:
            errs.append(f"rho must be in (0, 1), got {self.rho!r}")
        if not 0 < self.delta < 1:
            errs.append(f"delta must be in (0, 1), got {self.delta!r}")
        if self.n_points is not None and self.n_points < 1:
            errs.append("n_points must be >= 1")
        if self.max_boxes is not None and self.max_boxes < 1:
            errs.append("max_boxes must be >= 1")
        if self.max_depth < 0:
            errs.append("max_depth must be >= 0")
        if not 0 <= self.drop_share < 1:
            errs.append("drop_share must be in [0, 1)")
        if self.split not in SPLITS:
            errs.append(f"split must be one of {', '.join(SPLITS)}, got {self.split!r}")
        if self.split_witness not in ("smart", "trial"):
            errs.append(f"split_witness must be 'smart' or 'trial', got {self.split_witness!r}")
        if self.refine not in REFINES:
            errs.append(f"refine must be one of {', '.join(REFINES)}, got {self.refine!r}")
        if self.box_falsify < 0 or self.screen_points < 1 or self.try_sides < 0 or self.try_full_every < 1:
            errs.append("box_falsify >= 0, screen_points >= 1, try_sides >= 0 and try_full_every >= 1 are required")
        if self.point_timeout <= 0 or self.falsify_random < 0 or self.pgd_steps < 0 or self.z_split_rounds < 0 or self.sample_from_depth < 0 or self.exact_points_max < 0 or self.rescue_max < 1:
            errs.append("point_timeout > 0, falsify_random >= 0 and pgd_steps >= 0 are required")
        if self.time_budget is not None and self.time_budget <= 0:
            errs.append("time_budget must be > 0")
        if not errs and self.n_points is None and self.max_boxes is None:
            errs.append("give n_points or max_boxes (or both)")
        if not errs and 0 < self.rho < 1 and 0 < self.delta < 1:
            if self.n_points is not None and self.max_boxes is not None:
                need = stats.samples_needed(self.rho, self.delta, self.max_boxes)
                if self.n_points < need:
                    errs.append(
                        f"n_points={self.n_points} is too few for max_boxes={self.max_boxes} at rho={self.rho}, "
                        f"delta={self.delta}: need >= {need} (or max_boxes <= "
                        f"{stats.max_boxes_covered(self.rho, self.delta, self.n_points)})"
                    )
            elif self.n_points is not None and stats.max_boxes_covered(self.rho, self.delta, self.n_points) < 1:
                errs.append(
                    f"n_points={self.n_points} cannot give delta={self.delta} at rho={self.rho} even for one box "
                    f"(need >= {stats.samples_needed(self.rho, self.delta, 1)})"
                )
        if not errs and self.shards > self.box_budget:
            errs.append(f"shards={self.shards} is more than the box budget max_boxes={self.box_budget}: every "
                        "shard needs at least one box")
        if errs:
            raise ValueError("; ".join(errs))

    def exact_boxes_for(self, z_box) -> str:
        """The exact box stage's mode (``"on"``, ``"stalled"`` or ``"off"``) for a property whose context
        box is ``z_box``."""
        if self.exact_boxes != "auto":
            return self.exact_boxes
        wide = int(np.count_nonzero(np.asarray(z_box.hi) > np.asarray(z_box.lo)))
        return "on" if wide <= self.exact_auto_max_dc else "stalled"

    @property
    def points(self) -> int:
        """Samples per box actually used."""
        if self.n_points is not None:
            return self.n_points
        return stats.samples_needed(self.rho, self.delta, self.box_budget)

    @property
    def box_budget(self) -> int:
        """Most boxes sampled per property run (the union-bound count)."""
        if self.max_boxes is not None:
            return self.max_boxes
        return stats.max_boxes_covered(self.rho, self.delta, self.n_points)  # type: ignore[arg-type]

    def resolved(self) -> dict:
        """The config with derived ``n_points``/``max_boxes`` filled in (JSON-ready)."""
        from dataclasses import asdict

        d = asdict(self)
        d["n_points"] = self.points
        d["max_boxes"] = self.box_budget
        return d


@dataclass(frozen=True)
class EnumerateConfig:
    """Exact enumeration (backend ``"enumerate"``): every box decided over box x Z.

    Attributes:
        max_depth: deepest split; open boxes there get the exact backend.
        max_boxes: most boxes alive at once (work budget); beyond it open
            boxes are no longer split but handed to the exact backend.
        box_timeout: seconds of the exact backend (``bab.decide``) per box.
        exact_from_depth: call the exact backend on open boxes from this
            depth on (before it, open boxes are just split: cheaper).
        refine_refuted: keep splitting refuted boxes (to localise the unsafe
            part) until ``max_depth`` / the box budget.
        falsify_samples: random (s, z) points per open box per level.
        pgd_steps: sign-gradient steps of the falsifier per open box.
        time_budget: seconds for the whole run (``None``: only ``timeout``).
        shards: cut each property's precondition into this many pieces,
            enumerated independently (:mod:`fearl.certify.shards`) so that
            ``workers`` processes can share ONE property; each gets its own
            random stream and ``1/shards`` of ``max_boxes``.  The certificate
            depends on ``shards``, never on the worker count.
    """

    max_depth: int = 20
    max_boxes: int = 20000
    box_timeout: float = 0.5
    exact_from_depth: int = 6
    refine_refuted: bool = True
    falsify_samples: int = 32
    pgd_steps: int = 8
    time_budget: float | None = None
    shards: int = 1

    def __post_init__(self) -> None:
        errs = []
        _check_shards(self.shards, errs)
        if not errs and self.shards > self.max_boxes:
            errs.append(f"shards={self.shards} is more than max_boxes={self.max_boxes}: every shard needs a box")
        if self.max_depth < 0 or self.max_boxes < 1 or self.exact_from_depth < 0:
            errs.append("max_depth >= 0, max_boxes >= 1 and exact_from_depth >= 0 are required")
        if self.box_timeout <= 0 or self.falsify_samples < 0 or self.pgd_steps < 0:
            errs.append("box_timeout > 0, falsify_samples >= 0 and pgd_steps >= 0 are required")
        if self.time_budget is not None and self.time_budget <= 0:
            errs.append("time_budget must be > 0")
        if errs:
            raise ValueError("; ".join(errs))

    def resolved(self) -> dict:
        from dataclasses import asdict

        return asdict(self)


@dataclass(frozen=True)
class CrossCheckConfig:
    """Exact re-decision of accepted probabilistic boxes (the false-positive check).

    Attributes:
        engine: ``"exact"`` (branch and bound) or ``"milp"``.
        max_boxes: boxes re-decided per property (``None``: all); when fewer
            than the accepted boxes, a seeded uniform random sample is taken.
        box_timeout: seconds per box.
        volume_samples: sensor points sampled (and decided for all z) in each
            box found violating, to estimate its violating volume share.
        time_budget: seconds for the whole cross-check per property.
    """

    engine: str = "exact"
    max_boxes: int | None = None
    box_timeout: float = 2.0
    volume_samples: int = 400
    time_budget: float | None = 120.0

    def __post_init__(self) -> None:
        if self.engine not in ("exact", "milp"):
            raise ValueError(f"engine must be 'exact' or 'milp', got {self.engine!r}")
        if self.max_boxes is not None and self.max_boxes < 1:
            raise ValueError("max_boxes must be >= 1")
        if self.box_timeout <= 0 or self.volume_samples < 0:
            raise ValueError("box_timeout > 0 and volume_samples >= 0 are required")
        if self.time_budget is not None and self.time_budget <= 0:
            raise ValueError("time_budget must be > 0")
