"""The one result type every backend returns.

``Status.HOLDS`` (VNN-COMP ``unsat``): no input in the box reaches the unsafe
set, with the strength stated by :class:`Guarantee`.  ``Status.VIOLATED``
(``sat``): a counterexample exists *and was replayed in float64* through the
network.  A witness that fails replay is ``UNKNOWN`` (never ``VIOLATED``), and
a backend exception is ``ERROR`` (never ``HOLDS``).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from fearl.versions import versions


class Status(str, enum.Enum):
    HOLDS = "holds"
    VIOLATED = "violated"
    UNKNOWN = "unknown"
    TIMEOUT = "timeout"
    ERROR = "error"

    @property
    def vnncomp(self) -> str:
        """VNN-COMP word: holds -> unsat, violated -> sat."""
        return {"holds": "unsat", "violated": "sat"}.get(self.value, self.value)


# exit codes and tables of the results: fearl.report

#: The ``fearl verify --json`` schema, one for every backend and mode (docs/result-schema.md, fearl/data/result-schema.json).
RESULT_SCHEMA = "fearl-result/1"

#: Severity order used to combine several results into one top-level status.
_SEVERITY = [Status.HOLDS, Status.UNKNOWN, Status.TIMEOUT, Status.ERROR, Status.VIOLATED]


def combine(statuses) -> Status:
    """Top-level status: violated beats error beats timeout beats unknown beats holds."""
    statuses = list(statuses)
    if not statuses:
        return Status.HOLDS
    return max(statuses, key=_SEVERITY.index)


class GuaranteeKind(str, enum.Enum):
    """Strength of a ``HOLDS``; what each promises is stated in docs/soundness.md.

    Every kind is about the network in *real* arithmetic over the stored
    weights (unless ``fearl verify --semantics float32|float64`` asked for a
    verdict that survives evaluation in that format; the result's stats then
    record ``"semantics"``).
    """

    EXACT = "exact"  # complete & sound decision (MILP/SMT/BaB)
    SOUND_INCOMPLETE = "sound-incomplete"  # bound propagation proved it; "unknown" otherwise
    PROBABILISTIC = "probabilistic"  # sampling; never a proof
    NONE = "none"  # nothing established (unknown/timeout/error)


@dataclass(frozen=True)
class Guarantee:
    """How strong a ``HOLDS`` (or a certified box) is.

    For ``PROBABILISTIC``: with confidence ``delta`` (over the verifier's own
    randomness), at most a fraction ``rho`` of the certified volume violates;
    ``n`` samples per box; ``covers`` says over what the statement is made.
    """

    kind: GuaranteeKind
    rho: float | None = None
    delta: float | None = None
    n: int | None = None
    covers: str | None = None

    def statement(self) -> str:
        if self.kind is GuaranteeKind.PROBABILISTIC:
            return (
                f"probabilistic (not a proof): with confidence {self.delta:.6g}, at most "
                f"{self.rho:.4g} of the certified volume violates ({self.n} samples per box; {self.covers})"
            )
        return {
            GuaranteeKind.EXACT: "exact: formally decided",
            GuaranteeKind.SOUND_INCOMPLETE: "sound: proved by bound propagation",
            GuaranteeKind.NONE: "none",
        }[self.kind]

    def to_json(self) -> dict:
        d = {"kind": self.kind.value, "statement": self.statement()}
        for k in ("rho", "delta", "n", "covers"):
            v = getattr(self, k)
            if v is not None:
                d[k] = v
        return d


EXACT = Guarantee(GuaranteeKind.EXACT)
SOUND = Guarantee(GuaranteeKind.SOUND_INCOMPLETE)
NO_GUARANTEE = Guarantee(GuaranteeKind.NONE)


@dataclass(frozen=True, eq=False)
class Counterexample:
    """A replayed witness: input ``x`` (``s`` then ``z``), outputs in float64.

    Attributes:
        x: full network input, shape ``(n_inputs,)``.
        outputs: ``f(x)`` recomputed in float64.
        d_s: number of sensor coordinates (``s = x[:d_s]``, ``z = x[d_s:]``).
        action: ``argmax(outputs)`` (first maximal index) for discrete specs.
        disjunct: index of the unsafe polytope it lands in.
        margin: ``max_i (A_i y - b_i)`` of that polytope (``<= 0``: inside).
    """

    x: np.ndarray
    outputs: np.ndarray
    d_s: int | None = None
    action: int | None = None
    disjunct: int | None = None
    margin: float | None = None

    @property
    def s(self) -> np.ndarray:
        return self.x if self.d_s is None else self.x[: self.d_s]

    @property
    def z(self) -> np.ndarray:
        return self.x[:0] if self.d_s is None else self.x[self.d_s :]

    def to_json(self) -> dict:
        d: dict[str, Any] = {"x": self.x.tolist(), "outputs": self.outputs.tolist()}
        if self.d_s is not None:
            d["s"] = self.s.tolist()
            d["z"] = self.z.tolist()
        for k in ("action", "disjunct", "margin"):
            v = getattr(self, k)
            if v is not None:
                d[k] = v
        return d


@dataclass(frozen=True, eq=False)
class Result:
    """Outcome of deciding one query (or one property).

    Attributes:
        status: see :class:`Status`.
        guarantee: strength of a ``HOLDS``; ``NO_GUARANTEE`` otherwise.
        backend: which engine decided it (``"milp"``, ``"z3"``, ``"bab"``...).
        counterexample: replayed witness when ``VIOLATED``.
        name: property / query label.
        seconds: wall-clock time.
        seed: the seed used by randomised parts (``None`` if none).
        reason: why ``UNKNOWN``/``ERROR``/``TIMEOUT`` (human-readable).
        stats: backend counters (nodes, LPs, ...).
        versions: library versions.
    """

    status: Status
    guarantee: Guarantee = NO_GUARANTEE
    backend: str = ""
    counterexample: Counterexample | None = None
    name: str = ""
    seconds: float = 0.0
    seed: int | None = None
    reason: str = ""
    stats: Mapping[str, Any] = field(default_factory=dict)
    versions: Mapping[str, str] = field(default_factory=versions)

    def __post_init__(self) -> None:
        if self.status is Status.VIOLATED and self.counterexample is None:
            raise ValueError("a VIOLATED result needs a replayed counterexample")
        if self.status is not Status.HOLDS and self.guarantee.kind not in (GuaranteeKind.NONE,):
            object.__setattr__(self, "guarantee", NO_GUARANTEE)

    def to_json(self) -> dict:
        d: dict[str, Any] = {
            "name": self.name,
            "status": self.status.value,
            "guarantee": self.guarantee.to_json(),
            "backend": self.backend,
            "seconds": round(self.seconds, 6),
            "seed": self.seed,
            "stats": jsonable(dict(self.stats)),
            "versions": dict(self.versions),
        }
        if self.reason:
            d["reason"] = self.reason
        if self.counterexample is not None:
            d["counterexample"] = self.counterexample.to_json()
        return d


def jsonable(v):
    """Plain JSON data from nested dicts/lists/numpy values (non-finite floats -> None)."""
    if isinstance(v, dict):
        return {str(k): jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [jsonable(x) for x in v]
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, np.ndarray):
        return jsonable(v.tolist())
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v

