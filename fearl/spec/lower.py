"""Stage 5: a resolved, validated spec -> immutable :class:`~fearl.spec.property.Spec`.

Lowering rules (documented in docs/spec-language.md):

* Preconditions are normalised to DNF (:mod:`fearl.spec.dnf`); every disjunct
  is one box over **all** ``d_s`` sensors (a sensor a disjunct does not
  mention takes its declared domain).
* ``(forbid A...)`` -> :meth:`UnsafeSet.from_forbidden_actions` (ties unsafe).
* ``(require F)`` -> the unsafe set is the DNF of ``not F`` where each negated
  atom is **non-strict**: ``not (e <= c)`` is lowered to ``e >= c``.  The
  boundary therefore counts as unsafe, which is conservative (a verifier may
  report a violation exactly on the boundary; it never misses one).
* Several postconditions in one property must all hold: the unsafe sets are
  united.

The boxes and polytopes are built by :func:`fearl.spec.resolve.resolve`;
this stage only assembles them into the Spec and sets its digest.
"""

from __future__ import annotations

import hashlib
from dataclasses import replace

from fearl.box import Box
from fearl.errors import ErrorList
from fearl.spec import ast as A
from fearl.spec.printer import format_spec
from fearl.spec.property import Polytope, Property, Spec, UnsafeSet
from fearl.spec.resolve import Resolved
from fearl.spec.validate import Analysis, analyze

__all__ = ["lower", "lower_analysis", "spec_digest"]


def spec_digest(spec) -> str:
    """sha256 of the canonical printed text of the lowered spec (comments and sugar do not matter)."""
    return hashlib.sha256(format_spec(spec).encode("utf-8")).hexdigest()


def lower(ast: A.SpecAST, source: str | None = None) -> Spec:
    """Validate and lower a syntax tree (analysed once: see :func:`fearl.spec.validate.analyze`).

    Args:
        ast: from :func:`fearl.spec.parser.parse_spec`.
        source: path recorded in :attr:`Spec.source` (default: ``ast.filename``
            unless it is ``"<string>"``).

    Returns:
        The immutable :class:`~fearl.spec.property.Spec` (``digest`` set).

    Raises:
        SpecError / ErrorList: every error diagnostic of
        :func:`fearl.spec.validate.validate` (warnings do not raise).
    """
    if source is None and ast.filename != "<string>":
        source = ast.filename
    return lower_analysis(analyze(ast), source)


def lower_analysis(analysis: Analysis, source: str | None = None) -> Spec:
    """The Spec of an :class:`~fearl.spec.validate.Analysis` (no check is re-run).

    Args:
        analysis: from :func:`fearl.spec.validate.analyze`.
        source: path recorded in :attr:`Spec.source`.

    Raises:
        SpecError / ErrorList: the analysis has error diagnostics.
    """
    ErrorList.raise_if_any([d.to_error() for d in analysis.errors])
    spec = _to_spec(analysis.resolved, source)
    return replace(spec, digest=spec_digest(spec))


def _to_spec(r: Resolved, source: str | None) -> Spec:
    n = len(r.output_names)
    props = []
    for p in r.properties:
        if p.forbidden is not None and not p.polytopes:
            unsafe = UnsafeSet.from_forbidden_actions(sorted(p.forbidden), n)
        else:
            polys = []
            if p.forbidden:
                polys.extend(UnsafeSet.from_forbidden_actions(sorted(p.forbidden), n).polytopes)
            polys.extend(Polytope(Am, b) for Am, b in p.polytopes)
            unsafe = UnsafeSet(tuple(polys), n, None)
        boxes = tuple(Box(lo, hi) for lo, hi, _ in p.boxes)
        props.append(Property(p.name, boxes, Box(p.z_lo, p.z_hi), unsafe, p.loc))
    return Spec(
        sensor_names=tuple(r.sensor_names),
        sensor_domain=Box(r.sensor_lo, r.sensor_hi),
        z_box=Box(r.z_lo, r.z_hi),
        output_names=tuple(r.output_names),
        discrete_actions=r.discrete,
        properties=tuple(props),
        source=source,
    )
