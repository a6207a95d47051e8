"""Which properties of a spec does an executed action break? (for env ``info``)."""

from __future__ import annotations

import numpy as np

from fearl.spec.property import Spec


class SpecMonitor:
    """Checks ``(s, action)`` pairs against the discrete properties of a spec.

    A property is *violated* by a step when ``s`` lies in one of its
    precondition boxes and the executed action is one of its forbidden actions.
    """

    def __init__(self, spec: Spec):
        self.spec = spec
        self._props = [p for p in spec.properties if p.unsafe.forbidden_actions is not None]
        self._los = [np.stack([b.lo for b in p.sensor_boxes]) for p in self._props]
        self._his = [np.stack([b.hi for b in p.sensor_boxes]) for p in self._props]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self._props)

    def active(self, s) -> dict[str, bool]:
        """Whether ``s`` (shape ``(d_s,)``) lies in each property's precondition."""
        s = np.asarray(s, dtype=np.float64)
        return {
            p.name: bool(np.any(np.all((s >= lo) & (s <= hi), axis=1)))
            for p, lo, hi in zip(self._props, self._los, self._his)
        }

    def violations(self, s, action: int) -> dict[str, bool]:
        """Per property: did executing ``action`` at sensors ``s`` break it?"""
        act = self.active(s)
        return {p.name: act[p.name] and int(action) in p.unsafe.forbidden_actions for p in self._props}

    def forbidden(self, s) -> set[int]:
        """Union of the forbidden actions of the properties active at ``s``."""
        act = self.active(s)
        out: set[int] = set()
        for p in self._props:
            if act[p.name]:
                out.update(p.unsafe.forbidden_actions)
        return out
