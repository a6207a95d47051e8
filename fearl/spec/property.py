"""Lowered, solver-ready properties.

Polarity is in the names: a :class:`UnsafeSet` is the set of network outputs
that *violate* a property; a property **holds** on its precondition when no
input there maps into the unsafe set.

Module S properties are ``s in R  =>  f(s, z) not in U`` **for every** ``z`` in
the context box ``Z``.  Lowering a :class:`Property` gives one
:class:`~fearl.solvers.query.Query` per precondition box: ``R_k x Z``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fearl.box import Box
from fearl.errors import SourceLocation


@dataclass(frozen=True, eq=False)
class Polytope:
    """``{y : A y <= b}`` over the network outputs (an *unsafe* disjunct).

    Attributes:
        A: shape ``(m, n_outputs)``; ``b``: shape ``(m,)``.  ``m == 0`` means
           "every output is unsafe".
    """

    A: np.ndarray
    b: np.ndarray

    def __post_init__(self) -> None:
        A = np.array(self.A, dtype=np.float64, copy=True)
        if A.ndim == 1:
            A = A.reshape(1, -1) if A.size else A.reshape(0, 0)
        b = np.array(self.b, dtype=np.float64, copy=True).reshape(-1)
        if A.shape[0] != b.shape[0]:
            raise ValueError(f"polytope rows: A has {A.shape[0]}, b has {b.shape[0]}")
        A.setflags(write=False)
        b.setflags(write=False)
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "b", b)

    def contains(self, y, tol: float = 0.0) -> np.ndarray | bool:
        """Whether outputs ``y`` (``(n,)`` or ``(batch, n)``) lie in the polytope."""
        y = np.asarray(y, dtype=np.float64)
        if self.A.shape[0] == 0:
            r = np.ones(y.shape[:-1], dtype=bool)
        else:
            r = np.all(y @ self.A.T - self.b <= tol, axis=-1)
        return bool(r) if np.ndim(r) == 0 else r

    def margin(self, y) -> np.ndarray:
        """``max_i (A_i y - b_i)``: ``<= 0`` inside (unsafe), ``> 0`` outside."""
        y = np.asarray(y, dtype=np.float64)
        if self.A.shape[0] == 0:
            return np.full(y.shape[:-1], -np.inf)
        return np.max(y @ self.A.T - self.b, axis=-1)

    def to_json(self) -> dict:
        return {"A": self.A.tolist(), "b": self.b.tolist()}


@dataclass(frozen=True, eq=False)
class UnsafeSet:
    """Union of polytopes over the outputs: the outputs that violate a property.

    Attributes:
        polytopes: the unsafe disjuncts.
        n_outputs: output dimension the polytopes are written for.
        forbidden_actions: when the property came from ``argmax not in F``, the
            sorted action indices ``F``; then polytope ``k`` is "action
            ``F[k]`` scores >= every allowed action" (ties count as unsafe).
    """

    polytopes: tuple[Polytope, ...]
    n_outputs: int
    forbidden_actions: tuple[int, ...] | None = None

    @classmethod
    def from_forbidden_actions(cls, forbidden, n_actions: int) -> "UnsafeSet":
        """Unsafe iff some forbidden action's score >= every allowed one's."""
        forb = tuple(sorted(set(int(a) for a in forbidden)))
        allowed = [b for b in range(n_actions) if b not in forb]
        polys = []
        for a in forb:
            A = np.zeros((len(allowed), n_actions))
            for r, b in enumerate(allowed):
                A[r, b] = 1.0  # y_b - y_a <= 0
                A[r, a] = -1.0
            polys.append(Polytope(A, np.zeros(len(allowed))))
        return cls(tuple(polys), n_actions, forb)

    def contains(self, y, tol: float = 0.0):
        """Whether outputs ``y`` are unsafe (in some disjunct)."""
        y = np.asarray(y, dtype=np.float64)
        r = np.zeros(y.shape[:-1], dtype=bool)
        for p in self.polytopes:
            r = r | p.contains(y, tol)
        return bool(r) if np.ndim(r) == 0 else r

    def to_json(self) -> dict:
        d: dict = {"n_outputs": self.n_outputs, "polytopes": [p.to_json() for p in self.polytopes]}
        if self.forbidden_actions is not None:
            d["forbidden_actions"] = list(self.forbidden_actions)
        return d


@dataclass(frozen=True, eq=False)
class Property:
    """One lowered safety property of Module S.

    ``for all s in union(sensor_boxes), for all z in z_box: f([s; z]) not in unsafe``.

    Attributes:
        name: identifier from the spec.
        sensor_boxes: the precondition over the safety sensors ``s``
            (a union of boxes, each of dim ``d_s``).
        z_box: the universally quantified context box (dim ``d_c``; may be 0).
        unsafe: outputs that violate the property.
        location: where the property was written, if from a file.
    """

    name: str
    sensor_boxes: tuple[Box, ...]
    z_box: Box
    unsafe: UnsafeSet
    location: SourceLocation | None = field(default=None, compare=False)

    @property
    def d_s(self) -> int:
        return self.sensor_boxes[0].dim if self.sensor_boxes else 0

    @property
    def d_c(self) -> int:
        return self.z_box.dim

    def input_boxes(self) -> tuple[Box, ...]:
        """Full-input boxes ``R_k x Z`` (sensor coordinates first)."""
        return tuple(b.concat(self.z_box) for b in self.sensor_boxes)

    def to_json(self) -> dict:
        return {
            "name": self.name,
            "sensor_boxes": [b.to_json() for b in self.sensor_boxes],
            "z_box": self.z_box.to_json(),
            "unsafe": self.unsafe.to_json(),
        }


@dataclass(frozen=True, eq=False)
class Spec:
    """A validated, lowered property file.

    Attributes:
        sensor_names: names of the ``d_s`` safety-sensor inputs, in input order.
        sensor_domain: the declared domain of ``s`` (dim ``d_s``).
        z_box: the default context box (dim ``d_c``).
        output_names: names of the outputs/actions, index order (len = n_outputs).
        discrete_actions: whether outputs are action scores (argmax picks the action).
        properties: the properties, in file order.
        source: path it was read from (or ``None``).
        digest: sha256 of the canonical printed form (identifies the spec in certificates).
    """

    sensor_names: tuple[str, ...]
    sensor_domain: Box
    z_box: Box
    output_names: tuple[str, ...]
    discrete_actions: bool
    properties: tuple[Property, ...]
    source: str | None = None
    digest: str = ""

    @property
    def d_s(self) -> int:
        return len(self.sensor_names)

    @property
    def d_c(self) -> int:
        return self.z_box.dim

    @property
    def n_inputs(self) -> int:
        return self.d_s + self.d_c

    @property
    def n_outputs(self) -> int:
        return len(self.output_names)

    def conflict_at(self, x) -> tuple[str, ...]:
        """The properties active at input ``x = [s; z]`` when together they forbid every action.

        A property is active at ``x`` when ``s`` lies in one of its sensor
        boxes and ``z`` in its context box.  When the forbidden actions of the
        active properties cover every action, no network can satisfy the spec
        there: a violation at ``x`` is a *spec conflict*, not a fault of the
        network (``fearl-spec check`` reports such overlaps as conflicts).

        Returns:
            The names of the active properties, in spec order, if they forbid
            every action; ``()`` otherwise (also for continuous outputs, or
            when an active property is not of the forbid-actions form).
        """
        if not self.discrete_actions:
            return ()
        x = np.asarray(x, dtype=np.float64).reshape(-1)
        s, z = x[:self.d_s], x[self.d_s:]
        active, forbidden = [], set()
        for p in self.properties:
            if p.z_box.dim != z.size or not p.z_box.contains(z) or not any(b.contains(s) for b in p.sensor_boxes):
                continue
            if p.unsafe.forbidden_actions is None:
                return ()
            active.append(p.name)
            forbidden.update(p.unsafe.forbidden_actions)
        return tuple(active) if active and forbidden >= set(range(self.n_outputs)) else ()

    def property(self, name: str) -> Property:
        for p in self.properties:
            if p.name == name:
                return p
        raise KeyError(name)

    def to_json(self) -> dict:
        return {
            "source": self.source,
            "digest": self.digest,
            "sensors": list(self.sensor_names),
            "sensor_domain": self.sensor_domain.to_json(),
            "z_box": self.z_box.to_json(),
            "outputs": list(self.output_names),
            "discrete_actions": self.discrete_actions,
            "properties": [p.to_json() for p in self.properties],
        }
