"""Axis-aligned boxes ``{x : lo <= x <= hi}`` (closed on both sides)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def _frozen(a) -> np.ndarray:
    a = np.array(a, dtype=np.float64, copy=True).reshape(-1)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Box:
    """A closed hyper-rectangle.

    Attributes:
        lo: lower corner, shape ``(d,)``, float64, read-only.
        hi: upper corner, shape ``(d,)``, float64, read-only; ``lo <= hi``
            is *not* enforced here (validation reports empty boxes with a
            location); use :attr:`is_empty`.
    """

    lo: np.ndarray
    hi: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "lo", _frozen(self.lo))
        object.__setattr__(self, "hi", _frozen(self.hi))
        if self.lo.shape != self.hi.shape:
            raise ValueError(f"box corners differ in shape: {self.lo.shape} vs {self.hi.shape}")

    @property
    def dim(self) -> int:
        return int(self.lo.shape[0])

    @property
    def is_empty(self) -> bool:
        return bool(np.any(self.lo > self.hi))

    @property
    def widths(self) -> np.ndarray:
        return self.hi - self.lo

    def volume(self) -> float:
        return float(np.prod(np.maximum(self.widths, 0.0)))

    def contains(self, x, tol: float = 0.0) -> np.ndarray | bool:
        """Membership of points ``x`` (shape ``(d,)`` or ``(n, d)``)."""
        x = np.asarray(x, dtype=np.float64)
        ok = np.all((x >= self.lo - tol) & (x <= self.hi + tol), axis=-1)
        return bool(ok) if ok.ndim == 0 else ok

    def intersect(self, other: "Box") -> "Box":
        return Box(np.maximum(self.lo, other.lo), np.minimum(self.hi, other.hi))

    def concat(self, other: "Box") -> "Box":
        """The product box ``self x other`` (coordinates of ``self`` first)."""
        return Box(np.concatenate([self.lo, other.lo]), np.concatenate([self.hi, other.hi]))

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Box) and np.array_equal(self.lo, other.lo) and np.array_equal(self.hi, other.hi)

    def __hash__(self) -> int:
        return hash(((self.lo + 0.0).tobytes(), (self.hi + 0.0).tobytes()))  # -0.0 == 0.0: one hash

    def __repr__(self) -> str:
        pairs = ", ".join(f"[{a:g}, {b:g}]" for a, b in zip(self.lo, self.hi))
        return f"Box({pairs})"

    def to_json(self) -> dict:
        return {"lo": self.lo.tolist(), "hi": self.hi.tolist()}

    @classmethod
    def from_json(cls, d: dict) -> "Box":
        return cls(d["lo"], d["hi"])
