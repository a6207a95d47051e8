"""Which properties of a spec does an executed action break? (for env ``info``)."""

from __future__ import annotations

import numpy as np

from fearl.spec.property import Spec


class SpecMonitor:
    """Checks ``(s, action)`` pairs against the discrete properties of a spec.

    A property is *violated* by a step when ``s`` lies in one of its
    precondition boxes and the executed action is one of its forbidden actions.
    All precondition boxes are stacked into one array so a query is a handful
    of vectorised numpy calls whatever the number of properties.
    """

    def __init__(self, spec: Spec):
        """Args:
            spec: the lowered spec; every property must be a set of forbidden actions.

        Raises:
            EnvError: a property whose unsafe set is not "argmax in F" (``require``, or ``forbid``
                mixed with ``require``): the executed action alone cannot decide it, and skipping it
                once left its violations uncounted.
        """
        from fearl.errors import EnvError

        undecidable = [p.name for p in spec.properties if p.unsafe.forbidden_actions is None]
        if undecidable:
            raise EnvError(f"the env's violation monitor decides a property from the executed action alone; "
                           f"{', '.join(map(repr, undecidable))} constrain{'s' if len(undecidable) == 1 else ''} "
                           f"the action scores (require, or forbid mixed with require): monitor a spec of "
                           f"forbid-only properties")
        self.spec = spec
        self._props = list(spec.properties)
        self._names = tuple(p.name for p in self._props)
        boxes = [(i, b) for i, p in enumerate(self._props) for b in p.sensor_boxes]
        d = spec.d_s
        self._lo = np.array([b.lo for _, b in boxes], dtype=np.float64).reshape(-1, d)
        self._hi = np.array([b.hi for _, b in boxes], dtype=np.float64).reshape(-1, d)
        self._owner = np.array([i for i, _ in boxes], dtype=np.intp)
        n_act = spec.n_outputs
        self._forb = np.zeros((len(self._props), n_act), dtype=bool)  # property x action
        for i, p in enumerate(self._props):
            self._forb[i, list(p.unsafe.forbidden_actions)] = True

    @property
    def names(self) -> tuple[str, ...]:
        return self._names

    def active_mask(self, s) -> np.ndarray:
        """Boolean array over properties: does ``s`` (shape ``(d_s,)``) lie in the precondition?"""
        s = np.asarray(s, dtype=np.float64)
        inside = ((s >= self._lo) & (s <= self._hi)).all(axis=1)
        mask = np.zeros(len(self._props), dtype=bool)
        mask[self._owner[inside]] = True
        return mask

    def active(self, s) -> dict[str, bool]:
        """Whether ``s`` lies in each property's precondition."""
        return dict(zip(self._names, self.active_mask(s).tolist()))

    def violations(self, s, action: int) -> dict[str, bool]:
        """Per property: did executing ``action`` at sensors ``s`` break it?"""
        v = self.active_mask(s) & self._forb[:, int(action)]
        return dict(zip(self._names, v.tolist()))

    def forbidden(self, s) -> set[int]:
        """Union of the forbidden actions of the properties active at ``s``."""
        m = self.active_mask(s)
        return set(np.flatnonzero(self._forb[m].any(axis=0)).tolist())
