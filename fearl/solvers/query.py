"""The one question every verification backend answers.

Is there an input ``x`` with ``lo <= x <= hi`` whose output ``f(x)`` lies in
the unsafe set (some polytope ``A_k y <= b_k``)?  *No* means the property
holds on the whole box; *yes* comes with a witness.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fearl.box import Box
from fearl.spec.property import Polytope, Property, UnsafeSet


@dataclass(frozen=True, eq=False)
class Query:
    """Input box (all network inputs, sensors then context) and unsafe output set.

    Attributes:
        box: full input box, dim ``n_inputs``.
        unsafe: outputs that violate.
        name: label for reports (property name, sub-box id...).
        d_s: how many leading coordinates are safety sensors (rest is ``z``);
             only used for reporting counterexamples as ``(s, z)``.
    """

    box: Box
    unsafe: UnsafeSet
    name: str = ""
    d_s: int | None = None

    @property
    def polytopes(self) -> tuple[Polytope, ...]:
        return self.unsafe.polytopes

    @classmethod
    def from_property(cls, prop: Property, index: int = 0, sensor_box: Box | None = None) -> "Query":
        """Query for ``sensor_box`` (default: the property's ``index``-th box) x ``Z``."""
        sb = prop.sensor_boxes[index] if sensor_box is None else sensor_box
        return cls(sb.concat(prop.z_box), prop.unsafe, name=prop.name, d_s=sb.dim)

    def is_unsafe(self, y) -> np.ndarray | bool:
        return self.unsafe.contains(y)
